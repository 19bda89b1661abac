"""One policy-input pipeline for training and acting (agents.policy_input)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from agents.controller import LearnedController  # noqa: E402
from agents.policy_input import PolicyInput  # noqa: E402
from agents.presets import PRETRAINED_DIR  # noqa: E402
from agents.residual import make_base  # noqa: E402
from agents.vec_env import FormationVecEnv  # noqa: E402


@pytest.mark.parametrize(
    "model, kwargs",
    [
        ("mix_residual_ppo", {"k_neighbours": 6, "obstacle_slots": 4}),
        ("triangle_residual_ppo", {}),
    ],
)
def test_training_and_acting_read_the_same_input(model, kwargs):
    scenario = "crowd10" if model.startswith("mix") else "triangle"
    venv = FormationVecEnv(3, base=make_base(formation_env.vector_env(1, scenario=scenario)),
                           scenario=scenario, **kwargs)  # fmt: skip
    venv.seed(5)
    slots = venv.reset()
    controller = LearnedController(venv.core, PRETRAINED_DIR / f"{model}.zip")
    obs, _ = venv.core.reset(seed=5)
    inputs, base = controller.policy_input(obs)
    assert controller.inputs.dim == venv.inputs.dim == slots.shape[1]
    np.testing.assert_array_equal(inputs.reshape(slots.shape), slots)
    np.testing.assert_array_equal(inputs[..., -2:], base.astype(np.float32))


def test_a_knn_env_and_a_full_env_give_the_same_input():
    full = formation_env.vector_env(2, scenario="crowd10")
    knn = formation_env.vector_env(
        2, scenario="crowd10", observation="k_nearest", k_neighbours=6
    )
    a = PolicyInput(full.task.layout, 6)(full.reset(seed=1)[0])
    b = PolicyInput(knn.task.layout, 6)(knn.reset(seed=1)[0])
    assert a.dtype == b.dtype == np.float32
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_base_actions_must_match_the_policy_kind():
    env = formation_env.vector_env(1, scenario="triangle")
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="needs base actions"):
        PolicyInput(env.task.layout, residual=True)(obs)
    with pytest.raises(ValueError, match="reads no base actions"):
        PolicyInput(env.task.layout)(obs, np.zeros((1, 3, 2)))
    plain = PolicyInput(env.task.layout)
    assert plain(obs) is obs and plain.dim == env.task.obs_dim

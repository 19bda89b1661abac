"""The compiled act path of learned controllers equals SB3's policy to 1e-5."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402

import formation_env  # noqa: E402
from agents.controller import LearnedController  # noqa: E402
from agents.inference import compile_policy, compiled  # noqa: E402
from agents.presets import PRETRAINED_DIR  # noqa: E402

torch.set_num_threads(1)

TOL = 1e-5
MODELS = sorted(PRETRAINED_DIR.glob("*.zip"))
SCENARIOS_PER_MIX_MODEL = ("pair", "crowd10", "obstacle_field", "corridor")
"""Scenarios of a model covering many: pairs, a crowd with padding-free slots,
obstacle slots in use, and a corridor."""


def _scenarios(path: Path) -> list[str]:
    meta = json.loads(path.with_suffix(".json").read_text())
    covered = meta.get("scenarios") or [meta["scenario"]]
    picked = [s for s in SCENARIOS_PER_MIX_MODEL if s in covered]
    return picked or covered[:1]


def _rollout_inputs(controller: LearnedController, env, steps: int) -> np.ndarray:
    """Policy inputs ``(rows, dim)`` met along the controller's own rollout."""
    obs, _ = env.reset(seed=3)
    rows = []
    for t in range(steps):
        inputs, _ = controller.policy_input(obs)
        if t % 5 == 0:
            rows.append(inputs.reshape(-1, inputs.shape[-1]))
        obs, *_ = env.step(controller.act_batch(obs))
    return np.concatenate(rows)


def _reference(policy, flat: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return policy._predict(torch.as_tensor(flat), deterministic=True).numpy()


@pytest.mark.parametrize("path", MODELS, ids=[p.stem for p in MODELS])
def test_shipped_models_match_sb3(path: Path) -> None:
    assert MODELS, "no shipped models found"
    for scenario in _scenarios(path):
        env = formation_env.vector_env(4, scenario=scenario)
        controller = LearnedController(env, path)
        flat = _rollout_inputs(controller, env, 60)
        assert len(flat) >= 48
        fast = compile_policy(controller.model.policy)
        assert fast is not None, f"{path.name} has no compiled path"
        got = fast(flat)
        want = _reference(controller.model.policy, flat)
        assert got.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL, err_msg=scenario)


def test_controller_acts_through_compiled_path_with_same_actions() -> None:
    env = formation_env.vector_env(3, scenario="triangle")
    controller = formation_env.load_controller("ppo", env)
    obs, _ = env.reset(seed=1)
    inputs, _ = controller.policy_input(obs)
    flat = inputs.reshape(-1, inputs.shape[-1])
    assert compiled(controller.model.policy) is compiled(controller.model.policy)
    want = np.clip(_reference(controller.model.policy, flat), -1, 1).reshape(3, 3, 2)
    np.testing.assert_allclose(controller.act_batch(obs), want, rtol=0, atol=TOL)


def test_weights_changed_in_place_are_picked_up() -> None:
    """A policy still training (DAgger, evaluations) acts with its latest weights."""
    env = formation_env.vector_env(2, scenario="triangle")
    controller = formation_env.load_controller("ppo", env)
    policy = controller.model.policy
    obs, _ = env.reset(seed=2)
    before = controller.act_batch(obs)
    first = compiled(policy)
    with torch.no_grad():
        policy.action_net.bias.add_(0.25)
    assert compiled(policy) is not first
    after = controller.act_batch(obs)
    assert not np.allclose(before, after)
    inputs, _ = controller.policy_input(obs)
    want = np.clip(_reference(policy, inputs.reshape(-1, inputs.shape[-1])), -1, 1)
    np.testing.assert_allclose(after.reshape(-1, 2), want, rtol=0, atol=TOL)


def test_other_networks_keep_sb3_path() -> None:
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy
    from torch import nn

    policy = ActorCriticPolicy(
        spaces.Box(-1.0, 1.0, (5,), np.float32),
        spaces.Box(-1.0, 1.0, (2,), np.float32),
        lambda _: 0.0,
        activation_fn=nn.ReLU,
    )
    assert compile_policy(policy) is None
    assert compiled(policy) is None


def test_tanh_matches_torch_over_its_range() -> None:
    from agents.inference import _bias_act

    x = np.linspace(-20.0, 20.0, 40001, dtype=np.float32).reshape(1, -1)
    y = x.copy()
    _bias_act(y, np.zeros(x.shape[1], np.float32), True)
    want = torch.tanh(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(y, want, rtol=0, atol=1e-6)

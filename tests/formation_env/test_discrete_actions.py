"""The optional discrete action set through every shell, TorchRL included."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, parallel_api_test

import formation_env
from formation_env.actions import DISCRETE_ACTIONS, N_DISCRETE

KW = {"scenario": "triangle", "continuous_actions": False, "max_cycles": 40}


def test_the_set_is_stop_and_eight_unit_directions():
    assert DISCRETE_ACTIONS.shape == (N_DISCRETE, 2) == (9, 2)
    assert np.array_equal(DISCRETE_ACTIONS[0], [0.0, 0.0])
    assert np.allclose(np.linalg.norm(DISCRETE_ACTIONS[1:], axis=1), 1.0)
    assert len({tuple(np.round(a, 9)) for a in DISCRETE_ACTIONS}) == 9


def test_pettingzoo_and_gymnasium_checkers_pass():
    parallel_api_test(formation_env.parallel_env(**KW), num_cycles=50)
    api_test(formation_env.env(**KW), num_cycles=50)
    env = gym.make("formation_env/Triangle-v0", continuous_actions=False, max_cycles=40)
    assert isinstance(env.action_space, gym.spaces.MultiDiscrete)
    check_env(env.unwrapped, skip_render_check=True)


def test_an_index_acts_as_its_continuous_action_in_every_shell():
    rng = np.random.default_rng(0)
    indices = rng.integers(0, N_DISCRETE, (30, 2, 3))
    discrete = formation_env.vector_env(2, **KW)
    continuous = formation_env.vector_env(2, scenario="triangle", max_cycles=40)
    a, _ = discrete.reset(seed=5)
    b, _ = continuous.reset(seed=5)
    par = formation_env.parallel_env(**KW)
    p, _ = par.reset(seed=5)
    single = gym.make("formation_env/Triangle-v0", continuous_actions=False, max_cycles=40)
    s, _ = single.reset(seed=5)
    for k in indices:
        a = discrete.step(k)[0]
        b = continuous.step(DISCRETE_ACTIONS[k])[0]
        p = par.step({f"robot_{i}": int(k[0, i]) for i in range(3)})[0]
        s = single.step(k[0])[0]
        assert np.array_equal(a, b)
        assert np.array_equal(a[0], np.stack([p[f"robot_{i}"] for i in range(3)]))
        assert np.array_equal(a[0].ravel(), s)


@pytest.mark.parametrize("bad", [9, -1, 2.5, True, "1", np.nan])
def test_bad_indices_are_refused_and_change_nothing(bad):
    env = formation_env.vector_env(1, **KW)
    env.reset(seed=0)
    poses = env.poses.copy()
    with pytest.raises(ValueError):
        env.step(np.array([[0, 1, bad]], dtype=object) if isinstance(bad, str) else [[0, 1, bad]])
    assert np.array_equal(poses, env.poses)
    par = formation_env.parallel_env(**KW)
    par.reset(seed=0)
    with pytest.raises(ValueError):
        par.step({"robot_0": 0, "robot_1": 1, "robot_2": bad})


def test_make_vec_and_torchrl():
    vec = gym.make_vec("formation_env/Triangle-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       continuous_actions=False, max_cycles=10)  # fmt: skip
    vec.reset(seed=0)
    for _ in range(12):
        vec.step(vec.action_space.sample())
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    env = formation_env.torchrl_env(3, **KW)
    check_env_specs(env)
    td = env.rollout(5, break_when_any_done=False)
    assert td["robot", "action"].shape == (3, 5, 3)


def test_analytic_controllers_refuse_a_discrete_env():
    pytest.importorskip("baselines")
    env = formation_env.parallel_env(**KW)
    with pytest.raises(ValueError, match="continuous_actions=True"):
        formation_env.load_controller("vector_field", env)

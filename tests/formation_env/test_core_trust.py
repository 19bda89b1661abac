"""Trust in the core: a broken state stops the step, a step commits all or nothing,
registries refuse built-in and reserved names, one input convention in every shell."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numba import njit

import formation_env
from formation_env import NonFiniteStateError, TaskHooks
from formation_env.dynamics.base import _MODELS, Dynamics, register_dynamics
from formation_env.dynamics.unicycle import Unicycle
from formation_env.metrics import (
    BUILTIN_NAMES,
    RESERVED_NAMES,
    Metric,
    episode_metrics,
    register_metric,
    unregister_metric,
)
from formation_env.scenarios import SCENARIOS, register_scenario


@njit(cache=False)
def _nan_kernel(active, actions, poses, extra, rs, delay, noise, params):
    for b in range(poses.shape[0]):
        if active[b]:
            poses[b, 0, 0] = np.nan


class _NanDynamics(Unicycle):
    name = "test_nan_dynamics"

    def kernel(self, parallel):
        return _nan_kernel


@pytest.fixture
def nan_dynamics():
    register_dynamics(_NanDynamics)
    yield _NanDynamics.name
    _MODELS.pop(_NanDynamics.name, None)


def _core_state(core):
    return [
        a.copy()
        for a in (core.poses, core.extra, core._rs, core.t, core._acc, core._ring, core.done)
    ]


def _same(before, after):
    return all(np.array_equal(a, b, equal_nan=True) for a, b in zip(before, after, strict=True))


# --------------------------------------------------------------- non-finite state
@pytest.mark.parametrize("num_envs", [1, 3, 9])
def test_a_dynamics_model_that_writes_nan_stops_the_step(nan_dynamics, num_envs):
    env = formation_env.vector_env(num_envs, n_agents=3, dynamics=nan_dynamics)
    env.reset(seed=0)
    before = _core_state(env)
    obs = env.observations
    with pytest.raises(NonFiniteStateError, match="test_nan_dynamics.*robot_0"):
        env.step(np.zeros((num_envs, 3, 2)))
    assert _same(before, _core_state(env))
    assert np.array_equal(obs, env.observations)


def test_nan_state_is_never_scored_in_the_parallel_env(nan_dynamics):
    env = formation_env.parallel_env(n_agents=2, dynamics=nan_dynamics)
    env.reset(seed=0)
    state = env.state()
    with pytest.raises(NonFiniteStateError):
        env.step({a: np.zeros(2) for a in env.agents})
    assert np.array_equal(state, env.state())
    assert env.agents  # the episode did not end as a "success"


class _NanStart(TaskHooks):
    def start(self, rng, task, spawn_radius):
        poses = np.zeros((task.n_agents, 3))
        poses[:, 0] = np.arange(task.n_agents)
        poses[0, 1] = np.nan
        return poses


@pytest.fixture
def nan_start_scenario():
    name = "test_nan_start"
    base = SCENARIOS["pair"]
    register_scenario(dataclasses.replace(base, name=name, hooks=_NanStart()))
    yield name
    SCENARIOS.pop(name, None)


def test_a_start_hook_that_returns_nan_is_refused_naming_the_hook(nan_start_scenario):
    env = formation_env.parallel_env(scenario=nan_start_scenario)
    with pytest.raises(ValueError, match="_NanStart.start.*NaN"):
        env.reset(seed=0)


# --------------------------------------------------------------- atomic steps
class _Boom(Exception):
    pass


def _raising_step(view):
    if (view.t >= 3).any():
        raise _Boom("metric failure")
    return np.zeros(view.poses.shape[0])


@pytest.fixture
def raising_metric():
    register_metric(Metric("test_raises", "raises at t = 3", step=_raising_step))
    yield
    unregister_metric("test_raises")


def test_a_metric_that_raises_leaves_the_step_uncommitted(raising_metric):
    env = formation_env.vector_env(2, n_agents=3)
    env.reset(seed=0)
    for _ in range(2):
        env.step(np.zeros((2, 3, 2)))
    before = _core_state(env)
    with pytest.raises(RuntimeError, match="test_raises") as info:
        env.step(np.full((2, 3, 2), 0.5))
    assert isinstance(info.value.__cause__, _Boom)
    assert _same(before, _core_state(env))
    assert env.t.tolist() == [2, 2]


def test_a_metric_of_the_wrong_shape_is_named():
    register_metric(
        Metric("test_bad_shape", "wrong shape", step=lambda view: np.zeros(7))
    )
    try:
        env = formation_env.vector_env(2, n_agents=3)
        with pytest.raises(ValueError, match="test_bad_shape.*shape \\(7,\\)"):
            env.reset(seed=0)
    finally:
        unregister_metric("test_bad_shape")


class _RewardBoom(TaskHooks):
    def rewards(self, view, rewards):
        if (view.t >= 2).any():
            raise _Boom("hook failure")


def test_a_hook_that_raises_leaves_the_step_uncommitted():
    name = "test_reward_boom"
    base = SCENARIOS["triangle"]
    register_scenario(dataclasses.replace(base, name=name, hooks=_RewardBoom()))
    try:
        env = formation_env.vector_env(3, scenario=name)
        env.reset(seed=4)
        env.step(np.zeros((3, 3, 2)))
        before = _core_state(env)
        with pytest.raises(_Boom):
            env.step(np.full((3, 3, 2), 0.3))
        assert _same(before, _core_state(env))
        # and the env goes on as if the failed call never happened
        env2 = formation_env.vector_env(3, scenario="triangle")
        env2.reset(seed=4)
        env2.step(np.zeros((3, 3, 2)))
        assert np.array_equal(env.poses, env2.poses)
    finally:
        SCENARIOS.pop(name, None)


# --------------------------------------------------------------- obstacle starts
def test_obstacles_that_leave_no_room_for_starts_are_refused_at_construction():
    with pytest.raises(ValueError, match="trial starts are clear.*p = 0"):
        formation_env.parallel_env(n_agents=3, obstacles=[[0.0, 0.0, 0.42]])


def test_an_env_with_obstacles_that_builds_always_resets():
    env = formation_env.vector_env(64, scenario="obstacle_field")
    for seed in range(5):
        env.reset(seed=seed * 64)
    for _ in range(3):
        env.step(np.zeros((64, env.n_agents, 2)))


# --------------------------------------------------------------- registries
@pytest.mark.parametrize(
    "name", ["formation_error", "episode", "controller", "seed", "formation_episode_x", "_x"]
)
def test_register_metric_refuses_reserved_names(name):
    before = [m.name for m in episode_metrics()]
    with pytest.raises(ValueError, match="reserved"):
        register_metric(Metric(name, "x", step=lambda v: np.zeros(v.poses.shape[0])))
    assert [m.name for m in episode_metrics()] == before


def test_register_metric_refuses_builtins_unless_replace():
    metric = Metric("success", "mine", kind="bool", step=lambda v: np.ones(v.poses.shape[0]))
    with pytest.raises(ValueError, match="built-in.*replace=True"):
        register_metric(metric)
    register_metric(metric, replace=True)
    try:
        env = formation_env.vector_env(1, scenario="pair", max_cycles=3)
        env.reset(seed=0)
        for _ in range(3):
            _, _, term, trunc, infos = env.step(np.zeros((1, 2, 2)))
        assert infos["formation_episode"]["success"][0]
    finally:
        unregister_metric("success")
    assert "success" in [m.name for m in episode_metrics()]
    with pytest.raises(ValueError, match="built-in"):
        unregister_metric("success")


def test_register_metric_refuses_a_non_metric():
    with pytest.raises(TypeError, match="Metric"):
        register_metric({"name": "x"})


def test_register_dynamics_refuses_builtins_and_non_models():
    class Other(Unicycle):
        name = "unicycle"

    with pytest.raises(ValueError, match="built-in.*replace=True"):
        register_dynamics(Other)
    assert _MODELS["unicycle"] is Unicycle
    with pytest.raises(TypeError, match="subclass of formation_env.Dynamics"):
        register_dynamics(object)

    class Half(Dynamics):
        name = "test_half"

    with pytest.raises(TypeError, match="must implement"):
        register_dynamics(Half)
    register_dynamics(Other, replace=True)
    try:
        assert _MODELS["unicycle"] is Other
    finally:
        register_dynamics(Unicycle, replace=True)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.one_of(st.sampled_from(sorted(RESERVED_NAMES | set(BUILTIN_NAMES))), st.text(max_size=12)))
def test_metric_names_property(name):
    """Any name: registered (then removable) or refused, never a silent replacement."""
    before = {m.name: m for m in episode_metrics()}
    try:
        metric = Metric(name, "x", step=lambda v: np.zeros(v.poses.shape[0]))
    except ValueError:
        return  # not an identifier
    try:
        register_metric(metric)
    except ValueError:
        assert {m.name: m for m in episode_metrics()} == before
        assert name in before or name in RESERVED_NAMES or name.startswith(("_", "formation_episode"))
        return
    try:
        assert name not in before and name not in RESERVED_NAMES
    finally:
        unregister_metric(name)
    assert {m.name: m for m in episode_metrics()} == before


# --------------------------------------------------------------- one input convention
_BAD_ACTIONS = [np.array(["0.1", "0.2"]), np.array([True, False]), ["0.1", 0.2], [1j, 0.0]]


def _shells():
    yield "parallel", formation_env.parallel_env(scenario="pair")
    yield "aec", formation_env.env(scenario="pair")
    yield "gym", gym.make("formation_env/Pair-v0")
    yield "vector", formation_env.vector_env(1, scenario="pair")
    yield "gym_vector", gym.make_vec(
        "formation_env/Pair-v0", num_envs=1, vectorization_mode="vector_entry_point"
    )


def _step(kind, env, action):
    a = np.asarray(action, dtype=object)
    if kind == "parallel":
        env.step({"robot_0": action, "robot_1": [0.0, 0.0]})
    elif kind == "aec":
        env.step(action)
    elif kind == "gym":
        env.step(np.concatenate([a, np.zeros(2, dtype=object)]) if a.dtype != object else list(action) + [0.0, 0.0])
    elif kind == "vector":
        env.step(np.array([[list(action), [0.0, 0.0]]], dtype=a.dtype))
    else:
        env.step(np.array([list(action) + [0.0, 0.0]], dtype=a.dtype))


@pytest.mark.parametrize("action", _BAD_ACTIONS, ids=["str", "bool", "mixed", "complex"])
def test_every_shell_refuses_the_same_actions(action):
    for kind, env in _shells():
        env.reset(seed=0)
        with pytest.raises(ValueError):
            _step(kind, env, action)


@pytest.mark.parametrize("seed", [np.int64(3), 3])
def test_every_shell_takes_numpy_integer_seeds(seed):
    for _, env in _shells():
        env.reset(seed=seed)


@pytest.mark.parametrize("seed", [True, 3.0, "3"])
def test_every_shell_refuses_non_integer_seeds(seed):
    for _, env in _shells():
        with pytest.raises(ValueError, match="integer"):
            env.reset(seed=seed)


def test_gym_env_keeps_its_generator_on_a_refused_reset():
    env = gym.make("formation_env/Pair-v0")
    env.reset(seed=1)
    state = env.unwrapped.np_random.bit_generator.state
    with pytest.raises(ValueError):
        env.reset(seed=99, options={"initial_state": [[0.0, 0.0, 0.0]]})
    assert env.unwrapped.np_random.bit_generator.state == state
    with pytest.raises(ValueError):
        env.reset(seed=99, options={"spawn_radius": -1.0})
    assert env.unwrapped.np_random.bit_generator.state == state


def test_wheel_accel_max_is_refused_where_it_would_be_ignored():
    for dynamics in ("unicycle", "point"):
        with pytest.raises(ValueError, match="unicycle_accel"):
            formation_env.parallel_env(n_agents=3, dynamics=dynamics, wheel_accel_max=5.0)
    formation_env.parallel_env(n_agents=3, dynamics="unicycle_accel", wheel_accel_max=5.0)


def test_analytic_controllers_on_a_k_nearest_env_say_what_to_do():
    pytest.importorskip("baselines")
    env = formation_env.parallel_env(scenario="crowd10", observation="k_nearest", k_neighbours=4)
    for name in ("vector_field", "khatib", "cbf"):
        with pytest.raises(ValueError, match="observation='full'"):
            formation_env.load_controller(name, env)


def test_torchrl_all_false_reset_resets_nothing():
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from tensordict import TensorDict

    env = formation_env.torchrl_env(3, scenario="pair")
    td = env.reset()
    td = env.rand_step(td)
    poses = env.core.poses.copy()
    out = env.reset(TensorDict({"_reset": torch.zeros(3, 1, dtype=torch.bool)}, batch_size=[3]))
    assert np.array_equal(poses, env.core.poses)
    assert out["robot", "observation"].shape[0] == 3

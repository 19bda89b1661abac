"""The compiled multi-step path (formation_env.fused) against step(), bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

import formation_env
from formation_env import NonFiniteStateError
from formation_env.fused import (
    CONTINUE,
    E_ACTIONS,
    E_ACTIVE,
    E_T,
    LAW_FALLBACK,
    env_step,
)


@njit(cache=False)
def _wave_loop(max_steps, law, env):
    """Actions that depend on the env's clock only (a test law): law = (scale, nan_at)."""
    scale, nan_at = law
    active, actions, t = env[E_ACTIVE], env[E_ACTIONS], env[E_T]
    for s in range(max_steps):
        for b in range(active.shape[0]):
            if active[b]:
                if t[b] == nan_at:
                    return s, LAW_FALLBACK, -1
                for i in range(actions.shape[1]):
                    actions[b, i, 0] = np.float32(scale * np.sin(0.01 * t[b] + i))
                    actions[b, i, 1] = np.float32(scale * np.cos(0.03 * t[b] - b))
        code, bad = env_step(env)
        if code != CONTINUE:
            return s + 1, code, bad
    return max_steps, CONTINUE, -1


def _wave_actions(env, scale):
    t = env.t.astype(np.float64)
    b = np.arange(env.num_envs, dtype=np.float64)
    i = np.arange(env.n_agents, dtype=np.float64)
    a = np.empty((env.num_envs, env.n_agents, 2))
    a[..., 0] = (scale * np.sin(0.01 * t[:, None] + i[None, :])).astype(np.float32)
    a[..., 1] = (scale * np.cos(0.03 * t[:, None] - b[:, None])).astype(np.float32)
    return a


def _state(env):
    return [env.poses.copy(), env.t.copy(), env.done.copy(), env.observations]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"scenario": "triangle"},
        {"scenario": "crowd10"},
        {"n_agents": 4, "dynamics": "point"},
        {"n_agents": 3, "dynamics": "unicycle_accel", "max_cycles": 300},
        {"n_agents": 3, "action_type": "unicycle", "max_cycles": 200},
    ],
)
def test_compiled_steps_equal_python_steps(kwargs):
    fused = formation_env.vector_env(5, autoreset=False, **kwargs)
    stepped = formation_env.vector_env(5, autoreset=False, **kwargs)
    assert fused.compiled_reason() is None
    fused.reset(seed=3)
    stepped.reset(seed=3)
    law = (0.7, -1)
    while not fused.done.all():
        steps, out = fused.compiled_step(_wave_loop, law, 50)
        assert 1 <= steps <= 50
        for _ in range(steps):
            result = stepped.step(_wave_actions(stepped, 0.7))
        for a, b in zip(out[:4], result[:4], strict=True):
            assert np.array_equal(a, b)
        assert out[4].keys() == result[4].keys()
        for key in out[4]:
            if key != "formation_episode":
                assert np.array_equal(out[4][key], result[4][key]), key
        if "formation_episode" in out[4]:
            ended = out[4]["_formation_episode"]
            for key, value in out[4]["formation_episode"].items():
                assert np.array_equal(
                    value[ended],
                    result[4]["formation_episode"][key][ended],
                    equal_nan=True,
                ), key
        for a, b in zip(_state(fused), _state(stepped), strict=True):
            assert np.array_equal(a, b)
    assert stepped.done.all()


def test_a_law_fallback_changes_nothing_and_hands_the_step_back():
    env = formation_env.vector_env(3, autoreset=False, n_agents=3)
    env.reset(seed=0)
    env.compiled_step(_wave_loop, (0.5, -1), 7)
    before = _state(env)
    steps, out = env.compiled_step(_wave_loop, (0.5, 7), 10)  # t = 7 at once
    assert (steps, out) == (0, None)
    for a, b in zip(before, _state(env), strict=True):
        assert np.array_equal(a, b)
    env.step(_wave_actions(env, 0.5))  # the step Python takes instead
    assert env.t.tolist() == [8, 8, 8]


def test_a_non_finite_state_is_refused_as_step_refuses_it():
    paths = []
    for compiled in (True, False):
        env = formation_env.vector_env(2, autoreset=False, n_agents=3)
        env.reset(seed=0)
        env.poses[1, 2, 2] = np.nan
        with pytest.raises(
            NonFiniteStateError, match="robot_2 \\(environment 1\\)"
        ) as err:
            if compiled:
                env.compiled_step(_wave_loop, (0.5, -1), 5)
            else:
                env.step(_wave_actions(env, 0.5))
        paths.append(str(err.value))
        with pytest.raises(RuntimeError, match="reset"):
            env.step(_wave_actions(env, 0.5))
    assert paths[0] == paths[1]


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"autoreset": True}, "autoreset"),
        ({"autoreset": False, "position_noise": 0.01}, "noise"),
        ({"autoreset": False, "actuation_noise": 0.01}, "noise"),
        ({"autoreset": False, "continuous_actions": False}, "discrete"),
        ({"autoreset": False, "scenario": "obstacle_field"}, "hooks"),
    ],
)
def test_the_compiled_path_declines_what_step_does_in_python(kwargs, reason):
    if "scenario" not in kwargs:
        kwargs = {"n_agents": 3, **kwargs}
    env = formation_env.vector_env(2, **kwargs)
    assert reason in env.compiled_reason()
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="use step"):
        env.compiled_step(_wave_loop, (0.5, -1), 5)


def test_compiled_step_needs_a_reset_and_a_running_env():
    env = formation_env.vector_env(1, autoreset=False, n_agents=2, max_cycles=20)
    with pytest.raises(RuntimeError, match="reset"):
        env.compiled_step(_wave_loop, (0.5, -1), 5)
    env.reset(seed=0)
    while not env.done.all():
        env.compiled_step(_wave_loop, (0.5, -1), 100)
    assert env.t[0] == 20
    with pytest.raises(RuntimeError, match="finished"):
        env.compiled_step(_wave_loop, (0.5, -1), 5)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="max_steps must be an integer >= 1"):
            env.compiled_step(_wave_loop, (0.5, -1), bad)


def test_a_trace_of_other_sizes_is_refused_before_anything_changes():
    """The loop writes through the slots unchecked: only this core's buffers pass."""
    from formation_env.fused import trace_buffers

    env = formation_env.vector_env(3, autoreset=False, n_agents=3)
    env.reset(seed=0)
    before = _state(env)
    good = trace_buffers(3, 3, 3, 1, 4, 2)
    bad_slot = list(good)
    bad_slot[0] = np.array([0, 1, -1])  # slot 1 of a one-slot buffer
    wrong = [
        trace_buffers(4, 3, 3, 1, 4, 2),  # another batch
        trace_buffers(3, 3, 2, 1, 4, 2),  # point robots' poses
        tuple(bad_slot),
        good[:7],
        "trace",
    ]
    for trace in wrong:
        with pytest.raises(ValueError, match="trace_buffers\\(3, 3, 3"):
            env.compiled_step(_wave_loop, (0.5, -1), 5, trace)
        for a, b in zip(before, _state(env), strict=True):
            assert np.array_equal(a, b)
    good[0][1] = 0
    steps, _ = env.compiled_step(_wave_loop, (0.5, -1), 5, good)
    assert steps == 5 and good[2][0] == 2  # samples at t = 2 and 4
    assert good[3][0, :2].tolist() == [2, 4]


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0, 3, 3, 1, 4, 2), "num_envs"),
        ((3, 3, 3, 1, 4, 0), "stride"),
        ((3, 3, 3, 1.5, 4, 2), "slots"),
        ((3, 3, 4, 1, 4, 2), "pose_dim"),
    ],
)
def test_trace_buffers_refuse_bad_sizes(args, match):
    from formation_env.fused import trace_buffers

    with pytest.raises(ValueError, match=match):
        trace_buffers(*args)

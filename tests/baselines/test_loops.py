"""The laws' compiled loop (baselines._loops) gives act_batch's episodes, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

import formation_env
from baselines.controllers import VectorFieldController
from baselines.vector_field import VectorFieldParams
from formation_env.policy import load_controller
from formation_env.rollout import rollout, rollout_seeds


def _episodes(name, scenario, compiled, runner="seeds"):
    env = formation_env.vector_env(4, autoreset=False, scenario=scenario)
    if not compiled:
        env.compiled_reason = lambda: "off for the comparison"
    controller = load_controller(name, env)
    if runner == "seeds":
        return rollout_seeds(controller, env, range(50, 57), trace=[0, 4], stride=5)
    return rollout(
        controller, env, 50, trace=[1], stride=3, commands=True, max_steps=700
    )


def _same_episode(a, b):
    assert a.seed == b.seed and a.env == b.env
    assert a.metrics.keys() == b.metrics.keys()
    for key, value in a.metrics.items():
        other = b.metrics[key]
        nan = isinstance(value, float) and math.isnan(value)
        assert (nan and math.isnan(other)) or value == other, key
    assert (a.trajectory is None) == (b.trajectory is None)
    if a.trajectory is not None:
        assert a.trajectory.keys() == b.trajectory.keys()
        for key in a.trajectory:
            assert np.array_equal(a.trajectory[key], b.trajectory[key]), key


@pytest.mark.parametrize(
    ("name", "scenario"),
    [
        ("vector_field", "triangle"),
        ("vector_field_eps0", "swap"),
        ("vector_field_normalised", "crowd10"),
        ("khatib", "square"),
        ("khatib_printed", "swap"),
        ("cbf", "crowd10"),
    ],
)
def test_refilled_episodes_are_those_of_python_steps(name, scenario):
    compiled = _episodes(name, scenario, True)
    stepped = _episodes(name, scenario, False)
    assert len(compiled) == len(stepped) == 7
    for a, b in zip(compiled, stepped, strict=True):
        _same_episode(a, b)


def test_fixed_batches_with_commands_and_a_step_cap_are_those_of_python_steps():
    compiled = _episodes("vector_field", "pentagon", True, runner="fixed")
    stepped = _episodes("vector_field", "pentagon", False, runner="fixed")
    for a, b in zip(compiled, stepped, strict=True):
        _same_episode(a, b)
    assert any(not e.metrics for e in compiled)  # the cap stopped some


@pytest.mark.parametrize(
    "kwargs", [{"scenario": "square"}, {"n_agents": 3, "dynamics": "point"}]
)
def test_traces_the_loop_writes_are_those_of_python_steps(kwargs):
    """Samples written in the fused loop, many per call (stride 2, 900 steps)."""
    runs = []
    for compiled in (True, False):
        env = formation_env.vector_env(3, autoreset=False, max_cycles=900, **kwargs)
        if not compiled:
            env.compiled_reason = lambda: "off for the comparison"
        runs.append(
            rollout(load_controller("vector_field", env), env, 8, trace=True, stride=2)
        )
    for a, b in zip(*runs, strict=True):
        _same_episode(a, b)
        assert len(a.trajectory["time_s"]) == 900 // 2 + 1


def test_the_laws_offer_the_loop_and_a_changed_subclass_does_not():
    env = formation_env.vector_env(2, autoreset=False, scenario="triangle")
    for name in ("vector_field", "khatib", "cbf", "vector_field_normalised"):
        assert load_controller(name, env).compiled_loop(env) is not None

    class Slower(VectorFieldController):
        def velocity(self, *args, **kwargs):
            return 0.5 * super().velocity(*args, **kwargs)

    assert Slower(env, VectorFieldParams()).compiled_loop(env) is None
    other = formation_env.vector_env(2, autoreset=False, n_agents=4)
    assert load_controller("vector_field", env).compiled_loop(other) is None


def test_the_loop_actions_are_act_batch_actions():
    """One compiled step from the same state applies act_batch's actions."""
    env = formation_env.vector_env(6, autoreset=False, scenario="crowd10")
    obs, _ = env.reset(seed=11)
    controller = load_controller("vector_field", env)
    expected = controller.act_batch(obs).astype(np.float64)
    steps, _ = env.compiled_step(*controller.compiled_loop(env), 1)
    assert steps == 1
    assert np.array_equal(env._loop_actions, expected)

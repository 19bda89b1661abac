"""numba's threading layer: chosen at import, never resetting torch's thread count."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata

import numpy as np
import pytest

import formation_env
from formation_env import _threads
from formation_env.core import FormationCore

PROBE = """
import json, numpy as np
{before}
import formation_env, numba
env = formation_env.vector_env(64, n_agents=3, max_cycles=20, num_threads={threads})
env._parallel = True  # a prange launch fixes numba's layer
env.reset(seed=0)
env.step(np.zeros((64, 3, 2)))
out = {{"layer": numba.threading_layer()}}
{after}
print(json.dumps(out))
"""


def _probe(env_vars: dict, before: str = "", after: str = "", threads: int = 1) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING")}
    env.update(env_vars)
    code = PROBE.format(before=before, after=after, threads=threads)
    run = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


def _preferred() -> str:
    """The layer the package picks here: TBB where its wheel loads, else workqueue."""
    return "tbb" if _threads._load_tbb() else "workqueue"


def test_the_preferred_layer_is_chosen_when_the_user_chose_none():
    assert _probe({})["layer"] == _preferred()


def _has_tbb_wheel() -> bool:
    try:
        metadata.version("tbb")
    except metadata.PackageNotFoundError:
        return False
    return True


needs_tbb = pytest.mark.skipif(
    not _has_tbb_wheel(), reason="the tbb wheel (a Linux x86-64 dependency)"
)


@needs_tbb
def test_tbb_is_chosen_where_its_wheel_is_installed():
    assert _probe({})["layer"] == "tbb"


HIDE_TBB = """
import sys
sys.modules["numba.np.ufunc.tbbpool"] = None  # import fails: as where TBB is absent
"""


def test_workqueue_is_chosen_where_tbb_cannot_load():
    assert _probe({}, before=HIDE_TBB)["layer"] == "workqueue"


@needs_tbb
def test_a_user_choice_of_tbb_loads_the_wheel():
    assert _probe({"NUMBA_THREADING_LAYER": "tbb"})["layer"] == "tbb"


def test_a_layer_the_user_chose_is_kept():
    assert _probe({"NUMBA_THREADING_LAYER": "omp"})["layer"] == "omp"


def test_torch_keeps_its_thread_count_after_a_parallel_launch():
    pytest.importorskip("torch")
    out = _probe(
        {},
        before="import torch; torch.set_num_threads(1)",
        after="out['torch'] = torch.get_num_threads()",
    )
    assert out == {"layer": _preferred(), "torch": 1}


def test_one_thread_takes_the_serial_kernels_at_every_batch_size():
    small = FormationCore(16, n_agents=3)
    assert not small._parallel
    two = 2 if formation_env._threads.numba.config.NUMBA_NUM_THREADS >= 2 else 1
    many = FormationCore(16, n_agents=3, num_threads=two)
    assert many._parallel == (two > 1)
    assert not _threads.use_prange(8192, 1)
    assert _threads.use_prange(2, 2)
    assert not _threads.use_prange(1, 4)


@pytest.mark.parametrize("kwargs", [dict(scenario="crowd10"), dict(n_agents=3)])
def test_serial_and_prange_kernels_give_the_same_bits(kwargs):
    actions = np.random.default_rng(3).uniform(-1, 1, (25, 12, 10, 2))

    def rollout(parallel: bool) -> list:
        env = FormationCore(12, max_cycles=10, **kwargs)
        env._parallel = parallel
        n = env.n_agents
        out = [env.reset(seed=7)[0].copy()]
        for a in actions[:, :, :n]:
            obs, rewards, *_ = env.step(a)
            out += [obs.copy(), rewards.copy()]
        return out

    for a, b in zip(rollout(False), rollout(True), strict=True):
        assert np.array_equal(a, b)


def _task_arguments(env: FormationCore, actions: np.ndarray) -> list:
    """The task kernel's arguments (task_serial's order) for a step, arrays copied."""
    args = [
        env._all, False, actions, env.poses, env._rs, env._no_noise, env._geom,
        env._obstacles, env._task_params, env._template, env.t, env._acc, env._ring,
        env._obs, env._rewards, env._env_out, env._agent_out,
    ]  # fmt: skip
    return [a.copy() if isinstance(a, np.ndarray) else a for a in args]


@pytest.mark.parametrize("kwargs", [dict(scenario="crowd10"), dict(n_agents=3)])
def test_the_prange_task_body_gives_the_serial_bits(kwargs):
    # task_parallel runs the serial kernel on one thread, so the prange body is
    # compared here directly, whatever numba's thread count.
    import numba

    from formation_env import kernel

    env = FormationCore(9, max_cycles=10, **kwargs)
    env.reset(seed=5)
    actions = np.random.default_rng(1).uniform(-1, 1, (9, env.n_agents, 2))
    serial, pranged = _task_arguments(env, actions), _task_arguments(env, actions)
    kernel.task_serial(*serial)
    numba.set_num_threads(1)
    kernel._task_prange(*pranged)
    caller = _task_arguments(env, actions)
    kernel.task_parallel(*caller)  # one thread: the serial kernel, in this thread
    for a, b, c in zip(serial, pranged, caller, strict=True):
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b) and np.array_equal(a, c)


@pytest.mark.parametrize("dynamics", ["unicycle", "point", "unicycle_accel"])
def test_the_one_launch_step_gives_the_separate_kernels_bits(dynamics):
    # More threads run dynamics, check and task in one prange loop
    # (formation_env.parallel_step); forced here whatever numba's thread count.
    actions = np.random.default_rng(4).uniform(-1, 1, (20, 10, 4, 2))

    def rollout(parallel: bool) -> list:
        env = FormationCore(10, n_agents=4, max_cycles=8, dynamics=dynamics)
        assert env._step_code is not None  # a built-in model has one
        env._parallel = parallel
        out = [env.reset(seed=2)[0].copy()]
        for a in actions:
            obs, rewards, term, trunc, infos = env.step(a)
            out += [
                obs.copy(),
                rewards.copy(),
                term.copy(),
                infos["min_distance"].copy(),
            ]
        return out

    for a, b in zip(rollout(False), rollout(True), strict=True):
        assert np.array_equal(a, b)


def test_the_one_launch_step_refuses_a_non_finite_state_as_the_serial_one():
    from formation_env import NonFiniteStateError

    messages = []
    for parallel in (False, True):
        env = FormationCore(3, n_agents=3, autoreset=False)
        env._parallel = parallel
        before = env.reset(seed=0)[0].copy()
        env.poses[1, 2, 0] = np.nan
        with pytest.raises(
            NonFiniteStateError, match=r"robot_2 \(environment 1\)"
        ) as err:
            env.step(np.zeros((3, 3, 2)))
        messages.append(str(err.value))
        # The refused step leaves the outputs of the last one.
        assert np.array_equal(env.observations, before)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros((3, 3, 2)))
    assert messages[0] == messages[1]

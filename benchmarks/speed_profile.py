"""Where the time of a ``vector_env`` step goes: kernels, infos, the rest of Python.

Section (b) of ``benchmarks/speed.py`` uses :func:`step_breakdown` beside each of its
rates. Steps are timed plainly (the wall time per step) and under :mod:`cProfile`, whose
per-function times sort the step into

* ``dynamics``: the dynamics model's compiled kernel (``formation_env/dynamics/``);
* ``finite``: the check that the dynamics kept the state finite
  (``formation_env.kernel.first_nonfinite``);
* ``task``: the compiled task kernel (metrics, rewards, accumulators, observations);
* ``infos``: the info dicts and episode records (``formation_env/schema.py``,
  ``episode.py``, ``metrics.py``, ``infos.py``);
* ``python``: everything else (action checks, the core's bookkeeping, numpy calls).

A compiled kernel is one call per step, so the profiler's own cost hardly touches its
time: the kernels' microseconds are the profiled ones. The profiler inflates the many
small Python calls, so the rest of the plain step time is split between ``infos`` and
``python`` in the ratio the profile shows. Each kind of timing is repeated and its
fastest round kept, as the rest of the script does.

Run alone for one size::

    python benchmarks/speed_profile.py 8192 10     # B, N
"""

from __future__ import annotations

import cProfile
import os
import pstats
import sys
import time
from typing import Any

import numpy as np

import formation_env

__all__ = ["PARTS", "classify", "step_breakdown", "wake_cost"]

PARTS = ("dynamics", "finite", "task", "infos", "python")
"""The categories of :func:`step_breakdown`, in table order."""
_COMPILED = ("dynamics", "finite", "task")
_INFO_FILES = ("schema.py", "episode.py", "metrics.py", "infos.py")


def classify(filename: str, function: str) -> str:
    """The category (one of :data:`PARTS`) of a profiled function.

    Args:
        filename: the function's source file, as :mod:`pstats` records it.
        function: the function's name.

    Returns:
        ``"dynamics"``, ``"finite"``, ``"task"``, ``"infos"`` or ``"python"``.
    """
    path = filename.replace(os.sep, "/")
    if "/formation_env/dynamics/" in path:
        return "dynamics"
    if path.endswith("/formation_env/kernel.py"):
        return "finite" if function == "first_nonfinite" else "task"
    if any(path.endswith("/formation_env/" + name) for name in _INFO_FILES):
        return "infos"
    return "python"


def _stepper(batch: int, n: int, seed: int, max_cycles: int, dt: float) -> Any:
    env = formation_env.vector_env(batch, n_agents=n, max_cycles=max_cycles, dt=dt)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = [rng.uniform(-1, 1, (batch, n, 2)).astype(np.float32) for _ in range(4)]

    def run(steps: int) -> None:
        for k in range(steps):
            env.step(actions[k % 4])

    run(3)  # warm: compiled code loaded, output buffers in use
    return run


def _profiled(run: Any, steps: int) -> dict[str, float]:
    """Seconds of ``run(steps)`` by category, under :mod:`cProfile`."""
    profile = cProfile.Profile()
    profile.runcall(run, steps)
    spent = dict.fromkeys(PARTS, 0.0)
    for (filename, _, function), row in pstats.Stats(profile).stats.items():
        spent[classify(filename, function)] += row[2]  # tottime [s]
    return spent


def step_breakdown(
    batch: int,
    n: int,
    steps: int | None = None,
    seed: int = 0,
    rounds: int = 3,
    max_cycles: int = 1000,
    dt: float = 0.01,
) -> dict[str, Any]:
    """Microseconds per step of ``vector_env(batch, n_agents=n)`` by category.

    Args:
        batch: environments B.
        n: robots per environment N.
        steps: steps per timing (default: about 200 000 robot-steps, 20 to 2000).
        seed: the reset seed and the random actions' seed.
        rounds: timings of each kind; the fastest plain one and the fastest
            profiled one are kept.
        max_cycles: episode length [steps] (episodes that end are reset inside).
        dt: sample period [s].

    Returns:
        ``step_us`` (plain wall time of a step [µs]) and one entry [µs] per name
        of :data:`PARTS`: the compiled ones as profiled, ``infos`` and ``python``
        the rest of ``step_us`` (so the five add up to it unless the profiled
        kernels alone took longer, when those two are 0).

    Raises:
        ValueError: ``batch``, ``n``, ``steps`` or ``rounds`` below 1 (nothing is
            run).
    """
    if steps is None:
        steps = max(20, min(2000, 200_000 // max(1, batch * n)))
    for name, value in (
        ("batch", batch),
        ("n", n),
        ("steps", steps),
        ("rounds", rounds),
    ):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value!r}")
    run = _stepper(batch, n, seed, max_cycles, dt)
    step_us, spent = np.inf, None
    for _ in range(rounds):  # best of rounds, plain and profiled alike (load drifts)
        start = time.perf_counter()
        run(steps)
        step_us = min(step_us, (time.perf_counter() - start) / steps * 1e6)
        profiled = _profiled(run, steps)
        if spent is None or sum(profiled.values()) < sum(spent.values()):
            spent = profiled
    out = {name: spent[name] / steps * 1e6 for name in _COMPILED}
    rest = max(0.0, step_us - sum(out.values()))
    interpreted = spent["infos"] + spent["python"]
    share = spent["infos"] / interpreted if interpreted > 0 else 0.0
    out["infos"], out["python"] = rest * share, rest * (1.0 - share)
    return {"step_us": step_us, **out}


def _busy(seconds: float) -> None:
    """Keep the calling thread busy in Python for ``seconds`` (a step's own Python)."""
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        pass


def wake_cost(
    batch: int, n: int, threads: int = 2, gaps_ms: tuple = (0.0, 0.5, 1.0, 3.0)
) -> dict[str, Any]:
    """The task kernel's time with ``threads`` threads after a gap of Python [ms].

    A step runs about a millisecond of Python between its ``prange`` launches. numba's
    ``workqueue`` pool sleeps on a condition variable between launches; where waking
    it is slow (a virtual machine's idle vCPU), the gap shows as a slower kernel.
    Each figure is the median of 40 calls, each after ``gap`` of busy Python.

    Returns:
        ``serial_ms`` (one thread, no gap) and ``parallel_ms`` (``{gap: ms}``).
    """
    import numba

    from formation_env import kernel

    env = formation_env.vector_env(batch, n_agents=n, num_threads=threads)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (batch, n, 2))
    active = ~env.done
    args = (
        active, False, actions, env.poses, env._rs, env._no_noise, env._geom,
        env._obstacles, env._task_params, env._template, env.t, env._acc, env._ring,
        env._obs, env._rewards, env._env_out, env._agent_out,
    )  # fmt: skip

    def median(run: Any, gap: float) -> float:
        times = []
        for _ in range(40):
            _busy(gap)
            start = time.perf_counter()
            run(*args)
            times.append(time.perf_counter() - start)
        return float(np.median(times)) * 1e3

    kernel.task_serial(*args)
    serial = median(kernel.task_serial, 0.0)
    numba.set_num_threads(threads)
    kernel._task_prange(*args)
    parallel = {g: median(kernel._task_prange, g / 1e3) for g in gaps_ms}
    return {"num_envs": batch, "n_agents": n, "threads": threads,
            "serial_ms": serial, "parallel_ms": parallel}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    """Print the breakdown of ``B N`` (the command-line arguments)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or not all(a.isdigit() for a in argv):
        raise SystemExit(
            "usage: python benchmarks/speed_profile.py B N  (two integers)"
        )
    row = step_breakdown(int(argv[0]), int(argv[1]))
    print(" ".join(f"{k} {v:.1f}" for k, v in row.items()), "(µs per step)")


if __name__ == "__main__":
    main()

"""Constants, timing and peer lookup shared by ``benchmarks/speed.py`` and its parts."""

from __future__ import annotations

import gc
import sys
import time
from collections.abc import Callable
from importlib import metadata

PARALLEL_N = (3, 10, 30)
VECTOR_N = (3, 10, 30)
VECTOR_BATCH = (1, 64, 1024, 8192)
THREADS_BATCH = 8192
LOOP_SCENARIOS = ("triangle", "crowd10", "crowd30")
LOOP_BATCH = (1, 16, 64, 256, 1024)
LOOP_BATCH_QUICK = (16, 256)
COST_CONTROLLERS = ("vector_field", "khatib", "cbf", "ppo", "residual_ppo")
COST_SCENARIO = "crowd30"
COST_BATCH = 16
DEFAULT_THREAD_VARS = (
    "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
    "NUMBA_THREADING_LAYER", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT",
)  # fmt: skip
"""Variables that section (g) removes: it measures what a user's plain script gets."""
MAX_CYCLES = 1000
"""Episode length [steps] of (a)-(c); episodes that end are reset while timed."""
DT = 0.01
"""Sample period [s] of every side (formation_env's default, the paper's 100 Hz)."""
SEED = 0
NAVGROUND_STEPS = 1000
"""Steps of one timed ``world.run`` call of navground."""
TARGETS = {
    "parallel": {3: 10.0, 30: 100.0},
    "vector": {(1024, 10): 5.0, (8192, 10): 5.0, (8192, 3): 5.0},
    "threads": 1.7,
    "loop": 1.0,
    "bench": 2.0,
    "controllers": 5.0,
}
"""The speed targets of the core rewrite (ratios); reported, never asserted."""

StepFn = Callable[[int], "int | None"]
"""One timed unit of work: ``step(k)`` returns its work count (``None``: 1)."""


# ---------------------------------------------------------------------------- timing
def _time(step: StepFn, seconds: float, min_steps: int) -> float:
    """Call ``step(k)`` for ``k = 0, 1, ...`` for about ``seconds``; return work/s.

    Args:
        step: the unit of work; returns how much it did (``None`` counts 1).
        seconds: minimum timed duration [s].
        min_steps: minimum number of timed calls.

    Returns:
        Work per second (steps/s when ``step`` returns ``None``).
    """
    step(0)  # warm-up: first-call allocations and caches
    work = calls = 0
    start = time.perf_counter()
    elapsed = 0.0
    while elapsed < seconds or calls < min_steps:
        done = step(calls)
        work += 1 if done is None else done
        calls += 1
        elapsed = time.perf_counter() - start
    return work / elapsed


def _interleave(
    sides: dict[str, StepFn], rounds: int, seconds: float, min_steps: int
) -> dict[str, float]:
    """Best work/s of each side over ``rounds`` alternating rounds."""
    best = dict.fromkeys(sides, 0.0)
    for _ in range(rounds):
        for name, step in sides.items():
            gc.collect()
            best[name] = max(best[name], _time(step, seconds, min_steps))
    return best


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- peers
def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def have_peer(name: str) -> bool:
    """Whether the optional peer distribution ``name`` is installed."""
    return _version(name) is not None

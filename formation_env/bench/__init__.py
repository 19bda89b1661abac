"""The benchmark behind ``formation-bench``: every controller on the same episodes.

Controllers are found by name through the ``formation_env.controllers`` entry points
(or as ``"module:attr"``), so this package never imports ``baselines`` or ``agents``.
Episode ``e`` of a scenario starts from seed ``seed + e`` for every controller; episodes
run in fixed chunks on ``vector_env``; metrics are the env's own
(docs/environment.md, "Metrics"), aggregated into one row per controller and scenario
(docs/benchmark.md, "Outputs").

Use from Python::

    from formation_env.bench import BenchConfig, ControllerSpec, run_benchmark

    config = BenchConfig(
        controllers=(ControllerSpec("vector_field", "vector_field"),),
        scenarios=("triangle",),
        episodes=16,
    )
    result = run_benchmark(config, out="bench-results", workers=2)
    result.summary["rows"][0]["success_rate"]       # a fraction
    result.summary["rows"][0]["success_rate_ci95"]  # its Wilson 95 % interval

matplotlib, tqdm and ray are imported only when a run needs them.
"""

from __future__ import annotations

from typing import Any

from formation_env.bench.aggregate import (
    TIMING_KEYS,
    markdown_table,
    row_keys,
    without_timing,
)
from formation_env.bench.config import BenchConfig, ControllerSpec
from formation_env.bench.layout import ResultsLayout
from formation_env.bench.plan import default_controllers
from formation_env.bench.run import BenchResult, run_benchmark
from formation_env.bench.storage import FolderLocked, read_episodes

__all__ = [
    "BenchConfig",
    "ControllerSpec",
    "BenchResult",
    "run_benchmark",
    "default_controllers",
    "read_episodes",
    "markdown_table",
    "without_timing",
    "ROW_KEYS",  # noqa: F822 - module __getattr__, follows the metric registry
    "TIMING_KEYS",
    "row_keys",
    "ResultsLayout",
    "FolderLocked",
]


def __getattr__(name: str) -> Any:
    # ROW_KEYS follows the metric registry: a metric registered later is in it.
    if name == "ROW_KEYS":
        return row_keys()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

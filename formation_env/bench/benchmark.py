"""The benchmark's entry points, kept at their first address.

The run itself is four modules: :mod:`~formation_env.bench.plan` (rows and chunks),
:mod:`~formation_env.bench.resume` (what of an earlier run is kept),
:mod:`~formation_env.bench.writer` (episodes, traces and progress as they come) and
:mod:`~formation_env.bench.run` (:func:`run_benchmark`). A controller is looked up by
:func:`formation_env.policy.resolve` (``load=False`` checks a name without building).
"""

from __future__ import annotations

from formation_env.bench.layout import trace_path
from formation_env.bench.plan import default_controllers
from formation_env.bench.run import BenchResult, run_benchmark
from formation_env.bench.storage import FolderLocked, read_episodes

__all__ = [
    "run_benchmark",
    "default_controllers",
    "read_episodes",
    "trace_path",
    "FolderLocked",
    "BenchResult",
]

"""Seeded evaluation of any controller on the batched core.

The metrics are those of docs/environment.md, "Metrics".

Episode ``k`` of an evaluation with ``seed = s`` starts as ``parallel_env`` reset with
``seed = s + k``, so every controller meets the same starts. Rates are fractions of the
episodes; ``min_distance_ratio`` is the worst episode, ``final_error_m`` the median and
``time_to_formation_s`` the median over successful episodes, as in the benchmark.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from formation_env.policy import BatchController
from formation_env.rollout import run_episodes
from formation_env.schema import EPISODE_FIELDS

__all__ = ["evaluate", "run_episodes", "summarise"]

_SUMMARY = (
    "success", "collision", "violation", "trapped", "min_distance_ratio",
    "final_error_m", "time_to_formation_s",
)  # fmt: skip
"""The episode quantities a summary reports, each aggregated as its schema field says."""
_REDUCE = {"rate": np.mean, "min": np.min, "median": np.median}


def summarise(metrics: dict[str, np.ndarray]) -> dict[str, Any]:
    """Benchmark-style summary of per-episode metrics (JSON values).

    Keys are the benchmark's row keys (``success_rate``, ``min_distance_ratio``,
    ...), aggregated as ``formation_env.schema.EPISODE_FIELDS`` declares.
    """
    success = metrics["success"].astype(bool)
    out: dict[str, Any] = {"episodes": int(len(success))}
    for field in EPISODE_FIELDS:
        if field.key not in _SUMMARY:
            continue
        values = metrics[field.key]
        if field.aggregate == "median_success":
            values = values[success]
            out[field.row_key] = float(np.median(values)) if len(values) else None
        else:
            out[field.row_key] = float(_REDUCE[field.aggregate](values))
    return out


def evaluate(
    controller: BatchController | Callable[[Any], BatchController],
    episodes: int = 200,
    seed: int = 0,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Benchmark-style summary of seeded episodes, plus the seed range.

    The episodes are :func:`formation_env.rollout.run_episodes`' (the benchmark's
    episode loop, re-exported here as ``run_episodes``), 200 stepped together.

    Args:
        controller: a controller, or a factory ``f(env) -> controller``.
        episodes: number of episodes.
        seed: episode ``k`` is seeded ``seed + k``.
        **env_kwargs: environment keyword arguments (e.g. ``scenario``).

    Returns:
        :func:`summarise` of the episodes, and ``seeds`` (first and last).
    """
    summary = summarise(run_episodes(controller, episodes, seed, 200, **env_kwargs))
    summary["seeds"] = [seed, seed + episodes - 1]
    return summary

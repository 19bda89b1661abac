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

from formation_env import rollout
from formation_env.policy import BatchController
from formation_env.schema import EPISODE_FIELDS

__all__ = ["evaluate", "run_episodes", "summarise"]


def run_episodes(
    controller: BatchController | Callable[[Any], BatchController],
    episodes: int,
    seed: int,
    chunk: int = 200,
    **env_kwargs: Any,
) -> dict[str, np.ndarray]:
    """Run ``episodes`` seeded episodes to their end; return per-episode metrics.

    The episode loop is :func:`formation_env.rollout.run_episodes`, the one the
    benchmark runs too.

    Args:
        controller: a controller, or a factory ``f(env) -> controller``.
        episodes: number of episodes.
        seed: episode ``k`` is seeded ``seed + k``.
        chunk: episodes stepped together (memory bound).
        **env_kwargs: environment keyword arguments (e.g. ``scenario``).

    Returns:
        Arrays ``(episodes,)`` per metric of ``infos["formation_episode"]``.
    """
    return rollout.run_episodes(controller, episodes, seed, chunk, **env_kwargs)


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
    """Summary of :func:`run_episodes` (see :func:`summarise`), plus the seed range."""
    summary = summarise(run_episodes(controller, episodes, seed, **env_kwargs))
    summary["seeds"] = [seed, seed + episodes - 1]
    return summary

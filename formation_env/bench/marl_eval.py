"""marl-eval's JSON of a benchmark run: its episodes as seed blocks (runs).

``marl_eval.json`` is ``{"formation_env": {scenario: {controller: {"seed_k":
{"step_0": {"step_count": 0, metric: [...]}, "absolute_metrics": {metric:
[...]}}}}}}`` (:func:`marl_eval_results`), and :func:`score_matrices` reads it back
as rliable's ``{algorithm: (runs, tasks)}``. How episodes become runs and values is
told in :mod:`formation_env.bench.report` ("Runs are seed blocks", "Values").
Needs nothing beyond numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from formation_env.metrics import episode_metrics

__all__ = [
    "ENV_NAME",
    "EPISODES_PER_BLOCK",
    "seed_blocks",
    "marl_eval_results",
    "score_matrices",
    "ok_rows",
    "longest_row",
]

ENV_NAME = "formation_env"
"""The environment key of ``marl_eval.json`` (its tasks are the scenarios)."""
EPISODES_PER_BLOCK = 4
"""Episodes per seed block (one marl-eval run): 32 episodes make 8 runs of 4."""
STEP = "step_0"
"""The one evaluation step of a run: nothing is trained between evaluations."""
ABSOLUTE = "absolute_metrics"



def seed_blocks(episodes: int, per_block: int = EPISODES_PER_BLOCK) -> list[list[int]]:
    """The episode indices of each seed block (run) of a row with ``episodes``.

    Args:
        episodes: the run's episodes per scenario ``E`` (>= 1).
        per_block: the block size aimed at (>= 1); blocks are ``max(1, E //
            per_block)``, consecutive, sizes differing by at most one.

    Returns:
        One list of episode indices per block, in order.

    Raises:
        ValueError: ``episodes`` or ``per_block`` is not an integer >= 1.
    """
    for name, value in (("episodes", episodes), ("per_block", per_block)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    count = max(1, episodes // per_block)
    return [b.tolist() for b in np.array_split(np.arange(episodes), count)]


def _number(value: Any, kind: str) -> int | float | None:
    """An episode value as a JSON number; ``None`` when it is missing or not finite."""
    if value is None or isinstance(value, str):
        return None
    if kind in ("bool", "int"):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


def _run_metrics(block: Sequence[Mapping[str, Any]]) -> dict[str, list]:
    """``{metric: [value per episode]}`` of one block, non-finite values left out."""
    out: dict[str, list] = {}
    for metric in episode_metrics():
        if not any(metric.name in record for record in block):
            continue  # a metric registered after these episodes ran
        values = [_number(record.get(metric.name), metric.kind) for record in block]
        out[metric.name] = [v for v in values if v is not None]
    return out


def _row_blocks(
    records: Sequence[Mapping[str, Any]],
    episodes: int,
    blocks: Sequence[Sequence[int]],
) -> list[list[Mapping[str, Any]]] | None:
    """A row's records cut into ``blocks``; ``None`` if the row cannot fill them."""
    # Episodes past the row's count are an earlier, longer run's (as in the summary).
    by_episode = {r["episode"]: r for r in records if r["episode"] < episodes}
    if episodes == 1 and 0 in by_episode:
        # A fixed start: the one episode is what every seed would give.
        return [[by_episode[0]] for _ in blocks]
    if any(e not in by_episode for block in blocks for e in block):
        return None
    return [[by_episode[e] for e in block] for block in blocks]


def ok_rows(summary: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The rows of a summary that ran (status ``"ok"``, at least one episode)."""
    return [r for r in summary["rows"] if r["status"] == "ok" and r["episodes"] > 0]


def longest_row(rows: Sequence[Mapping[str, Any]]) -> int:
    """The run's episodes per scenario: its longest row (fixed starts run one)."""
    return max((r["episodes"] for r in rows), default=1)


def marl_eval_results(
    summary: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    per_block: int = EPISODES_PER_BLOCK,
) -> dict[str, Any]:
    """The run in marl-eval's layout (module docstring): env, task, algorithm, run.

    Args:
        summary: the content of ``summary.json`` (its rows give order and status).
        records: the episode records (``episodes.jsonl``).
        per_block: episodes per seed block (:func:`seed_blocks`).

    Returns:
        ``{"formation_env": {scenario: {controller: {"seed_k": {"step_0": {...},
        "absolute_metrics": {...}}}}}}``, scenarios and controllers in table order.
        A row whose status is not ``"ok"``, or that lacks an episode of a block, is
        left out.
    """
    rows = ok_rows(summary)
    blocks = seed_blocks(longest_row(rows), per_block)
    by_row: dict[tuple[str, str], list] = {}
    for record in records:
        by_row.setdefault((record["controller"], record["scenario"]), []).append(record)
    tasks: dict[str, Any] = {}
    for row in rows:
        key = (row["controller"], row["scenario"])
        cut = _row_blocks(by_row.get(key, []), row["episodes"], blocks)
        if cut is None:
            continue
        runs = {}
        for k, block in enumerate(cut):
            values = _run_metrics(block)
            runs[f"seed_{k}"] = {STEP: {"step_count": 0, **values}, ABSOLUTE: values}
        tasks.setdefault(row["scenario"], {})[row["controller"]] = runs
    return {ENV_NAME: tasks}


def _run_score(run: Mapping[str, Any], metric: str) -> float:
    """The mean of ``metric`` over a run's final evaluation (``nan`` if absent)."""
    if ABSOLUTE in run:
        final = run[ABSOLUTE]
    else:  # marl-eval files without absolute metrics: the last logged step
        steps = [v for k, v in run.items() if k.startswith("step_")]
        final = max(steps, key=lambda s: s.get("step_count", 0), default={})
    values = final.get(metric)
    if isinstance(values, (int, float)):
        return float(values)
    return float(np.mean(values)) if values else math.nan


def _run_order(name: str) -> tuple[int, str]:
    tail = name.rsplit("_", 1)[-1]
    return (int(tail), name) if tail.isdigit() else (-1, name)


def score_matrices(
    data: Mapping[str, Any],
    metric: str = "success",
    env: str = ENV_NAME,
    algorithms: Sequence[str] | None = None,
) -> tuple[dict[str, np.ndarray], list[str]]:
    """Score matrices for rliable from marl-eval JSON (ours or BenchMARL's).

    Args:
        data: a marl-eval dictionary (``json.load`` of ``marl_eval.json``, or files of
            several sources merged by environment and task).
        metric: the metric whose per-run mean is the score.
        env: the environment key.
        algorithms: the algorithms to compare (default: every one, first-seen order).

    Returns:
        ``({algorithm: (runs, tasks) array}, tasks)``: only the tasks every compared
        algorithm ran, in first-seen order; an algorithm's runs are the run keys it
        has in every one of those tasks (``seed_k`` order).

    Raises:
        KeyError: ``env`` is not in ``data`` (the message lists what is).
        ValueError: an algorithm has no task in common with the others, or a run
            lacks ``metric``.
    """
    if env not in data:
        raise KeyError(f"no environment {env!r} in the data; it has {sorted(data)}")
    tasks_of = data[env]
    names = (
        list(algorithms)
        if algorithms is not None
        else list(dict.fromkeys(a for task in tasks_of.values() for a in task))
    )
    tasks = [t for t, by_algo in tasks_of.items() if all(a in by_algo for a in names)]
    if not tasks or not names:
        raise ValueError(
            f"no task of {env!r} has every algorithm {names}; pass algorithms= with "
            f"those to compare"
        )
    scores = {}
    for name in names:
        runs = set.intersection(*(set(tasks_of[t][name]) for t in tasks))
        order = sorted(runs, key=_run_order)
        matrix = np.array(
            [[_run_score(tasks_of[t][name][r], metric) for t in tasks] for r in order]
        ).reshape(len(order), len(tasks))
        if matrix.size == 0 or np.isnan(matrix).any():
            raise ValueError(
                f"algorithm {name!r} has runs without {metric!r} in tasks {tasks}"
            )
        scores[name] = matrix
    return scores, tasks

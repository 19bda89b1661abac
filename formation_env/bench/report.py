"""Reporting across scenarios: marl-eval's JSON and rliable's aggregates.

The MARL field compares methods over a suite of tasks with marl-eval and rliable:
interquartile means with stratified-bootstrap intervals, probabilities of
improvement and performance profiles (Agarwal et al., 2021). A benchmark run writes
the same, so that its controllers can be set beside learned ones trained elsewhere
(BenchMARL writes the same JSON):

* ``marl_eval.json``: ``{"formation_env": {scenario: {controller: {"seed_k":
  {"step_0": {"step_count": 0, metric: [...]}, "absolute_metrics": {metric:
  [...]}}}}}}`` (:func:`marl_eval_results`); written with the summary, needs nothing
  beyond numpy;
* ``aggregate.json`` and ``aggregate.md``: the IQM and mean of the success rate
  across scenarios per controller with stratified-bootstrap 95 % intervals, and the
  probability of improvement of each controller pair (:func:`aggregate_scores`);
* ``plots/performance_profile.png``: rliable's performance profile of the success
  rate (:func:`write_performance_profile`).

The last two need the ``report`` extra (``pip install 'formation-env[report]'``);
without it the benchmark still finishes and says so.

**Runs are seed blocks.** An analytic controller has no training seed, so a "run"
(marl-eval's ``seed_k``, a row of rliable's score matrix) is a block of consecutive
episodes: a row's episodes, in episode order (episode ``e`` starts from seed
``--seed + e``), are cut into ``max(1, E // EPISODES_PER_BLOCK)`` blocks of
consecutive episodes whose sizes differ by at most one (``numpy.array_split``),
``E`` being the run's episodes per scenario. The standard suite's 32 episodes make 8
runs of 4. A fixed-start scenario runs one episode (every seed would repeat it
exactly), so each of its blocks holds that episode: the run a seed would give.

**Values.** Each list holds one number per episode of the block, in episode order:
flags as 0 or 1, counts as integers, the rest as floats. An episode whose value is
not finite (``time_to_formation_s`` of an episode that never formed,
``obstacle_clearance_ratio`` with no obstacle: ``null`` in ``episodes.jsonl``) is
left out of that metric's list, which may then be empty, so every list stays numbers
that marl-eval can average. Only rows whose status is ``"ok"`` are written.

**Determinism.** rliable draws its bootstrap indices from numpy's global generator,
so every estimate runs with that generator seeded with :data:`BOOTSTRAP_SEED` (and
its state restored afterwards): the same episodes give the same files, bit for bit.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.bench.layout import (
    AGGREGATE_JSON,
    AGGREGATE_MD,
    MARL_EVAL,
    ResultsLayout,
)
from formation_env.bench.marl_eval import (
    ENV_NAME,
    EPISODES_PER_BLOCK,
    longest_row,
    marl_eval_results,
    ok_rows,
    score_matrices,
    seed_blocks,
)
from formation_env.bench.storage import (
    atomic_write_json,
    atomic_write_text,
    atomic_writer,
)

__all__ = [
    "ENV_NAME",
    "EPISODES_PER_BLOCK",
    "BOOTSTRAP_REPS",
    "BOOTSTRAP_SEED",
    "PROFILE_TAUS",
    "PROFILE_PLOT",
    "REPORT_EXTRA",
    "seed_blocks",
    "marl_eval_results",
    "score_matrices",
    "probability_of_improvement",
    "aggregate_scores",
    "aggregate_markdown",
    "write_performance_profile",
    "write_report",
    "report_folder",
]

BOOTSTRAP_REPS = 2000
"""Bootstrap resamples of every interval (rliable's default for profiles)."""
BOOTSTRAP_SEED = 0
"""Seed of numpy's global generator while rliable resamples."""
PROFILE_TAUS = tuple(i / 20 for i in range(21))
"""Thresholds ``tau`` of the performance profile: success rates 0, 5 %, ..., 100 %."""
PROFILE_PLOT = "performance_profile.png"
"""File name of the performance profile in ``plots/``."""
REPORT_EXTRA = "pip install 'formation-env[report]'"
"""What installs rliable (and a pandas that its ``arch`` dependency imports with)."""
def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """P(X > Y) averaged over tasks, as ``rliable.metrics.probability_of_improvement``.

    rliable computes each task's term with a Mann-Whitney test, about a millisecond a
    call; this is the same number (the U statistic over ``n_x n_y``: pairs won plus
    half the ties) from one comparison of all pairs, which keeps thousands of
    bootstrap resamples of every controller pair cheap. The tests check the two agree.

    Args:
        scores_x: ``(runs_x, tasks)`` scores of X.
        scores_y: ``(runs_y, tasks)`` scores of Y, the same tasks.

    Returns:
        The probability, in [0, 1]; 0.5 for X against itself.
    """
    x = np.asarray(scores_x, dtype=float)[:, None, :]
    y = np.asarray(scores_y, dtype=float)[None, :, :]
    per_task = (x > y).mean(axis=(0, 1)) + 0.5 * (x == y).mean(axis=(0, 1))
    return float(np.mean(per_task))


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Seed numpy's global generator for the block, then restore it.

    rliable's stratified bootstraps draw their indices with ``np.random.choice``
    whatever ``random_state`` they are given, so seeding that generator is what
    makes the intervals reproducible.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _interval(point: Any, interval: Any, i: int = 0) -> dict[str, Any]:
    low, high = np.asarray(interval, dtype=float).reshape(2, -1)[:, i]
    return {"estimate": float(np.ravel(point)[i]), "ci95": [float(low), float(high)]}


def _iqm_and_mean(scores: np.ndarray) -> np.ndarray:
    from rliable import metrics

    return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])


def aggregate_scores(
    scores: Mapping[str, np.ndarray],
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, Any]:
    """IQM and mean per algorithm and probabilities of improvement, with rliable.

    Args:
        scores: ``{algorithm: (runs, tasks)}`` (:func:`score_matrices`).
        reps: bootstrap resamples of each interval.
        seed: seed of the resampling.

    Returns:
        ``{"iqm": {name: {"estimate", "ci95"}}, "mean": {...},
        "probability_of_improvement": [{"x", "y", "estimate", "ci95"}, ...]}``; the
        pairs are ``x`` before ``y`` in ``scores``' order (P(y > x) is 1 - P(x > y)).
        The intervals are stratified-bootstrap (over the runs of each task)
        percentile 95 % intervals.

    Raises:
        ImportError: rliable is not installed (the message names the extra).
    """
    _check_scores(scores, reps)
    rly = _rliable()
    names = list(scores)
    with _seeded(seed):
        points, intervals = rly.get_interval_estimates(
            dict(scores), _iqm_and_mean, reps=reps
        )
    out: dict[str, Any] = {
        "iqm": {n: _interval(points[n], intervals[n], 0) for n in names},
        "mean": {n: _interval(points[n], intervals[n], 1) for n in names},
    }
    pairs = {
        (x, y): (scores[x], scores[y])
        for i, x in enumerate(names)
        for y in names[i + 1 :]
    }
    improvement = []
    for (x, y), pair in pairs.items():
        with _seeded(seed):
            point, interval = rly.get_interval_estimates(
                {"pair": pair}, probability_of_improvement, reps=reps
            )
        improvement.append(
            {"x": x, "y": y, **_interval(point["pair"], interval["pair"])}
        )
    out["probability_of_improvement"] = improvement
    return out


def _check_scores(scores: Mapping[str, np.ndarray], reps: int) -> None:
    """Refuse what rliable would fail on deep inside its bootstrap."""
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be an integer >= 1, got {reps!r}")
    shapes = {name: np.shape(matrix) for name, matrix in scores.items()}
    if not shapes:
        raise ValueError("no scores to aggregate: pass {name: (runs, tasks) array}")
    bad = {n: s for n, s in shapes.items() if len(s) != 2 or s[0] < 1 or s[1] < 1}
    if bad or len({s[1] for s in shapes.values()}) != 1:
        raise ValueError(
            f"scores must be (runs, tasks) arrays with the same tasks, got shapes "
            f"{shapes}"
        )


def _rliable() -> Any:
    try:
        from rliable import library
    except ImportError as error:
        raise ImportError(
            f"the aggregate across scenarios needs rliable: {REPORT_EXTRA}"
        ) from error
    return library


def _pct(value: float) -> str:
    return f"{100 * value:.1f}"


def aggregate_markdown(aggregate: Mapping[str, Any]) -> str:
    """``aggregate.md``: the IQM table and the probabilities of improvement.

    Args:
        aggregate: the content of ``aggregate.json``.
    """
    boot = aggregate["bootstrap"]
    lines = [
        "# Across scenarios",
        "",
        f"Success rate of {aggregate['runs']} seed blocks (runs) of about "
        f"{aggregate['episodes_per_block']} episodes on each of "
        f"{len(aggregate['tasks'])} scenarios ({', '.join(aggregate['tasks'])}). "
        f"Interquartile mean (IQM) and mean over runs x scenarios, with "
        f"stratified-bootstrap 95 % intervals ({boot['reps']} resamples, seed "
        f"{boot['seed']}; rliable).",
        "",
        "| controller | IQM success [%] | 95 % CI [%] | mean success [%] | 95 % CI [%] |",
        "|---|---|---|---|---|",
    ]
    for name in aggregate["controllers"]:
        iqm, mean = aggregate["iqm"][name], aggregate["mean"][name]
        lines.append(
            f"| {name} | {_pct(iqm['estimate'])} | [{_pct(iqm['ci95'][0])}, "
            f"{_pct(iqm['ci95'][1])}] | {_pct(mean['estimate'])} | "
            f"[{_pct(mean['ci95'][0])}, {_pct(mean['ci95'][1])}] |"
        )
    if aggregate["excluded"]:
        lines += [
            "",
            "Left out: "
            + "; ".join(f"{k} ({v})" for k, v in aggregate["excluded"].items())
            + ".",
        ]
    lines += [
        "",
        "## Probability of improvement",
        "",
        "P(X > Y): the chance that X's success rate on a run beats Y's on the same "
        "scenario (ties count half), averaged over scenarios; P(Y > X) = 1 - P(X > Y).",
        "",
        "| X | Y | P(X > Y) | 95 % CI |",
        "|---|---|---|---|",
    ]
    for pair in aggregate["probability_of_improvement"]:
        low, high = pair["ci95"]
        lines.append(
            f"| {pair['x']} | {pair['y']} | {pair['estimate']:.2f} | "
            f"[{low:.2f}, {high:.2f}] |"
        )
    return "\n".join(lines) + "\n"


def write_performance_profile(
    scores: Mapping[str, np.ndarray],
    path: Path | str,
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, Any]:
    """Write rliable's performance profile of the scores as a PNG.

    Args:
        scores: ``{algorithm: (runs, tasks)}`` success rates in [0, 1].
        path: the PNG file (written atomically).
        reps: bootstrap resamples of the profile's bands.
        seed: seed of the resampling.

    Returns:
        ``{"tau": [...], "profiles": {name: [fraction of runs with score > tau]}}``.
    """
    rly = _rliable()
    from matplotlib.figure import Figure
    from rliable import plot_utils

    from formation_env.bench.plots import controller_styles

    taus = np.array(PROFILE_TAUS)
    with _seeded(seed):
        profiles, bands = rly.create_performance_profile(dict(scores), taus, reps=reps)
    styles = controller_styles(list(scores))
    fig = Figure(figsize=(6.0, 3.6), layout="constrained")
    ax = fig.add_subplot()
    plot_utils.plot_performance_profiles(
        profiles,
        taus,
        performance_profile_cis=bands,
        ax=ax,
        colors={n: s["color"] for n, s in styles.items()},
        linestyles={n: s["ls"] for n, s in styles.items()},
        xlabel=r"success rate of a run $\tau$",
        ylabel=r"fraction of runs with success $> \tau$",
        labelsize="medium",
        ticklabelsize="small",
    )
    ax.legend(fontsize="small", loc="lower left")
    with atomic_writer(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=200)
    return {
        "tau": taus.tolist(),
        "profiles": {
            n: np.asarray(p, dtype=float).tolist() for n, p in profiles.items()
        },
    }


def _selection(
    data: Mapping[str, Any], controllers: Sequence[str]
) -> tuple[list[str], dict[str, str], dict[str, list[str]]]:
    """The compared controllers, those left out and the scenarios left out."""
    tasks = data[ENV_NAME]
    ran = [c for c in controllers if any(c in by_algo for by_algo in tasks.values())]
    excluded = {c: "no finished row" for c in controllers if c not in ran}
    partial = {
        task: [c for c in ran if c not in by_algo]
        for task, by_algo in tasks.items()
        if any(c not in by_algo for c in ran)
    }
    return ran, excluded, partial


def _aggregate_section(
    data: Mapping[str, Any],
    summary: Mapping[str, Any],
    per_block: int,
    profile_path: Path | None,
) -> dict[str, Any]:
    """The content of ``aggregate.json`` (writes the profile to ``profile_path``)."""
    controllers = list(dict.fromkeys(row["controller"] for row in summary["rows"]))
    names, excluded, partial = _selection(data, controllers)
    scores, tasks = score_matrices(data, "success", algorithms=names)
    out: dict[str, Any] = {
        "env": ENV_NAME,
        "metric": "success",
        "score": "success rate of a seed block (run) on a scenario",
        "episodes_per_block": per_block,
        "runs": int(next(iter(scores.values())).shape[0]),
        "blocks": seed_blocks(longest_row(ok_rows(summary)), per_block),
        "tasks": tasks,
        "controllers": names,
        "excluded": excluded,
        "scenarios_left_out": {t: f"not run by {m}" for t, m in partial.items()},
        "bootstrap": {
            "method": "stratified (runs within each scenario), percentile",
            "reps": BOOTSTRAP_REPS,
            "seed": BOOTSTRAP_SEED,
            "confidence": 0.95,
        },
        **aggregate_scores(scores),
    }
    if profile_path is not None:
        out["performance_profile"] = write_performance_profile(scores, profile_path)
    return out


def write_report(
    summary: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    out: Path | str,
    plots: bool = True,
    warn: Callable[[str], None] | None = None,
    per_block: int = EPISODES_PER_BLOCK,
) -> list[Path]:
    """Write ``marl_eval.json``, ``aggregate.json``, ``aggregate.md`` and the profile.

    ``marl_eval.json`` needs numpy only. The aggregate needs rliable (the ``report``
    extra): without it, or when no scenario was run by every controller, ``warn``
    says why and the aggregate files of an earlier run are removed, so the folder
    never shows an aggregate of other episodes.

    Args:
        summary: the content of ``summary.json``.
        records: the episode records (``episodes.jsonl``).
        out: the results folder.
        plots: also write ``plots/performance_profile.png`` (needs matplotlib).
        warn: called with a message when the aggregate is skipped (default:
            :func:`warnings.warn`).
        per_block: episodes per seed block (:func:`seed_blocks`).

    Returns:
        The figures written (the profile, or nothing).
    """
    layout = ResultsLayout(Path(out))
    data = marl_eval_results(summary, records, per_block)
    atomic_write_json(layout.root / MARL_EVAL, data)
    profile = layout.plots / PROFILE_PLOT
    # Without matplotlib the numbers are still written, only the figure is not.
    plots = plots and importlib.util.find_spec("matplotlib") is not None
    try:
        if plots:
            layout.plots.mkdir(parents=True, exist_ok=True)
        aggregate = _aggregate_section(
            data, summary, per_block, profile if plots else None
        )
    except (ImportError, ValueError) as error:
        for stale in (
            layout.root / AGGREGATE_JSON,
            layout.root / AGGREGATE_MD,
            profile,
        ):
            stale.unlink(missing_ok=True)
        (warn or _warn)(f"no aggregate across scenarios: {error}")
        return []
    atomic_write_json(layout.root / AGGREGATE_JSON, aggregate)
    atomic_write_text(layout.root / AGGREGATE_MD, aggregate_markdown(aggregate))
    return [profile] if plots else []


def _warn(text: str) -> None:
    import warnings

    warnings.warn(text, stacklevel=3)


def report_folder(
    out: Path | str, plots: bool = True, warn: Callable[[str], None] | None = None
) -> list[Path]:
    """Recompute the report of an existing results folder (its files are kept).

    Reads ``summary.json`` and ``episodes.jsonl`` and calls :func:`write_report`,
    holding the folder's lock, so a folder written before this module existed gets
    its ``marl_eval.json`` and aggregate too.

    Args:
        out: the results folder (``--out`` of a finished run).
        plots: also write the performance profile.
        warn: called with a message when the aggregate is skipped.

    Returns:
        The figures written.

    Raises:
        FileNotFoundError: the folder has no ``summary.json``.
        FolderLocked: a run is writing the folder.
    """
    from formation_env.bench.storage import hold_folder, read_episodes

    layout = ResultsLayout(Path(out))
    if not layout.summary_json.is_file():
        raise FileNotFoundError(
            f"{layout.summary_json} does not exist; pass the --out folder of a "
            f"finished formation-bench run"
        )
    with hold_folder(layout):
        summary = json.loads(layout.summary_json.read_text(encoding="utf-8"))
        records = read_episodes(layout.episodes)
        return write_report(summary, records, layout.root, plots, warn)

"""From episode records to summary rows and the Markdown table.

The row format is documented in docs/benchmark.md, "Outputs".

One row per controller and scenario, built from the metric registry
(:mod:`formation_env.metrics`): each metric's ``aggregate`` says how its episode values
make row fields (:func:`metric_fields`), so a metric registered there appears in the
rows, the table and the plots with no change here.

* ``rate``: ``<name>_rate``, the fraction of the row's episodes where it holds, and
  ``<name>_rate_ci95``, its Wilson 95 % interval ``[low, high]``;
* ``median``, ``min``, ``max``: over the episodes (``min_distance_ratio`` is the worst,
  smallest, episode);
* ``median_success``: the median over successful episodes (``None`` if none succeeded),
  as ``time_to_formation_s``.

``steps_per_s`` is the row's environment steps (one team, one ``dt``, controller
included) per second of stepping time of one worker, after the worker's untimed
warm-up episode of a compiled controller (:mod:`formation_env.bench.runner`). Rows
are built from the records sorted by episode, so they do not depend on the order
episodes arrived in.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from formation_env.metrics import Metric, episode_metrics
from formation_env.schema import DISPLAY

__all__ = [
    "ROW_KEYS",  # noqa: F822 - module __getattr__, follows the registry
    "TIMING_KEYS",
    "IDENTITY_KEYS",
    "row_keys",
    "row_metrics",
    "metric_fields",
    "wilson_interval",
    "summary_row",
    "markdown_table",
    "terminal_table",
    "without_timing",
]

IDENTITY_KEYS = ("controller", "scenario", "n_agents", "episodes")
"""The first keys of every row: what the row is about."""
TIMING_KEYS = ("steps_per_s",)
"""Row keys that measure the machine, not the controller: they differ between runs."""
WILSON_Z = 1.959963984540054
"""The standard normal quantile of 97.5 %: a two-sided 95 % interval."""


def row_metrics() -> tuple[Metric, ...]:
    """The registered metrics that appear in benchmark rows, in registry order."""
    return tuple(m for m in episode_metrics() if m.aggregate is not None)


def row_keys() -> tuple[str, ...]:
    """The row keys of ``summary.json`` (docs/benchmark.md, "Outputs"), in order.

    Identity, one key per aggregated metric, ``steps_per_s``, then the Wilson
    intervals of the rates. Rows also carry ``status`` (``"ok"``, ``"failed"`` or
    ``"unavailable"``), ``error``, ``privileged`` and ``params``.
    """
    metrics = row_metrics()
    intervals = [f"{m.row_key}_ci95" for m in metrics if m.aggregate == "rate"]
    return (*IDENTITY_KEYS, *(m.row_key for m in metrics), *TIMING_KEYS, *intervals)


def __getattr__(name: str) -> Any:
    # ROW_KEYS follows the registry: a metric registered after import is in it.
    if name == "ROW_KEYS":
        return row_keys()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def wilson_interval(
    successes: int, trials: int, z: float = WILSON_Z
) -> list[float] | None:
    """Wilson score interval of a binomial proportion.

    Args:
        successes: episodes where the event happened.
        trials: episodes.
        z: normal quantile (the default gives 95 %).

    Returns:
        ``[low, high]`` fractions in ``[0, 1]``, or ``None`` for no trials.
    """
    if trials <= 0:
        return None
    p = successes / trials
    z2n = z * z / trials
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z / (1.0 + z2n) * math.sqrt(p * (1.0 - p) / trials + z2n / (4.0 * trials))
    # Exact ends at 0 and n (the formula leaves rounding noise there).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return [low, high]


def _finite(values: Iterable[Any]) -> list[float]:
    out = []
    for value in values:
        if value is None or isinstance(value, str):
            continue
        value = float(value)
        if math.isfinite(value):
            out.append(value)
    return out


def metric_fields(
    metric: Metric, records: Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """The row fields of one metric over a row's records.

    Args:
        metric: a registered metric with an ``aggregate``.
        records: the row's episode records; a record without a value for the
            metric (``None`` or absent: an env that does not compute it) is left
            out of that metric's figures.

    Returns:
        ``{row_key: value}``, plus ``{row_key + "_ci95": [low, high]}`` for a rate;
        values are ``None`` when no record has one.
    """
    key, how = metric.row_key, metric.aggregate
    if how == "rate":
        flags = [
            bool(r[metric.name]) for r in records if r.get(metric.name) is not None
        ]
        hits, count = sum(flags), len(flags)
        return {
            key: hits / count if count else None,
            f"{key}_ci95": wilson_interval(hits, count),
        }
    if how == "median_success":
        records = [r for r in records if r.get("success")]
    values = _finite(r.get(metric.name) for r in records)
    if not values:
        return {key: None}
    reduce = {"min": min, "max": max, "mean": lambda v: float(np.mean(v))}.get(how)
    return {key: reduce(values) if reduce else float(np.median(values))}


def summary_row(
    label: str,
    scenario: str,
    n_agents: int,
    records: Sequence[Mapping[str, Any]],
    status: str = "ok",
    error: str | None = None,
    privileged: bool | None = None,
    params: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Aggregate one controller's episodes on one scenario into a summary row.

    Args:
        label: controller label.
        scenario: scenario name.
        n_agents: team size.
        records: the row's episode records (any order).
        status: ``"ok"``, ``"failed"`` (the controller raised) or ``"unavailable"``
            (it could not be loaded).
        error: what went wrong, for the last two.
        privileged: whether the controller reads more than its robot's observation.
        params: the controller's parameters as it reported them.

    Returns:
        A dict with :func:`row_keys` in order (metrics ``None`` when there are no
        episodes), then ``status``, ``error``, ``privileged``, ``params``.
    """
    records = sorted(records, key=lambda r: r["episode"])
    fields: dict[str, Any] = {
        "controller": label,
        "scenario": scenario,
        "n_agents": n_agents,
        "episodes": len(records),
    }
    for metric in row_metrics():
        fields.update(metric_fields(metric, records))
    steps = sum(int(r.get("length") or 0) for r in records)
    wall = sum(float(r.get("wall_s") or 0.0) for r in records)
    fields["steps_per_s"] = steps / wall if wall > 0 else None
    row = {key: fields[key] for key in row_keys()}
    row["status"] = status
    row["error"] = error
    row["privileged"] = privileged
    row["params"] = dict(params) if params is not None else None
    return row


def without_timing(summary: Mapping[str, Any]) -> dict[str, Any]:
    """``summary.json`` less the timing fields: equal for equal configurations."""
    return {
        **summary,
        "rows": [
            {k: v for k, v in row.items() if k not in TIMING_KEYS}
            for row in summary["rows"]
        ],
    }


_DISPLAY = {
    # row key: (header, scale, digits), from the schema; other metrics get a header
    # from their name.
    **DISPLAY,
    "steps_per_s": ("steps/s [1/s]", 1.0, 0),
}


def _columns() -> list[tuple[str, str, float, int]]:
    """``(header, row key, scale, digits)`` of the full table, from the registry."""
    columns = []
    for metric in row_metrics():
        key = metric.row_key
        if key in _DISPLAY:
            columns.append((_DISPLAY[key][0], key, *_DISPLAY[key][1:]))
        elif metric.aggregate == "rate":
            columns.append((f"{metric.name.replace('_', ' ')} [%]", key, 100.0, 0))
        else:
            unit = metric.unit or "-"
            columns.append((f"{metric.name.replace('_', ' ')} [{unit}]", key, 1.0, 3))
    columns.append((_DISPLAY["steps_per_s"][0], "steps_per_s", 1.0, 0))
    return columns


def _fmt(value: Any, scale: float = 1.0, digits: int = 2) -> str:
    if value is None:
        return "-"
    return f"{value * scale:.{digits}f}"


def _cell(row: Mapping[str, Any], key: str, scale: float, digits: int) -> str:
    text = _fmt(row.get(key), scale, digits)
    interval = row.get(f"{key}_ci95")
    if interval is not None:
        low, high = interval
        text += f" [{low * scale:.{digits}f}, {high * scale:.{digits}f}]"
    return text


def _notes(rows: Sequence[Mapping[str, Any]], controllers, scenarios) -> list[str]:
    notes: dict[str, str] = {}
    for label in controllers:
        # One note per controller and kind of trouble, not one per scenario.
        for status, text in (("unavailable", "not available"), ("failed", "failed")):
            hit = [
                r for r in rows if r["controller"] == label and r["status"] == status
            ]
            if not hit:
                continue
            where = (
                ""
                if len(hit) == len(scenarios)
                else " on " + ", ".join(r["scenario"] for r in hit)
            )
            same = len({r["error"] for r in hit}) == 1
            first = "" if same else "first error: "
            notes[f"{label} {status}"] = (
                f"{label}: {text}{where} ({first}{hit[0]['error']})"
            )
    if any(r.get("privileged") for r in rows):
        notes["*"] = "*: privileged, reads more than its own robot's observation"
    return list(notes.values())


def _overview(rows: Sequence[Mapping[str, Any]], controllers, scenarios, name) -> list:
    by_key = {(r["controller"], r["scenario"]): r for r in rows}
    lines = ["### Success rate [%] [Wilson 95 % interval] (episodes)", ""]
    lines.append("| scenario | n | " + " | ".join(name(c) for c in controllers) + " |")
    lines.append("|---|---:|" + "---:|" * len(controllers))
    for scenario in scenarios:
        cells = []
        n_agents = next(r["n_agents"] for r in rows if r["scenario"] == scenario)
        for label in controllers:
            row = by_key.get((label, scenario))
            if row is None or row["status"] == "unavailable":
                cells.append("n/a")
            elif row["episodes"] == 0:
                cells.append("failed")
            else:
                mark = " !" if row["status"] == "failed" else ""
                rate = _cell(row, "success_rate", 100.0, 0)
                cells.append(f"{rate} ({row['episodes']}){mark}")
        lines.append(f"| {scenario} | {n_agents} | " + " | ".join(cells) + " |")
    return lines


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The results as Markdown: a success-rate overview, then the full table.

    Rates are shown in percent with their Wilson 95 % interval in brackets, the
    final error in millimetres; ``summary.json`` keeps SI units and fractions.
    Privileged controllers are marked ``*``.
    """
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))

    def name(label: str) -> str:
        flagged = any(r.get("privileged") for r in rows if r["controller"] == label)
        return f"{label}*" if flagged else label

    lines = _overview(rows, controllers, scenarios, name)
    lines += ["", "### All metrics", ""]
    columns = _columns()
    headers = ["controller", "scenario", "n", "episodes"] + [c[0] for c in columns]
    lines.append("| " + " | ".join(headers) + " |")
    lines.append("|---|---|" + "---:|" * (len(headers) - 2))
    for row in rows:
        if row["status"] == "unavailable" or row["episodes"] == 0:
            continue
        cells = [
            name(row["controller"]),
            row["scenario"],
            str(row["n_agents"]),
            str(row["episodes"]),
        ]
        cells += [_cell(row, key, scale, digits) for _, key, scale, digits in columns]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Rates in %, [low, high]: Wilson 95 % interval over the episodes."]
    notes = _notes(rows, controllers, scenarios)
    if notes:
        lines += ["", "Notes:", ""]
        lines += [f"- {text}" for text in notes]
    return "\n".join(lines) + "\n"


TERMINAL_WIDTH = 100
"""Widest line of :func:`terminal_table` by default [characters]."""


def _success_cell(row: Mapping[str, Any] | None) -> str:
    if row is None or row["status"] == "unavailable":
        return "n/a"
    if row["episodes"] == 0 or row.get("success_rate") is None:
        return "failed"
    mark = "!" if row["status"] == "failed" else ""
    return f"{100 * row['success_rate']:.0f}{mark}"


def _column_blocks(widths: Sequence[int], room: int) -> list[list[int]]:
    """Indices of the controller columns, packed into blocks ``room`` wide."""
    blocks: list[list[int]] = [[]]
    used = 0
    for i, width in enumerate(widths):
        if blocks[-1] and used + 2 + width > room:
            blocks.append([])
            used = 0
        blocks[-1].append(i)
        used += 2 + width
    return blocks


def terminal_table(
    rows: Sequence[Mapping[str, Any]], width: int = TERMINAL_WIDTH
) -> str:
    """The success rates as aligned plain text, no line wider than ``width``.

    Scenarios down, controllers across; when the controllers do not fit one line,
    they continue in further blocks under the same scenario column, so no line wraps.
    A name longer than a whole line is shortened (``..``) and given in full below.
    The Wilson intervals and every other metric stay in ``summary.md``
    (:func:`markdown_table`).

    Args:
        rows: summary rows (``summary.json``'s ``"rows"``).
        width: the widest line allowed [characters], at least 40.

    Returns:
        The table, lines joined by newlines; cells are success rates in percent,
        ``n/a`` (not available), ``failed`` (no episode), ``!`` (some chunks failed).

    Raises:
        ValueError: for a ``width`` under 40.
    """
    if width < 40:
        raise ValueError(f"terminal_table needs width >= 40 characters, got {width=}")
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    by_key = {(r["controller"], r["scenario"]): r for r in rows}
    left = max([len("scenario"), *(len(s) for s in scenarios)])
    lead = left + len("    n  episodes")
    room = width - lead
    starred = {r["controller"] for r in rows if r.get("privileged")}
    names, cut = [], []
    for label in controllers:
        name = label + ("*" if label in starred else "")
        if len(name) + 2 > room:
            short = name[: room - 4] + ".."
            cut.append(f"{short} is {name}")
            name = short
        names.append(name)
    cells = {
        (c, s): _success_cell(by_key.get((c, s))) for c in controllers for s in scenarios
    }
    widths = [max(len(name), 6) for name in names]
    lines = [
        "Success rate [%] (intervals and every metric: summary.md)"[:width],
    ]
    for block in _column_blocks(widths, room):
        header = f"{'scenario':<{left}}    n  episodes"
        header += "".join(f"  {names[i]:>{widths[i]}}" for i in block)
        lines += ["", header]
        for scenario in scenarios:
            mine = [r for r in rows if r["scenario"] == scenario]
            episodes = max(r["episodes"] for r in mine)
            line = f"{scenario:<{left}} {mine[0]['n_agents']:>4d} {episodes:>9d}"
            line += "".join(
                f"  {cells[(controllers[i], scenario)]:>{widths[i]}}" for i in block
            )
            lines.append(line)
    notes = list(cut)
    if starred:
        notes.append("*: privileged, reads more than its own robot's observation")
    if notes:
        lines += [""] + [textwrap.fill(n, width, break_on_hyphens=False) for n in notes]
    return "\n".join(lines)


def speed_table(
    records: Sequence[Mapping[str, Any]], order: Sequence[str] = ()
) -> str:
    """Per controller: episodes, stepping time, episodes/s and robot-steps/s.

    ``order`` lists the controllers in table order (others follow as met).

    From the records' ``wall_s`` (each episode's share of its chunk's stepping time)
    and ``length`` [steps] times ``n_agents``: what each controller cost in this run,
    the env included, summed over its scenarios.
    """
    totals: dict[str, list[float]] = {}
    for r in records:
        wall, length = r.get("wall_s"), r.get("length")
        if not isinstance(wall, (int, float)) or not isinstance(length, (int, float)):
            continue
        entry = totals.setdefault(r["controller"], [0, 0.0, 0.0])
        entry[0] += 1
        entry[1] += float(wall)
        entry[2] += float(length) * int(r.get("n_agents") or 0)
    lines = [f"{'controller':24s} {'episodes':>8s} {'stepping [s]':>12s} "
             f"{'episodes/s':>10s} {'robot-steps/s':>14s}"]  # fmt: skip
    names = [c for c in dict.fromkeys(order) if c in totals]
    names += [c for c in totals if c not in names]
    for name in names:
        count, wall, steps = totals[name]
        # No stepping time (every episode of a resumed folder timed 0): no rate.
        rate = (count / wall, steps / wall) if wall > 0 else (math.nan, math.nan)
        lines.append(
            f"{name[:24]:24s} {count:8d} {wall:12.1f} {rate[0]:10.2f} "
            f"{rate[1]:14.3g}"
        )
    return "\n".join(lines)

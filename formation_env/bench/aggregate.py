"""From episode records to summary rows and the Markdown table (README, "Benchmark").

One row per controller and scenario. Rates are fractions of the row's episodes;
``min_distance_ratio`` is the worst (smallest) episode; ``time_to_formation_s`` is the
median over successful episodes (``None`` if none succeeded); ``final_error_m``,
``control_effort``, ``chattering`` and ``path_length_m`` are medians over episodes.
``steps_per_s`` is the row's environment steps (one team, one ``dt``, controller
included) per second of stepping time of one worker. Rows are built from the records
sorted by episode, so they do not depend on the order episodes arrived in.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "ROW_KEYS",
    "TIMING_KEYS",
    "summary_row",
    "markdown_table",
    "without_timing",
]

ROW_KEYS = (
    "controller",
    "scenario",
    "n_agents",
    "episodes",
    "success_rate",
    "collision_rate",
    "violation_rate",
    "trapped_rate",
    "min_distance_ratio",
    "final_error_m",
    "time_to_formation_s",
    "control_effort",
    "chattering",
    "path_length_m",
    "steps_per_s",
)
"""The row keys of ``summary.json`` (README, "Benchmark"), in order. Rows also carry
``status`` (``"ok"``, ``"failed"`` or ``"unavailable"``), ``error``, ``privileged`` and
``params``."""

TIMING_KEYS = ("steps_per_s",)
"""Row keys that measure the machine, not the controller: they differ between runs."""

_RATES = (
    ("success_rate", "success"),
    ("collision_rate", "collision"),
    ("violation_rate", "violation"),
    ("trapped_rate", "trapped"),
)
_MEDIANS = ("final_error_m", "control_effort", "chattering", "path_length_m")


def _median(values: Iterable[Any]) -> float | None:
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.median(finite)) if finite else None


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
        A dict with :data:`ROW_KEYS` (metrics ``None`` when there are no episodes)
        and ``status``, ``error``, ``privileged``, ``params``.
    """
    records = sorted(records, key=lambda r: r["episode"])
    count = len(records)
    row: dict[str, Any] = {
        "controller": label,
        "scenario": scenario,
        "n_agents": n_agents,
        "episodes": count,
    }
    for key, field in _RATES:
        row[key] = sum(bool(r[field]) for r in records) / count if count else None
    ratios = [
        r["min_distance_ratio"] for r in records if r["min_distance_ratio"] is not None
    ]
    row["min_distance_ratio"] = min(ratios) if ratios else None
    row["final_error_m"] = _median(r["final_error_m"] for r in records)
    row["time_to_formation_s"] = _median(
        r["time_to_formation_s"] for r in records if r["success"]
    )
    for key in _MEDIANS[1:]:
        row[key] = _median(r[key] for r in records)
    steps = sum(int(r["length"]) for r in records)
    wall = sum(float(r.get("wall_s") or 0.0) for r in records)
    row["steps_per_s"] = steps / wall if wall > 0 else None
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


def _fmt(value: Any, scale: float = 1.0, digits: int = 2) -> str:
    if value is None:
        return "-"
    return f"{value * scale:.{digits}f}"


_COLUMNS = (
    # (header, key, scale, digits)
    ("success [%]", "success_rate", 100.0, 0),
    ("collision [%]", "collision_rate", 100.0, 0),
    ("violation [%]", "violation_rate", 100.0, 0),
    ("trapped [%]", "trapped_rate", 100.0, 0),
    ("min dist / d [-]", "min_distance_ratio", 1.0, 3),
    ("final error [mm]", "final_error_m", 1000.0, 1),
    ("time to formation [s]", "time_to_formation_s", 1.0, 2),
    ("control effort [m²/s]", "control_effort", 1.0, 4),
    ("chattering [1/s]", "chattering", 1.0, 2),
    ("path [m]", "path_length_m", 1.0, 3),
    ("steps/s [1/s]", "steps_per_s", 1.0, 0),
)


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The results as Markdown: a success-rate overview, then the full table.

    Rates are shown in percent, the final error in millimetres; ``summary.json``
    keeps SI units and fractions. Privileged controllers are marked ``*``.
    """
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    by_key = {(r["controller"], r["scenario"]): r for r in rows}

    def name(label: str) -> str:
        flagged = any(r.get("privileged") for r in rows if r["controller"] == label)
        return f"{label}*" if flagged else label

    lines = ["### Success rate [%] (episodes)", ""]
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
                cells.append(
                    f"{_fmt(row['success_rate'], 100.0, 0)} ({row['episodes']}){mark}"
                )
        lines.append(f"| {scenario} | {n_agents} | " + " | ".join(cells) + " |")

    lines += ["", "### All metrics", ""]
    headers = ["controller", "scenario", "n", "episodes"] + [c[0] for c in _COLUMNS]
    lines.append("| " + " | ".join(headers) + " |")
    lines.append("|---|---|" + "---:|" * (len(headers) - 2))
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
    for row in rows:
        if row["status"] == "unavailable" or row["episodes"] == 0:
            continue
        cells = [
            name(row["controller"]),
            row["scenario"],
            str(row["n_agents"]),
            str(row["episodes"]),
        ]
        cells += [_fmt(row[key], scale, digits) for _, key, scale, digits in _COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    if any(r.get("privileged") for r in rows):
        notes["*"] = "*: privileged, reads more than its own robot's observation"
    if notes:
        lines += ["", "Notes:", ""]
        lines += [f"- {text}" for text in notes.values()]
    return "\n".join(lines) + "\n"

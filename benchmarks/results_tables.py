"""The tables of docs/results.md, made from a ``formation-bench`` results folder.

    formation-bench --out bench-results
    python benchmarks/results_tables.py bench-results > tables.md

Prints, as Markdown: the success rates, how the episodes end (collision / violation /
trapped / livelock [%] and the worst minimum distance over ``d``), the median chattering
and time to formation, the per-robot rates of the crowds, and rliable's aggregate
(copied from ``aggregate.md``). Every figure is read from ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PER_ROBOT_SCENARIOS = ("crowd10", "crowd30", "hexagon", "corridor")


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f}"


def _grid(rows: list[dict]) -> tuple[list[str], list[str], dict]:
    """Scenarios and controllers in run order, and the rows by ``(scenario, label)``."""
    scenarios, controllers, cell = [], [], {}
    for row in rows:
        if row["scenario"] not in scenarios:
            scenarios.append(row["scenario"])
        if row["controller"] not in controllers:
            controllers.append(row["controller"])
        cell[(row["scenario"], row["controller"])] = row
    return scenarios, controllers, cell


def _table(head: list[str], body: list[list[str]], numeric_from: int) -> str:
    align = ["---"] * numeric_from + ["---:"] * (len(head) - numeric_from)
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines)


def _ending(row: dict) -> str:
    keys = ("collision_rate", "violation_rate", "trapped_rate", "livelock_rate")
    text = " / ".join(_pct(row[k]) for k in keys) + f", {row['min_distance_ratio']:.2f}"
    obstacle = row.get("obstacle_collision_rate")
    if obstacle:
        text += f" (obst. {_pct(obstacle)})"
    return text


def _median(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def tables(folder: Path) -> str:
    """The Markdown tables of one results folder."""
    rows = [r for r in json.loads((folder / "summary.json").read_text())["rows"]]
    rows = [r for r in rows if r.get("status", "ok") == "ok"]
    scenarios, controllers, cell = _grid(rows)
    out = ["Success rate [%]:", ""]
    out.append(_table(
        ["scenario", "n", "episodes", *controllers],
        [[s, str(cell[(s, controllers[0])]["n_agents"]),
          str(cell[(s, controllers[0])]["episodes"]),
          *(_pct(cell[(s, c)]["success_rate"]) for c in controllers)] for s in scenarios],
        1,
    ))  # fmt: skip
    out += ["", "Collision / violation / trapped / livelock [%], worst distance over d:", ""]
    out.append(_table(
        ["scenario", *controllers],
        [[s, *(_ending(cell[(s, c)]) for c in controllers)] for s in scenarios], 1,
    ))  # fmt: skip
    out += ["", "Median chattering [1/s], median time to formation [s]:", ""]
    out.append(_table(
        ["scenario", *controllers],
        [[s, *(f"{_median(cell[(s, c)]['chattering'])}, "
               f"{_median(cell[(s, c)]['time_to_formation_s'])}" for c in controllers)]
         for s in scenarios], 1,
    ))  # fmt: skip
    out += ["", "Per-robot safe / finish / robot success [%]:", ""]
    out.append(_table(
        ["scenario", *controllers],
        [[s, *(" / ".join(_pct(cell[(s, c)][k]) for k in
                          ("safe_rate", "finish_rate", "robot_success_rate"))
               for c in controllers)]
         for s in PER_ROBOT_SCENARIOS if s in scenarios], 1,
    ))  # fmt: skip
    aggregate = folder / "aggregate.md"
    if aggregate.is_file():
        text = aggregate.read_text().split("## Probability of improvement")[0]
        table = [line for line in text.splitlines() if line.startswith("|")]
        out += ["", "Across scenarios (rliable):", "", *table]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    """``python benchmarks/results_tables.py FOLDER``: print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a formation-bench results folder")
    folder = parser.parse_args(argv).folder
    if not (folder / "summary.json").is_file():
        parser.error(
            f"{folder} has no summary.json: pass the --out folder of a finished "
            f"formation-bench run (default bench-results)"
        )
    print(tables(folder), end="")


if __name__ == "__main__":
    main()

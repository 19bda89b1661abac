"""Figures of a benchmark run (matplotlib, imported here only; no pyplot, no GUI).

A figure with more panels than a page holds is split into pages: ``<name>.png`` when
one page suffices, else ``<name>_1.png``, ``<name>_2.png``, ... (scenarios in run
order; :func:`page_names`).

* ``plots/rates*.png``: every rate of the metric registry (success, collision,
  violation, trapped, livelock, ...) in percent, one row of panels per scenario
  (:data:`RATE_ROWS_PER_PAGE` a page), one dot per controller with its Wilson 95 %
  interval as a bar;
* ``plots/min_distance*.png``: the smallest inter-robot (front-point) distance over
  ``d`` against time, first episode of each row, with the lines ``d`` (1.0) and
  ``0.98 d`` (the violation threshold); each panel's y-range is its own, from the
  data's lowest value to at most :data:`RATIO_TOP`, so the region near ``d`` is
  resolved;
* ``plots/trajectories/<scenario>.png``: front-point paths of the traced episodes,
  one panel per controller on shared axes, with the goal formation (placed at the
  final centroid) and circles of diameter ``d`` around the final front points
  (two circles overlap exactly when two robots are closer than ``d``);
* ``plots/time_to_formation*.png``: time-to-formation distributions of the
  successful episodes, controllers down each scenario's panel.

Controllers keep one style in every figure (:func:`controller_styles`): up to
:data:`MAX_DISTINCT` controllers differ in colour, marker and dash, more differ in
the colour and dash pair. Legends sit outside the axes and titles are wrapped to the
figure width. Every figure is written atomically.
"""

from __future__ import annotations

import math
import re
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.bench.layout import ResultsLayout
from formation_env.bench.storage import atomic_writer

__all__ = [
    "write_plots", "build_figures", "figure_specs", "figure_context", "draw_figure",
    "save_figure", "prepare_plots", "remove_stale_pages", "controller_styles",
    "page_names", "PALETTE", "MAX_DISTINCT", "RATE_ROWS_PER_PAGE", "PANELS_PER_PAGE",
    "RATIO_TOP",
]  # fmt: skip

PALETTE = (
    "#0072B2",  # blue          (Okabe-Ito)
    "#E69F00",  # orange        (Okabe-Ito)
    "#009E73",  # bluish green  (Okabe-Ito)
    "#CC79A7",  # reddish purple (Okabe-Ito)
    "#56B4E9",  # sky blue      (Okabe-Ito)
    "#D55E00",  # vermillion    (Okabe-Ito)
    "#000000",  # black         (Okabe-Ito)
    "#8C564B",  # brown         (tab10)
    "#7F7F7F",  # grey          (tab10)
    "#9467BD",  # purple        (tab10)
    "#BCBD22",  # olive         (tab10)
    "#882255",  # wine          (Tol's muted)
)
"""Twelve colours, Okabe & Ito's colour-blind-safe seven first, in the order used."""
_MARKERS = ("o", "s", "D", "^", "v", "P", "X", "*", "<", ">", "h", "p")
_DASHES = ("-", "--", "-.", ":")
MAX_DISTINCT = len(PALETTE)
"""Controllers that get a colour, a marker and a dash pattern each their own."""
RATE_ROWS_PER_PAGE = 4
"""Scenarios (rows of panels) per page of ``rates*.png``."""
PANELS_PER_PAGE = 9
"""Scenario panels (3 x 3) per page of ``min_distance*.png`` and
``time_to_formation*.png``."""
RATIO_TOP = 2.0
"""Highest ``min distance / d`` shown [-]: the start, far apart, is cut off so that
the region near ``d`` keeps the panel's height."""
_TITLES = {"violation": "violation\n(< 0.98 d)"}
_PAGE_WIDTH = 7.0
"""Figure width [in] of the page-wide figures: a printed page less its margins."""
_DPI = 200
_FONT = {"font.size": 8, "axes.titlesize": 8, "legend.fontsize": 7}
_CHAR_WIDTH = 0.55
"""Mean glyph width of the sans-serif font [em], to wrap titles to a width."""


def _matplotlib() -> Any:
    try:
        import matplotlib
    except ImportError as error:
        raise ImportError(
            "plots need matplotlib: pip install 'formation-env[plot]' "
            "(or pass --no-plots)"
        ) from error
    return matplotlib


def _figure(width: float, height: float) -> Any:
    from matplotlib.figure import Figure

    # A bare Figure renders with Agg and touches no global pyplot state, so this works
    # headless and inside a user's notebook alike.
    return Figure(figsize=(width, height), layout="constrained")


def _save(fig: Any, path: Path) -> None:
    with atomic_writer(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=_DPI)


def controller_styles(controllers: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The colour, marker and line style of each controller, by its position.

    Args:
        controllers: controller labels in the run's order (the order of the rows).

    Returns:
        ``{label: {"color", "marker", "ls"}}``; the first :data:`MAX_DISTINCT`
        controllers differ in all three, later ones repeat a colour with another dash.
    """
    styles = {}
    for i, label in enumerate(dict.fromkeys(controllers)):
        lap = i // len(PALETTE)
        styles[label] = {
            "color": PALETTE[i % len(PALETTE)],
            "marker": _MARKERS[(i + lap) % len(_MARKERS)],
            "ls": _DASHES[(i + lap) % len(_DASHES)],
        }
    return styles


def page_names(stem: str, pages: int) -> list[str]:
    """File names of a figure of ``pages`` pages: ``stem.png`` or ``stem_1.png`` ..."""
    if pages <= 1:
        return [f"{stem}.png"]
    return [f"{stem}_{k}.png" for k in range(1, pages + 1)]


def _chunks(items: Sequence[Any], size: int) -> list[list[Any]]:
    return [list(items[i : i + size]) for i in range(0, len(items), size)] or [[]]


def _grid(count: int, most: int = 3) -> tuple[int, int]:
    cols = max(1, min(most, count))
    return max(1, math.ceil(count / cols)), cols


def _wrap(text: str, width_in: float, size_pt: float) -> str:
    """``text`` broken into lines that fit ``width_in`` inches at ``size_pt``."""
    chars = max(20, int(width_in * 72 / (size_pt * _CHAR_WIDTH)))
    return "\n".join(
        textwrap.fill(part, chars, break_on_hyphens=False) for part in text.split("\n")
    )


def _fit(label: str, width_in: float, size_pt: float) -> str:
    """A controller label broken after ``:`` or ``.`` (else cut) to fit a width."""
    chars = max(8, int(width_in * 72 / (size_pt * _CHAR_WIDTH)))
    lines = []
    while len(label) > chars:
        cut = max(label.rfind(":", 0, chars), label.rfind(".", 0, chars)) + 1
        cut = cut if cut > 0 else chars
        lines.append(label[:cut])
        label = label[cut:]
    return "\n".join([*lines, label])


def _rate_metrics(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """``(row key, title)`` of every rate in the rows, in registry order."""
    from formation_env.bench.aggregate import row_metrics

    keys = set().union(*(row.keys() for row in rows)) if rows else set()
    # Titles of at most 12 characters a line: six panels share a page's width.
    return [
        (m.row_key, _TITLES.get(m.name) or textwrap.fill(m.name.replace("_", " "), 12))
        for m in row_metrics()
        if m.aggregate == "rate" and m.row_key in keys
    ]


def _rate_cell(ax, by_key, key, scenario, controllers, styles) -> None:
    # One line per controller, top down: dot the rate, bar its Wilson interval.
    for j, label in enumerate(controllers):
        row = by_key.get((label, scenario)) or {}
        value, interval = row.get(key), row.get(f"{key}_ci95")
        if value is None:
            continue
        color = styles[label]["color"]
        if interval is not None:
            ax.plot([100 * v for v in interval], [j, j], color=color, lw=1.4)
        marker = styles[label]["marker"]
        ax.plot(100 * value, j, ls="none", ms=3.5, color=color, marker=marker)
    ax.set_xlim(-4, 104)
    ax.set_xticks([0, 50, 100])
    ax.set_ylim(len(controllers) - 0.5, -0.5)
    ax.grid(axis="x", alpha=0.3)


def _rates_page(rows, controllers, scenarios, styles) -> Any:
    by_key = {(r["controller"], r["scenario"]): r for r in rows}
    rates = _rate_metrics(rows)
    band = 0.75 + 0.13 * max(3, len(controllers))  # inches per scenario row
    fig = _figure(_PAGE_WIDTH, 0.45 + band * len(scenarios))
    fig.suptitle("Rates [%] per scenario: dot, the rate; bar, its Wilson 95 % interval")
    subfigs = np.atleast_1d(fig.subfigures(len(scenarios), 1))
    for subfig, scenario in zip(subfigs, scenarios, strict=True):
        n_agents = next(r["n_agents"] for r in rows if r["scenario"] == scenario)
        subfig.suptitle(f"{scenario} (n = {n_agents})", fontweight="bold")
        axes = np.atleast_1d(subfig.subplots(1, max(1, len(rates)), sharey=True))
        for ax, (key, title) in zip(axes, rates, strict=False):
            _rate_cell(ax, by_key, key, scenario, controllers, styles)
            ax.set_title(title)
        axes[0].set_yticks(range(len(controllers)), controllers)
        axes[0].tick_params(axis="y", labelsize=6.5)
    return fig


def _load_trace(path: Path) -> dict[str, np.ndarray] | None:
    if not path.exists():
        return None
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


def _controller_legend(fig: Any, axes: Sequence[Any], controllers: Sequence[str]):
    # Every controller once, even one that only some scenarios have (a learned one),
    # outside the axes, above them.
    legend: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    labels = [c for c in controllers if c in legend] + [
        k for k in legend if k not in controllers
    ]
    if labels:
        fig.legend(
            [legend[k] for k in labels],
            labels,
            loc="outside upper center",
            ncols=min(4, len(labels)),
        )


def _ratio_range(ax: Any, lowest: float, highest: float) -> None:
    """A y-range from the lowest ratio (at most 0.95) to at most :data:`RATIO_TOP`."""
    low = min(lowest, 0.95)
    high = min(max(highest, 1.1), RATIO_TOP)
    pad = 0.05 * (high - low)
    ax.set_ylim(max(0.0, low - pad), high + pad)


def _min_distance_page(traces, controllers, scenarios, styles) -> Any:
    n_rows, n_cols = _grid(len(scenarios))
    fig = _figure(_PAGE_WIDTH, 1.0 + 2.0 * n_rows)
    axes = np.atleast_1d(fig.subplots(n_rows, n_cols, squeeze=False).ravel())
    for ax, scenario in zip(axes, scenarios, strict=False):
        lowest, highest = 1.0, 1.0
        for label in controllers:
            trace = traces.get((label, scenario, 0))
            if trace is None:
                continue
            ratio = trace["min_distance"] / float(trace["d"])
            style = styles[label]
            ax.plot(
                trace["time_s"],
                ratio,
                color=style["color"],
                ls=style["ls"],
                label=label,
                lw=1.0,
            )
            lowest = min(lowest, float(np.nanmin(ratio)))
            highest = max(highest, float(np.nanmax(ratio)))
        # Wide pale lines behind the data: no controller's thin line looks like them.
        ax.axhline(1.0, color="0.72", lw=2.4, zorder=0, label="d (1.0)")
        dotted = (0, (1, 0.8))
        ax.axhline(0.98, color="0.72", ls=dotted, lw=2.4, zorder=0, label="0.98 d")
        _ratio_range(ax, lowest, highest)
        ax.set_title(f"{scenario} (episode 0)")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    for ax in axes[::n_cols]:
        ax.set_ylabel("min distance / d [-]")
    for ax in axes[len(scenarios) :]:
        ax.set_visible(False)
    _controller_legend(fig, axes[: len(scenarios)], controllers)
    return fig


def _front_points(trace: Mapping[str, np.ndarray]) -> np.ndarray:
    if "front_points" in trace:
        return trace["front_points"]
    return trace["poses"][..., :2]  # a trace of an older run: axle centres


def _goal(ax: Any, trace: Mapping[str, np.ndarray], points: np.ndarray) -> None:
    """The goal formation at the final centroid, and d circles at the end."""
    from matplotlib.patches import Circle

    d = float(trace["d"])
    end = points[-1]
    for i, (x, y) in enumerate(end):
        circle = Circle((x, y), d / 2, fill=False, lw=0.6, ls="--")
        circle.set_edgecolor(PALETTE[i % len(PALETTE)])
        ax.add_patch(circle)
    offsets = trace.get("offsets")
    if offsets is not None and len(offsets) == len(end):
        goal = offsets - offsets.mean(axis=0) + end.mean(axis=0)
        ax.plot(goal[:, 0], goal[:, 1], "+", color="0.35", ms=7, mew=1.2)


def _obstacles(ax: Any, scenario: str) -> None:
    """The scenario's obstacle discs, grey (a run's ``obstacles`` kwarg is not shown)."""
    from matplotlib.patches import Circle

    try:
        from formation_env.scenarios import get_scenario

        discs = get_scenario(scenario).obstacles
    except ValueError:  # a scenario of another process's registry
        return
    for x, y, radius in discs:
        ax.add_patch(Circle((x, y), radius, color="0.7", lw=0, zorder=0))


def _trajectory_panel(ax, traces, label, scenario, episodes, side) -> None:
    last = None
    for k, episode in enumerate(episodes):
        trace = traces.get((label, scenario, episode))
        if trace is None:
            continue
        points = _front_points(trace)  # (T, n, 2) [m]
        for i in range(points.shape[1]):
            color = PALETTE[i % len(PALETTE)]
            ax.plot(*points[:, i].T, color=color, ls=_DASHES[k % 4], lw=0.9)
            ax.plot(*points[0, i], "o", color=color, ms=3)
            ax.plot(*points[-1, i], "s", color=color, ms=4, mfc="none")
        last = (trace, points)
    if last is not None:
        _goal(ax, *last)
    _obstacles(ax, scenario)
    ax.set_title(_fit(label, side - 0.1, 8))
    ax.grid(alpha=0.3)


def _equal_limits(ax: Any, traces: Mapping, scenario: str) -> None:
    """One square window for every panel: all paths and circles, 1 m = 1 m."""
    boxes = []
    for (_, name, _), trace in traces.items():
        if name == scenario:
            points = _front_points(trace).reshape(-1, 2)
            pad = float(trace["d"])
            boxes.append((*(points.min(axis=0) - pad), *(points.max(axis=0) + pad)))
    x0, y0 = np.min([b[:2] for b in boxes], axis=0)
    x1, y1 = np.max([b[2:] for b in boxes], axis=0)
    half = max(x1 - x0, y1 - y0) / 2
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")  # shared: every panel follows


def _trajectories(traces, controllers, scenario, episodes) -> Any | None:
    present = [
        c for c in controllers if any((c, scenario, e) in traces for e in episodes)
    ]
    if not present:
        return None
    n_rows, n_cols = _grid(len(present), most=3 if len(present) <= 9 else 4)
    side = min(2.6, _PAGE_WIDTH / n_cols)
    width = max(side * n_cols, 3.0)  # room for the title beside a single panel
    fig = _figure(width, 1.0 + side * n_rows)
    axes = fig.subplots(n_rows, n_cols, squeeze=False, sharex=True, sharey=True)
    axes = axes.ravel()
    for ax, label in zip(axes, present, strict=False):
        _trajectory_panel(ax, traces, label, scenario, episodes, side)
    _equal_limits(axes[0], traces, scenario)
    for ax in axes[len(present) :]:
        ax.set_visible(False)
    for ax in axes[::n_cols]:
        ax.set_ylabel("y [m]")
    for ax in axes[len(present) - n_cols : len(present)]:
        ax.set_xlabel("x [m]")
    shown = ", ".join(str(e) for e in episodes[:4])
    dashes = ", ".join(_DASHES[: min(4, len(episodes))])
    caption = (
        f"{scenario}: front-point paths of episodes {shown} ({dashes})\n"
        f"o start, square end, + goal formation (at the final centroid); dashed "
        f"circles of diameter d (overlap: closer than d) in the last episode"
    )
    fig.suptitle(_wrap(caption, width - 0.2, 8), fontsize=8)
    return fig


def _times(records, label: str, scenario: str) -> list[float]:
    return [
        r["time_to_formation_s"]
        for r in records
        if r["controller"] == label
        and r["scenario"] == scenario
        and r.get("success")
        and r.get("time_to_formation_s") is not None
    ]


def _time_panel(ax, records, controllers, scenario, styles) -> None:
    # Controllers down the panel, as in rates*.png: one box and its dots per row.
    for k, label in enumerate(controllers):
        times = _times(records, label, scenario)
        if not times:
            continue
        color = styles[label]["color"]
        # The interquartile range as a wide pale bar, the median as a tick (drawn by
        # hand: boxplot's orientation keyword changed between matplotlib versions).
        q1, median, q3 = np.percentile(times, [25, 50, 75])
        ax.plot([q1, q3], [k, k], color=color, lw=5, alpha=0.3, solid_capstyle="butt")
        ax.plot(median, k, ls="none", marker="|", color=color, ms=9, mew=1.5)
        # Jitter from the episode order only, so the figure is reproducible.
        jitter = (np.arange(len(times)) % 7 - 3) * 0.05
        marker = styles[label]["marker"]
        ax.plot(times, k + jitter, ls="none", marker=marker, color=color, ms=2.5)
    ax.set_ylim(len(controllers) - 0.5, -0.5)
    ax.set_title(scenario)
    ax.set_xlabel("time to formation [s]")
    ax.grid(axis="x", alpha=0.3)


def _time_to_formation_page(records, controllers, scenarios, styles) -> Any:
    n_rows, n_cols = _grid(len(scenarios))
    band = 0.7 + 0.13 * max(3, len(controllers))
    fig = _figure(_PAGE_WIDTH, 0.4 + band * n_rows)
    axes = fig.subplots(n_rows, n_cols, squeeze=False, sharey=True).ravel()
    for ax, scenario in zip(axes, scenarios, strict=False):
        _time_panel(ax, records, controllers, scenario, styles)
    axes[0].set_yticks(range(len(controllers)), controllers)
    for ax in axes[::n_cols]:
        ax.tick_params(axis="y", labelsize=6.5)
    for ax in axes[len(scenarios) :]:
        ax.set_visible(False)
    fig.suptitle("Time to formation of successful episodes")
    return fig


def _traces(layout: ResultsLayout, controllers, scenarios) -> tuple[dict, list[int]]:
    episodes = sorted({layout.trace_episode(p) for p in layout.traces.glob("*.npz")})
    traces: dict[tuple[str, str, int], dict[str, np.ndarray]] = {}
    for label in controllers:
        for scenario in scenarios:
            for episode in episodes:
                trace = _load_trace(layout.trace(label, scenario, episode))
                if trace is not None:
                    traces[(label, scenario, episode)] = trace
    return traces, episodes


def figure_specs(summary: Mapping[str, Any], out: Path) -> list[tuple[Path, str, Any]]:
    """What :func:`build_figures` draws, one ``(path, kind, what)`` per figure.

    Each figure can be drawn on its own (:func:`draw_figure`), so several processes
    can share a run's figures. A trajectory figure is listed whether or not its
    scenario has traces (it is then not drawn).

    Args:
        summary: the content of ``summary.json``.
        out: the run's output folder.

    Returns:
        ``kind`` is ``"rates"``, ``"min_distance"``, ``"trajectories"`` or
        ``"time_to_formation"``; ``what`` the page's scenarios, or the scenario.
    """
    layout = ResultsLayout(Path(out))
    scenarios = list(dict.fromkeys(r["scenario"] for r in summary["rows"]))
    specs: list[tuple[Path, str, Any]] = []

    def paged(kind: str, per_page: int) -> None:
        pages = _chunks(scenarios, per_page)
        names = page_names(kind, len(pages))
        specs.extend(
            (layout.plots / n, kind, p) for n, p in zip(names, pages, strict=True)
        )

    paged("rates", RATE_ROWS_PER_PAGE)
    paged("min_distance", PANELS_PER_PAGE)
    specs.extend((layout.trajectory_plot(s), "trajectories", s) for s in scenarios)
    paged("time_to_formation", PANELS_PER_PAGE)
    return specs


def figure_context(
    summary: Mapping[str, Any], records: Sequence[Mapping[str, Any]], out: Path
) -> dict[str, Any]:
    """What every figure of a run reads, loaded once (traces from ``out/traces``)."""
    layout = ResultsLayout(Path(out))
    rows = summary["rows"]
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    wanted = {(r["controller"], r["scenario"]) for r in rows}
    traces, episodes = _traces(layout, controllers, scenarios)
    # By episode, not as workers finished them: the time-to-formation jitter follows it.
    mine = [r for r in records if (r["controller"], r["scenario"]) in wanted]
    return {
        "rows": rows,
        "controllers": controllers,
        "styles": controller_styles(controllers),
        "records": sorted(mine, key=lambda r: r["episode"]),
        "trace_arrays": traces,
        "episodes": episodes,
    }


def draw_figure(context: Mapping[str, Any], kind: str, what: Any) -> Any | None:
    """One figure of :func:`figure_specs` (``None``: a scenario without traces)."""
    controllers, styles = context["controllers"], context["styles"]
    traces = context["trace_arrays"]
    with _matplotlib().rc_context(_FONT):  # font sizes are fixed when text is made
        if kind == "rates":
            return _rates_page(context["rows"], controllers, what, styles)
        if kind == "min_distance":
            return _min_distance_page(traces, controllers, what, styles)
        if kind == "trajectories":
            return _trajectories(traces, controllers, what, context["episodes"])
        if kind == "time_to_formation":
            records = context["records"]
            return _time_to_formation_page(records, controllers, what, styles)
    raise ValueError(f"unknown figure kind {kind!r}")


def build_figures(
    summary: Mapping[str, Any], records: Sequence[Mapping[str, Any]], out: Path
) -> dict[Path, Any]:
    """The figures of a run, unsaved: what :func:`write_plots` writes.

    Args:
        summary: the content of ``summary.json``.
        records: the episode records (``episodes.jsonl``).
        out: the run's output folder (traces are read from ``out/traces``).

    Returns:
        ``{path: matplotlib Figure}``, paths inside ``out/plots``, in writing order.
    """
    context = figure_context(summary, records, out)
    figures = {}
    for path, kind, what in figure_specs(summary, out):
        fig = draw_figure(context, kind, what)
        if fig is not None:
            figures[path] = fig
    return figures


def save_figure(fig: Any, path: Path) -> None:
    """Write ``fig`` as ``path`` (PNG, atomically), in the run's font sizes."""
    with _matplotlib().rc_context(_FONT):
        _save(fig, path)


def _stale_pages(plots: Path, keep: set[Path]) -> list[Path]:
    """Pages of an earlier, differently sized figure that this run does not write."""
    # Only names this module writes (a page number, digits only): a user's
    # plots/rates_mine.png stays.
    page = re.compile(r"(?:rates|min_distance|time_to_formation)(?:_\d+)?\.png")
    return sorted(
        path
        for path in plots.glob("*.png")
        if page.fullmatch(path.name) and path.is_file() and path not in keep
    )


def write_plots(
    summary: Mapping[str, Any], records: Sequence[Mapping[str, Any]], out: Path
) -> list[Path]:
    """Write the figures of a run into ``out/plots``.

    Args:
        summary: the content of ``summary.json``.
        records: the episode records (``episodes.jsonl``).
        out: the run's output folder (traces are read from ``out/traces``).

    Returns:
        The paths written (pages of an earlier plot that this one does not have are
        removed, so the folder shows one figure set).
    """
    prepare_plots(out)
    figures = build_figures(summary, records, out)
    for path, fig in figures.items():
        save_figure(fig, path)
    remove_stale_pages(out, list(figures))
    return list(figures)


def prepare_plots(out: Path) -> None:
    """Make ``out/plots`` and its ``trajectories`` folder (matplotlib must import)."""
    _matplotlib()
    (ResultsLayout(Path(out)).plots / "trajectories").mkdir(parents=True, exist_ok=True)


def remove_stale_pages(out: Path, written: Sequence[Path]) -> None:
    """Remove pages of an earlier, differently paged figure, so one set shows."""
    plots = ResultsLayout(Path(out)).plots
    for path in _stale_pages(plots, set(written)):
        path.unlink()

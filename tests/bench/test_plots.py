"""The benchmark's figures and terminal table stay readable at full-suite size.

A synthetic run of 12 controllers on the 16 canonical scenarios (rows built by the
aggregate module from hand-made episode records, traces written where the benchmark
writes them) is drawn; the tests check the image sizes, that no text leaves its
figure, that every controller has its own style, and the terminal table's width.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from formation_env.bench.aggregate import summary_row, terminal_table  # noqa: E402
from formation_env.bench.layout import ResultsLayout  # noqa: E402
from formation_env.bench.plots import (  # noqa: E402
    MAX_DISTINCT,
    build_figures,
    controller_styles,
    page_names,
    write_plots,
)
from formation_env.scenarios import CANONICAL, get_scenario  # noqa: E402

CONTROLLERS = [
    "vector_field",
    "vector_field_eps0",
    "khatib",
    "khatib_printed",
    "cbf",
    "ppo",
    "residual_ppo",
    "shield:ppo",
    "shield:residual_ppo",
    "shield:mix_residual_ppo",
    "mypackage.controllers:MyController",
    "vf3",
]
MAX_PIXELS = 2400
"""Longest side [px] any figure may have: readable on a screen without scrolling."""
STEPS = 40
TRACED = CANONICAL[:4]
"""Scenarios with traces (a trajectory figure each, 12 panels): enough to check the
layout, few enough to draw quickly; the other min-distance panels stay empty."""


def _record(label: str, scenario: str, episode: int, rng) -> dict:
    success = bool(rng.random() < 0.6)
    return {
        "controller": label,
        "scenario": scenario,
        "episode": episode,
        "seed": episode,
        "success": success,
        "collision": bool(rng.random() < 0.1),
        "violation": bool(rng.random() < 0.3),
        "trapped": bool(rng.random() < 0.1),
        "livelock": bool(rng.random() < 0.1),
        "obstacle_collision": bool(rng.random() < 0.05),
        "min_distance_ratio": float(rng.uniform(0.3, 1.2)),
        "final_error_m": float(rng.uniform(0, 0.1)),
        "time_to_formation_s": float(rng.uniform(2, 20)) if success else None,
        "control_effort": float(rng.uniform(0, 1)),
        "chattering": float(rng.uniform(0, 100)),
        "path_length_m": float(rng.uniform(0.5, 3)),
        "length": 400,
        "wall_s": 0.1,
    }


def _trace(layout: ResultsLayout, label: str, scenario: str, episode: int, rng) -> None:
    n = get_scenario(scenario).n_agents
    d = 0.2
    start = rng.uniform(-1, 1, (n, 2))
    end = rng.uniform(-0.5, 0.5, (n, 2))
    s = np.linspace(0, 1, STEPS)[:, None, None]
    points = (1 - s) * start + s * end
    distance = np.linspace(rng.uniform(2, 5), rng.uniform(0.9, 1.3), STEPS) * d
    layout.traces.mkdir(parents=True, exist_ok=True)
    np.savez(
        layout.trace(label, scenario, episode),
        time_s=np.linspace(0, 10, STEPS),
        min_distance=distance,
        d=np.float64(d),
        front_points=points,
        offsets=rng.uniform(-0.3, 0.3, (n, 2)),
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A full-size synthetic run: (summary, records, out)."""
    out = tmp_path_factory.mktemp("run")
    layout = ResultsLayout(out)
    rng = np.random.default_rng(0)
    rows, records = [], []
    for scenario in CANONICAL:
        n_agents = get_scenario(scenario).n_agents
        for label in CONTROLLERS:
            mine = [_record(label, scenario, e, rng) for e in range(8)]
            records += mine
            rows.append(summary_row(label, scenario, n_agents, mine))
            if scenario in TRACED:
                for episode in range(1 if scenario == TRACED[0] else 3):
                    _trace(layout, label, scenario, episode, rng)
    return {"rows": rows}, records, out


@pytest.fixture(scope="module")
def figures(run):
    built = build_figures(*run)
    yield built
    for fig in built.values():  # free the canvases of the module's figures
        fig.clear()


def test_the_synthetic_run_is_full_size():
    # Guards the tests below against passing on a shrunken suite.
    assert len(CANONICAL) >= 16 and len(CONTROLLERS) == MAX_DISTINCT == 12


def test_every_image_is_within_the_size_bounds(run, tmp_path):
    from PIL import Image

    summary, records, out = run
    written = write_plots(summary, records, out)
    assert len(written) >= 3 + len(TRACED)
    for path in written:
        with Image.open(path) as image:
            width, height = image.size
        assert 300 <= width <= MAX_PIXELS and 300 <= height <= MAX_PIXELS, (
            f"{path.name}: {width} x {height} px"
        )


def test_long_figures_are_split_into_pages(figures, run):
    names = {path.name for path in figures}
    pages = -(-len(CANONICAL) // 4)
    assert set(page_names("rates", pages)) <= names
    assert "rates.png" not in names  # one name per figure set, no stale first page
    assert any(name.startswith("min_distance_") for name in names)
    trajectories = {p.name for p in figures if p.parent.name == "trajectories"}
    assert trajectories == {f"{s}.png" for s in TRACED}


def _inside(extent, box) -> bool:
    return (
        extent.x0 >= box.x0 - 0.5
        and extent.y0 >= box.y0 - 0.5
        and extent.x1 <= box.x1 + 0.5
        and extent.y1 <= box.y1 + 0.5
    )


def _text_outside(fig) -> list[str]:
    """The texts of ``fig`` (titles, labels, legends, drawn tick labels) cut off."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    shown = [ax for ax in fig.axes if ax.get_visible()]
    ticks = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                ticks |= {id(tick.label1), id(tick.label2)}
    bad = []
    for text in fig.findobj(Text):
        # Tick labels are checked below as drawn: ticks outside the view keep labels
        # that are never drawn.
        if id(text) in ticks or not text.get_visible() or not text.get_text().strip():
            continue
        if text.axes is not None and not text.axes.get_visible():
            continue
        if not _inside(text.get_window_extent(renderer), fig.bbox):
            bad.append(text.get_text()[:40])
    for ax in shown:
        for axis in (ax.xaxis, ax.yaxis):
            extent = axis.get_tightbbox(renderer)
            if extent is not None and not _inside(extent, fig.bbox):
                bad.append(f"tick labels of {ax.get_title()!r}")
    return bad


def test_no_text_is_clipped(figures):
    clipped = {}
    for path, fig in figures.items():
        bad = _text_outside(fig)
        if bad:
            clipped[path.name] = bad
    assert not clipped, f"text outside its figure: {clipped}"


def test_the_clipping_check_sees_a_clipped_title():
    # The check above must be able to fail: a title wider than its figure.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    fig.suptitle("a title far too long for a figure two inches wide, cut both sides")
    assert _text_outside(fig) == ["a title far too long for a figure two in"]
    fig = Figure(figsize=(2, 2))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xticks([])
    ax.set_yticks([0.5], ["a tick label"])
    assert _text_outside(fig) == ["tick labels of ''"]


def test_every_controller_has_its_own_style():
    styles = controller_styles(CONTROLLERS)
    for key in ("color", "marker", "ls"):
        values = [styles[c][key] for c in CONTROLLERS[: MAX_DISTINCT // 4 * 4]]
        if key == "ls":  # four dashes: distinct within each group of four
            assert len(set(values[:4])) == 4
        else:
            assert len(set(values)) == len(values), key
    more = controller_styles([f"c{i}" for i in range(40)])
    pairs = {(s["color"], s["ls"]) for s in more.values()}
    assert len(pairs) == 40  # beyond twelve: the colour and dash pair still differs


def test_controllers_keep_their_style_across_figures(figures):
    from matplotlib.lines import Line2D

    styles = controller_styles(CONTROLLERS)
    fig = next(f for p, f in figures.items() if p.name.startswith("min_distance"))
    lines = [
        line
        for ax in fig.axes
        for line in ax.get_lines()
        if isinstance(line, Line2D) and line.get_label() in styles
    ]
    assert {line.get_label() for line in lines} == set(CONTROLLERS)
    for line in lines:
        style = styles[line.get_label()]
        assert line.get_color() == style["color"]


def test_min_distance_panels_show_d_and_the_violation_line(figures):
    fig = next(f for p, f in figures.items() if p.name.startswith("min_distance"))
    for ax in [ax for ax in fig.axes if ax.get_visible()]:
        levels = {
            tuple(line.get_ydata())
            for line in ax.get_lines()
            if line.get_label() in ("d (1.0)", "0.98 d")
        }
        assert levels == {(1.0, 1.0), (0.98, 0.98)}
        low, high = ax.get_ylim()
        assert low < 0.98 and 1.0 < high <= 2.2  # the region near d fills the panel


def test_terminal_table_fits_100_columns(run):
    summary, _, _ = run
    table = terminal_table(summary["rows"], width=100)
    lines = table.splitlines()
    assert max(len(line) for line in lines) <= 100, max(lines, key=len)
    for label in CONTROLLERS:
        assert label in table, label  # every controller named in full somewhere
    for scenario in CANONICAL:
        assert scenario in table


@pytest.mark.parametrize("width", [60, 80])
def test_terminal_table_fits_a_narrower_terminal(run, width):
    summary, _, _ = run
    lines = terminal_table(summary["rows"], width=width).splitlines()
    assert max(len(line) for line in lines) <= width


def test_terminal_table_refuses_a_width_too_small(run):
    summary, _, _ = run
    with pytest.raises(ValueError, match="width=10"):
        terminal_table(summary["rows"], width=10)


def test_a_smaller_rerun_removes_the_pages_it_does_not_write(tmp_path):
    rng = np.random.default_rng(1)

    def summary(scenarios):
        rows = [
            summary_row(c, s, get_scenario(s).n_agents, [_record(c, s, 0, rng)])
            for s in scenarios
            for c in CONTROLLERS[:2]
        ]
        return {"rows": rows}

    plots = tmp_path / "plots"
    write_plots(summary(CANONICAL[:5]), [], tmp_path)
    assert {p.name for p in plots.glob("rates*.png")} == {"rates_1.png", "rates_2.png"}
    (plots / "rates_mine.png").write_bytes(b"a user's file")
    written = write_plots(summary(CANONICAL[:2]), [], tmp_path)
    assert {p.name for p in plots.glob("*.png")} == {p.name for p in written} | {
        "rates_mine.png"
    }
    assert "rates.png" in {p.name for p in written}


def test_figures_do_not_depend_on_the_order_of_the_records(run, tmp_path):
    # Workers finish episodes in any order, so episodes.jsonl's lines come in any
    # order; the time-to-formation jitter must follow the episode, not the line.
    import io

    from formation_env.bench.plots import draw_figure, figure_context, figure_specs

    summary, records, out = run
    shuffled = list(records)
    np.random.default_rng(1).shuffle(shuffled)
    pages = [s for s in figure_specs(summary, out) if s[1] == "time_to_formation"]
    images = []
    for order in (records, shuffled):
        context = figure_context(summary, order, out)
        data = io.BytesIO()
        draw_figure(context, "time_to_formation", pages[0][2]).savefig(
            data, format="png"
        )
        images.append(data.getvalue())
    assert images[0] == images[1]

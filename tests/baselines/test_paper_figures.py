"""The paper figures: one unit per axis, labels clear of each other, a safe palette."""

import re
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from baselines.paper import figures  # noqa: E402

OKABE_ITO = {
    "#000000",
    "#E69F00",
    "#56B4E9",
    "#009E73",
    "#F0E442",
    "#0072B2",
    "#D55E00",
    "#CC79A7",
}


@pytest.fixture
def captured(monkeypatch):
    figs = []

    def keep(fig, path):
        fig.canvas.draw()
        figs.append(fig)

    monkeypatch.setattr(figures, "_save", keep)
    yield figs
    import matplotlib.pyplot as plt

    plt.close("all")


def _record(T=200):
    t = np.linspace(0.0, 2.0, T + 1)
    poses = np.zeros((T + 1, 2, 3))
    poses[:, 0, 0], poses[:, 1, 0] = 0.1 * t, -0.1 * t
    poses[:, :, 2] = np.linspace(0, 4, T + 1)[:, None]
    return SimpleNamespace(
        t=t,
        poses=poses,
        front=poses[..., :2] + 0.028,
        commands=np.full((T, 2, 2), 0.05),
        wheels=np.full((T, 2, 2), 3.0),
        min_distance=np.linspace(0.5, 0.2, T + 1),
        d=0.198,
    )


def _units(label):
    return set(re.findall(r"\[([^\]]+)\]", label))


def test_fig5_and_6_give_each_unit_its_own_axis(captured):
    figures.plot_experiment(_record(), None, "test")
    (fig,) = captured
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert len(labels) == 6
    for label in labels:
        assert len(_units(label)) == 1, label  # metres and radians never share
    assert {"m", "rad", "m/s", "rad/s"} <= set().union(*map(_units, labels))


def test_filippov_panels_have_no_overlapping_labels(captured):
    t = np.linspace(0, 2, 201)
    z = np.stack((0.2 * np.cos(t), 0.2 * np.sin(t)), axis=-1)
    figures.plot_filippov_vs_sampled(
        0.198,
        [(t, z)],
        [(t, z * 0.995)],
        np.array([0.14, -0.14]),
        np.array([-0.14, -0.14]),
        None,
        "test",
    )
    (fig,) = captured
    renderer = fig.canvas.get_renderer()
    boxes = []
    for ax in fig.axes:
        for text in (ax.yaxis.label, ax.xaxis.label, ax.title):
            boxes.append(text.get_window_extent(renderer))
        legend = ax.get_legend()
        if legend is not None:
            boxes.append(legend.get_window_extent(renderer))
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b), (a, b)
    # No axis label runs into a neighbouring panel.
    for ax in fig.axes:
        label = ax.yaxis.label.get_window_extent(renderer)
        for other in fig.axes:
            if other is not ax:
                assert not label.overlaps(other.get_window_extent(renderer))


def test_the_figures_draw_with_the_colour_blind_safe_palette(captured):
    import matplotlib.colors as mcolors

    figures.plot_experiment(_record(), None, "test")
    (fig,) = captured
    used = set()
    for ax in fig.axes:
        for line in ax.get_lines():
            rgba = mcolors.to_rgba(line.get_color())
            if rgba[0] == rgba[1] == rgba[2]:
                continue  # greys and black carry no hue
            used.add(mcolors.to_hex(rgba).upper())
    assert used and used <= OKABE_ITO, used - OKABE_ITO

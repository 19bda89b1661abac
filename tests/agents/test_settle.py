"""The residual's settle near the slot (agents.residual.fade_weight)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

import formation_env as fe  # noqa: E402
from agents.distill import residual_target  # noqa: E402
from agents.residual import (  # noqa: E402
    FADE_CLEARANCE,
    RESIDUAL_FADE,
    check_fade,
    compose,
    fade_weight,
)
from formation_env.neighbours import knn_layout  # noqa: E402
from formation_env.observation import ObsLayout  # noqa: E402

D = 0.2


def _full(rel: np.ndarray, phi: np.ndarray) -> tuple[ObsLayout, np.ndarray]:
    """One robot's full observation (three robots) with the given fields."""
    layout = ObsLayout(3)
    obs = np.zeros((1, layout.size))
    obs[0, layout.slices["relative_positions"]] = np.ravel(rel)
    obs[0, layout.slices["formation_error"]] = phi
    return layout, obs


def test_the_clearance_reads_the_full_and_the_k_nearest_observation():
    """A robot within FADE_CLEARANCE d keeps the whole residual; padding is no robot."""
    inside, outside = 0.99 * FADE_CLEARANCE * D, 1.01 * FADE_CLEARANCE * D
    layout, obs = _full([[inside, 0.0], [1.0, 0.0]], [0.001, 0.0])
    assert fade_weight(layout, obs, 0.02, D) is None
    layout, obs = _full([[outside, 0.0], [1.0, 0.0]], [0.001, 0.0])
    assert fade_weight(layout, obs, 0.02, D)[0, 0] == pytest.approx(0.05)
    knn = knn_layout(3)
    obs = np.zeros((3, knn.size), np.float32)
    obs[:, knn.slices["formation_error"]] = [0.001, 0.0]
    obs[:, knn.slices["neighbour_positions"]] = [outside, 0.0, inside, 0, 0, 0]
    obs[0, knn.slices["neighbour_valid"]] = [1, 0, 0]  # the near slot is padding
    obs[1, knn.slices["neighbour_valid"]] = [1, 1, 0]  # a real robot within
    obs[2, knn.slices["neighbour_valid"]] = 0  # a robot alone observes nobody
    np.testing.assert_allclose(fade_weight(knn, obs, 0.02, D)[:, 0], [0.05, 1, 0.05])
    with pytest.raises(KeyError, match="observe_others"):
        fade_weight(ObsLayout(3, with_others=False), np.zeros((1, 7)), 0.02, D)


def _formed(errors: np.ndarray, goal: float = 0.0) -> tuple[ObsLayout, np.ndarray]:
    """One robot of four with all three others close, at ``c_ij`` plus ``errors``."""
    layout = ObsLayout(4)
    desired = np.array([[D, 0.0], [0.5 * D, 0.87 * D], [-0.5 * D, 0.87 * D]])
    errors = np.asarray(errors, np.float64)
    obs = np.zeros((1, layout.size))
    obs[0, layout.slices["relative_positions"]] = np.ravel(desired + errors)
    obs[0, layout.slices["desired_relative_positions"]] = np.ravel(desired)
    obs[0, layout.slices["neighbour_mask"]] = 1.0
    obs[0, layout.slices["formation_error"]] = errors.sum(axis=0) + [goal, 0.0]
    return layout, obs


def test_a_formed_tight_team_settles_by_its_worst_edge():
    """phi_i sums the edges (0.024 m here, above the radius); the worst edge is 8 mm."""
    layout, obs = _formed([[0.008, 0.0], [0.008, 0.0], [0.008, 0.0]])
    assert fade_weight(layout, obs, 0.02, D)[0, 0] == pytest.approx(0.4)
    # A goal term in phi_i (what the edges do not explain) counts as well.
    layout, obs = _formed([[0.008, 0.0], [0.0, 0.0], [0.0, 0.0]], goal=0.012)
    assert fade_weight(layout, obs, 0.02, D)[0, 0] == pytest.approx(0.6)
    # One close robot out of place (more than twice the radius off c_ij): no settle.
    layout, obs = _formed([[0.008, 0.0], [0.0, 0.05], [0.0, 0.0]])
    assert fade_weight(layout, obs, 0.02, D) is None


def test_the_k_nearest_settle_needs_close_robots_to_be_graph_neighbours():
    """c_ij is known for graph neighbours only: a close other robot keeps the residual."""
    knn = knn_layout(3)
    obs = np.zeros((2, knn.size))
    obs[:, knn.slices["neighbour_positions"]] = [D + 0.005, 0, 0, 3 * D, 0, 0]
    obs[:, knn.slices["neighbour_desired"]] = [D, 0, 0, 0, 0, 0]
    obs[:, knn.slices["neighbour_valid"]] = [1, 1, 0]  # the third slot is padding
    obs[:, knn.slices["neighbour_is_graph"]] = [1, 0, 0]
    obs[:, knn.slices["formation_error"]] = [0.03, 0.0]  # 5 mm edge, 25 mm goal term
    # Row 0: the other robot is far (no edge, no matter); row 1: close, not an edge.
    obs[1, knn.slices["neighbour_positions"]] = [D + 0.005, 0, 0, D, 0, 0]
    assert fade_weight(knn, obs, 0.02, D) is None  # goal term 25 mm > radius
    obs[:, knn.slices["formation_error"]] = [0.015, 0.0]  # goal term 10 mm
    np.testing.assert_allclose(fade_weight(knn, obs, 0.02, D)[:, 0], [0.5, 1.0])


@pytest.mark.parametrize(
    ("error", "expected"), [(0.0, 0.0), (0.005, 0.25), (0.02, 1.0), (0.5, 1.0)]
)
def test_the_residual_fades_linearly_within_the_radius(error, expected):
    layout, obs = _full([[0.3, 0.0], [0.0, 0.3]], [error, 0.0])
    weight = fade_weight(layout, obs, 0.02, D)
    if expected == 1.0:
        assert weight is None  # full weight everywhere: nothing to fade
    else:
        assert weight.shape == (1, 1)
        assert weight[0, 0] == pytest.approx(expected)
    # In a batch with a robot far from its slot, that one keeps its whole residual.
    _, far = _full([[0.3, 0.0], [0.0, 0.3]], [0.4, 0.0])
    both = fade_weight(layout, np.concatenate((obs, far)), 0.02, D)
    if expected < 1.0:
        np.testing.assert_allclose(both[:, 0], [expected, 1.0])


def test_no_radius_no_settle_and_bad_radii_are_refused():
    layout, obs = _full([[0.3, 0.0], [0.0, 0.3]], [0.0, 0.0])
    assert fade_weight(layout, obs, 0.0, D) is None
    assert check_fade(RESIDUAL_FADE) == RESIDUAL_FADE
    for bad in (-0.01, float("nan"), float("inf"), "2 cm", None, True):
        with pytest.raises(ValueError, match="residual_fade"):
            check_fade(bad)


def test_compose_and_the_dagger_label_use_the_same_weight():
    rng = np.random.default_rng(0)
    base = rng.uniform(-0.5, 0.5, (5, 2))
    raw = rng.uniform(-1, 1, (5, 2))
    weight = np.array([[1.0], [0.5], [0.25], [1e-3], [0.0]])
    acted = compose(base, raw, 0.5, weight)
    np.testing.assert_allclose(acted, base + 0.5 * weight * raw, atol=1e-6)
    label = residual_target(acted, base, 0.5, weight)
    # Where the residual acts at all, the label is the output that gave the action.
    np.testing.assert_allclose(label[:3], raw[:3], atol=1e-5)
    assert np.all(label[4] == 0.0)  # weight 0: the action ignores r
    np.testing.assert_allclose(compose(base, raw, 0.5, None), compose(base, raw, 0.5))


def test_the_learned_controller_settles_by_default_and_can_be_told_not_to():
    from formation_env.policy import load_controller

    env = fe.vector_env(2, scenario="corridor")
    obs, _ = env.reset(seed=0)
    settled = load_controller("residual_ppo", env)
    full = load_controller("residual_ppo", env, residual_fade=0.0)
    assert settled.params["residual_fade"] == RESIDUAL_FADE
    assert full.fade(obs) is None
    # Far from the slots (an episode's start) the two act the same.
    np.testing.assert_array_equal(settled.act_batch(obs), full.act_batch(obs))
    with pytest.raises(ValueError, match="residual_fade"):
        load_controller("residual_ppo", env, residual_fade=-1.0)
    plain = load_controller("ppo", env)
    assert plain.fade(obs) is None and plain.params["residual_fade"] is None

"""A robot's slot measure from its observation (baselines.settle)."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from baselines.settle import slot_columns, slot_errors
from formation_env.observation import ObsLayout

D = 0.2
SIDE = np.array([[D, 0.0], [0.5 * D, 0.87 * D], [-0.5 * D, 0.87 * D]])


def _robot(errors, goal=0.0, mask=(1.0, 1.0, 1.0)):
    """One robot of four, its three others at ``c_ij`` plus ``errors``."""
    layout = ObsLayout(4)
    errors = np.asarray(errors, np.float64)
    obs = np.zeros((1, layout.size))
    obs[0, layout.slices["relative_positions"]] = np.ravel(SIDE + errors)
    obs[0, layout.slices["desired_relative_positions"]] = np.ravel(SIDE)
    obs[0, layout.slices["neighbour_mask"]] = mask
    edges = (errors * np.asarray(mask)[:, None]).sum(axis=0)
    obs[0, layout.slices["formation_error"]] = edges + [goal, 0.0]
    return layout, obs


def test_a_formed_robot_is_measured_by_its_worst_edge_and_the_rest_of_phi():
    layout, obs = _robot([[0.008, 0.0], [0.006, 0.0], [0.0, 0.004]], goal=0.003)
    norm, worst, near = slot_errors(layout, obs, 0.02, 1.25 * D)[0]
    assert norm == pytest.approx(np.hypot(0.017, 0.004))  # phi_i sums the edges
    assert worst == pytest.approx(0.008)
    assert near == 1.0
    layout, obs = _robot([[0.008, 0.0], [0.0, 0.0], [0.0, 0.0]], goal=0.012)
    assert slot_errors(layout, obs, 0.02, 1.25 * D)[0, 1] == pytest.approx(0.012)


def test_one_robot_out_of_place_leaves_the_team_unformed():
    # Out of place: more than twice the radius from c_ij, graph neighbour or not.
    for mask in ((1.0, 1.0, 1.0), (1.0, 0.0, 1.0)):
        layout, obs = _robot([[0.0, 0.0], [0.0, 0.041], [0.0, 0.0]], mask=mask)
        assert slot_errors(layout, obs, 0.02, 1.25 * D)[0, 1] == np.inf
    layout, obs = _robot([[0.0, 0.0], [0.0, 0.039], [0.0, 0.0]])
    assert slot_errors(layout, obs, 0.02, 1.25 * D)[0, 1] == pytest.approx(0.039)


def test_the_measure_reads_the_env_s_own_observations_in_any_batch_shape():
    env = formation_env.vector_env(3, scenario="hexagon")
    obs, _ = env.reset(seed=0)
    layout = env.task.layout
    out = slot_errors(layout, obs, 0.02, 1.25 * D)
    assert out.shape == obs.shape[:-1] + (3,)
    phi = layout.get(obs, "formation_error")
    np.testing.assert_allclose(out[..., 0], np.linalg.norm(phi, axis=-1), rtol=1e-6)
    with pytest.raises(KeyError, match="observe_others"):
        slot_columns(ObsLayout(3, with_others=False))

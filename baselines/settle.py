"""How far a robot is from its slot, as its own observation shows it.

Settling rules (the learned residual's settle, ``agents.residual.fade_weight``, and the
shield's ``settled`` radius, :class:`baselines.shield.ShieldController`) ask one
question of each robot: is it at its slot? The observation's ``phi_i``
(``formation_error``) answers it for a robot alone, but it *sums* over the robot's
graph edges, so in a formed tight team it stays at several times the edges' error
(19-32 mm in a fresh ``hexagon`` episode whose edges end 10.06-10.08 mm off, against a
success tolerance of 10 mm). So a robot whose every observed other robot is *in place*
(within ``2 radius`` of ``c_ij``: both ends of the pair within the radius of their
slots) is measured by its *worst edge* instead: the larger of the worst observed
``||(alpha_j - alpha_i) - c_ij||`` over graph neighbours and what of ``phi_i`` those
edges leave (a goal slot, unobserved neighbours).

A k-nearest observation knows ``c_ij`` of graph neighbours only, so a close robot
that is no graph neighbour counts as out of place there.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

__all__ = ["slot_columns", "slot_errors"]

SLOT_FIELDS = 3
"""Columns of :func:`slot_errors`: ``||phi_i||``, the worst-edge error, near."""


def slot_columns(layout: Any) -> tuple[int | bool, ...]:
    """Columns of the fields the slot measure reads, for the compiled loops.

    Returns:
        ``(phi, rel, desired, m, graph, valid, known)``: the first columns of
        ``formation_error``, the others' positions and desired positions, their count
        ``m``, the graph flags' and the valid flags' first columns (-1: none in this
        layout), and whether ``c_ij`` is known for every other robot.

    Raises:
        KeyError: the observation holds no other robot's position.
    """
    cols = layout.slices
    if "relative_positions" in cols:
        # The full observation holds c_ij for every other robot.
        rel, desired = cols["relative_positions"], cols["desired_relative_positions"]
        graph, valid, known = cols["neighbour_mask"], None, True
    elif "neighbour_positions" in cols:
        # The k-nearest one holds c_ij for graph neighbours only.
        rel, desired = cols["neighbour_positions"], cols["neighbour_desired"]
        graph, valid, known = cols["neighbour_is_graph"], cols["neighbour_valid"], False
    else:
        raise KeyError(
            f"the observation holds no other robot's position (fields: "
            f"{list(layout.fields)}); observe_others=True or a k-nearest hook adds one"
        )
    return (
        cols["formation_error"].start,
        rel.start,
        desired.start,
        (rel.stop - rel.start) // 2,
        graph.start,
        -1 if valid is None else valid.start,
        known,
    )


def slot_errors(
    layout: Any, observations: np.ndarray, radius: float, clearance: float
) -> np.ndarray:
    """Each robot's slot measure from its observation.

    Args:
        layout: the env's :class:`~formation_env.observation.ObsLayout`.
        observations: ``(..., n, obs_dim)`` as the env returns them.
        radius: [m] the settling radius (others within ``2 radius`` of ``c_ij`` are
            in place).
        clearance: [m] another robot this close is *near*.

    Returns:
        ``(..., n, 3)`` float64: ``||phi_i||`` [m]; the worst-edge error [m] when
        every observed robot is in place, else ``inf``; 1.0 where another robot is
        near, else 0.0. Where ``||phi_i|| >= radius`` and a robot is out of place, the
        robot is not at its slot by either measure, and the scan stops there: *near*
        then counts only the robots scanned.
    """
    obs = np.asarray(observations)
    flat = obs.reshape(-1, obs.shape[-1])
    out = np.empty((flat.shape[0], SLOT_FIELDS))
    _slot_rows(flat, *slot_columns(layout), float(radius), float(clearance), out)
    return out.reshape(obs.shape[:-1] + (SLOT_FIELDS,))


@njit(cache=True)
def _slot_rows(
    obs, phi, rel, desired, m, graph, valid, known, radius, clearance, out
):  # pragma: no cover
    """:func:`slot_error` of every row into ``out`` ``(R, 3)``."""
    for r in range(obs.shape[0]):
        norm, worst, near = slot_error(
            obs, r, phi, rel, desired, m, graph, valid, known, radius, clearance
        )
        out[r, 0], out[r, 1], out[r, 2] = norm, worst, near


@njit(cache=True, error_model="numpy")
def slot_error(
    obs, r, phi, rel, desired, m, graph, valid, known, radius, clearance
):  # pragma: no cover
    """Row ``r``'s ``(||phi_i||, worst edge or inf, near)`` (module docstring)."""
    px, py = np.float64(obs[r, phi]), np.float64(obs[r, phi + 1])
    norm = np.sqrt(px * px + py * py)
    limit, tol = clearance * clearance, 4.0 * radius * radius
    near, formed, pair = False, True, 0.0
    for j in range(m):
        if valid >= 0 and not obs[r, valid + j] > 0:
            continue  # a padding slot of a k-nearest observation
        x = np.float64(obs[r, rel + 2 * j])
        y = np.float64(obs[r, rel + 2 * j + 1])
        close = x * x + y * y <= limit
        near |= close
        edge = obs[r, graph + j] > 0
        if known or edge:
            ex = x - np.float64(obs[r, desired + 2 * j])
            ey = y - np.float64(obs[r, desired + 2 * j + 1])
            formed &= ex * ex + ey * ey <= tol
            if edge:
                pair = max(pair, ex * ex + ey * ey)
                px, py = px - ex, py - ey  # what is left: the goal, the unseen
        else:
            formed &= not close  # c_ij unknown: a close robot is out of place
        if not formed and norm >= radius:
            break  # decided: not at its slot either way (a crowd's usual case)
    worst = max(np.sqrt(pair), np.sqrt(px * px + py * py)) if formed else np.inf
    return norm, worst, 1.0 if near else 0.0

"""Shared geometry of the analytic laws: pair separations and the Sec. 5 normalisation.

Every law in :mod:`baselines` works on the *front points* ``alpha_i`` of eq. (20) of
Hernandez-Martinez and Aranda-Bricaire, "Collision Avoidance in Formation Control using
Discontinuous Vector Fields" (IFAC, 2012), or on the positions ``z_i`` of the point
robots of eq. (1): the dynamics (21) under ``[v, w] = A^-1(th) u`` is ``alpha_i' =
u_i``, so the same array functions serve both. Arrays are batch-first: any leading axes,
then the robot's other robots ``(m, 2)``, then the plane.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ACTIVE_TOL",
    "COINCIDENT_FRACTION",
    "degree_gain",
    "normalise",
    "separations",
]

COINCIDENT_FRACTION = 1e-6
"""[-] Pairs closer than this fraction of the repulsion radius count as coincident."""
ACTIVE_TOL = 1e-9
"""[-] A barrier constraint ``a^T u <= b`` is active at ``u`` when
``b - a^T u <= ACTIVE_TOL (1 + |b|)`` (the shield's deadlock resolution)."""


def separations(
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    radius: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vectors ``alpha_i - alpha_j`` and squared lengths, finite when robots coincide.

    When two front points coincide, ``alpha_i - alpha_j`` has no direction, yet every
    law divides by its length. Such a pair (closer than ``COINCIDENT_FRACTION *
    radius``) is replaced by a vector of that floor length pointing along ``-c_ij``, the
    *desired* ``alpha_i - alpha_j``. Because ``c_ji = -c_ij``, the two robots of the
    pair pick opposite directions and separate, deterministically and without any
    randomness. If the desired vector is zero too (two robots sharing a slot), the world
    x axis is used.

    Args:
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i`` for the other
            robots.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``, desired ``alpha_j -
            alpha_i``.
        radius: [m] the law's repulsion (or safety) radius; sets the coincidence floor.

    Returns:
        ``(e, r2)``: ``e`` ``(..., m, 2)`` [m] is ``alpha_i - alpha_j`` (floored),
        ``r2`` ``(..., m)`` [m^2] its squared length.
    """
    e = -np.asarray(relative_positions, dtype=np.float64)
    r2 = np.einsum("...k,...k->...", e, e)
    floor = COINCIDENT_FRACTION * float(radius)
    coincident = r2 < floor * floor
    if np.any(coincident):
        fallback = -np.asarray(desired_relative_positions, dtype=np.float64)
        fallback = np.broadcast_to(fallback, e.shape).copy()
        norm = np.sqrt(np.einsum("...k,...k->...", fallback, fallback))
        degenerate = norm <= 0.0
        fallback[degenerate] = (1.0, 0.0)
        norm[degenerate] = 1.0
        fallback *= (floor / norm)[..., None]
        e = np.where(coincident[..., None], fallback, e)
        r2 = np.where(coincident, floor * floor, r2)
    return e, r2


def normalise(field: ArrayLike, mu: float, eps_n: float) -> NDArray[np.float64]:
    """Sec. 5 normalisation ``mu F / sqrt(||F||^2 + eps_n)`` of a velocity field.

    The paper normalises before ``A^-1(th)``; since ``A^-1`` is linear, normalising the
    front-point velocity is the same. The result has length below ``mu``, so the env's
    ``u_max = mu`` never clips it.

    Args:
        field: ``(..., 2)`` [m/s] composite field ``F_i``.
        mu: [m/s] mu, the speed reached for large ``||F||``.
        eps_n: [m^2/s^2] eps_n, regulariser; the law is linear in F below its root.

    Returns:
        ``(..., 2)`` [m/s] normalised front-point velocity.
    """
    f = np.asarray(field, dtype=np.float64)
    norm2 = np.einsum("...k,...k->...", f, f)
    with np.errstate(over="ignore", invalid="ignore"):
        scale = mu / np.sqrt(norm2 + eps_n)
    out = f * scale[..., None]
    # A huge field (coincident robots) overflows ||F||^2; its direction is still exact.
    bad = ~np.isfinite(norm2)
    if np.any(bad):
        big = f[bad] / np.max(np.abs(f[bad]), axis=-1, keepdims=True)
        out[bad] = mu * big / np.linalg.norm(big, axis=-1, keepdims=True)
    return out


def degree_gain(
    k: float, neighbour_mask: ArrayLike | None, degree_normalised: bool
) -> float | NDArray[np.float64]:
    """The attraction gain of each robot: ``k``, or ``k / m_i`` when degree-normalised.

    Args:
        k: [1/s] the law's ``k``.
        neighbour_mask: ``(..., m)`` 1 for graph neighbours (the observation's
            ``neighbour_mask``); needed only when ``degree_normalised``.
        degree_normalised: divide ``k`` by the degree ``m_i = sum_j mask_ij``.

    Returns:
        ``k`` (a float), or ``(..., 1)`` [1/s] ``k / max(m_i, 1)`` (a robot without
        neighbours has ``phi_i = 0``: any gain gives no attraction).

    Raises:
        ValueError: ``degree_normalised`` without a ``neighbour_mask``.
    """
    if not degree_normalised:
        return k
    if neighbour_mask is None:
        raise ValueError(
            "degree_normalised=True divides k by each robot's graph degree: pass "
            "neighbour_mask (the observation's neighbour_mask field)"
        )
    degree = np.sum(np.asarray(neighbour_mask, np.float64), axis=-1)
    return (k / np.maximum(degree, 1.0))[..., None]

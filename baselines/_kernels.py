"""Compiled forms of the vector-field and Khatib laws, robot by robot.

The numpy functions of :mod:`baselines.vector_field`, :mod:`baselines.khatib` and
:mod:`baselines.geometry` are the readable reference; the kernels here compute the
same velocities (to 1e-12, checked by ``tests/baselines/test_baselines_kernels.py``) in one
serial loop over the robots of a batch, without the temporaries of the array form:
the coincidence floor of :func:`~baselines.geometry.separations`, the repulsion of
eq. (9) (or of eq. (6) / eq. (8)), the obstacles' foci, and the Sec. 5
normalisation with its overflow fallback. ``vector_field_control`` and
``khatib_control`` run them unless called with ``reference=True``.

Inputs are flattened to rows: ``fe (R, 2)``, ``rel`` and ``desired (R, m, 2)``,
``obstacles (R, K, 3)`` and ``mask (R, K)`` (``K = 0`` without obstacles).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from baselines.geometry import ACTIVE_TOL, COINCIDENT_FRACTION, degree_gain
from baselines.qp import daqp_qp

__all__ = [
    "cbf_filter_velocity",
    "cbf_velocity",
    "khatib_velocity",
    "vector_field_velocity",
]

_GRADIENT, _PRINTED = 0, 1
VARIANTS = {"gradient": _GRADIENT, "printed": _PRINTED}


@njit(cache=True)
def _separation(rx, ry, cx, cy, floor):  # pragma: no cover - compiled
    """``alpha_i - alpha_j`` and its squared length, floored as ``separations``."""
    ex, ey = -rx, -ry
    r2 = ex * ex + ey * ey
    if r2 < floor * floor:
        fx, fy = -cx, -cy
        norm = np.sqrt(fx * fx + fy * fy)
        if norm <= 0.0:
            fx, fy, norm = 1.0, 0.0, 1.0
        ex, ey = fx * (floor / norm), fy * (floor / norm)
        r2 = floor * floor
    return ex, ey, r2


@njit(cache=True)
def _disc(ox, oy, floor):  # pragma: no cover - compiled
    """``alpha_i - o`` and its squared length, floored as ``obstacle_separations``."""
    ex, ey = -ox, -oy
    s2 = ex * ex + ey * ey
    if s2 < floor * floor:
        ex, ey, s2 = floor, 0.0, floor * floor
    return ex, ey, s2


@njit(cache=True, error_model="numpy")
def _normalise(fx, fy, mu, eps_n, out, r):  # pragma: no cover - compiled
    """Sec. 5 normalisation of row ``r`` as :func:`baselines.geometry.normalise`."""
    norm2 = fx * fx + fy * fy
    if np.isfinite(norm2):
        scale = mu / np.sqrt(norm2 + eps_n)
        out[r, 0], out[r, 1] = fx * scale, fy * scale
    else:
        # A huge field (coincident robots) overflows ||F||^2; its direction is exact.
        top = max(abs(fx), abs(fy))
        bx, by = fx / top, fy / top
        length = np.sqrt(bx * bx + by * by)
        out[r, 0], out[r, 1] = mu * bx / length, mu * by / length


@njit(cache=True, error_model="numpy")
def _vector_field(
    fe, rel, desired, obstacles, mask, graph, gains, out
):  # pragma: no cover
    """Eqs. (9), (10), (22) with obstacle foci, row by row.

    ``gains``: k, eta, epsilon, mu, eps_n, d, eta_o, epsilon_o, margin. ``graph``
    ``(R, m)``: the neighbour mask, whose row sum (the degree) divides ``k``; of zero
    width, ``k`` is used as it is.
    """
    k_law, eta, epsilon, mu, eps_n, d, eta_o, epsilon_o, margin = gains
    floor, d2 = COINCIDENT_FRACTION * d, d * d
    floor_o = COINCIDENT_FRACTION * margin
    for r in range(fe.shape[0]):
        k = k_law
        if graph.shape[1]:
            degree = 0.0
            for j in range(graph.shape[1]):
                degree += graph[r, j]
            k = k_law / max(degree, 1.0)
        bx, by = 0.0, 0.0
        for j in range(rel.shape[1]):
            ex, ey, r2 = _separation(
                rel[r, j, 0], rel[r, j, 1], desired[r, j, 0], desired[r, j, 1], floor
            )
            if r2 < d2:
                v = d2 / r2 - 1.0 + epsilon
                bx += v * (ex - ey)
                by += v * (ex + ey)
        fx, fy = k * fe[r, 0] + eta * bx, k * fe[r, 1] + eta * by
        if obstacles.shape[1]:
            ox, oy = 0.0, 0.0
            for o in range(obstacles.shape[1]):
                ex, ey, s2 = _disc(obstacles[r, o, 0], obstacles[r, o, 1], floor_o)
                reach = obstacles[r, o, 2] + margin
                if s2 < reach * reach and mask[r, o] != 0.0:
                    v = reach * reach / s2 - 1.0 + epsilon_o
                    ox += v * (ex - ey)
                    oy += v * (ex + ey)
            fx, fy = fx + eta_o * ox, fy + eta_o * oy
        _normalise(fx, fy, mu, eps_n, out, r)


@njit(cache=True)
def _khatib_scale(variant, eta, bracket, denominator):  # pragma: no cover - compiled
    """As ``baselines.khatib._scale``: gradient of eq. (6), or eq. (8) as printed."""
    if variant == _GRADIENT:
        return 4.0 * eta * bracket / denominator
    return eta * bracket * bracket / denominator


@njit(cache=True, error_model="numpy")
def _khatib(fe, rel, desired, obstacles, mask, gains, variant, out):  # pragma: no cover
    """Eqs. (3)-(8) with obstacle repulsion, row by row.

    ``gains``: k, eta (physical), mu, eps_n, d, eta_o (physical), margin.
    """
    k, eta, mu, eps_n, d, eta_o, margin = gains
    floor, d2 = COINCIDENT_FRACTION * d, d * d
    floor_o, m2 = COINCIDENT_FRACTION * margin, margin * margin
    for r in range(fe.shape[0]):
        fx, fy = k * fe[r, 0], k * fe[r, 1]
        rx, ry = 0.0, 0.0
        for j in range(rel.shape[1]):
            ex, ey, r2 = _separation(
                rel[r, j, 0], rel[r, j, 1], desired[r, j, 0], desired[r, j, 1], floor
            )
            if r2 <= d2:
                s = _khatib_scale(variant, eta, 1.0 / r2 - 1.0 / d2, r2 * r2)
                rx += s * ex
                ry += s * ey
        fx, fy = fx + rx, fy + ry
        if obstacles.shape[1]:
            ox, oy = 0.0, 0.0
            for o in range(obstacles.shape[1]):
                ex, ey, s2 = _disc(obstacles[r, o, 0], obstacles[r, o, 1], floor_o)
                dist = np.sqrt(s2)
                # Inside a disc the edge distance is floored: push out hard.
                rho = max(dist - obstacles[r, o, 2], floor_o)
                if rho <= margin and mask[r, o] != 0.0:
                    bracket = 1.0 / (rho * rho) - 1.0 / m2
                    s = _khatib_scale(variant, eta_o, bracket, rho * rho * rho) / dist
                    ox += s * ex
                    oy += s * ey
            fx, fy = fx + ox, fy + oy
        _normalise(fx, fy, mu, eps_n, out, r)


_NO_DISCS = np.zeros((1, 0, 3))
_NO_MASK = np.zeros((1, 0))
_NO_GRAPH = np.zeros((1, 0))


def _flat(a: NDArray, lead: tuple[int, ...], tail: tuple[int, ...]) -> NDArray:
    """``a`` broadcast to ``lead + tail`` as C-contiguous rows ``(R,) + tail``."""
    if a.shape != lead + tail:
        a = np.broadcast_to(a, lead + tail)
    return np.ascontiguousarray(a.reshape((math.prod(lead),) + tail))


def _rows(
    fe: NDArray,
    rel: NDArray,
    desired: NDArray,
    obstacles: NDArray | None,
    mask: NDArray | None,
) -> tuple[tuple[int, ...], tuple[NDArray, ...]]:
    """Broadcast the law's inputs and flatten their leading axes to rows (float64).

    Inputs that already agree (the controllers' decoded fields) are only viewed.
    """
    fe = np.asarray(fe, np.float64)
    rel = np.asarray(rel, np.float64)
    desired = np.asarray(desired, np.float64)
    lead = fe.shape[:-1]
    if rel.shape[:-2] != lead or desired.shape != rel.shape:
        lead = np.broadcast_shapes(lead, rel.shape[:-2], desired.shape[:-2])
    m = max(rel.shape[-2], desired.shape[-2])
    arrays = [
        _flat(fe, lead, (2,)),
        _flat(rel, lead, (m, 2)),
        _flat(desired, lead, (m, 2)),
    ]
    if obstacles is None:
        return lead, (*arrays, _NO_DISCS, _NO_MASK)
    obstacles = np.asarray(obstacles, np.float64)
    count = obstacles.shape[-2]
    arrays.append(_flat(obstacles, lead, (count, 3)))
    arrays.append(_flat(np.asarray(mask, np.float64), lead, (count,)))
    return lead, tuple(arrays)


def vector_field_velocity(
    fe, rel, desired, params, d, obstacles=None, mask=None, neighbour_mask=None
) -> NDArray:
    """Compiled :func:`baselines.vector_field.vector_field_control` (same arguments).

    Returns:
        ``(..., 2)`` [m/s] the normalised front-point velocity.
    """
    lead, arrays = _rows(fe, rel, desired, obstacles, mask)
    graph = _NO_GRAPH
    if params.degree_normalised:
        degree_gain(params.k, neighbour_mask, True)  # refuses a missing mask
        m = arrays[1].shape[1]
        graph = _flat(np.asarray(neighbour_mask, np.float64), lead, (m,))
    out = np.empty((arrays[0].shape[0], 2))
    _vector_field(*arrays, graph, vector_field_gains(params, d), out)
    return out.reshape(lead + (2,))


def vector_field_gains(params: Any, d: float) -> tuple[float, ...]:
    """``_vector_field``'s gains: k, eta, epsilon, mu, eps_n, d, eta_o, epsilon_o, margin."""
    margin = params.obstacle_margin or 0.5 * d
    gains = (
        params.k, params.eta, params.epsilon, params.mu, params.eps_n, d,
        params.eta_obstacle, params.epsilon_obstacle, margin,
    )  # fmt: skip
    return tuple(float(g) for g in gains)


def khatib_velocity(
    fe, rel, desired, params, d, eta, eta_obstacle, obstacles=None, mask=None
) -> NDArray:
    """Compiled :func:`baselines.khatib.khatib_control`.

    Args:
        fe: ``(..., 2)`` [m] ``phi_i``.
        rel: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired: ``(..., m, 2)`` [m] ``c_ij``.
        params: the law's :class:`~baselines.khatib.KhatibParams`.
        d: [m] repulsion radius.
        eta: [m^6/s or m^8/s] the physical gain for robots (``physical_eta``).
        eta_obstacle: the physical gain for discs (``physical_eta`` at the margin).
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None``.
        mask: ``(..., K)`` their mask.

    Returns:
        ``(..., 2)`` [m/s] the normalised front-point velocity.
    """
    lead, arrays = _rows(fe, rel, desired, obstacles, mask)
    out = np.empty((arrays[0].shape[0], 2))
    gains = khatib_gains(params, d, eta, eta_obstacle)
    _khatib(*arrays, gains, VARIANTS[params.variant], out)
    return out.reshape(lead + (2,))


def khatib_gains(
    params: Any, d: float, eta: float, eta_obstacle: float
) -> tuple[float, ...]:
    """``_khatib``'s gains: k, eta (physical), mu, eps_n, d, eta_o (physical), margin."""
    margin = params.obstacle_margin or 0.5 * d
    gains = (params.k, eta, params.mu, params.eps_n, d, eta_obstacle, margin)
    return tuple(float(g) for g in gains)


# ---------------------------------------------------------------- the CBF filter
_FEAS_TOL = 1e-12
_KEEP = 6
_PADDING_B = 1e30


@njit(cache=True)
def _nearest(a, b, keep):  # pragma: no cover - compiled
    """Indices of the ``keep`` lines nearest the origin, nearest first.

    As ``baselines.cbf._nearest_lines`` (signed distance ``b / ||a||``), by
    insertion into a list of ``keep``: cheaper to compile and run than a sort for
    the handful kept.
    """
    idx = np.empty(keep, np.int64)
    best = np.empty(keep)
    count = 0
    for j in range(b.shape[0]):
        dist = b[j] / np.sqrt(a[j, 0] * a[j, 0] + a[j, 1] * a[j, 1])
        if count == keep and not dist < best[keep - 1]:
            continue
        t = min(count, keep - 1)
        while t > 0 and dist < best[t - 1]:
            best[t], idx[t] = best[t - 1], idx[t - 1]
            t -= 1
        best[t], idx[t] = dist, j
        count = min(count + 1, keep)
    return idx[:count]


@njit(cache=True)
def _feasible(ux, uy, a, b, scale):  # pragma: no cover - compiled
    """Whether ``u`` keeps every constraint ``a_j^T u <= b_j`` to the tolerance."""
    for j in range(b.shape[0]):
        if ux * a[j, 0] + uy * a[j, 1] - b[j] > _FEAS_TOL * scale[j]:
            return False
    return True


@njit(cache=True)
def _one_active(ux, uy, a, b, scale, slack, near):  # pragma: no cover - compiled
    """The nearest feasible projection onto one constraint line, as ``project_qp``."""
    best, bx, by = np.inf, 0.0, 0.0
    for t in near:
        if slack[t] <= 0.0:
            continue
        norm2 = a[t, 0] * a[t, 0] + a[t, 1] * a[t, 1]
        step = slack[t] / norm2
        cx, cy = ux - step * a[t, 0], uy - step * a[t, 1]
        dist = step * step * norm2
        if dist < best and _feasible(cx, cy, a, b, scale):
            best, bx, by = dist, cx, cy
    return best < np.inf, bx, by


@njit(cache=True)
def _two_active(ux, uy, a, b, scale, near):  # pragma: no cover - compiled
    """The nearest KKT vertex of two constraint lines, as ``cbf._two_active``."""
    best, bx, by = np.inf, 0.0, 0.0
    k = near.shape[0]
    for qi in range(k):
        for qj in range(qi + 1, k):
            i, j = near[qi], near[qj]
            g11 = a[i, 0] * a[i, 0] + a[i, 1] * a[i, 1]
            g22 = a[j, 0] * a[j, 0] + a[j, 1] * a[j, 1]
            g12 = a[i, 0] * a[j, 0] + a[i, 1] * a[j, 1]
            r1 = a[i, 0] * ux + a[i, 1] * uy - b[i]
            r2 = a[j, 0] * ux + a[j, 1] * uy - b[j]
            det = g11 * g22 - g12 * g12
            if not det > 1e-12 * g11 * g22:
                continue
            lam1 = (g22 * r1 - g12 * r2) / det
            lam2 = (g11 * r2 - g12 * r1) / det
            if lam1 < 0.0 or lam2 < 0.0:
                continue
            cx = ux - lam1 * a[i, 0] - lam2 * a[j, 0]
            cy = uy - lam1 * a[i, 1] - lam2 * a[j, 1]
            gap = (cx - ux) * (cx - ux) + (cy - uy) * (cy - uy)
            if gap < best and _feasible(cx, cy, a, b, scale):
                best, bx, by = gap, cx, cy
    return best < np.inf, bx, by


@njit(cache=True)
def _cbf_rows(rel, desired, obstacles, mask, r, gains, a, b):  # pragma: no cover
    """Constraints of row ``r`` (``cbf_constraints``, then ``obstacle_constraints``)."""
    gamma, radius, margin = gains[1], gains[4], gains[5]
    floor, floor_o = COINCIDENT_FRACTION * radius, COINCIDENT_FRACTION * margin
    m = rel.shape[1]
    for j in range(m):
        ex, ey, r2 = _separation(
            rel[r, j, 0], rel[r, j, 1], desired[r, j, 0], desired[r, j, 1], floor
        )
        a[j, 0], a[j, 1] = -2.0 * ex, -2.0 * ey
        b[j] = 0.5 * gamma * (r2 - radius * radius)
    for o in range(obstacles.shape[1]):
        if mask[r, o] != 0.0:
            ex, ey, s2 = _disc(obstacles[r, o, 0], obstacles[r, o, 1], floor_o)
            reach = obstacles[r, o, 2] + margin
            a[m + o, 0], a[m + o, 1] = -2.0 * ex, -2.0 * ey
            b[m + o] = gamma * (s2 - reach * reach)
        else:
            a[m + o, 0], a[m + o, 1], b[m + o] = 1.0, 0.0, _PADDING_B


@njit(cache=True)
def _project_row(ux, uy, a, b, scale, slack):  # pragma: no cover - compiled
    """``project_qp`` of one row: ``(how, u)``; ``how = 3``: left to DAQP."""
    total = b.shape[0]
    todo = False
    for j in range(total):
        scale[j] = 1.0 + abs(b[j])
        slack[j] = a[j, 0] * ux + a[j, 1] * uy - b[j]
        todo = todo or slack[j] > _FEAS_TOL * scale[j]
    if not todo:
        return 0, ux, uy
    near = _nearest(a, b, min(_KEEP, total))
    found, vx, vy = _one_active(ux, uy, a, b, scale, slack, near)
    if found:
        return 1, vx, vy
    found, vx, vy = _two_active(ux, uy, a, b, scale, near)
    if found:
        return 2, vx, vy
    return 3, ux, uy


@njit(cache=True, error_model="numpy")
def _cbf(fe, rel, desired, obstacles, mask, gains, out, how, a, b):  # pragma: no cover
    """The barrier QP of every row; rows the closed forms leave get ``how = 3``.

    ``gains``: k, gamma, mu, eps_n, safety radius ``d + margin``, obstacle margin.
    ``a`` ``(R, M, 2)`` and ``b`` ``(R, M)`` receive the constraints (for DAQP).
    ``fe`` of zero width (``(R, 0)``) takes ``out`` as the nominal input instead (the
    shield's), and then the result is not scaled back to ``mu``.
    """
    k, mu, eps_n = gains[0], gains[2], gains[3]
    total = a.shape[1]
    scale = np.empty(total)
    slack = np.empty(total)
    nominal_given = fe.shape[1] == 0
    for r in range(out.shape[0]):
        if not nominal_given:
            _normalise(k * fe[r, 0], k * fe[r, 1], mu, eps_n, out, r)
        how[r] = 0
        if total == 0:
            continue
        _cbf_rows(rel, desired, obstacles, mask, r, gains, a[r], b[r])
        how[r], vx, vy = _project_row(out[r, 0], out[r, 1], a[r], b[r], scale, slack)
        if how[r] == 0 or how[r] == 3:
            continue
        # Inside a circle the escape speed may exceed mu: keep the direction only.
        shrink = 1.0
        if not nominal_given:
            shrink = min(1.0, mu / max(np.sqrt(vx * vx + vy * vy), 1e-300))
        out[r, 0], out[r, 1] = vx * shrink, vy * shrink


def cbf_velocity(fe, rel, desired, params, d, obstacles=None, mask=None) -> NDArray:
    """Compiled :func:`baselines.cbf.cbf_control`; DAQP (Python) for what remains.

    The nominal input, the constraints, the feasibility test and the one- and
    two-constraint closed forms run compiled; the rows they leave (conflicting
    constraints, degenerate geometry: rare) go to ``baselines.qp.daqp_qp`` as in the
    numpy form.

    Args:
        fe: ``(..., 2)`` [m] ``phi_i``.
        rel: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired: ``(..., m, 2)`` [m] ``c_ij``.
        params: the law's :class:`~baselines.cbf.CBFParams`.
        d: [m] safety radius before ``params.margin``.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None``.
        mask: ``(..., K)`` their mask.

    Returns:
        ``(..., 2)`` [m/s] the filtered velocity, ``||u|| <= mu``.
    """
    lead, arrays = _rows(fe, rel, desired, obstacles, mask)
    rows, total = arrays[0].shape[0], arrays[1].shape[1] + arrays[3].shape[1]
    out = np.empty((rows, 2))
    how = np.empty(rows, np.int64)
    a, b = np.empty((rows, total, 2)), np.empty((rows, total))
    _cbf(*arrays, cbf_gains(params, d), out, how, a, b)
    for r in np.flatnonzero(how == 3):
        u, _ = daqp_qp(out[r].copy(), a[r], b[r])
        speed = np.sqrt(u @ u)
        out[r] = u * min(1.0, params.mu / max(speed, 1e-300))
    return out.reshape(lead + (2,))


def cbf_gains(params: Any, d: float) -> tuple[float, ...]:
    """``_cbf``'s gains: k, gamma, mu, eps_n, safety radius ``d + margin``, obstacle margin."""
    margin = params.obstacle_margin or 0.5 * d
    gains = (params.k, params.gamma, params.mu, params.eps_n, d + params.margin, margin)
    return tuple(float(g) for g in gains)


@njit(cache=True, error_model="numpy")
def _unstall(u_nom, out, a, b, turn, stall, turned, how):  # pragma: no cover
    """``baselines.cbf.unstall_nominal`` and the second projection, row by row.

    Rows left to DAQP get ``how = 3`` and their turned nominal in ``turned``; rows
    that are not stalled get ``how = 0`` (``out`` kept).
    """
    total = a.shape[1]
    scale = np.empty(total)
    slack = np.empty(total)
    for r in range(out.shape[0]):
        how[r] = 0
        ux, uy = u_nom[r, 0], u_nom[r, 1]
        speed = np.sqrt(ux * ux + uy * uy)
        kept = np.sqrt(out[r, 0] * out[r, 0] + out[r, 1] * out[r, 1])
        if not (turn[r] > 0.0 and speed > 0.0 and kept < stall * speed):
            continue
        tx, ty = 0.0, 0.0
        for j in range(total):
            gap = b[r, j] - (a[r, j, 0] * out[r, 0] + a[r, j, 1] * out[r, 1])
            if gap <= ACTIVE_TOL * (1.0 + abs(b[r, j])):
                norm = np.sqrt(a[r, j, 0] * a[r, j, 0] + a[r, j, 1] * a[r, j, 1])
                tx += a[r, j, 1] / norm
                ty -= a[r, j, 0] / norm
        length = np.sqrt(tx * tx + ty * ty)
        if not length > 0.0:
            continue
        gain = turn[r] * speed / length
        vx, vy = ux + gain * tx, uy + gain * ty
        turned[r, 0], turned[r, 1] = vx, vy
        how[r], wx, wy = _project_row(vx, vy, a[r], b[r], scale, slack)
        if how[r] == 0:
            out[r, 0], out[r, 1] = vx, vy
        elif how[r] != 3:
            out[r, 0], out[r, 1] = wx, wy


def cbf_filter_velocity(
    u_nom, rel, desired, d, gamma, obstacles=None, mask=None, margin=0.0,
    turn=0.0, stall=0.0,
) -> NDArray:  # fmt: skip
    """Compiled :func:`baselines.cbf.cbf_filter` (the shield's QP).

    Args:
        u_nom: ``(..., 2)`` [m/s] nominal front-point velocity.
        rel: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired: ``(..., m, 2)`` [m] ``c_ij``.
        d: [m] safety radius.
        gamma: [1/s] class-K gain.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None``.
        mask: ``(..., K)`` their mask.
        margin: [m] clearance kept from a disc's edge.
        turn: [-] tangential term for stalled robots (0: none), one value or one
            per robot ``(...)``.
        stall: [-] kept speed fraction below which a robot is stalled.

    Returns:
        ``(..., 2)`` [m/s] the filtered velocity.
    """
    u_nom = np.asarray(u_nom, np.float64)
    turn = np.broadcast_to(np.asarray(turn, np.float64), u_nom.shape[:-1]).ravel()
    lead, arrays = _rows(u_nom, rel, desired, obstacles, mask)
    out = arrays[0].copy()
    rows, total = out.shape[0], arrays[1].shape[1] + arrays[3].shape[1]
    how = np.empty(rows, np.int64)
    a, b = np.empty((rows, total, 2)), np.empty((rows, total))
    no_fe = np.empty((rows, 0))
    gains = (0.0, float(gamma), 1.0, 1.0, float(d), float(margin))
    _cbf(no_fe, *arrays[1:], gains, out, how, a, b)
    for r in np.flatnonzero(how == 3):
        out[r] = daqp_qp(arrays[0][r], a[r], b[r])[0]
    if total and turn.size and turn.max() > 0.0:
        turned = np.empty_like(out)
        _unstall(arrays[0], out, a, b, turn, float(stall), turned, how)
        for r in np.flatnonzero(how == 3):
            out[r] = daqp_qp(turned[r], a[r], b[r])[0]
    return out.reshape(lead + (2,))

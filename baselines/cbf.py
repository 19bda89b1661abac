"""Control-barrier-function safety filter over the paper's attractive law.

The modern reference a roboticist would pick for inter-robot collision avoidance: the
barrier certificates of Wang, Ames and Egerstedt, "Safety Barrier Certificates for
Collisions-Free Multirobot Systems" (IEEE T-RO 33(3), 2017), as used by the Robotarium's
``create_single_integrator_barrier_certificate``, applied to the front points of the
unicycles (eq. (21) of the paper makes them single integrators, ``alpha_i' = u_i``).

- Nominal input: the attractive node of Sec. 3, ``k phi_i``, normalised as in Sec. 5
  (:func:`baselines.geometry.normalise`), so it is the vector field without repulsion.
- Barrier per pair: ``h_ij = ||alpha_i - alpha_j||^2 - d^2 >= 0``; the pair's condition
  ``h_ij' >= -gamma h_ij`` is split evenly (decentralised, each robot takes half):
  ``-2 (alpha_i - alpha_j)^T u_i <= (gamma / 2) h_ij``.
- Barrier per observed obstacle (a disc of radius ``rho`` at ``o``, which does not
  move, so the robot takes the whole condition): ``h_o = ||alpha_i - o||^2 - (rho +
  m)^2``, ``-2 (alpha_i - o)^T u_i <= gamma h_o`` (:func:`obstacle_constraints`).
- Robot ``i`` solves ``min ||u_i - u_nom||^2`` subject to its constraints
  (:func:`cbf_filter`). In the plane the minimiser generically has at most two active
  constraints; closed forms cover one and two (exact, vectorised, each checked by its
  optimality conditions), and what remains (conflicting constraints, degenerate
  geometry) goes to the DAQP active-set solver (Arnstrom, Bemporad and Axehill, IEEE
  TAC 2022).

Because ``u = 0`` satisfies every constraint while the robots are outside each other's
circles, the feasible set contains the origin and the filter never lengthens the nominal
input: the output keeps ``||u|| <= mu``. Inside a circle (``h < 0``, possible only after
a violation) the barrier demands an escape speed that may exceed ``mu`` (the output is
then scaled back to ``mu``, direction kept), and constraints may conflict; then the
right-hand sides are clipped at zero ("do not get any closer"), which is always
feasible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.geometry import ACTIVE_TOL, normalise, separations
from baselines.qp import daqp_qp as _daqp
from baselines.vector_field import check_gains, check_margin, obstacle_separations

__all__ = [
    "CBFParams",
    "all_constraints",
    "cbf_control",
    "cbf_constraints",
    "cbf_filter",
    "obstacle_constraints",
    "project_qp",
    "unstall_nominal",
]

_FEAS_TOL = 1e-12
_KEEP = 6
"""Constraints tried by the closed forms: the lines nearest the origin."""


@dataclass(frozen=True)
class CBFParams:
    """Gains of the barrier-certificate filter. Nominal: the Exp. gains of the paper."""

    k: float = 0.2
    """[1/s] k: gain of the nominal attractive node ``k phi_i``."""
    gamma: float = 2.0
    """[1/s] gamma: class-K gain, pair barrier kept by ``h' >= -gamma h``."""
    mu: float = 0.1
    """[m/s] mu: speed of the nominal's Sec. 5 normalisation."""
    eps_n: float = 1e-4
    """[m^2/s^2] eps_n: regulariser of the nominal's normalisation."""
    d: float | None = None
    """[m] d: safety radius of the barriers; None takes the task's ``d``."""
    margin: float = 0.0
    """[m] margin: added to the safety radius to absorb sampling (0: the task's d)."""
    obstacle_margin: float | None = None
    """[m] m: kept clearance from an obstacle's edge; None takes ``d / 2``."""

    def __post_init__(self) -> None:
        check_gains(
            self, positive=("k", "gamma", "mu", "eps_n"), non_negative=("margin",)
        )
        check_margin(self)


def cbf_constraints(
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    d: float,
    gamma: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Half-plane constraints ``a_j^T u_i <= b_j`` of robot ``i``, one per other robot.

    Args:
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij`` (coincidence fallback).
        d: [m] safety radius.
        gamma: [1/s] class-K gain.

    Returns:
        ``(a, b)``: ``a`` ``(..., m, 2)`` [m] is ``-2 (alpha_i - alpha_j)`` and ``b``
        ``(..., m)`` [m^2/s] is ``(gamma / 2) (||alpha_i - alpha_j||^2 - d^2)``.
    """
    e, r2 = separations(relative_positions, desired_relative_positions, d)
    return -2.0 * e, 0.5 * gamma * (r2 - d * d)


def obstacle_constraints(
    obstacles: ArrayLike, obstacle_mask: ArrayLike, margin: float, gamma: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Half-plane constraints ``a_o^T u_i <= b_o``, one per observed disc.

    Args:
        obstacles: ``(..., K, 3)`` [m] observed ``[o - alpha, radius]``.
        obstacle_mask: ``(..., K)`` 1 for a real disc; padding gets a constraint
            that never binds.
        margin: [m] clearance kept from the edge.
        gamma: [1/s] class-K gain.

    Returns:
        ``(a, b)``: ``a`` ``(..., K, 2)`` [m] ``-2 (alpha_i - o)``, ``b`` ``(..., K)``
        [m^2/s] ``gamma (||alpha_i - o||^2 - (rho + m)^2)``.
    """
    obs = np.asarray(obstacles, np.float64)
    e, s2 = obstacle_separations(obs, margin)
    reach = obs[..., 2] + margin
    real = np.asarray(obstacle_mask) != 0
    a = np.where(real[..., None], -2.0 * e, np.array([1.0, 0.0]))
    b = np.where(real, gamma * (s2 - reach * reach), 1e30)
    return a, b


def project_qp(
    u_nom: ArrayLike, a: ArrayLike, b: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Solve ``min ||u - u_nom||^2 s.t. a_j^T u <= b_j`` for a batch of planar problems.

    Exact closed forms when one or two constraints are active (in the plane, all but
    degenerate cases), DAQP for the rest. A problem whose constraints conflict is
    solved again with ``b`` clipped at zero (``u = 0`` is then feasible).

    Args:
        u_nom: ``(..., 2)`` nominal inputs.
        a: ``(..., m, 2)`` constraint normals (nonzero).
        b: ``(..., m)`` bounds.

    Returns:
        ``(u, how)``: ``u`` ``(..., 2)`` the minimisers; ``how`` ``(...)`` records the
        path: 0 nominal kept, 1 one active constraint, 2 two active constraints
        (both closed form), 3 DAQP, 4 DAQP with clipped bounds.
    """
    u_nom = np.asarray(u_nom, np.float64)
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    lead = u_nom.shape[:-1]
    m = a.shape[-2]
    u0 = u_nom.reshape(-1, 2)
    a = np.broadcast_to(a, lead + (m, 2)).reshape(-1, m, 2)
    b = np.broadcast_to(b, lead + (m,)).reshape(-1, m)
    u = u0.copy()
    how = np.zeros(u0.shape[0], np.int64)
    if m == 0:
        return u.reshape(lead + (2,)), how.reshape(lead)
    scale = 1.0 + np.abs(b)
    slack = np.einsum("pmk,pk->pm", a, u0) - b
    todo = np.nonzero(np.any(slack > _FEAS_TOL * scale, axis=-1))[0]
    if todo.size:
        ut, af, bf = u0[todo], a[todo], b[todo]
        # Any feasible projection onto one half-plane is the minimiser (it minimises
        # over a superset), so it suffices to try the lines nearest the origin: when
        # u = 0 is feasible the minimiser lies within ||u_nom|| of it.
        near = _nearest_lines(af, bf, _KEEP)
        at = np.take_along_axis(af, near[..., None], axis=1)
        st = np.take_along_axis(slack[todo], near, axis=1)
        step = np.where(st > 0.0, st, 0.0) / np.einsum("pmk,pmk->pm", at, at)
        cand = ut[:, None, :] - step[..., None] * at  # (p, keep, 2)
        cand_slack = np.einsum("pik,pjk->pij", cand, af) - bf[:, None, :]
        feasible = np.all(cand_slack <= _FEAS_TOL * scale[todo][:, None, :], axis=-1)
        feasible &= st > 0.0
        # Among feasible one-constraint projections the nearest is the QP's minimiser.
        dist = np.where(
            feasible, step * step * np.einsum("pmk,pmk->pm", at, at), np.inf
        )
        best = np.argmin(dist, axis=-1)
        ok = np.isfinite(dist[np.arange(todo.size), best])
        u[todo[ok]] = cand[np.nonzero(ok)[0], best[ok]]
        how[todo[ok]] = 1
        rest = todo[~ok]
        if rest.size:
            pair_u, pair_ok = _two_active(u0[rest], a[rest], b[rest], scale[rest])
            u[rest[pair_ok]] = pair_u[pair_ok]
            how[rest[pair_ok]] = 2
            for p in rest[~pair_ok]:
                u[p], how[p] = _daqp(u0[p], a[p], b[p])
    return u.reshape(lead + (2,)), how.reshape(lead)


def _nearest_lines(a: NDArray, b: NDArray, keep: int) -> NDArray[np.int64]:
    """Indices ``(p, keep)`` of the constraint lines nearest the origin (signed)."""
    dist = b / np.sqrt(np.einsum("pmk,pmk->pm", a, a))
    keep = min(keep, b.shape[-1])
    if keep == b.shape[-1]:
        return np.argsort(dist, axis=-1)
    part = np.argpartition(dist, keep - 1, axis=-1)[:, :keep]
    order = np.argsort(np.take_along_axis(dist, part, axis=-1), axis=-1)
    return np.take_along_axis(part, order, axis=-1)


def _two_active(
    u0: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    scale: NDArray[np.float64],
    keep: int = _KEEP,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Closed-form minimisers with two active constraints, checked by KKT.

    Only the ``keep`` constraints whose boundary lines pass closest to the origin are
    paired: when ``u = 0`` is feasible the minimiser lies in the ball of radius
    ``||u_nom||``, which farther lines do not cut. A pair is accepted when its
    multipliers are non-negative and its vertex satisfies every constraint, which makes
    it the QP's minimiser; rows without such a pair are left to the solver.
    """
    p, m = b.shape
    k = min(keep, m)
    idx = _nearest_lines(a, b, k)
    ak = np.take_along_axis(a, idx[..., None], axis=1)
    bk = np.take_along_axis(b, idx, axis=1)
    i, j = np.triu_indices(k, 1)
    a1, a2, b1, b2 = ak[:, i], ak[:, j], bk[:, i], bk[:, j]
    g11 = np.einsum("pqk,pqk->pq", a1, a1)
    g22 = np.einsum("pqk,pqk->pq", a2, a2)
    g12 = np.einsum("pqk,pqk->pq", a1, a2)
    r1 = np.einsum("pqk,pk->pq", a1, u0) - b1
    r2 = np.einsum("pqk,pk->pq", a2, u0) - b2
    det = g11 * g22 - g12 * g12
    valid = det > 1e-12 * g11 * g22
    det = np.where(valid, det, 1.0)
    lam1 = (g22 * r1 - g12 * r2) / det
    lam2 = (g11 * r2 - g12 * r1) / det
    cand = u0[:, None, :] - lam1[..., None] * a1 - lam2[..., None] * a2  # (p, q, 2)
    tol = _FEAS_TOL * scale[:, None, :]
    primal = np.all(np.einsum("pqk,pmk->pqm", cand, a) - b[:, None, :] <= tol, axis=-1)
    ok = valid & (lam1 >= 0.0) & (lam2 >= 0.0) & primal
    gap = np.where(
        ok, np.einsum("pqk,pqk->pq", cand - u0[:, None], cand - u0[:, None]), np.inf
    )
    best = np.argmin(gap, axis=-1)
    found = np.isfinite(gap[np.arange(p), best])
    return cand[np.arange(p), best], found


def all_constraints(
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    d: float,
    gamma: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
    obstacle_margin: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The pair constraints (:func:`cbf_constraints`), then the discs' ones.

    Args:
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        d: [m] safety radius of the pairs.
        gamma: [1/s] class-K gain.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.
        obstacle_margin: [m] clearance kept from a disc's edge.

    Returns:
        ``(a, b)`` of shapes ``(..., m + K, 2)`` and ``(..., m + K)``.
    """
    a, b = cbf_constraints(relative_positions, desired_relative_positions, d, gamma)
    if obstacles is None:
        return a, b
    a_o, b_o = obstacle_constraints(obstacles, obstacle_mask, obstacle_margin, gamma)
    lead = np.broadcast_shapes(a.shape[:-2], a_o.shape[:-2])
    a = np.concatenate(
        (
            np.broadcast_to(a, lead + a.shape[-2:]),
            np.broadcast_to(a_o, lead + a_o.shape[-2:]),
        ),
        -2,
    )
    b = np.concatenate(
        (
            np.broadcast_to(b, lead + b.shape[-1:]),
            np.broadcast_to(b_o, lead + b_o.shape[-1:]),
        ),
        -1,
    )
    return a, b


def unstall_nominal(
    u_nom: ArrayLike,
    u_safe: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    turn: float,
    stall: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """A nominal turned along the blocking barriers where the filter stalls a robot.

    A robot is stalled when the filter keeps less than ``stall`` of its nominal speed,
    ``||u_safe|| < stall ||u_nom||`` (the nominal pushes into a barrier it cannot
    cross: head on into a robot or a disc, or into a corner of two). Its new nominal is
    ``u_nom + turn ||u_nom|| t``, with ``t`` the unit sum of the counter-clockwise
    tangents ``(a_y, -a_x) / ||a||`` of the constraints active at ``u_safe``: the
    robot circles what blocks it, counter-clockwise as the paper's focus ``R`` turns
    (eq. (9)), so two robots that meet head on pass each other on the same side.
    The tangent keeps every active barrier's value (``a^T t = 0``); filtering the new
    nominal again keeps all of them.

    Args:
        u_nom: ``(..., 2)`` [m/s] the nominal velocities.
        u_safe: ``(..., 2)`` [m/s] their filtered velocities.
        a: ``(..., M, 2)`` the constraint normals.
        b: ``(..., M)`` their bounds.
        turn: [-] size of the tangential term as a multiple of ``||u_nom||``, one
            value or one per robot ``(...)`` (0: that robot is never turned).
        stall: [-] the kept fraction of the nominal speed below which a robot is
            stalled.

    Returns:
        ``(u_turned, stalled)``: ``(..., 2)`` new nominals (``u_nom`` where not
        stalled) and ``(...)`` the stalled robots.
    """
    u_nom = np.asarray(u_nom, np.float64)
    u_safe = np.asarray(u_safe, np.float64)
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    speed = np.sqrt(np.einsum("...k,...k->...", u_nom, u_nom))
    kept = np.sqrt(np.einsum("...k,...k->...", u_safe, u_safe))
    gap = b - np.einsum("...mk,...k->...m", a, u_safe)
    active = gap <= ACTIVE_TOL * (1.0 + np.abs(b))
    norm = np.sqrt(np.einsum("...mk,...mk->...m", a, a))
    weight = np.where(active, 1.0 / norm, 0.0)
    tx = np.einsum("...m,...m->...", weight, a[..., 1])
    ty = np.einsum("...m,...m->...", -weight, a[..., 0])
    length = np.sqrt(tx * tx + ty * ty)
    turn = np.asarray(turn, np.float64)
    stalled = (turn > 0.0) & (speed > 0.0) & (kept < stall * speed) & (length > 0.0)
    gain = np.where(stalled, turn * speed / np.where(length > 0.0, length, 1.0), 0.0)
    turned = u_nom + gain[..., None] * np.stack((tx, ty), axis=-1)
    return turned, stalled


def cbf_filter(
    u_nom: ArrayLike,
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    d: float,
    gamma: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
    *,
    obstacle_margin: float | None = None,
    turn: float | ArrayLike = 0.0,
    stall: float = 0.0,
    reference: bool = False,
) -> NDArray[np.float64]:
    """Minimally modify ``u_nom`` so every pair and disc barrier is kept.

    With ``turn > 0``, a robot the filter stalls gets a tangential nominal
    (:func:`unstall_nominal`), filtered again: the barriers hold either way.
    Compiled (:func:`baselines._kernels.cbf_filter_velocity`, the same velocities
    to 1e-12) unless ``reference``.

    Args:
        u_nom: ``(..., 2)`` [m/s] nominal front-point velocity.
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i`` of every other
            robot.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        d: [m] safety radius.
        gamma: [1/s] class-K gain.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.
        obstacle_margin: [m] clearance kept from a disc's edge; None takes ``d / 2``.
        turn: [-] tangential term of :func:`unstall_nominal` (0: none), one value
            or one per robot ``(...)``.
        stall: [-] kept speed fraction below which a robot is stalled.
        reference: the numpy composition (:func:`all_constraints`,
            :func:`project_qp`, :func:`unstall_nominal`).

    Returns:
        ``(..., 2)`` [m/s] the filtered velocity.
    """
    margin = 0.5 * d if obstacle_margin is None else float(obstacle_margin)
    if not reference:
        from baselines._kernels import cbf_filter_velocity

        return cbf_filter_velocity(
            u_nom, relative_positions, desired_relative_positions, d, gamma,
            obstacles, obstacle_mask, margin, turn, stall,
        )  # fmt: skip
    a, b = all_constraints(
        relative_positions, desired_relative_positions, d, gamma,
        obstacles, obstacle_mask, margin,
    )  # fmt: skip
    u = project_qp(u_nom, a, b)[0]
    lead = u.shape[:-1]
    turn = np.broadcast_to(np.asarray(turn, np.float64), lead)
    if not np.any(turn > 0.0):
        return u
    a = np.broadcast_to(a, lead + a.shape[-2:])
    b = np.broadcast_to(b, lead + b.shape[-1:])
    turned, stalled = unstall_nominal(u_nom, u, a, b, turn, stall)
    if np.any(stalled):
        u[stalled] = project_qp(turned[stalled], a[stalled], b[stalled])[0]
    return u


def cbf_control(
    formation_error: ArrayLike,
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    params: CBFParams,
    d: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
    *,
    reference: bool = False,
) -> NDArray[np.float64]:
    """Filtered front-point velocity: normalised ``k phi_i`` through the barrier QP.

    Runs the compiled form (:func:`baselines._kernels.cbf_velocity`: the same
    velocities to 1e-12, DAQP still called from Python for the rare rows the closed
    forms leave) unless ``reference``; this module's array functions define it.

    Args:
        formation_error: ``(..., 2)`` [m] ``phi_i``.
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        params: gains.
        d: [m] safety radius before ``params.margin`` is added.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.
        reference: evaluate the numpy composition (:func:`project_qp` on
            :func:`cbf_constraints`) instead of the compiled kernel.

    Returns:
        ``(..., 2)`` [m/s] velocity with ``||u|| <= mu``.
    """
    if not reference:
        from baselines._kernels import cbf_velocity

        return cbf_velocity(
            formation_error, relative_positions, desired_relative_positions,
            params, d, obstacles, obstacle_mask,
        )  # fmt: skip
    u_nom = normalise(
        params.k * np.asarray(formation_error, np.float64), params.mu, params.eps_n
    )
    a, b = all_constraints(
        relative_positions, desired_relative_positions, d + params.margin,
        params.gamma, obstacles, obstacle_mask, params.obstacle_margin or 0.5 * d,
    )  # fmt: skip
    u = project_qp(u_nom, a, b)[0]
    # Inside a circle the barrier asks for an escape speed that grows as 1 / r; keep its
    # direction but not more than mu (outside, the filter never exceeds ||u_nom|| < mu).
    speed = np.sqrt(np.einsum("...k,...k->...", u, u))
    return u * np.minimum(1.0, params.mu / np.maximum(speed, 1e-300))[..., None]

"""The paper's vector-field law: attractive stable node plus a scaled unstable focus.

Hernandez-Martinez, E. G. and Aranda-Bricaire, E., "Collision Avoidance in Formation
Control using Discontinuous Vector Fields", IFAC Proceedings Volumes 45(22), 2012.

Equations, generalised from two robots to ``n`` robots with a formation graph (the
paper's stated future work: attraction sums over graph neighbours, repulsion over every
robot closer than the repulsion radius ``d``):

- attraction, Sec. 3: ``phi_i = sum_{j in N_i} ((alpha_j - alpha_i) - c_ij)``, the
  stable node at the robot's slot (:func:`attractive_field`);
- repulsion, eq. (9) with Prop. 2's ``V``: ``beta_i = sum_j delta_ij V_ij R (alpha_i -
  alpha_j)``, ``V_ij = d^2 / r_ij^2 - 1 + epsilon``, ``delta_ij = [r_ij < d]``,
  ``R = [[1, -1], [1, 1]]`` a counter-clockwise unstable focus
  (:func:`repulsive_field`);
- the composite field, eq. (10): ``F_i = k phi_i + eta beta_i``
  (:func:`composite_field`);
- eq. (22) and Sec. 5: the front-point velocity ``mu F_i / sqrt(||F_i||^2 + eps_n)``
  (:func:`vector_field_control`); the env applies ``A^-1(th_i)``.

With ``epsilon = 0`` the field is continuous and has the saddle of eq. (14); with
``epsilon > 0`` it jumps on ``r_ij = d`` and trajectories slide along that circle.

Static obstacles are neighbours that do not move (:func:`obstacle_field`): a disc of
radius ``rho`` at ``o`` repels inside the circle of radius ``D = rho + margin`` with
its own scaled focus ``eta_o delta V_o R (alpha_i - o)``, ``V_o = D^2 / ||alpha_i -
o||^2 - 1 + epsilon_o``. The one-robot-one-obstacle closed loop is eq. (12) with the
goal in place of ``c_21``, ``D`` in place of ``d`` and half the speed (only the robot
moves): :mod:`baselines.paper.obstacle` analyses it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.geometry import COINCIDENT_FRACTION, degree_gain, normalise, separations

__all__ = [
    "FOCUS",
    "VectorFieldParams",
    "attractive_field",
    "check_gains",
    "check_margin",
    "obstacle_field",
    "obstacle_separations",
    "composite_field",
    "degree_gain",
    "repulsion_scale",
    "repulsive_field",
    "vector_field_control",
]

FOCUS = np.array([[1.0, -1.0], [1.0, 1.0]])
"""``R`` of eq. (9): ``sqrt(2)`` times a rotation by +45 degrees (counter-clockwise
focus)."""


@dataclass(frozen=True)
class VectorFieldParams:
    """Gains of the vector-field law, eqs. (9), (10), (22); defaults: Exp. 2."""

    k: float = 0.2
    """[1/s] k: gain of the attractive stable node ``phi_i``, eq. (10)."""
    eta: float = 1.0
    """[1/s] eta: gain of the repulsive focus ``beta_i``, eq. (10); Prop. 2 takes 1."""
    epsilon: float = 6.0
    """[-] epsilon: jump of ``V`` on the circle ``r = d`` (Prop. 2); 0 gives eq. (9)."""
    mu: float = 0.1
    """[m/s] mu: speed of the Sec. 5 normalisation ``mu F / sqrt(||F||^2 + eps_n)``."""
    eps_n: float = 1e-4
    """[m^2/s^2] eps_n: regulariser of the Sec. 5 normalisation (the paper's 0.0001)."""
    d: float | None = None
    """[m] d: repulsion radius (``delta = 1`` below it); None takes the task's ``d``."""
    eta_obstacle: float = 1.0
    """[1/s] eta_o: gain of an obstacle's repulsive focus."""
    epsilon_obstacle: float = 6.0
    """[-] epsilon_o: jump of ``V_o`` on an obstacle's circle ``D = rho + margin``."""
    obstacle_margin: float | None = None
    """[m] margin: repulsion reach beyond an obstacle's edge; None takes ``d / 2``."""
    degree_normalised: bool = False
    """[-] k divided by each robot's graph degree ``m_i`` (its attraction is then the mean
    edge error, not the sum): the n-robot boundary condition becomes the two-robot
    one, ``k E <= eta epsilon d`` (``docs/paper_findings.md``, section 5)."""

    def __post_init__(self) -> None:
        check_gains(
            self,
            positive=("k", "eta", "mu", "eps_n", "eta_obstacle"),
            non_negative=("epsilon", "epsilon_obstacle"),
        )
        check_margin(self)
        if not isinstance(self.degree_normalised, (bool, np.bool_)):
            raise ValueError(
                f"degree_normalised must be True or False, got degree_normalised = "
                f"{self.degree_normalised!r}"
            )


_WHY = {
    "eps_n": (
        "; it keeps mu F / sqrt(||F||^2 + eps_n) finite where F = 0 (at an exact "
        "formation 0 / 0 is NaN); the paper uses 1e-4 m^2/s^2"
    ),
}


def check_gains(
    params: object,
    positive: tuple[str, ...] = (),
    non_negative: tuple[str, ...] = (),
) -> None:
    """Refuse gains that are not finite real numbers of the right sign.

    Shared by the parameter dataclasses of the vector field, Khatib and CBF laws. The
    optional repulsion radius ``d`` must be ``None`` or positive.

    Args:
        params: the dataclass instance.
        positive: fields that must be ``> 0``.
        non_negative: fields that must be ``>= 0``.

    Raises:
        ValueError: naming the field, its value and the fix.
    """
    checks = [(name, True) for name in positive]
    checks += [(name, False) for name in non_negative]
    if getattr(params, "d", None) is not None:
        checks.append(("d", True))
    for name, strict in checks:
        value = getattr(params, name)
        real = isinstance(value, (int, float, np.integer, np.floating)) and not (
            isinstance(value, (bool, np.bool_))
        )
        ok = real and np.isfinite(value) and (value > 0 if strict else value >= 0)
        if not ok:
            sign = "> 0" if strict else ">= 0"
            extra = " or None (the task's d)" if name == "d" else ""
            raise ValueError(
                f"{name} must be a finite real number {sign}{extra}, got "
                f"{name} = {value!r}{_WHY.get(name, '')}"
            )


def check_margin(params: object) -> None:
    """Refuse an ``obstacle_margin`` that is not ``None`` or a finite number > 0."""
    value = getattr(params, "obstacle_margin", None)
    if value is None:
        return
    real = isinstance(value, (int, float, np.integer, np.floating)) and not (
        isinstance(value, (bool, np.bool_))
    )
    if not (real and np.isfinite(value) and value > 0):
        raise ValueError(
            f"obstacle_margin must be a finite number > 0 [m] or None (d / 2), got "
            f"obstacle_margin = {value!r}"
        )


def obstacle_separations(
    obstacles: ArrayLike, radius_floor: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vectors ``alpha_i - o`` from the observed discs, finite at a disc's centre.

    Args:
        obstacles: ``(..., K, 3)`` [m] observed ``[o_x - alpha_x, o_y - alpha_y,
            radius]`` (the env's ``obstacles`` field).
        radius_floor: [m] vectors shorter than ``COINCIDENT_FRACTION`` times this are
            replaced by one of that length along the world x axis.

    Returns:
        ``(e, s2)``: ``e`` ``(..., K, 2)`` [m] ``alpha_i - o``, ``s2`` ``(..., K)``
        [m^2] its squared length.
    """
    e = -np.asarray(obstacles, np.float64)[..., :2]
    s2 = np.einsum("...k,...k->...", e, e)
    floor = COINCIDENT_FRACTION * float(radius_floor)
    tiny = s2 < floor * floor
    if np.any(tiny):
        e = np.where(tiny[..., None], np.array([floor, 0.0]), e)
        s2 = np.where(tiny, floor * floor, s2)
    return e, s2


def obstacle_field(
    obstacles: ArrayLike,
    obstacle_mask: ArrayLike,
    margin: float,
    epsilon: float,
) -> NDArray[np.float64]:
    """Obstacles' repulsive foci ``sum_o delta_o V_o R (alpha_i - o)`` [m].

    Each disc of radius ``rho`` is a static neighbour whose repulsion region is the
    circle ``D = rho + margin`` around its centre: ``V_o = D^2 / ||alpha_i - o||^2 - 1
    + epsilon`` inside it, zero outside.

    Args:
        obstacles: ``(..., K, 3)`` [m] the observed discs (relative centre, radius).
        obstacle_mask: ``(..., K)`` 1 for a real disc, 0 for padding.
        margin: [m] reach beyond the edge.
        epsilon: [-] epsilon_o.

    Returns:
        ``(..., 2)`` [m] the summed foci.
    """
    obs = np.asarray(obstacles, np.float64)
    reach = obs[..., 2] + margin
    e, s2 = obstacle_separations(obs, margin)
    inside = (s2 < reach * reach) & (np.asarray(obstacle_mask) != 0)
    scale = np.where(inside, reach * reach / s2 - 1.0 + epsilon, 0.0)
    return np.einsum("...m,...mk->...k", scale, e @ FOCUS.T)


def attractive_field(
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    neighbour_mask: ArrayLike,
) -> NDArray[np.float64]:
    """Attractive node ``phi_i = sum_{j in N_i} ((alpha_j - alpha_i) - c_ij)`` (Sec. 3).

    For two robots this is ``phi_1 = -(z_1 - z_1^*)`` with ``z_1^* = z_2 + c_21``, eq.
    (2).

    Args:
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        neighbour_mask: ``(..., m)`` 1 for graph neighbours, 0 otherwise.

    Returns:
        ``(..., 2)`` [m] ``phi_i``.
    """
    err = np.asarray(relative_positions, np.float64) - np.asarray(
        desired_relative_positions, np.float64
    )
    return np.einsum("...m,...mk->...k", np.asarray(neighbour_mask, np.float64), err)


def repulsion_scale(r2: ArrayLike, d: float, epsilon: float) -> NDArray[np.float64]:
    """``delta V`` of eqs. (4), (9) and Prop. 2: ``[r < d] (d^2 / r^2 - 1 + epsilon)``.

    Args:
        r2: ``(...)`` [m^2] squared distances ``||alpha_i - alpha_j||^2`` (positive).
        d: [m] repulsion radius.
        epsilon: [-] epsilon of Prop. 2.

    Returns:
        ``(...)`` [-] the scale of the focus, zero outside the circle.
    """
    r2 = np.asarray(r2, np.float64)
    inside = r2 < d * d
    with np.errstate(divide="ignore"):
        v = d * d / r2 - 1.0 + epsilon
    return np.where(inside, v, 0.0)


def repulsive_field(
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    d: float,
    epsilon: float,
) -> NDArray[np.float64]:
    """Repulsive focus ``beta_i = sum_j delta_ij V_ij R (alpha_i - alpha_j)``, eq. (9).

    Coincident robots are handled by :func:`baselines.geometry.separations`.

    Args:
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i`` of every other
            robot.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij`` (coincidence fallback).
        d: [m] repulsion radius.
        epsilon: [-] epsilon of Prop. 2.

    Returns:
        ``(..., 2)`` [m] ``beta_i``.
    """
    e, r2 = separations(relative_positions, desired_relative_positions, d)
    scale = repulsion_scale(r2, d, epsilon)
    return np.einsum("...m,...mk->...k", scale, e @ FOCUS.T)


def composite_field(
    formation_error: ArrayLike,
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    params: VectorFieldParams,
    d: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
    neighbour_mask: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Composite field ``F_i = k phi_i + eta beta_i`` of eq. (10), before normalisation.

    With ``params.degree_normalised`` the attraction is ``(k / m_i) phi_i``
    (:func:`degree_gain`).

    Args:
        formation_error: ``(..., 2)`` [m] ``phi_i`` (:func:`attractive_field`; the env's
            observation carries it as ``formation_error``).
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i`` of every other
            robot.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        params: gains.
        d: [m] repulsion radius (``params.d`` if set, else the task's ``d``: the caller
            resolves it).
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.
        neighbour_mask: ``(..., m)`` graph neighbours (for ``degree_normalised``).

    Returns:
        ``(..., 2)`` [m/s] ``F_i``.
    """
    beta = repulsive_field(
        relative_positions, desired_relative_positions, d, params.epsilon
    )
    k = degree_gain(params.k, neighbour_mask, params.degree_normalised)
    f = k * np.asarray(formation_error, np.float64) + params.eta * beta
    if obstacles is not None:
        margin = params.obstacle_margin or 0.5 * d
        f = f + params.eta_obstacle * obstacle_field(
            obstacles, obstacle_mask, margin, params.epsilon_obstacle
        )
    return f


def vector_field_control(
    formation_error: ArrayLike,
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    params: VectorFieldParams,
    d: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
    neighbour_mask: ArrayLike | None = None,
    *,
    reference: bool = False,
) -> NDArray[np.float64]:
    """Front-point velocity of eq. (22) with the Sec. 5 normalisation.

    Runs the compiled form (:mod:`baselines._kernels`, the same velocities to 1e-12)
    unless ``reference``; the array functions of this module are its definition.

    Args:
        formation_error: ``(..., 2)`` [m] ``phi_i``.
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i`` of every other
            robot.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        params: gains.
        d: [m] repulsion radius.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.
        neighbour_mask: ``(..., m)`` 1 for graph neighbours; needed only with
            ``params.degree_normalised`` (:func:`degree_gain`).
        reference: evaluate the numpy composition (:func:`composite_field`, then
            :func:`~baselines.geometry.normalise`) instead of the compiled kernel.

    Returns:
        ``(..., 2)`` [m/s] ``mu F_i / sqrt(||F_i||^2 + eps_n)``, length below ``mu``.
    """
    if not reference:
        from baselines._kernels import vector_field_velocity

        return vector_field_velocity(
            formation_error, relative_positions, desired_relative_positions,
            params, d, obstacles, obstacle_mask, neighbour_mask,
        )  # fmt: skip
    f = composite_field(
        formation_error,
        relative_positions,
        desired_relative_positions,
        params,
        d,
        obstacles,
        obstacle_mask,
        neighbour_mask,
    )
    return normalise(f, params.mu, params.eps_n)

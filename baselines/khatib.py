"""Potential fields with Khatib's repulsive potential, eqs. (3)-(8) of the paper.

Hernandez-Martinez, E. G. and Aranda-Bricaire, E., "Collision Avoidance in Formation
Control using Discontinuous Vector Fields", IFAC Proceedings Volumes 45(22), 2012, Sec.
2; the repulsive potential is Khatib's (Khatib 1986, via Rimon and Koditschek 1992).

Robot ``i`` descends its own potential (decentralised, eq. (5)):

- attraction, eq. (3): ``gamma_i = ||alpha_i - alpha_i^*||^2``; this module uses
  ``(k / 2) gamma_i`` so the attractive velocity is ``k phi_i``, the same node the
  vector field uses (and the ``-k (p - h_21)`` of eq. (8));
- repulsion, eq. (6): ``psi_ij = eta (1 / r_ij^2 - 1 / d^2)^2`` for ``r_ij <= d``;
- ``variant="gradient"`` (default): the true negative gradient of (6),
  ``-grad_i psi_ij = 4 eta (1 / r^2 - 1 / d^2) (alpha_i - alpha_j) / r^4``;
- ``variant="printed"``: the term as printed in eq. (8),
  ``eta (1 / r^2 - 1 / d^2)^2 (alpha_i - alpha_j) / r^4``, which is *not* the gradient
  of (6) (the bracket is squared and the factor 4 is missing);
- the Sec. 5 normalisation ``mu F / sqrt(||F||^2 + eps_n)`` so speeds compare with the
  vector field.

Gain scaling. ``eta`` has units (m^6/s for the gradient, m^8/s for the printed term) and
the paper's ``eta = 1000`` belongs to Fig. 1, where ``d = ||c_21|| = 3 sqrt(2) m`` and
``k = 1 1/s``. Scaling lengths by ``L`` multiplies the attraction by ``L`` and the
repulsion by ``L^-5`` (``L^-7`` printed), so the field keeps its shape in units of ``d``
when ``eta_phys = eta (k / 1 s^-1) (d / 3 sqrt(2) m)^p`` with ``p = 6`` (``8`` printed).
With ``scale_to_task=True`` (default) ``eta`` is read at the paper's scale and rescaled
this way (:func:`physical_eta`): ``eta = 1000`` on a ``d = 0.198 m`` task draws Fig. 1
shrunk.

Obstacles (:func:`khatib_obstacle_repulsion`): a disc repels with the same potential
in the distance ``rho_e = ||alpha_i - o|| - radius`` to its edge,
``psi_o = eta_o (1 / rho_e^2 - 1 / m^2)^2`` for ``rho_e <= m`` (``m`` the margin), so
``-grad psi_o = 4 eta_o (1 / rho_e^2 - 1 / m^2) / rho_e^3`` along ``alpha_i - o``;
``eta_o`` is read at Fig. 1's scale with ``m`` in place of ``d``. A robot heading
straight at a disc's centre with its goal behind it stops where attraction and
repulsion balance: the classic local minimum of potential fields.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.geometry import COINCIDENT_FRACTION, normalise, separations
from baselines.vector_field import check_gains, check_margin, obstacle_separations

__all__ = [
    "REFERENCE_D",
    "REFERENCE_K",
    "KhatibParams",
    "khatib_control",
    "khatib_field",
    "khatib_obstacle_repulsion",
    "khatib_repulsion",
    "physical_eta",
    "physical_etas",
]

REFERENCE_D = 3.0 * math.sqrt(2.0)
"""[m] ``d = ||c_21||`` of the paper's Fig. 1 (``c_21 = [-3, -3]``)."""
REFERENCE_K = 1.0
"""[1/s] ``k`` of the paper's Fig. 1."""

_EXPONENT = {"gradient": 6, "printed": 8}


@dataclass(frozen=True)
class KhatibParams:
    """Gains of the potential-field law, eqs. (3)-(8); eta is Fig. 1's by default."""

    k: float = 0.2
    """[1/s] k: attractive gain (velocity ``k phi_i``), the vector field's Exp. gain."""
    eta: float = 1000.0
    """[-] eta: repulsive gain of eq. (6) at the paper's Fig. 1 scale (module doc)."""
    variant: Literal["gradient", "printed"] = "gradient"
    """[-] variant: "gradient" (true gradient of (6)) or "printed" (eq. (8))."""
    scale_to_task: bool = True
    """[-] rescale eta from Fig. 1 to the task's d and k; False: eta is physical."""
    mu: float = 0.1
    """[m/s] mu: speed of the Sec. 5 normalisation."""
    eps_n: float = 1e-4
    """[m^2/s^2] eps_n: regulariser of the Sec. 5 normalisation."""
    d: float | None = None
    """[m] d: radius of the repulsive potential; None takes the task's ``d``."""
    eta_obstacle: float = 1000.0
    """[-] eta_o: obstacles' repulsive gain at Fig. 1's scale (margin for ``d``)."""
    obstacle_margin: float | None = None
    """[m] margin: reach of an obstacle's potential beyond its edge; None: ``d / 2``."""

    def __post_init__(self) -> None:
        check_gains(self, positive=("k", "eta", "mu", "eps_n", "eta_obstacle"))
        check_margin(self)
        if self.variant not in _EXPONENT:
            raise ValueError(
                f"variant must be one of {sorted(_EXPONENT)}, got {self.variant!r}"
            )


def physical_eta(params: KhatibParams, d: float, eta: float | None = None) -> float:
    """Gain of eq. (6) in physical units for a repulsion radius ``d``.

    Args:
        params: gains; ``params.eta`` is rescaled when ``params.scale_to_task``.
        d: [m] repulsion radius of the task.
        eta: the gain to rescale instead of ``params.eta`` (an obstacle's).

    Returns:
        ``eta`` [m^6/s] (gradient) or [m^8/s] (printed).
    """
    eta = float(params.eta if eta is None else eta)
    if not params.scale_to_task:
        return eta
    p = _EXPONENT[params.variant]
    return float(eta * (params.k / REFERENCE_K) * (d / REFERENCE_D) ** p)


def _scale(
    variant: str, eta: float, bracket: np.ndarray, denominator: np.ndarray
) -> np.ndarray:
    """Repulsion magnitude over distance: the true gradient of eq. (6) or eq. (8).

    ``bracket`` is ``1 / r^2 - 1 / d^2``; ``denominator`` the power of the distance
    that turns the magnitude into a factor of the separation vector.
    """
    if variant == "gradient":
        return 4.0 * eta * bracket / denominator
    if variant == "printed":
        return eta * bracket * bracket / denominator
    raise ValueError(f"variant must be 'gradient' or 'printed', got {variant!r}")


def khatib_repulsion(
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    d: float,
    eta: float,
    variant: str = "gradient",
) -> NDArray[np.float64]:
    """Repulsive velocity summed over every robot closer than ``d``, eqs. (6), (8).

    Args:
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij`` (coincidence fallback).
        d: [m] radius of the repulsive potential.
        eta: physical gain, see :func:`physical_eta`.
        variant: "gradient" or "printed".

    Returns:
        ``(..., 2)`` [m/s] the repulsive velocity.
    """
    e, r2 = separations(relative_positions, desired_relative_positions, d)
    scale = _scale(variant, eta, 1.0 / r2 - 1.0 / (d * d), r2 * r2)
    # Eq. (6) is defined piecewise with psi = 0 for r > d; r = d is the C^1 seam.
    scale = np.where(r2 <= d * d, scale, 0.0)
    return np.einsum("...m,...mk->...k", scale, e)


def khatib_obstacle_repulsion(
    obstacles: ArrayLike,
    obstacle_mask: ArrayLike,
    margin: float,
    eta: float,
    variant: str = "gradient",
) -> NDArray[np.float64]:
    """Repulsive velocity of the observed discs (module docstring) [m/s].

    Args:
        obstacles: ``(..., K, 3)`` [m] observed ``[o - alpha, radius]``.
        obstacle_mask: ``(..., K)`` 1 for a real disc, 0 for padding.
        margin: [m] reach of the potential beyond a disc's edge.
        eta: physical gain, :func:`physical_eta` with ``d = margin``.
        variant: "gradient" or "printed" (as for robots).

    Returns:
        ``(..., 2)`` [m/s] the summed repulsion.
    """
    obs = np.asarray(obstacles, np.float64)
    e, s2 = obstacle_separations(obs, margin)
    s = np.sqrt(s2)
    # Inside a disc (after a contact) the edge distance is floored: push out hard.
    rho = np.maximum(s - obs[..., 2], COINCIDENT_FRACTION * margin)
    scale = _scale(variant, eta, 1.0 / (rho * rho) - 1.0 / (margin * margin), rho**3)
    scale = np.where((rho <= margin) & (np.asarray(obstacle_mask) != 0), scale, 0.0)
    return np.einsum("...m,...mk->...k", scale / s, e)


def khatib_field(
    formation_error: ArrayLike,
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    params: KhatibParams,
    d: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Field ``k phi_i - sum_j grad_i psi_ij`` of eq. (5), before normalisation.

    Args:
        formation_error: ``(..., 2)`` [m] ``phi_i``.
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        params: gains.
        d: [m] repulsion radius.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.

    Returns:
        ``(..., 2)`` [m/s] the field.
    """
    rep = khatib_repulsion(
        relative_positions,
        desired_relative_positions,
        d,
        physical_eta(params, d),
        params.variant,
    )
    f = params.k * np.asarray(formation_error, np.float64) + rep
    if obstacles is not None:
        margin = params.obstacle_margin or 0.5 * d
        f = f + khatib_obstacle_repulsion(
            obstacles,
            obstacle_mask,
            margin,
            physical_eta(params, margin, params.eta_obstacle),
            params.variant,
        )
    return f


def physical_etas(params: KhatibParams, d: float) -> tuple[float, float]:
    """The physical gains of eq. (6): for robots (radius ``d``) and for discs.

    The discs' gain is ``params.eta_obstacle`` at the obstacle margin
    (``params.obstacle_margin``, default ``d / 2``).
    """
    margin = params.obstacle_margin or 0.5 * d
    return physical_eta(params, d), physical_eta(params, margin, params.eta_obstacle)


def khatib_control(
    formation_error: ArrayLike,
    relative_positions: ArrayLike,
    desired_relative_positions: ArrayLike,
    params: KhatibParams,
    d: float,
    obstacles: ArrayLike | None = None,
    obstacle_mask: ArrayLike | None = None,
    *,
    reference: bool = False,
) -> NDArray[np.float64]:
    """Normalised front-point velocity of the potential-field law.

    Runs the compiled form (:mod:`baselines._kernels`, the same velocities to 1e-12)
    unless ``reference``; :func:`khatib_field` is its definition.

    Args:
        formation_error: ``(..., 2)`` [m] ``phi_i``.
        relative_positions: ``(..., m, 2)`` [m] ``alpha_j - alpha_i``.
        desired_relative_positions: ``(..., m, 2)`` [m] ``c_ij``.
        params: gains.
        d: [m] repulsion radius.
        obstacles: ``(..., K, 3)`` [m] observed discs, or ``None`` for none.
        obstacle_mask: ``(..., K)`` their mask.
        reference: evaluate the numpy composition (:func:`khatib_field`, then
            :func:`~baselines.geometry.normalise`) instead of the compiled kernel.

    Returns:
        ``(..., 2)`` [m/s] ``mu F / sqrt(||F||^2 + eps_n)``.
    """
    if not reference:
        from baselines._kernels import khatib_velocity

        return khatib_velocity(
            formation_error, relative_positions, desired_relative_positions,
            params, d, *physical_etas(params, d), obstacles, obstacle_mask,
        )  # fmt: skip
    f = khatib_field(
        formation_error,
        relative_positions,
        desired_relative_positions,
        params,
        d,
        obstacles,
        obstacle_mask,
    )
    return normalise(f, params.mu, params.eps_n)

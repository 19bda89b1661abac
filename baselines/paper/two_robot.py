"""Two point robots in relative coordinates ``(p, q) = z_1 - z_2``, eqs. (7), (8), (12).

The closed loops of the paper reduce, for two robots, to a planar system in ``z = (p,
q)`` (eq. (7)) with the switching circle ``sigma = p^2 + q^2 - d^2 = 0`` (eq. (18)):

- vector field, eq. (12): ``z' = 2 (-k (z - c_21) + delta eta V R z)``,
  ``V = d^2 / tau - 1 + epsilon``, ``tau = p^2 + q^2`` (Prop. 2 adds ``epsilon``);
- Khatib as printed, eq. (8): ``z' = 2 (-k (z - c_21) + delta eta tau^-2 (1/tau -
  1/d^2)^2 z)``;
- Khatib, true gradient of (6): ``z' = 2 (-k (z - c_21) + delta 4 eta tau^-2 (1/tau -
  1/d^2) z)``.

:class:`PairSystem` holds the two smooth sides (``inside``: ``delta = 1``, ``outside``:
``delta = 0``) written from the paper's formulas, and :meth:`PairSystem.law_field` which
evaluates the same closed loop through the controllers of :mod:`baselines` (``u_1 -
u_2``), so a test can hold the printed equations and the implemented laws against each
other. Paper formulas (14), (15), (17) are reproduced in :func:`paper_saddle` and
:func:`paper_eigenvalues`; :func:`find_equilibria` and :func:`jacobian` compute the same
numerically.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from baselines.geometry import normalise
from baselines.khatib import KhatibParams, khatib_field
from baselines.vector_field import FOCUS, VectorFieldParams, composite_field

__all__ = [
    "Equilibrium",
    "PairSystem",
    "find_equilibria",
    "jacobian",
    "paper_eigenvalues",
    "paper_jacobian",
    "paper_saddle",
]

Field = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def _tau(z: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("...k,...k->...", z, z)


@dataclass(frozen=True)
class PairSystem:
    """The relative dynamics of two point robots under one law.

    Attributes:
        name: label used in tables and figures.
        law: "vector_field" or "khatib".
        c21: ``(2,)`` [m] desired ``z_1 - z_2``.
        d: [m] radius of the repulsion circle.
        params: the law's parameters (un-normalised fields use only the gains).
    """

    name: str
    law: str
    c21: NDArray[np.float64]
    d: float
    params: VectorFieldParams | KhatibParams = field(repr=False)

    @classmethod
    def vector_field(
        cls,
        c21: ArrayLike = (-3.0, -3.0),
        k: float = 1.0,
        eta: float = 1.0,
        epsilon: float = 0.0,
        d: float | None = None,
        name: str | None = None,
    ) -> PairSystem:
        """Eq. (12) (``epsilon = 0``) or Prop. 2's discontinuous field (``> 0``).

        Args:
            c21: [m] desired ``z_1 - z_2``.
            k: [1/s] attractive gain.
            eta: [1/s] repulsive gain.
            epsilon: [-] Prop. 2's jump.
            d: [m] repulsion radius; None takes ``||c21||`` as the paper does.
            name: label; default from the gains.

        Returns:
            The system.
        """
        c = np.asarray(c21, np.float64)
        d = float(np.linalg.norm(c)) if d is None else float(d)
        p = VectorFieldParams(k=k, eta=eta, epsilon=epsilon, d=d)
        label = name or f"vector field, k={k:g}, eta={eta:g}, epsilon={epsilon:g}"
        return cls(label, "vector_field", c, d, p)

    @classmethod
    def khatib(
        cls,
        c21: ArrayLike = (-3.0, -3.0),
        k: float = 1.0,
        eta: float = 1000.0,
        variant: str = "gradient",
        d: float | None = None,
        name: str | None = None,
    ) -> PairSystem:
        """Khatib's potential field, true gradient of (6) or the printed eq. (8).

        Args:
            c21: [m] desired ``z_1 - z_2``.
            k: [1/s] attractive gain.
            eta: physical gain of eq. (6) (m^6/s gradient, m^8/s printed); the paper's
                1000 at its Fig. 1 scale.
            variant: "gradient" or "printed".
            d: [m] repulsion radius; None takes ``||c21||``.
            name: label.

        Returns:
            The system.
        """
        c = np.asarray(c21, np.float64)
        d = float(np.linalg.norm(c)) if d is None else float(d)
        p = KhatibParams(k=k, eta=eta, variant=variant, scale_to_task=False, d=d)
        label = name or f"Khatib ({variant}), k={k:g}, eta={eta:g}"
        return cls(label, "khatib", c, d, p)

    @property
    def epsilon(self) -> float:
        """[-] epsilon of the vector field (0 for Khatib, whose field is continuous)."""
        return float(getattr(self.params, "epsilon", 0.0))

    def outside(self, z: ArrayLike) -> NDArray[np.float64]:
        """Field with ``delta = 0``: ``2 (-k (z - c_21))`` [m/s] at ``z`` [m]."""
        z = np.asarray(z, np.float64)
        return -2.0 * self.params.k * (z - self.c21)

    def inside(self, z: ArrayLike) -> NDArray[np.float64]:
        """Field with ``delta = 1`` (the paper's formula, valid for any ``z != 0``).

        Args:
            z: ``(..., 2)`` [m] relative position.

        Returns:
            ``(..., 2)`` [m/s] ``(p', q')``.
        """
        z = np.asarray(z, np.float64)
        tau = _tau(z)
        p = self.params
        d2 = self.d * self.d
        if self.law == "vector_field":
            v = d2 / tau - 1.0 + p.epsilon
            rep = p.eta * v[..., None] * (z @ FOCUS.T)
        elif p.variant == "gradient":
            rep = (4.0 * p.eta * (1.0 / tau - 1.0 / d2) / tau**2)[..., None] * z
        else:
            rep = (p.eta * (1.0 / tau - 1.0 / d2) ** 2 / tau**2)[..., None] * z
        return self.outside(z) + 2.0 * rep

    def __call__(self, z: ArrayLike) -> NDArray[np.float64]:
        """The closed loop with the paper's ``delta`` (``inside`` iff ``tau < d^2``)."""
        z = np.asarray(z, np.float64)
        inner = (_tau(z) < self.d * self.d)[..., None]
        with np.errstate(divide="ignore", invalid="ignore"):
            fin = self.inside(z)
        return np.where(inner, fin, self.outside(z))

    def sigma(self, z: ArrayLike) -> NDArray[np.float64]:
        """Switching function ``sigma = p^2 + q^2 - d^2`` [m^2] of eq. (18)."""
        return _tau(np.asarray(z, np.float64)) - self.d * self.d

    def law_field(self, z: ArrayLike, normalised: bool = False) -> NDArray[np.float64]:
        """The same closed loop through the implemented controllers: ``u_1 - u_2``.

        Robot 1 sees robot 2 at ``z_2 - z_1 = -z`` with desired ``c_12 = -c_21``.

        Args:
            z: ``(..., 2)`` [m] relative position.
            normalised: apply the Sec. 5 normalisation of the law (``mu``, ``eps_n``).

        Returns:
            ``(..., 2)`` [m/s] ``z'``.
        """
        z = np.asarray(z, np.float64)
        c = np.broadcast_to(self.c21, z.shape)
        rel1, des1 = -z[..., None, :], -c[..., None, :]
        rel2, des2 = z[..., None, :], c[..., None, :]
        phi1 = (rel1 - des1)[..., 0, :]
        phi2 = (rel2 - des2)[..., 0, :]
        if self.law == "vector_field":
            u1 = composite_field(phi1, rel1, des1, self.params, self.d)
            u2 = composite_field(phi2, rel2, des2, self.params, self.d)
        else:
            u1 = khatib_field(phi1, rel1, des1, self.params, self.d)
            u2 = khatib_field(phi2, rel2, des2, self.params, self.d)
        if normalised:
            u1 = normalise(u1, self.params.mu, self.params.eps_n)
            u2 = normalise(u2, self.params.mu, self.params.eps_n)
        return u1 - u2


@dataclass(frozen=True)
class Equilibrium:
    """An equilibrium of one smooth side of a :class:`PairSystem`.

    Attributes:
        z: ``(2,)`` [m] location ``(p, q)``.
        side: "inside" (``delta = 1``) or "outside" (``delta = 0``).
        eigenvalues: ``(2,)`` [1/s] of the numerical Jacobian of that side (complex).
        kind: "stable node", "stable focus", "saddle", "unstable node", ...
    """

    z: NDArray[np.float64]
    side: str
    eigenvalues: NDArray[np.complex128]
    kind: str


def jacobian(f: Field, z: ArrayLike, h: float | None = None) -> NDArray[np.float64]:
    """Central-difference Jacobian of a planar field.

    Args:
        f: field ``(2,) -> (2,)``.
        z: ``(2,)`` [m] point.
        h: [m] step; default scales with ``||z||``.

    Returns:
        ``(2, 2)`` [1/s] ``df/dz``.
    """
    z = np.asarray(z, np.float64)
    h = 1e-6 * max(1.0, float(np.linalg.norm(z))) if h is None else h
    cols = [(f(z + h * e) - f(z - h * e)) / (2.0 * h) for e in np.eye(2)]
    return np.stack(cols, axis=-1)


def classify(eigenvalues: ArrayLike) -> str:
    """Name a planar equilibrium from its eigenvalues."""
    ev = np.asarray(eigenvalues, np.complex128)
    re = ev.real
    if np.any(np.abs(ev.imag) > 1e-9 * np.max(np.abs(ev))):
        return "stable focus" if re[0] < 0 else "unstable focus"
    if re[0] * re[1] < 0:
        return "saddle"
    return "stable node" if np.all(re < 0) else "unstable node"


def find_equilibria(system: PairSystem, seeds: int = 24) -> list[Equilibrium]:
    """Equilibria of both smooth sides that lie in their own region.

    The inside field is solved from a polar grid of seeds in the disc ``tau < d^2``; the
    outside field is linear with its only zero at ``c_21`` (on the circle when
    ``d = ||c_21||``, which the paper's ``delta`` counts as outside).

    Args:
        system: the pair system.
        seeds: number of seeds per polar ring.

    Returns:
        The equilibria, the desired one first.
    """
    d = system.d
    found: list[Equilibrium] = []
    ev = np.linalg.eigvals(jacobian(system.outside, system.c21))
    found.append(Equilibrium(system.c21.copy(), "outside", ev, classify(ev)))
    roots: list[NDArray[np.float64]] = []
    for radius in (0.15, 0.35, 0.55, 0.75, 0.95):
        for ang in np.linspace(0.0, 2 * math.pi, seeds, endpoint=False):
            z0 = radius * d * np.array([math.cos(ang), math.sin(ang)])
            sol = optimize.root(
                system.inside, z0, jac=lambda z: jacobian(system.inside, z)
            )
            if not sol.success:
                continue
            z = sol.x
            if not np.all(np.isfinite(z)) or _tau(z) >= d * d * (1 - 1e-9):
                continue
            if np.linalg.norm(system.inside(z)) > 1e-8 * max(1.0, d):
                continue
            if any(np.linalg.norm(z - r) < 1e-6 * d for r in roots):
                continue
            roots.append(z)
    for z in roots:
        ev = np.linalg.eigvals(jacobian(system.inside, z))
        found.append(Equilibrium(z, "inside", ev, classify(ev)))
    return found


def paper_saddle(c21: ArrayLike, k: float, eta: float) -> NDArray[np.float64]:
    """Eq. (14): the undesired equilibrium of (12) (``epsilon = 0``, ``d = ||c_21||``).

    Args:
        c21: [m] ``(h_21, v_21)``.
        k: [1/s] attractive gain.
        eta: [1/s] repulsive gain.

    Returns:
        ``(2,)`` [m] ``(p_02, q_02)``.
    """
    h, v = np.asarray(c21, np.float64)
    den = (k + eta) ** 2 + eta**2
    return np.array(
        [
            -eta * (k * h + v * (k + 2 * eta)) / den,
            -eta * (k * v - h * (k + 2 * eta)) / den,
        ]
    )


def paper_saddle_tau(c21: ArrayLike, k: float, eta: float) -> float:
    """Eq. (15) [m^2]: ``tau_02 = ||c_21||^2 2 eta^2 / ((k + eta)^2 + eta^2)``."""
    c = np.asarray(c21, np.float64)
    return float(c @ c * 2 * eta**2 / ((k + eta) ** 2 + eta**2))


def paper_jacobian(z: ArrayLike, c21: ArrayLike, k: float, eta: float) -> NDArray:
    """Eq. (16): Jacobian of (12) with ``delta = 1`` (and ``epsilon = 0``).

    Args:
        z: ``(2,)`` [m] point ``(p, q)``.
        c21: [m] ``c_21`` (only its norm enters).
        k: [1/s] attractive gain.
        eta: [1/s] repulsive gain.

    Returns:
        ``(2, 2)`` [1/s].
    """
    p, q = np.asarray(z, np.float64)
    c2 = float(np.asarray(c21) @ np.asarray(c21))
    tau = p * p + q * q
    a1 = eta - eta * c2 / tau
    b1 = 2 * eta * c2 / tau**2 * (p - q)
    b2 = 2 * eta * c2 / tau**2 * (p + q)
    return 2 * np.array(
        [[-(k + a1) - b1 * p, a1 - b1 * q], [-a1 - b2 * p, -(k + a1) - b2 * q]]
    )


def paper_eigenvalues(z: ArrayLike, c21: ArrayLike, k: float, eta: float) -> NDArray:
    """Eq. (17): ``-2 (k + eta -+ eta sqrt(2 (||c_21||^2 / tau)^2 - 1))`` [1/s].

    Args:
        z: ``(2,)`` [m] point where (17) is evaluated (the paper uses the equilibria).
        c21: [m] ``c_21``.
        k: [1/s] attractive gain.
        eta: [1/s] repulsive gain.

    Returns:
        ``(2,)`` [1/s] ``(lambda_1, lambda_2)`` as printed (complex if the root is).
    """
    z = np.asarray(z, np.float64)
    c2 = float(np.asarray(c21) @ np.asarray(c21))
    root = np.sqrt(complex(2 * (c2 / float(z @ z)) ** 2 - 1))
    return np.array([-2 * (k + eta - eta * root), -2 * (k + eta + eta * root)])


def paper_xi(k: float, eta: float) -> float:
    """Prop. 1's ``xi = sqrt(((k + eta)^2 + eta^2)^2 / (2 eta^4) - 1)``."""
    return math.sqrt(((k + eta) ** 2 + eta**2) ** 2 / (2 * eta**4) - 1)

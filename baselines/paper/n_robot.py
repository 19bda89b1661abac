"""The n-robot vector field: when the summed attraction beats the repulsion.

The paper analyses two robots; with ``n`` robots and a formation graph robot ``i``'s
attraction sums over its ``m_i`` graph neighbours, ``k phi_i = k sum_j e_ij``, while the
repulsion from a robot ``l`` at distance ``r < d`` is one term,
``eta V(r) R (alpha_i - alpha_l)`` with ``V(r) = d^2 / r^2 - 1 + epsilon``.

``R = [[1, -1], [1, 1]]`` is ``sqrt(2)`` times a rotation by 45 degrees, so the
repulsion's component along ``alpha_i - alpha_l`` (outwards) is ``eta V(r) r``: the
same as its tangential one. Take the worst case, an attraction of size ``k A``
pointing straight at ``l`` (``A = ||phi_i||`` up to ``m_i`` times the largest edge
error ``E``). The radial speed of ``alpha_i`` away from ``l`` then has the sign of

    g(r) = eta (d^2 / r + (epsilon - 1) r) - k A.

The Sec. 5 normalisation ``mu F / sqrt(||F||^2 + eps_n)`` scales ``F`` but keeps its
direction, so it changes no sign. Hence:

* **On the circle** ``r = d``: ``eta (d^2/d + (epsilon - 1) d) = eta epsilon d``. The
  robot cannot be pushed inside ``d`` iff ``k A <= eta epsilon d``
  (:func:`holds_at_boundary`): the sliding of Prop. 2 needs the jump ``epsilon`` to
  outweigh the *summed* attraction, ``epsilon >= k A / (eta d)``
  (:func:`epsilon_needed`). With ``A = m E``: the degree at which the field's own
  attraction breaks through is ``m* = eta epsilon d / (k E)`` (:func:`critical_degree`).
* **Inside**: ``h(r) = d^2 / r + (epsilon - 1) r`` falls to its minimum
  ``2 d sqrt(epsilon - 1)`` at ``r_b = d / sqrt(epsilon - 1)`` (for ``epsilon > 2``,
  ``r_b < d``; for ``epsilon <= 2`` it falls all the way to ``d``) and grows without
  bound as ``r -> 0``. Pushed through the circle, the robot stops at the root
  ``r*`` of ``eta h(r) = k A`` below ``r_b`` (:func:`penetration_radius`): the
  deepest it goes under a constant pull. Bodies touch when ``r*`` falls below the
  front-point distance at which they can overlap.
* **Degree normalisation** (``k / m_i``, ``VectorFieldParams(degree_normalised=True)``,
  the ``vector_field_normalised`` preset) bounds the pull by ``k E`` whatever the
  degree (:func:`worst_pull`), so the boundary condition becomes
  ``k E <= eta epsilon d``: the two-robot condition, for every degree
  (:func:`critical_degree` with ``degree_normalised``).

``docs/paper_findings.md``, section 5, gives the numbers for the
standard suite; ``tests/baselines/test_n_robot.py`` checks every statement against the law
itself (:func:`baselines.vector_field.composite_field`).
"""

from __future__ import annotations

import math

__all__ = [
    "worst_pull",
    "radial_margin",
    "holds_at_boundary",
    "epsilon_needed",
    "critical_degree",
    "branch_radius",
    "penetration_radius",
]


def _check(k: float, eta: float, epsilon: float, d: float) -> None:
    for name, value, strict in (("k", k, True), ("eta", eta, True), ("d", d, True),
                                ("epsilon", epsilon, False)):  # fmt: skip
        if not (math.isfinite(value) and (value > 0 if strict else value >= 0)):
            sign = "> 0" if strict else ">= 0"
            raise ValueError(f"{name} must be finite and {sign}, got {value!r}")


def radial_margin(
    r: float, k: float, eta: float, epsilon: float, d: float, pull: float
) -> float:
    """``g(r)`` [m/s]: outward radial component of ``F_i`` under the worst-case pull.

    Args:
        r: [m] front-point distance to the other robot, ``0 < r <= d``.
        k: [1/s] attraction gain.
        eta: [1/s] repulsion gain.
        epsilon: [-] the jump of Prop. 2.
        d: [m] repulsion radius.
        pull: [m] ``A``: size of the summed attraction ``||phi_i||``, pointing at the
            other robot.

    Returns:
        ``eta (d^2 / r + (epsilon - 1) r) - k A``; positive: the robot moves away.
    """
    _check(k, eta, epsilon, d)
    if not 0.0 < r <= d:
        raise ValueError(f"r must lie in (0, d] = (0, {d}], got {r!r}")
    return eta * (d * d / r + (epsilon - 1.0) * r) - k * pull


def holds_at_boundary(k: float, eta: float, epsilon: float, d: float, pull: float) -> bool:
    """Whether the worst-case pull ``k A`` cannot push a robot inside ``d``."""
    return radial_margin(d, k, eta, epsilon, d, pull) >= 0.0


def epsilon_needed(k: float, eta: float, d: float, pull: float) -> float:
    """[-] The least ``epsilon`` for which the circle ``r = d`` holds: ``k A / (eta d)``."""
    _check(k, eta, 0.0, d)
    return k * pull / (eta * d)


def worst_pull(degree: int, edge_error: float, degree_normalised: bool = False) -> float:
    """[m] ``A``: the attraction of ``degree`` aligned edge errors ``E``, as ``k`` sees it.

    Args:
        degree: ``m_i``, the robot's graph neighbours (``>= 1``).
        edge_error: [m] ``E``, the error of each edge.
        degree_normalised: the law divides ``k`` by ``m_i``.

    Returns:
        ``m E``, or ``E`` when degree-normalised (``(k / m) m E = k E``).
    """
    if degree < 1 or edge_error < 0.0:
        raise ValueError(
            f"degree must be >= 1 and edge_error >= 0, got degree={degree!r}, "
            f"edge_error={edge_error!r}"
        )
    return float(edge_error) if degree_normalised else degree * float(edge_error)


def critical_degree(
    k: float,
    eta: float,
    epsilon: float,
    d: float,
    edge_error: float,
    degree_normalised: bool = False,
) -> float:
    """Graph degree ``m*`` above which ``m`` aligned edge errors break through ``d``.

    Args:
        k: [1/s] attraction gain.
        eta: [1/s] repulsion gain.
        epsilon: [-] the jump of Prop. 2.
        d: [m] repulsion radius.
        edge_error: [m] ``E``: the error of each edge (the pull is ``m E``).
        degree_normalised: the law divides ``k`` by the degree: the pull is ``E``
            for every degree, so the circle holds for all of them or for none.

    Returns:
        ``eta epsilon d / (k E)`` (``inf`` for ``E = 0``); degree-normalised,
        ``inf`` when ``k E <= eta epsilon d`` and ``0`` otherwise.
    """
    _check(k, eta, epsilon, d)
    if edge_error <= 0.0:
        return math.inf
    if degree_normalised:
        return math.inf if holds_at_boundary(k, eta, epsilon, d, edge_error) else 0.0
    return eta * epsilon * d / (k * edge_error)


def branch_radius(epsilon: float, d: float) -> float:
    """[m] ``r_b``: where ``h(r) = d^2/r + (epsilon - 1) r`` is least on ``(0, d]``."""
    if epsilon <= 2.0:
        return d
    return d / math.sqrt(epsilon - 1.0)


def penetration_radius(
    k: float, eta: float, epsilon: float, d: float, pull: float
) -> float:
    """[m] ``r*``: how close a constant worst-case pull brings the front points.

    Returns ``d`` when the circle holds (:func:`holds_at_boundary`); otherwise the
    root of ``eta h(r) = k A`` below :func:`branch_radius` (the stable one: there the
    outward repulsion grows as ``r`` shrinks).
    """
    if holds_at_boundary(k, eta, epsilon, d, pull):
        return d
    c = k * pull / eta  # solve d^2 / r + (epsilon - 1) r = c on (0, r_b]
    a = epsilon - 1.0
    if abs(a) < 1e-15:
        return d * d / c
    disc = c * c - 4.0 * a * d * d
    # a > 0: the smaller root; a < 0 (epsilon < 1): the positive root.
    return (c - math.sqrt(disc)) / (2.0 * a)

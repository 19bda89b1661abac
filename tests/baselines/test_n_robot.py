"""The n-robot bound of baselines.paper.n_robot, checked against the law itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.paper.n_robot import (
    branch_radius,
    critical_degree,
    epsilon_needed,
    holds_at_boundary,
    penetration_radius,
    radial_margin,
    worst_pull,
)
from baselines.vector_field import VectorFieldParams, composite_field


def _outward(r, k, eta, epsilon, d, pull, angle=0.0):
    """Outward radial component of the real composite field F_i, robot l at distance r."""
    u = np.array([math.cos(angle), math.sin(angle)])
    rel = (r * u)[None]  # alpha_l - alpha_i
    phi = pull * u  # the summed attraction pointing straight at l
    params = VectorFieldParams(k=k, eta=eta, epsilon=epsilon)
    f = composite_field(phi, rel, np.array([[d, 0.0]]), params, d)
    return float(-(f @ u))


@pytest.mark.parametrize("seed", range(5))
def test_the_radial_margin_is_the_law_s_outward_component(seed):
    rng = np.random.default_rng(seed)
    for _ in range(200):
        k, eta = rng.uniform(0.05, 2.0, 2)
        epsilon = rng.uniform(0.0, 10.0)
        d = rng.uniform(0.05, 1.0)
        r = rng.uniform(0.05, 1.0) * d
        pull = rng.uniform(0.0, 20.0) * d
        angle = rng.uniform(-math.pi, math.pi)
        law = _outward(r, k, eta, epsilon, d, pull, angle)
        bound = radial_margin(r, k, eta, epsilon, d, pull)
        assert law == pytest.approx(bound, rel=1e-9, abs=1e-12)


def test_the_boundary_condition_is_sharp():
    k, eta, epsilon, d = 0.2, 1.0, 6.0, 0.2
    pull = eta * epsilon * d / k  # exactly the breaking pull
    assert holds_at_boundary(k, eta, epsilon, d, pull * (1 - 1e-9))
    assert not holds_at_boundary(k, eta, epsilon, d, pull * (1 + 1e-9))
    assert _outward(d * (1 - 1e-12), k, eta, epsilon, d, pull * 1.01) < 0
    assert epsilon_needed(k, eta, d, pull) == pytest.approx(epsilon)


def test_critical_degree_of_the_crowd():
    # crowd30: k = 0.2, eta = 1, epsilon = 6, d = 0.2 m; an edge error of 0.2 m
    # (one spacing) from each of m neighbours breaks through for m > 30.
    assert critical_degree(0.2, 1.0, 6.0, 0.2, 0.2) == pytest.approx(30.0)
    # aligned errors of 1.5 m (the start disc): two neighbours suffice
    assert critical_degree(0.2, 1.0, 6.0, 0.2, 1.5) == pytest.approx(4.0)
    assert critical_degree(0.2, 1.0, 6.0, 0.2, 0.0) == math.inf


@pytest.mark.parametrize("epsilon", [0.0, 0.5, 1.0, 1.5, 2.0, 6.0])
def test_the_penetration_radius_is_where_the_law_stops_pushing_inwards(epsilon):
    k, eta, d = 0.2, 1.0, 0.2
    pull = 1.5 * eta * max(epsilon, 0.5) * d / k  # breaks through the circle
    r_star = penetration_radius(k, eta, epsilon, d, pull)
    assert 0.0 < r_star < branch_radius(epsilon, d) + 1e-15 <= d + 1e-15
    assert _outward(r_star, k, eta, epsilon, d, pull) == pytest.approx(0.0, abs=1e-9)
    # inwards above it (down to the circle), outwards below it
    for r in np.linspace(r_star * 1.001, d, 20):
        assert _outward(r, k, eta, epsilon, d, pull) < 0
    for r in np.linspace(r_star * 0.2, r_star * 0.999, 20):
        assert _outward(r, k, eta, epsilon, d, pull) > 0


def test_a_pull_the_circle_holds_penetrates_nothing():
    assert penetration_radius(0.2, 1.0, 6.0, 0.2, 1.0) == 0.2


def test_bad_gains_are_refused():
    with pytest.raises(ValueError, match="k must be finite"):
        radial_margin(0.1, -1.0, 1.0, 6.0, 0.2, 1.0)
    with pytest.raises(ValueError, match="r must lie"):
        radial_margin(0.3, 1.0, 1.0, 6.0, 0.2, 1.0)


def _outward_with_degree(r, k, eta, epsilon, d, degree, edge_error, normalised):
    """Outward radial component of the real field with ``degree`` graph neighbours,
    each with the edge error ``E`` along the line to robot ``l`` at distance ``r``."""
    u = np.array([1.0, 0.0])
    far = 5.0 * d * np.stack([np.zeros(degree), np.ones(degree)], axis=-1)
    rel = np.concatenate([(r * u)[None], far + np.arange(degree)[:, None] * d])
    desired = rel - edge_error * u  # every graph edge errs by E towards l
    desired[0] = (d, 0.0)
    mask = np.r_[0.0, np.ones(degree)]  # l itself is not a graph neighbour
    phi = ((rel - desired) * mask[:, None]).sum(axis=0)  # = degree E u
    params = VectorFieldParams(
        k=k, eta=eta, epsilon=epsilon, degree_normalised=normalised
    )
    f = composite_field(phi, rel, desired, params, d, neighbour_mask=mask)
    return float(-(f @ u))


@pytest.mark.parametrize("normalised", [False, True])
def test_the_degree_bound_is_the_law_s(normalised):
    rng = np.random.default_rng(11)
    for _ in range(100):
        k, eta = rng.uniform(0.05, 2.0, 2)
        epsilon, d = rng.uniform(0.0, 10.0), rng.uniform(0.05, 1.0)
        r = rng.uniform(0.05, 1.0) * d
        degree, edge_error = int(rng.integers(1, 12)), rng.uniform(0.0, 3.0) * d
        law = _outward_with_degree(r, k, eta, epsilon, d, degree, edge_error, normalised)
        pull = worst_pull(degree, edge_error, normalised)
        bound = radial_margin(r, k, eta, epsilon, d, pull)
        assert law == pytest.approx(bound, rel=1e-9, abs=1e-12)


def test_degree_normalisation_recovers_the_two_robot_condition():
    # The crowd30 gains and an edge error of 1.5 m: m* = 4 without normalisation.
    k, eta, epsilon, d, e = 0.2, 1.0, 6.0, 0.2, 1.5
    m_star = critical_degree(k, eta, epsilon, d, e)
    assert m_star == pytest.approx(4.0)
    on_circle = d * (1 - 1e-12)
    for degree in range(1, 41):
        plain = _outward_with_degree(on_circle, k, eta, epsilon, d, degree, e, False)
        normalised = _outward_with_degree(on_circle, k, eta, epsilon, d, degree, e, True)
        assert (plain > 0) == (degree < m_star)  # the sum breaks through above m*
        assert normalised > 0  # the mean holds the circle at every degree
    assert critical_degree(k, eta, epsilon, d, e, degree_normalised=True) == math.inf
    # ... as long as the two-robot condition k E <= eta epsilon d holds.
    too_far = 1.01 * eta * epsilon * d / k
    assert critical_degree(k, eta, epsilon, d, too_far, degree_normalised=True) == 0
    assert _outward_with_degree(on_circle, k, eta, epsilon, d, 3, too_far, True) < 0
    with pytest.raises(ValueError, match="degree must be >= 1"):
        worst_pull(0, 1.0)

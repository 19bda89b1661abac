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

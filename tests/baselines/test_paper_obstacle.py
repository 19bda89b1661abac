"""One robot and one static obstacle under the vector field, checked numerically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.paper.obstacle import (
    ObstacleSystem,
    inside_equilibria,
    obstacle_table,
    pseudo_equilibria,
)
from baselines.paper.two_robot import PairSystem, find_equilibria, jacobian


def test_printed_field_equals_the_implemented_law():
    s = ObstacleSystem.make((-3.0, 2.0), k=0.7, eta=1.3, epsilon=2.0, radius=1.5)
    rng = np.random.default_rng(0)
    z = rng.uniform(-6, 6, (200, 2))
    np.testing.assert_allclose(s(z), s.law_field(z), rtol=1e-12, atol=1e-12)


def test_goal_on_the_circle_is_the_pair_system_at_half_speed():
    """D = ||g||: eq. (12) with g for c21, halved; the saddle of eq. (14)."""
    s = ObstacleSystem.make((-3.0, -3.0), k=1.0, eta=1.0, epsilon=0.0)
    pair = PairSystem.vector_field((-3.0, -3.0), k=1.0, eta=1.0, epsilon=0.0)
    z = np.array([[1.0, -2.0], [0.5, 0.5], [5.0, 1.0]])
    np.testing.assert_allclose(2.0 * s(z), pair(z), rtol=1e-12)
    (saddle,) = inside_equilibria(s)
    np.testing.assert_allclose(saddle, [2.4, -1.2], atol=1e-9)
    ev = np.sort(np.linalg.eigvals(jacobian(s.inside, saddle)).real)
    # Eq. (17) halved: -(k + eta +- eta xi), xi = sqrt(((k+eta)^2+eta^2)^2/(2 eta^4) - 1).
    xi = math.sqrt((2.0**2 + 1.0) ** 2 / 2.0 - 1.0)
    np.testing.assert_allclose(ev, [-(2.0 + xi), -(2.0 - xi)], rtol=1e-6)


@pytest.mark.parametrize("ratio", [1.0, 2.0, 5.0])
def test_a_saddle_remains_without_epsilon(ratio):
    goal = ratio * 3.0 * np.array([-1.0, -1.0])
    s = ObstacleSystem.make(goal, epsilon=0.0, radius=3.0 * math.sqrt(2) - 1.0)
    closed = inside_equilibria(s)
    numeric = [e for e in find_equilibria(s) if e.side == "inside"]
    assert len(closed) == len(numeric) == 1
    np.testing.assert_allclose(closed[0], numeric[0].z, atol=1e-8)
    assert numeric[0].kind == "saddle"
    assert np.linalg.norm(s.inside(closed[0])) < 1e-9


@pytest.mark.parametrize("ratio", [1.0, 2.0, 5.0])
def test_epsilon_removes_the_saddle_but_leaves_a_pseudo_saddle(ratio):
    goal = ratio * 3.0 * np.array([-1.0, -1.0])
    s = ObstacleSystem.make(goal, epsilon=6.0, radius=3.0 * math.sqrt(2) - 1.0)
    assert inside_equilibria(s) == []
    assert [e for e in find_equilibria(s) if e.side == "inside"] == []
    pseudo = pseudo_equilibria(s)
    assert [kind for _, kind in pseudo] == ["pseudo-saddle"]
    z = pseudo[0][0]
    assert abs(np.linalg.norm(z) - s.d) < 1e-9
    # Sliding there: the attraction points in, the repulsion (V = epsilon) out.
    n = z / np.linalg.norm(z)
    assert n @ s.outside(z) < 0 < n @ s.inside(z * (1 - 1e-9))


def test_pseudo_saddle_is_J_g_on_the_circle_and_tends_to_135_degrees():
    s = ObstacleSystem.make((-3.0, -3.0), epsilon=6.0)
    (z, _), *_ = pseudo_equilibria(s)
    np.testing.assert_allclose(z, [3.0, -3.0], atol=1e-9)  # J g
    # A far goal needs a larger epsilon to keep sliding (Prop. 2: the jump must beat
    # the attraction, eta_o epsilon_o D > k ||z - g||), else the robot crosses in.
    far = ObstacleSystem.make((-150.0, -150.0), epsilon=6.0, radius=3.0, margin=1.0)
    assert pseudo_equilibria(far) == []
    far = ObstacleSystem.make((-150.0, -150.0), epsilon=80.0, radius=3.0, margin=1.0)
    (z, _), *_ = pseudo_equilibria(far)
    cos = z @ far.goal / (np.linalg.norm(z) * np.linalg.norm(far.goal))
    assert abs(math.degrees(math.acos(cos)) - 135.0) < 2.0


def test_table_rows():
    rows = obstacle_table()
    kinds = {(r["goal_over_D"], r["epsilon_o"], r["kind"]) for r in rows}
    for ratio in (1.0, 2.0, 5.0):
        assert (ratio, 0.0, "saddle") in kinds
        assert (ratio, 6.0, "pseudo-saddle") in kinds
        assert (ratio, 6.0, "saddle") not in kinds

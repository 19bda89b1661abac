"""The paper's two-robot claims, checked numerically (and where they fail, how)."""

import math

import numpy as np
import pytest
from scipy import integrate

from baselines.paper import analysis as A
from baselines.paper.filippov import (
    SwitchedSystem,
    circle_pseudo_equilibria,
    filippov_solve,
)
from baselines.paper.sampled import simulate_sampled
from baselines.paper.two_robot import (
    PairSystem,
    find_equilibria,
    jacobian,
    paper_eigenvalues,
    paper_jacobian,
    paper_saddle,
    paper_saddle_tau,
)

C = np.array([-3.0, -3.0])


def _inside(sys_):
    return [e for e in find_equilibria(sys_) if e.side == "inside"]


def test_fig2_undesired_equilibrium_is_the_saddle_at_2p4_minus_1p2():
    sys_ = PairSystem.vector_field(C, k=1.0, eta=1.0, epsilon=0.0)
    (saddle,) = _inside(sys_)
    assert np.allclose(saddle.z, [2.4, -1.2], atol=1e-9)
    assert np.allclose(paper_saddle(C, 1.0, 1.0), [2.4, -1.2])
    assert saddle.z @ saddle.z == pytest.approx(7.2) == paper_saddle_tau(C, 1.0, 1.0)
    ev = np.sort(saddle.eigenvalues.real)
    assert ev[0] < 0 < ev[1] and saddle.kind == "saddle"
    # Eqs. (16) and (17) agree with the finite-difference Jacobian.
    assert np.allclose(
        np.sort(np.linalg.eigvals(paper_jacobian(saddle.z, C, 1, 1)).real), ev
    )
    assert np.allclose(
        np.sort(paper_eigenvalues(saddle.z, C, 1, 1).real), ev, atol=1e-6
    )


@pytest.mark.parametrize(
    ("c21", "k", "eta"), [(C, 1.0, 1.0), (A.EXP_C21, 0.2, 1.0), (C, 0.5, 2.0)]
)
def test_desired_equilibrium_is_a_stable_node_on_both_sides(c21, k, eta):
    sys_ = PairSystem.vector_field(c21, k=k, eta=eta, epsilon=0.0)
    goal = find_equilibria(sys_)[0]
    assert np.allclose(goal.z, c21) and goal.kind == "stable node"
    assert np.allclose(np.sort(goal.eigenvalues.real), [-2 * k, -2 * k], rtol=1e-6)
    inner = np.sort(np.linalg.eigvals(jacobian(sys_.inside, c21)).real)
    # The paper's lambda = -2k, -2k - 4 eta belong to the delta = 1 side.
    assert np.allclose(inner, [-2 * k - 4 * eta, -2 * k], rtol=1e-6)


def test_epsilon_six_has_no_classical_undesired_equilibrium():
    sys_ = PairSystem.vector_field(C, k=1.0, eta=1.0, epsilon=6.0)
    assert _inside(sys_) == []


def test_prop2_single_equilibrium_fails_under_filippov_a_pseudo_saddle_remains():
    for k, eta, eps in (
        (1.0, 1.0, 6.0),
        (0.2, 1.0, 6.0),
        (1.0, 1.0, 1.5),
        (0.5, 2.0, 0.3),
    ):
        c = C if k == 1.0 else A.EXP_C21
        sys_ = PairSystem.vector_field(c, k=k, eta=eta, epsilon=eps)
        found = circle_pseudo_equilibria(sys_.inside, sys_.outside, sys_.d, exclude=[c])
        assert len(found) == 1
        (pe,) = found
        assert np.allclose(pe.z, A.rotate90(c), atol=1e-9 * sys_.d)
        assert pe.kind == "pseudo-saddle"
        assert pe.tangential_rate == pytest.approx(2 * k, rel=1e-6)


def test_the_saddle_moves_onto_the_circle_at_epsilon_k_over_eta():
    rows = A.saddle_migration(C, 1.0, 1.0, [0.0, 0.5, 0.9, 0.99, 1.01, 2.0])
    radii = [r["inside"][0]["radius_over_d"] for r in rows if r["inside"]]
    assert len(radii) == 4 and np.all(np.diff(radii) > 0) and radii[-1] > 0.98
    for r in rows:
        assert bool(r["inside"]) != bool(r["sliding"])  # one or the other, never both
    assert rows[-1]["sliding"][0]["kind"] == "pseudo-saddle"


@pytest.mark.parametrize("variant", ["gradient", "printed"])
def test_khatib_saddle_lies_on_the_far_ray_and_is_a_saddle(variant):
    sys_ = PairSystem.khatib(C, k=1.0, eta=1000.0, variant=variant)
    (saddle,) = _inside(sys_)
    assert saddle.kind == "saddle"
    u = -C / np.linalg.norm(C)
    assert abs(saddle.z @ np.array([-u[1], u[0]])) < 1e-9 and saddle.z @ u > 0
    assert np.allclose(A.khatib_saddle_on_ray(sys_), saddle.z, atol=1e-8)


def test_khatib_traps_on_its_stable_set_and_the_vector_field_does_not():
    start = np.array([6.0, 6.0])  # the far ray p = -lambda c21
    kh = PairSystem.khatib(C, k=1.0, eta=1000.0)
    sol = integrate.solve_ivp(
        lambda _t, z: kh(z), (0, 20), start, rtol=1e-10, atol=1e-12
    )
    (saddle,) = _inside(kh)
    assert np.linalg.norm(sol.y[:, -1] - saddle.z) < 1e-6
    vf = PairSystem.vector_field(C, k=1.0, eta=1.0, epsilon=6.0)
    sw = SwitchedSystem.circle(vf.inside, vf.outside, vf.d)
    res = filippov_solve(sw, start, 20.0)
    assert np.linalg.norm(res.x[-1] - C) < 1e-3
    assert res.min_sigma > -1e-8


def test_filippov_solutions_slide_on_the_circle_and_reach_the_goal():
    vf = PairSystem.vector_field(C, k=1.0, eta=1.0, epsilon=6.0)
    sw = SwitchedSystem.circle(vf.inside, vf.outside, vf.d)
    for start in ((8.0, 8.0), (0.0, 7.0), (-7.0, 5.0), (5.0, -7.0)):
        res = filippov_solve(sw, start, 15.0)
        assert res.events[0][2] == "slide"
        assert res.min_sigma > -1e-8 * vf.d**2
        assert np.linalg.norm(res.x[-1] - C) < 1e-3, start


def test_filippov_start_on_the_pseudo_saddle_stable_set_is_held_there():
    vf = PairSystem.vector_field(C, k=1.0, eta=1.0, epsilon=6.0)
    sw = SwitchedSystem.circle(vf.inside, vf.outside, vf.d)
    pseudo = A.rotate90(C)
    res = filippov_solve(sw, C + 1.5 * (pseudo - C), 5.0)
    assert np.linalg.norm(res.x[-1] - pseudo) < 1e-6 * vf.d


def test_smallest_epsilon_is_2k_over_eta_not_rho():
    row = A.epsilon_threshold(A.EXP_C21, 0.2, 1.0, starts=8, iterations=9)
    res = row["bisection_resolution"]
    assert row["epsilon_closed_form"] == pytest.approx(0.4)
    assert abs(row["epsilon_filippov"] - 0.4) <= 2 * res
    assert row["epsilon_sampled"] <= row["epsilon_filippov"] + res
    # The paper's rho (a speed, 4 k d here) is smaller: epsilon > rho is not sufficient.
    assert row["rho"] == pytest.approx(4 * 0.2 * np.linalg.norm(A.EXP_C21))
    assert row["rho"] < row["epsilon_filippov"] and not row["rho_condition_sufficient"]


def test_just_below_the_threshold_a_filippov_solution_crosses_in():
    vf = PairSystem.vector_field(A.EXP_C21, k=0.2, eta=1.0, epsilon=0.35)
    sw = SwitchedSystem.circle(vf.inside, vf.outside, vf.d)
    far = -A.EXP_C21
    res = filippov_solve(sw, far * 2.0, 20.0, max_switches=1)
    assert res.events[0][2] == "cross in"


def test_sampled_loop_chatters_but_stays_within_one_step_of_the_circle():
    vf = PairSystem.vector_field(A.EXP_C21, k=0.2, eta=1.0, epsilon=6.0)
    z0 = A.arrival_starts(vf, 16)
    res = simulate_sampled(vf, z0, 20.0, dt=0.01, normalised=True)
    assert res.distance.min() >= vf.d - 2 * 0.1 * 0.01 - 1e-12
    assert np.all(np.linalg.norm(res.z[-1] - A.EXP_C21, axis=-1) < 0.05 * vf.d)
    crossings = np.sum(np.diff(np.sign(res.distance - vf.d), axis=0) != 0, axis=0)
    assert crossings.max() > 100  # chattering, where Filippov's solution slides


def test_pair_poses_place_the_relative_front_point():
    p0 = np.array([0.3, -0.1])
    poses = A.pair_poses(p0, A.EXP_C21, 0.028)
    front = poses[:, :2] + 0.028 * np.stack(
        (np.cos(poses[:, 2]), np.sin(poses[:, 2])), -1
    )
    assert np.allclose(front[0] - front[1], p0)
    go = A.EXP_C21 - p0
    assert math.isclose(math.atan2(go[1], go[0]), poses[0, 2], abs_tol=1e-12)


def test_stable_manifold_of_the_eps0_saddle_leaves_the_circle():
    vf = PairSystem.vector_field(A.EXP_C21, k=0.2, eta=1.0, epsilon=0.0)
    (saddle,) = _inside(vf)
    w = A.stable_manifold_exit(vf, saddle.z)
    assert np.linalg.norm(w) == pytest.approx(vf.d, rel=1e-6)
    # Integrated forward from just off the exit, the ideal flow approaches the saddle.
    sol = integrate.solve_ivp(
        lambda _t, z: vf(z), (0, 8), w * (1 + 1e-9), rtol=1e-12, atol=1e-15
    )
    dist = np.linalg.norm(sol.y.T - saddle.z, axis=-1)
    assert dist.min() < 0.01 * vf.d

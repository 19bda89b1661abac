"""Sec. 5 of the paper in the environment: Exp. 1 and 2, traps, the epsilon = 6
bound."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formation_env
from baselines import presets
from baselines.paper.experiments import (
    chirality,
    classify_team,
    experiment_claims,
    run_experiment,
    run_team,
)

D_PAPER = 0.14 * np.sqrt(2.0)
STEP = 2 * 0.1 * 0.01  # one sample of relative front-point motion: 2 mu dt [m]


def test_exp1_converges_and_its_distance_drops_below_d():
    claims = experiment_claims(run_experiment("paper_exp1", "vector_field_eps0"))
    assert claims["final_error_m"] < 0.05 * D_PAPER
    assert claims["time_to_formation_s"] < 10.0
    assert claims["min_distance_m"] < 0.95 * D_PAPER  # "can be less than d"
    assert claims["min_distance_m"] > 0.5 * D_PAPER
    assert (
        6.5 < claims["peak_wheel_speed_rad_s"] < 7.5
    )  # the paper's ~7.4 rad/s, unsaturated


def test_exp2_converges_above_d_and_chatters():
    rec = run_experiment("paper_exp2", "vector_field")
    claims = experiment_claims(rec)
    assert claims["final_error_m"] < 0.05 * D_PAPER
    assert claims["time_to_formation_s"] < 12.0
    assert claims["min_distance_m"] >= D_PAPER - STEP - 1e-9
    exp1 = experiment_claims(run_experiment("paper_exp2", "vector_field_eps0"))
    # Sliding chatters: many sign changes of w per second, two orders above epsilon = 0.
    assert claims["w_sign_changes_per_s"] > 10.0
    assert claims["chattering"] > 50 * exp1["chattering"]


def _pair_poses(a0, p, th):
    alpha = np.stack((a0, a0 - p))
    ell = 0.028
    centre = alpha - ell * np.stack((np.cos(th), np.sin(th)), -1)
    return np.column_stack((centre, th))


pair = st.tuples(
    st.floats(0.0, 2 * np.pi),  # direction of p = alpha_0 - alpha_1
    st.floats(1.05, 4.0),  # |p| / d
    st.floats(-np.pi, np.pi),
    st.floats(-np.pi, np.pi),
)


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(st.lists(pair, min_size=8, max_size=8))
def test_epsilon_six_keeps_front_points_within_one_step_of_d(starts):
    n = len(starts)
    poses = []
    for ang, r, th0, th1 in starts:
        p = r * D_PAPER * np.array([np.cos(ang), np.sin(ang)])
        poses.append(_pair_poses(np.zeros(2), p, np.array([th0, th1])))
    env = formation_env.vector_env(
        n, scenario="paper_exp2", autoreset=False, max_cycles=1000
    )
    ctrl = presets.vector_field(env)
    obs, info = env.reset(options={"initial_state": np.array(poses)})
    worst = info["min_distance"].min()
    for _ in range(1000):
        obs, _, _, _, info = env.step(ctrl.act_batch(obs))
        worst = min(worst, info["min_distance"].min())
    assert worst >= D_PAPER - STEP - 1e-9


def _episodes(name, scenario, seeds):
    env = formation_env.vector_env(len(seeds), scenario=scenario, autoreset=False)
    ctrl = getattr(presets, name)(env)
    obs, _ = env.reset(seed=list(seeds))
    for _ in range(env.max_cycles):
        obs, _, _, _, info = env.step(ctrl.act_batch(obs))
        if env.done.all():
            return info["formation_episode"]
    raise AssertionError("episodes did not end")


def test_khatib_is_trapped_on_its_saddle_and_the_vector_field_is_not():
    kh = _episodes("khatib", "saddle_trap", range(4))
    assert kh["trapped"].all() and not kh["success"].any()
    vf = _episodes("vector_field", "saddle_trap", range(4))
    assert vf["success"].all() and not vf["violation"].any()


@pytest.mark.parametrize("name", ["vector_field", "vector_field_eps0", "khatib", "cbf"])
def test_pseudo_saddle_start_delays_only_the_discontinuous_field(name):
    # Started on the stable set of the sliding pseudo-saddle J c21 of epsilon = 6.
    env = formation_env.vector_env(1, scenario="pseudo_saddle", autoreset=False)
    ctrl = getattr(presets, name)(env)
    obs, _ = env.reset(seed=0)
    for _ in range(env.max_cycles):
        obs, _, _, _, info = env.step(ctrl.act_batch(obs))
        if env.done.all():
            break
    ep = info["formation_episode"]
    assert ep["success"][0]
    if name == "vector_field":
        assert ep["time_to_formation_s"][0] > 10.0
    else:
        assert ep["time_to_formation_s"][0] < 8.0


def test_triangle_failures_of_the_vector_field_are_mirror_images():
    rec = run_team("triangle", "vector_field", 16, seed=0)
    out = classify_team(rec)
    assert 0.2 < out["success_rate"] < 0.9
    assert out["failures"]["mirror"] == round((1 - out["success_rate"]) * 16)
    # The mirrored triangle holds its sides at d and turns counter-clockwise.
    assert out["mirror_side_ratio_median"] == pytest.approx(1.0, abs=0.05)
    assert out["mirror_rotation_rate_rad_s_median"] > 0.05
    assert out["mirror_rotation_ccw_fraction"] == 1.0
    assert out["violation_rate"] == 0.0
    ok = rec.episode["success"].astype(bool)
    assert np.all(chirality(rec.front[-1][ok]) == chirality(rec.offsets))


def test_loose_triangle_is_solved_from_every_start():
    out = classify_team(run_team("triangle_loose", "vector_field", 16, seed=0))
    assert out["success_rate"] == 1.0 and out["violation_rate"] == 0.0

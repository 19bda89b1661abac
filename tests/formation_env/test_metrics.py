import numpy as np
import pytest

import formation_env
from formation_env.kinematics import front_point


def _place(env, alpha, theta=None):
    """Poses whose front points are ``alpha``."""
    alpha = np.asarray(alpha, float)
    theta = np.zeros(len(alpha)) if theta is None else np.asarray(theta, float)
    ell = env.task.ell
    poses = np.column_stack(
        (alpha[:, 0] - ell * np.cos(theta), alpha[:, 1] - ell * np.sin(theta), theta)
    )
    return env.reset(options={"initial_state": poses})


def test_formation_error_is_zero_at_the_target_anywhere():
    env = formation_env.parallel_env(scenario="triangle")
    target = env.task.formation.offsets + [1.0, -2.0]
    _, infos = _place(env, target, theta=[0.3, 2.0, -1.0])
    assert infos["robot_0"]["formation_error"] == pytest.approx(0.0, abs=1e-12)
    assert infos["robot_0"]["min_distance_ratio"] == pytest.approx(1.0)


def test_formation_error_is_the_worst_edge():
    env = formation_env.parallel_env(scenario="pair")
    offsets = env.task.formation.offsets
    _, infos = _place(env, offsets + [[0.0, 0.0], [0.03, 0.04]])
    assert infos["robot_0"]["formation_error"] == pytest.approx(0.05)


def test_min_distance_violation_and_collision():
    env = formation_env.parallel_env(scenario="pair")
    d = env.task.d
    _, infos = _place(env, [[0, 0], [0.97 * d, 0]])
    assert infos["robot_0"]["violation"] and not infos["robot_0"]["collision"]
    _, infos = _place(env, [[0, 0], [0.99 * d, 0]])
    assert not infos["robot_0"]["violation"]
    # Front points 0.1 m apart facing each other: centres 0.156 m apart, no collision,
    # however deep the violation of d.
    _, infos = _place(env, [[0, 0], [0.1, 0]], theta=[0.0, np.pi])
    assert infos["robot_0"]["violation"] and not infos["robot_0"]["collision"]
    # Facing away, 0.14 m: centres 0.084 m apart, just clear of the 0.075 m bodies;
    # driving both backwards at 0.1 m/s closes the 0.009 m gap within ten steps.
    _, infos = _place(env, [[0, 0], [0.14, 0]], theta=[np.pi, 0.0])
    assert not infos["robot_0"]["collision"]
    for _ in range(10):
        *_, infos = env.step({"robot_0": [1.0, 0.0], "robot_1": [-1.0, 0.0]})
        if not env.agents:
            break
    assert infos["robot_0"]["collision"] and infos["robot_1"]["agent_collision"]


def test_collision_terminates_by_default_and_not_when_disabled():
    for flag in (True, False):
        env = formation_env.parallel_env(scenario="pair", terminate_on_collision=flag)
        _place(env, [[0, 0], [0.18, 0]], theta=[np.pi, 0.0])
        # Drive the robots backwards into each other.
        for _ in range(200):
            _, _, term, _, infos = env.step(
                {"robot_0": [1.0, 0.0], "robot_1": [-1.0, 0.0]}
            )
            if infos["robot_0"]["collision"]:
                break
        assert infos["robot_0"]["collision"]
        assert term["robot_0"] is flag
        if flag:
            ep = formation_env.episode_from_info(infos["robot_0"])
            assert infos["robot_0"]["formation_episode_collision"] is True
            assert ep["collision"] and not ep["success"]


def test_episode_metrics_of_a_straight_drive():
    # Two point robots, one drives 0.1 m/s for 100 steps: effort, path and chattering
    # have closed forms.
    env = formation_env.parallel_env(
        scenario="pair", dynamics="point", max_cycles=100, reward_formation=0.0
    )
    env.reset(options={"initial_state": [[0.0, 0.0], [1.0, 0.0]]})
    for _ in range(100):
        *_, infos = env.step({"robot_0": [1.0, 0.0], "robot_1": [0.0, 0.0]})
    ep = formation_env.episode_from_info(infos["robot_0"])
    assert ep["length"] == 100 and ep["duration_s"] == pytest.approx(1.0)
    assert ep["control_effort"] == pytest.approx(0.01 * 1.0 / 2)  # ||u||^2 T / n robots
    assert ep["path_length_m"] == pytest.approx(0.1 / 2)
    assert ep["chattering"] == pytest.approx(0.0)
    assert not ep["success"] and not ep["trapped"]


def test_trapped_and_time_to_formation():
    env = formation_env.parallel_env(scenario="pair", dynamics="point", max_cycles=50)
    env.reset(options={"initial_state": [[0.0, 0.0], [0.5, 0.0]]})
    for _ in range(50):
        *_, infos = env.step({"robot_0": [0.0, 0.0], "robot_1": [0.0, 0.0]})
    ep = formation_env.episode_from_info(infos["robot_0"])
    # A time that does not exist is inf (NaN would fail PettingZoo's seed test).
    assert ep["trapped"] and not ep["success"] and ep["time_to_formation_s"] == np.inf
    env.reset(options={"initial_state": [[0.0, 0.0], [0.2145, 0.0]]})
    # 0.0145 m too far; robot 1 closes 0.001 m per step and is within 0.01 m (0.05 d)
    # from step 5 on.
    for _ in range(50):
        *_, infos = env.step(
            {"robot_0": [0.0, 0.0], "robot_1": [-1.0, 0.0]}
            if env.core.t[0] < 5
            else {"robot_0": [0.0, 0.0], "robot_1": [0.0, 0.0]}
        )
    ep = formation_env.episode_from_info(infos["robot_0"])
    assert ep["success"] and ep["time_to_formation_s"] == pytest.approx(0.05)
    assert ep["trapped"] is False


def test_infos_match_a_direct_computation():
    env = formation_env.parallel_env(scenario="square")
    env.reset(seed=0)
    for _ in range(20):
        *_, infos = env.step({a: np.array([0.5, 0.2]) for a in env.agents})
    poses = env.state().reshape(4, 3)
    alpha = front_point(poses, env.task.ell)
    gaps = np.linalg.norm(alpha[:, None] - alpha[None], axis=-1)
    np.fill_diagonal(gaps, np.inf)
    c = env.task.formation.desired_relative()
    ii, jj = env.task.formation.edges
    error = np.linalg.norm((alpha[jj] - alpha[ii]) - c[ii, jj], axis=-1).max()
    assert infos["robot_2"]["min_distance"] == pytest.approx(gaps.min())
    assert infos["robot_2"]["formation_error"] == pytest.approx(error)


def test_rewards_penalise_entering_d_and_reward_progress():
    env = formation_env.parallel_env(
        scenario="pair", dynamics="point", reward_control=0.0, reward_formation=0.0
    )
    env.reset(options={"initial_state": [[0.0, 0.0], [0.5, 0.0]]})
    _, rew, *_ = env.step({"robot_0": [0.0, 0.0], "robot_1": [-1.0, 0.0]})
    assert rew["robot_1"] > 0  # closer to its slot
    env.reset(options={"initial_state": [[0.0, 0.0], [0.19, 0.0]]})
    _, rew, *_ = env.step({"robot_0": [0.0, 0.0], "robot_1": [0.0, 0.0]})
    assert rew["robot_0"] == pytest.approx(-(1 - 0.19 / 0.2))

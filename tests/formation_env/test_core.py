"""The compiled core's seams: dynamics models, the metric registry, task hooks,
reset masks, threads, and the applied commands."""

import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import formation_env
from formation_env.core import FormationCore
from formation_env.dynamics import Dynamics, dynamics_models, get_dynamics
from formation_env.hooks import TaskHooks
from formation_env.metrics import (
    Metric,
    episode_metrics,
    register_metric,
    unregister_metric,
)
from formation_env.scenarios import SCENARIOS, Scenario, register_scenario


def test_registry_names_the_built_in_models():
    names = dynamics_models()
    assert {"unicycle", "point", "unicycle_accel"} <= set(names)
    assert formation_env.dynamics_models() == names
    for name in names:
        assert isinstance(get_dynamics(name), Dynamics)


def test_unknown_dynamics_is_refused_with_the_names():
    with pytest.raises(ValueError, match="unicycle_accel"):
        formation_env.parallel_env(dynamics="hovercraft")


@pytest.mark.parametrize("dynamics", ["unicycle", "point", "unicycle_accel"])
def test_every_dynamics_model_passes_the_pettingzoo_checks(dynamics):
    kwargs = dict(scenario="triangle", dynamics=dynamics, max_cycles=40)
    parallel_api_test(formation_env.parallel_env(**kwargs), num_cycles=60)
    parallel_seed_test(lambda: formation_env.parallel_env(**kwargs))


def _one_robot_step(dynamics, action, pose, **kwargs):
    """Step a two-robot env once with robot_0's action; return its new pose."""
    env = formation_env.vector_env(
        1, n_agents=2, dynamics=dynamics, autoreset=False, **kwargs
    )
    start = np.array([pose, [5.0, 5.0, 0.0]])
    if get_dynamics(dynamics).point:
        start = start[:, :2]
    env.reset(seed=0, options={"initial_state": start})
    actions = np.zeros((1, 2, 2))
    actions[0, 0] = action
    env.step(actions)
    return env, env.poses[0, 0].copy()


def test_point_integrator_is_exact_for_constant_velocity():
    _, pose = _one_robot_step("point", [0.5, -1.0], [0.1, 0.2, 0.0])
    u_max, dt = 0.1, 0.01
    assert pose[:2] == pytest.approx(
        [0.1 + 0.5 * u_max * dt, 0.2 - u_max * dt], abs=1e-15
    )


def test_unicycle_exact_arc_closed_form():
    # Unicycle actions: v = a0 v_max, omega = a1 omega_max held over dt.
    env, pose = _one_robot_step(
        "unicycle", [0.5, 0.4], [0.1, -0.2, 0.3], action_type="unicycle"
    )
    # |a0| + |a1| <= 1 keeps both wheels within their limit (no saturation).
    v, omega = 0.5 * env.task.v_max, 0.4 * env.task.omega_max
    dt, th = env.task.dt, 0.3
    x = 0.1 + v / omega * (math.sin(th + omega * dt) - math.sin(th))
    y = -0.2 - v / omega * (math.cos(th + omega * dt) - math.cos(th))
    assert pose == pytest.approx([x, y, th + omega * dt], abs=1e-14)
    cos, sin = env._rs[0, 0, 0], env._rs[0, 0, 1]
    assert (cos, sin) == pytest.approx(
        (math.cos(pose[2]), math.sin(pose[2])), abs=1e-15
    )


def test_unicycle_accel_ramps_wheels_at_the_limit_then_matches_unicycle():
    # From rest, each wheel may change by at most wheel_accel_max dt per step.
    accel = 50.0
    env, _ = _one_robot_step(
        "unicycle_accel", [1.0, 0.0], [0.0, 0.0, 0.0],
        action_type="unicycle", wheel_accel_max=accel,
    )  # fmt: skip
    wheels = env.applied["wheels"][0, 0]
    assert wheels == pytest.approx([accel * env.task.dt] * 2)
    assert env.extra[0, 0] == pytest.approx(wheels)
    v = env.task.wheel_radius * wheels[0]
    assert env.poses[0, 0] == pytest.approx([v * env.task.dt, 0.0, 0.0], abs=1e-15)
    # Without a limit it is the unicycle model, to the bit.
    a, pose_a = _one_robot_step(
        "unicycle_accel", [0.3, -0.7], [0.1, 0.2, 1.0],
        action_type="unicycle", wheel_accel_max=float("inf"),
    )  # fmt: skip
    _, pose_u = _one_robot_step(
        "unicycle", [0.3, -0.7], [0.1, 0.2, 1.0], action_type="unicycle"
    )
    assert np.array_equal(pose_a, pose_u)


def test_applied_commands_are_reported():
    env, _ = _one_robot_step("unicycle", [0.4, 0.0], [0.0, 0.0, 0.0])
    applied = env.applied
    # A front-point action along the heading is a pure forward speed.
    assert applied["u"][0, 0] == pytest.approx([0.04, 0.0])
    assert applied["v_omega"][0, 0] == pytest.approx([0.04, 0.0])
    r = env.task.wheel_radius
    assert applied["wheels"][0, 0] == pytest.approx([0.04 / r, 0.04 / r])


def test_reset_mask_resets_only_the_masked_environments():
    env = formation_env.vector_env(3, scenario="triangle")
    env.reset(seed=10)
    for _ in range(5):
        env.step(np.full((3, 3, 2), 0.3))
    before = env.poses.copy(), env.t.copy(), env.observations
    mask = np.array([False, True, False])
    obs, _ = env.reset(seed=20, options={"reset_mask": mask})
    assert np.array_equal(env.poses[[0, 2]], before[0][[0, 2]])
    assert env.t.tolist() == [5, 0, 5]
    assert np.array_equal(obs[[0, 2]], before[2][[0, 2]])
    # The masked environment starts as a fresh env seeded 20 + 1.
    single = formation_env.vector_env(1, scenario="triangle")
    first, _ = single.reset(seed=21)
    assert np.array_equal(env.poses[1], single.poses[0])
    assert np.array_equal(obs[1], first[0])


def test_reset_mask_of_the_wrong_shape_changes_nothing():
    env = formation_env.vector_env(2, scenario="pair")
    env.reset(seed=0)
    poses = env.poses.copy()
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(seed=3, options={"reset_mask": [True]})
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(2, bool)})
    assert np.array_equal(env.poses, poses)


def test_a_registered_metric_appears_in_infos_and_episodes():
    metric = Metric(
        "peak_speed_command",
        "largest commanded front-point speed",
        "m/s",
        aggregate="max",
        accumulate="max",
        step=lambda view: np.linalg.norm(view.commands, axis=-1).max(axis=1),
    )
    register_metric(metric)
    try:
        assert metric in episode_metrics()
        env = formation_env.vector_env(2, scenario="pair", max_cycles=4)
        _, infos = env.reset(seed=0)
        assert "peak_speed_command" in infos
        for k in range(4):
            _, _, _, _, infos = env.step(np.full((2, 2, 2), 0.1 * (k + 1)))
        expected = np.hypot(0.4, 0.4) * env.task.u_max
        assert infos["formation_episode"]["peak_speed_command"] == pytest.approx(
            [expected] * 2
        )
        # The PettingZoo shell's flat infos carry it too, from reset on.
        pz = formation_env.parallel_env(scenario="pair", max_cycles=2)
        _, pz_infos = pz.reset(seed=0)
        assert pz_infos["robot_0"]["formation_episode_peak_speed_command"] == 0.0
        for _ in range(2):
            *_, pz_infos = pz.step({a: np.full(2, 0.5) for a in pz.agents})
        info = pz_infos["robot_1"]
        assert info["peak_speed_command"] == pytest.approx(np.hypot(0.5, 0.5) * 0.1)
        assert info["formation_episode_peak_speed_command"] == pytest.approx(
            np.hypot(0.5, 0.5) * 0.1
        )
    finally:
        unregister_metric("peak_speed_command")
    assert "peak_speed_command" not in {m.name for m in episode_metrics()}


class _GoalHooks(TaskHooks):
    """Adds a `centroid` observation field and a reward for being near the origin."""

    def observation_fields(self, task):
        return {"centroid": (2,)}

    def observe(self, view, fields):
        centroid = view.front_points.mean(axis=1)
        fields["centroid"][view.active] = centroid[view.active, None, :]

    def rewards(self, view, rewards):
        rewards[view.active] -= np.linalg.norm(view.front_points, axis=-1)[view.active]

    def start(self, rng, task, spawn_radius):
        return np.array([[0.3, 0.0, 0.0], [-0.3, 0.0, np.pi]])


def test_task_hooks_change_start_observation_and_rewards():
    base = SCENARIOS["pair"]
    name = "pair_with_goal_hooks"
    register_scenario(
        Scenario(**{**base.__dict__, "name": name, "hooks": _GoalHooks()})
    )
    try:
        env = formation_env.vector_env(2, scenario=name)
        obs, _ = env.reset(seed=0)
        layout = env.layout
        assert "centroid" in layout.fields
        assert env.poses[0, 0, :2] == pytest.approx([0.3, 0.0])
        alpha = env.front_points[0]
        assert layout.get(obs, "centroid")[0, 0] == pytest.approx(alpha.mean(axis=0))
        plain = formation_env.vector_env(2, scenario="pair")
        plain.reset(seed=0, options={"initial_state": env.poses[0]})
        a = np.full((2, 2, 2), 0.2)
        _, r_hook, *_ = env.step(a)
        _, r_plain, *_ = plain.step(a)
        penalty = np.linalg.norm(env.front_points, axis=-1)
        assert r_hook == pytest.approx(r_plain - penalty)
    finally:
        SCENARIOS.pop(name, None)


def test_core_results_do_not_depend_on_the_batch_position_or_threads():
    actions = np.random.default_rng(1).uniform(-1, 1, (20, 6, 5, 2))
    batch = FormationCore(6, n_agents=5, num_threads=2, max_cycles=8)
    batch.reset(seed=3)
    lone = FormationCore(1, n_agents=5, max_cycles=8)
    lone.reset(seed=3 + 4)
    for a in actions:
        ob, rb, *_ = batch.step(a)
        ol, rl, *_ = lone.step(a[4:5])
        assert np.array_equal(ob[4], ol[0]) and np.array_equal(rb[4], rl[0])


def test_num_threads_is_validated():
    with pytest.raises(ValueError, match="num_threads"):
        FormationCore(2, num_threads=0)


def test_returned_arrays_stay_the_callers_while_held():
    # Output memory is reused only once nothing holds the arrays of two steps ago.
    env = FormationCore(3, scenario="triangle")
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (12, 3, 3, 2))
    obs, rewards, _, _, infos = env.step(actions[0])
    row = obs[1]  # a view keeps the whole array alive
    kept = (obs.copy(), rewards.copy(), infos["min_distance"].copy())
    del obs
    for a in actions[1:]:
        env.step(a)
    assert np.array_equal(row, kept[0][1])
    assert np.array_equal(rewards, kept[1])
    assert np.array_equal(infos["min_distance"], kept[2])
    # Released arrays are reused (every other step), with the same results.
    fresh = FormationCore(3, scenario="triangle")
    fresh.reset(seed=0)
    held = []
    again = FormationCore(3, scenario="triangle")
    again.reset(seed=0)
    for a in actions:
        held.append(fresh.step(a))  # never released: always fresh memory
        out = again.step(a)
        assert np.array_equal(out[0], held[-1][0])
        assert np.array_equal(out[1], held[-1][1])
        del out


def test_batches_stepped_from_two_python_threads_agree_with_one():
    # Only one thread at a time may run a prange kernel; the other takes the
    # serial kernel, which gives the same bits.
    import threading

    actions = np.random.default_rng(4).uniform(-1, 1, (30, 16, 3, 2))

    def run(out):
        env = FormationCore(16, scenario="triangle", max_cycles=20)
        env.reset(seed=1)
        for a in actions:
            out.append(env.step(a)[0].copy())

    alone: list = []
    run(alone)
    results: list[list] = [[], []]
    threads = [threading.Thread(target=run, args=(r,)) for r in results]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for got in results:
        assert len(got) == len(alone)
        assert all(np.array_equal(a, b) for a, b in zip(alone, got, strict=True))

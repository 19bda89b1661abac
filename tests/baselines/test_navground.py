"""navground's behaviours as controllers (baselines.navground), against real navground."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import formation_env
from formation_env.bench import cli
from formation_env.policy import load_controller
from formation_env.rollout import rollout

pytest.importorskip("navground.core")

from baselines.navground import (  # noqa: E402
    BEHAVIORS,
    NavgroundController,
    NavgroundMissing,
    NavgroundParams,
)

NAMES = sorted(BEHAVIORS)


def _episodes(name: str, scenario: str, seeds: int, **env_kwargs) -> list:
    env = formation_env.vector_env(
        seeds, autoreset=False, scenario=scenario, **env_kwargs
    )
    return rollout(load_controller(name, env), env, seed=0)


@pytest.mark.parametrize("name", NAMES)
def test_pair_forms_without_collision(name):
    # What the behaviours achieve on two robots: no body contact, and the formation
    # is reached (ORCA and HRVO slide along d and may dip below it: no claim there).
    for episode in _episodes(name, "pair", 3):
        assert not episode.metrics["collision"], episode.seed
        assert episode.metrics["success"], episode.seed


@pytest.mark.parametrize("name", NAMES)
def test_triangle_without_collision(name):
    # The tight triangle (side d): no body contact on any seed; the discs of radius
    # d / 2 keep the front points well apart even where d itself is not kept.
    for episode in _episodes(name, "triangle", 2):
        assert not episode.metrics["collision"], episode.seed
        assert episode.metrics["min_distance_ratio"] > 0.5, episode.seed


def _actions(controller, env, steps: int) -> np.ndarray:
    obs, _ = env.reset(seed=7)
    out = []
    for _ in range(steps):
        action = controller.act_batch(obs)
        out.append(action)
        obs, *_ = env.step(action)
    return np.stack(out)


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_actions(name):
    env = formation_env.vector_env(2, autoreset=False, scenario="triangle")
    controller = load_controller(name, env)
    first = _actions(controller, env, 60)
    controller.reset(seed=7)
    again = _actions(controller, env, 60)
    fresh = _actions(load_controller(name, env), env, 60)
    assert np.array_equal(first, again)
    assert np.array_equal(first, fresh)
    assert np.abs(first).max() > 0.1  # the robots do move


def _corridor_observation(env, disc: bool) -> tuple[np.ndarray, np.ndarray]:
    """A real corridor observation with one disc right ahead of robot 0 (or none)."""
    layout = env.task.layout
    obs, _ = env.reset(seed=0)
    obs = np.array(obs, dtype=np.float64)
    error = layout.get(obs, "formation_error")[0, 0]
    ahead = error / np.linalg.norm(error)
    discs = layout.get(obs, "obstacles")  # a view: edits land in obs
    mask = layout.get(obs, "obstacle_mask")
    mask[0] = 0.0
    discs[0] = 0.0
    if disc:
        radius = 0.05
        discs[0, 0] = [*(ahead * (radius + 0.5 * env.task.d + 0.01)), radius]
        mask[0, 0] = 1.0
    return obs.astype(np.float32), ahead


@pytest.mark.parametrize("name", NAMES)
def test_corridor_disc_ahead_is_avoided(name):
    env = formation_env.vector_env(1, autoreset=False, scenario="corridor")
    u_max = env.task.u_max
    free_obs, ahead = _corridor_observation(env, disc=False)
    blocked_obs, _ = _corridor_observation(env, disc=True)
    controller = load_controller(name, env)
    free = controller.act_batch(free_obs)[0, 0] * u_max
    controller.reset()
    blocked = controller.act_batch(blocked_obs)[0, 0] * u_max
    # Without the disc the robot heads for its slot; with it, it stops closing in.
    assert free @ ahead > 0.5 * np.linalg.norm(free)
    assert blocked @ ahead < 0.5 * (free @ ahead)


def test_orca_through_the_corridor():
    (episode,) = _episodes("orca", "corridor", 1)
    assert not episode.metrics["collision"]
    assert not episode.metrics["obstacle_collision"]
    assert episode.metrics["success"]


def test_non_finite_navground_commands_stop_the_robot():
    # HRVO with inflated discs returns NaN on this start (triangle, seed 4); the robot
    # stops for that step instead of sending NaN to the env, which would refuse it.
    env = formation_env.vector_env(1, autoreset=False, scenario="triangle")
    controller = load_controller("hrvo", env, safety_margin=0.02)
    (episode,) = rollout(controller, env, seed=4)
    assert episode.metrics["length"] == env.task.max_cycles
    assert not episode.metrics["collision"]


def test_unicycle_actions_map_v_and_omega():
    env = formation_env.vector_env(
        1, autoreset=False, scenario="pair", action_type="unicycle"
    )
    controller = load_controller("orca", env)
    obs, _ = env.reset(seed=3)
    action = controller.act_batch(obs)[0]
    u = controller._last_u[0]
    heading = env.task.layout.get(obs, "heading")[0]
    task = env.task
    v, omega = action[:, 0] * task.v_max, action[:, 1] * task.omega_max
    # A(th) [v, omega] is the front-point velocity navground commanded, eq. (21).
    back = np.stack(
        (
            heading[:, 0] * v - task.ell * heading[:, 1] * omega,
            heading[:, 1] * v + task.ell * heading[:, 0] * omega,
        ),
        axis=-1,
    )
    np.testing.assert_allclose(back, u, atol=1e-6)


@pytest.mark.parametrize(
    ("params", "needle"),
    [
        ({"k": -1.0}, "k must be"),
        ({"mu": 0.0}, "mu must be"),
        ({"horizon": float("nan")}, "horizon must be"),
        ({"safety_margin": -0.1}, "safety_margin must be"),
        ({"d": 0.0}, "d must be"),
        ({"neighbour_velocity": "exact"}, "neighbour_velocity must be one of"),
        ({"properties": [1]}, "properties must be a dict"),
    ],
)
def test_bad_params_are_refused(params, needle):
    with pytest.raises(ValueError, match=needle):
        NavgroundParams(**params)


def test_bad_navground_properties_are_refused():
    env = formation_env.parallel_env(scenario="pair")
    with pytest.raises(ValueError, match="no property 'nonsense'.*time_horizon"):
        load_controller("orca", env, nonsense=1.0)
    with pytest.raises(ValueError, match="time_horizon must be a finite float"):
        load_controller("orca", env, time_horizon="long")
    with pytest.raises(ValueError, match="max_neighbors must be a finite int"):
        load_controller("hrvo", env, max_neighbors=2.5)
    with pytest.raises(ValueError, match="unknown navground behaviour 'RVO'"):
        NavgroundController(env, "RVO")
    with pytest.raises(ValueError, match="k must be"):
        load_controller("social_force", env, k=-0.2)


def test_overrides_reach_navground():
    env = formation_env.parallel_env(scenario="pair")
    controller = load_controller("orca", env, time_horizon=2.5, safety_margin=0.01)
    assert controller.params["properties"] == {"time_horizon": 2.5}
    agent, _ = controller._make_agent()
    assert agent.get("time_horizon") == pytest.approx(2.5)
    assert agent.safety_margin == pytest.approx(0.01)
    assert agent.radius == pytest.approx(0.5 * env.task.d)


def test_import_baselines_does_not_import_navground():
    code = (
        "import sys, baselines, baselines.navground; "
        "assert 'navground' not in sys.modules, 'navground imported eagerly'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _hide_navground(monkeypatch):
    for module in [m for m in sys.modules if m.split(".")[0] == "navground"]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setitem(sys.modules, "navground", None)


def test_missing_navground_names_the_extra(monkeypatch):
    _hide_navground(monkeypatch)
    env = formation_env.parallel_env(scenario="pair")
    with pytest.raises(NavgroundMissing, match=r"formation-env\[navground\]"):
        load_controller("orca", env)


def _bench(tmp_path, status: int = 0) -> dict:
    out = tmp_path / "bench"
    args = ["--controllers", "orca", "--scenarios", "pair", "--episodes", "2"]
    args += ["--out", str(out), "--workers", "1", "--no-plots", "--no-progress"]
    assert cli.main(args) == status
    (row,) = json.loads((out / "summary.json").read_text())["rows"]
    return row


def test_benchmark_runs_a_row(tmp_path):
    row = _bench(tmp_path)
    assert row["status"] == "ok"
    assert row["episodes"] == 2
    assert row["collision_rate"] == 0.0
    assert row["params"]["behavior"] == "ORCA"


def test_benchmark_reports_missing_navground_unavailable(tmp_path, monkeypatch):
    _hide_navground(monkeypatch)
    # The row is reported, not a crash; with no other controller nothing ran (exit status 1).
    row = _bench(tmp_path, status=1)
    assert row["status"] == "unavailable"
    assert "formation-env[navground]" in row["error"]


def test_the_behaviours_are_opt_in_rows_of_the_benchmark():
    from formation_env.bench.benchmark import default_controllers

    defaults = default_controllers()
    assert "vector_field" in defaults
    assert not {"orca", "hrvo", "social_force"} & set(defaults)

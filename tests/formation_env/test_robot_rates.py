"""Per-robot safety rates (GCBF+'s safe, finish and success rates) in the registry."""

from __future__ import annotations

import json

import numpy as np
import pytest

import formation_env
from formation_env.metrics import VIOLATION_RATIO, get_metric


def _run(env, actions, steps):
    for _ in range(steps):
        *_, infos = env.step(actions)
        if "_formation_episode" in infos and infos["_formation_episode"].any():
            return infos["formation_episode"]
    raise AssertionError("no episode ended")


def test_the_rates_are_registered_means():
    for name in ("safe_rate", "finish_rate", "robot_success_rate"):
        metric = get_metric(name)
        assert metric.aggregate == "mean" and metric.row_key == name


def test_one_close_pair_of_three_makes_two_robots_unsafe():
    env = formation_env.vector_env(1, n_agents=3, max_cycles=5, terminate_on_collision=False)
    d = env.task.d
    gap = 0.9 * d  # closer than 0.98 d, bodies apart
    start = [[0.0, 0.0, 0.0], [gap, 0.0, 0.0], [0.0, 5.0 * d, 0.0]]
    env.reset(options={"initial_state": start})
    episode = _run(env, np.zeros((1, 3, 2)), 5)
    assert gap < VIOLATION_RATIO * d
    assert episode["safe_rate"][0] == pytest.approx(1.0 / 3.0)
    assert episode["robot_success_rate"][0] <= episode["safe_rate"][0]


def test_a_team_at_its_slots_and_apart_is_safe_and_finished():
    env = formation_env.vector_env(1, scenario="triangle_loose", max_cycles=3)
    offsets = env.task.formation.offsets
    ell = env.task.ell
    start = np.zeros((3, 3))
    start[:, :2] = offsets - [ell, 0.0]  # heading 0: the front points sit on the slots
    env.reset(options={"initial_state": start})
    episode = _run(env, np.zeros((1, 3, 2)), 3)
    assert episode["success"][0]
    assert episode["safe_rate"][0] == 1.0
    assert episode["finish_rate"][0] == 1.0
    assert episode["robot_success_rate"][0] == 1.0


def test_rates_agree_with_the_team_metrics_on_random_episodes():
    env = formation_env.vector_env(8, scenario="crowd10", max_cycles=60)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    done = np.zeros(8, dtype=bool)
    while not done.all():
        *_, infos = env.step(rng.uniform(-1, 1, (8, 10, 2)))
        if "_formation_episode" in infos:
            mask = infos["_formation_episode"] & ~done
            ep = infos["formation_episode"]
            for b in np.flatnonzero(mask):
                assert 0.0 <= ep["robot_success_rate"][b] <= min(ep["safe_rate"][b], ep["finish_rate"][b])
                if not ep["violation"][b] and not ep["collision"][b]:
                    assert ep["safe_rate"][b] == 1.0
                if ep["success"][b]:
                    assert ep["finish_rate"][b] == 1.0
            done |= mask


def test_rates_reach_the_parallel_env_and_a_benchmark_row(tmp_path):
    pytest.importorskip("baselines")
    from formation_env.bench.cli import main

    env = formation_env.parallel_env(scenario="pair")
    _, infos = env.reset(seed=0)
    assert "formation_episode_safe_rate" in infos["robot_0"]
    out = tmp_path / "r"
    main(["--controllers", "vector_field", "--scenarios", "pair", "--episodes", "2",
          "--out", str(out), "--workers", "1"])  # fmt: skip
    row = json.loads((out / "summary.json").read_text())["rows"][0]
    record = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    for key in ("safe_rate", "finish_rate", "robot_success_rate"):
        assert 0.0 <= row[key] <= 1.0
        assert key in record

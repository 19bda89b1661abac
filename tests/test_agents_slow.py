"""Slow: a short PPO run learns the pair (success above an untrained policy)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from agents.controller import LearnedController  # noqa: E402
from agents.evaluation import evaluate  # noqa: E402
from agents.train import _metadata, build_model, make_config, train  # noqa: E402
from agents.vec_env import FormationVecEnv  # noqa: E402


@pytest.mark.slow
def test_short_training_raises_the_success_rate_above_an_untrained_policy(tmp_path):
    cfg = make_config(
        "pair",
        "ppo",
        total_timesteps=400_000,
        eval_every=100_000,
        eval_episodes=40,
        final_episodes=40,
        progress_bar=False,
        tensorboard=False,
        out=str(tmp_path),
    )
    task = formation_env.vector_env(1, scenario="pair").task
    untrained = build_model(cfg, FormationVecEnv(4, scenario="pair", **cfg.env_kwargs))
    before = evaluate(
        LearnedController(task, untrained, _metadata(cfg, task, {})),
        40,
        cfg.final_seed,
        scenario="pair",
    )
    result = train(cfg)
    rows = [
        json.loads(line)
        for line in (cfg.run_dir / "evaluations.jsonl").read_text().splitlines()
    ]
    after = result.metadata["evaluation"]
    assert after["success_rate"] >= before["success_rate"] + 0.5, (before, rows)
    assert max(row["success_rate"] for row in rows) >= 0.8, rows
    assert after["collision_rate"] <= 0.05

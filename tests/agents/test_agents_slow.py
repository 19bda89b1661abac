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


@pytest.mark.slow
def test_mix_training_end_to_end(tmp_path):
    """A tiny multi-scenario residual run: metadata, any covered team size, resume."""
    from agents.controller import ModelLoadError

    cfg = make_config(
        "mix",
        "residual_ppo",
        scenarios=["pair:4", "square:2"],
        total_timesteps=8_000,
        n_steps=64,
        batch_size=512,
        n_epochs=2,
        eval_every=4_000,
        eval_episodes=2,
        final_episodes=2,
        checkpoint_every=4_000,
        progress_bar=False,
        out=str(tmp_path),
    )
    result = train(cfg)
    meta = result.metadata
    assert meta["scenarios"] == ["pair", "square"] and meta["n_agents"] is None
    assert meta["observation"] == {"kind": "k_nearest", "k": 6}
    assert set(meta["evaluation"]["per_scenario"]) == {"pair", "square"}
    assert meta["env_steps_per_s"] > 0 and meta["base_params"]["epsilon"] == 6.0
    for scenario in ("pair", "square"):
        env = formation_env.vector_env(2, scenario=scenario)
        obs, _ = env.reset(seed=0)
        actions = LearnedController(env, result.model_path).act_batch(obs)
        assert actions.shape == (2, env.n_agents, 2)
    # Any team of its family (hexagon too), but not another d.
    LearnedController(formation_env.vector_env(1, scenario="hexagon"), result.model_path)
    with pytest.raises(ModelLoadError, match="does not cover this task: d 0.2 m"):
        LearnedController(
            formation_env.vector_env(1, scenario="hexagon", d=0.3), result.model_path
        )
    longer = make_config(**(json.loads((cfg.run_dir / "config.json").read_text())))
    longer.resume, longer.total_timesteps = True, 12_000
    assert train(longer).metadata["total_timesteps"] >= 12_000


@pytest.mark.slow
def test_rllib_tiny_run():
    """RLlib PPO on Ray, one shared policy, one env runner: one iteration runs."""
    pytest.importorskip("ray.rllib")
    pytest.importorskip("ray.tune")
    import ray

    from agents.rllib import train as rllib_train

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rows = rllib_train(
            {"scenario": "pair", "max_cycles": 50},
            iterations=1,
            num_env_runners=1,
            train_batch_size=400,
            minibatch_size=200,
        )
    finally:
        ray.shutdown()
    assert rows[0]["env_steps"] >= 400


@pytest.mark.slow
def test_the_shipped_corridor_model_passes_the_gap_safely_under_the_shield():
    """corridor_ppo (DAgger from cbf) through the shield: success, nothing touched."""
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    env = formation_env.vector_env(6, autoreset=False, scenario="corridor")
    controller = load_controller("shield:ppo", env)
    episodes = rollout(controller, env, seed=700_000)  # fresh seeds, as docs/training.md
    for episode in episodes:
        m = episode.metrics
        assert m["success"], episode.seed
        assert not (m["collision"] or m["violation"] or m["obstacle_collision"]), m


@pytest.mark.slow
def test_the_general_residual_models_hexagon_failures_are_slow_not_stuck():
    """The general model's failing fresh hexagon seeds: still moving at 20 s, done in 40 s.

    docs/training.md ("hexagon and crowd10: what the time limit hides").
    """
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    failing = [700_003, 700_010, 700_019, 700_030, 700_034]
    for max_cycles, solved in ((None, False), (4000, True)):
        kwargs = {} if max_cycles is None else {"max_cycles": max_cycles}
        env = formation_env.vector_env(1, autoreset=False, scenario="hexagon", **kwargs)
        controller = load_controller("residual_ppo", env, model="mix_residual_ppo")
        for seed in failing:
            (episode,) = rollout(controller, env, seed=seed)
            m = episode.metrics
            assert bool(m["success"]) is solved, (seed, max_cycles, m["final_error_m"])
            assert not (m["collision"] or m["trapped"]), (seed, m)


@pytest.mark.slow
def test_the_general_residual_model_settles_through_the_gap_under_the_shield():
    """shield:residual_ppo on corridor: without the settle it rests 1.1 cm off its slot.

    docs/training.md ("The settle"): the residual's bias at the slot balances the
    field's pull just above the success tolerance (0.05 d = 1 cm); faded there, the
    field settles the team.
    """
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    env = formation_env.vector_env(4, autoreset=False, scenario="corridor")
    for fade, solved in ((0.0, False), (None, True)):
        kwargs = {} if fade is None else {"residual_fade": fade}
        controller = load_controller("shield:residual_ppo", env, **kwargs)
        for episode in rollout(controller, env, seed=700_000):
            m = episode.metrics
            assert bool(m["success"]) is solved, (episode.seed, fade, m["final_error_m"])
            assert bool(m["trapped"]) is not solved, (episode.seed, fade)
            assert not (m["collision"] or m["violation"] or m["obstacle_collision"]), m
            assert m["final_error_m"] < 0.0125, (episode.seed, fade)


@pytest.mark.slow
def test_the_hexagon_model_solves_seeds_the_general_model_fails():
    """hexagon_residual_ppo in 20 s where mix_residual_ppo runs out of time.

    docs/training.md ("hexagon: the general model over a base that orbits less").
    """
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    env = formation_env.vector_env(1, autoreset=False, scenario="hexagon")
    controller = load_controller("residual_ppo", env)
    assert controller.params["model"].endswith("hexagon_residual_ppo.zip")
    for seed in (700_010, 700_019, 700_034):
        (episode,) = rollout(controller, env, seed=seed)
        m = episode.metrics
        assert m["success"], (seed, m["final_error_m"])
        assert not (m["collision"] or m["violation"]), (seed, m["min_distance_ratio"])


@pytest.mark.slow
def test_the_hexagon_model_settles_in_the_formed_team():
    """hexagon_residual_ppo: without the settle it rests just above 1 cm off.

    docs/training.md ("The settle"): in a formed tight team the settle measures each
    robot by its worst edge, since ``phi_i`` sums over the edges and stays above the
    radius there.
    """
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    env = formation_env.vector_env(1, autoreset=False, scenario="hexagon")
    for fade, solved in ((0.0, False), (None, True)):
        kwargs = {} if fade is None else {"residual_fade": fade}
        controller = load_controller("residual_ppo", env, **kwargs)
        for seed in (700_025, 700_037):
            (episode,) = rollout(controller, env, seed=seed)
            m = episode.metrics
            assert bool(m["success"]) is solved, (seed, fade, m["final_error_m"])
            assert m["final_error_m"] < 0.0105, (seed, fade)
            assert not (m["collision"] or m["violation"]), (seed, m)


@pytest.mark.slow
def test_the_crowd10_model_solves_seeds_the_general_model_fails():
    """crowd10_residual_ppo (over Khatib, reach 1.25 d) forms where mix_residual_ppo
    runs out of time, never below d.

    docs/training.md ("crowd10: the general model over Khatib's potentials").
    """
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    env = formation_env.vector_env(1, autoreset=False, scenario="crowd10")
    for model, solved in (("mix_residual_ppo", False), (None, True)):
        kwargs = {} if model is None else {"model": model}
        controller = load_controller("residual_ppo", env, **kwargs)
        for seed in (700_004, 700_007, 700_008):
            (episode,) = rollout(controller, env, seed=seed)
            m = episode.metrics
            assert bool(m["success"]) is solved, (seed, model)
            assert not m["collision"], (seed, model)
            if solved:
                assert not m["violation"], (seed, m["min_distance_ratio"])


@pytest.mark.slow
def test_the_crowd30_model_forms_without_collision_where_the_general_model_collides():
    """crowd30_residual_ppo (over Khatib, reach 1.1 d, eta 3000) forms crowd30 teams,
    never touching, where mix_residual_ppo collides or runs out of time; it passes
    inside d on the way (the documented cost, docs/training.md "crowd30").
    """
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    env = formation_env.vector_env(3, autoreset=False, scenario="crowd30")
    seeds = 700_000  # rollout seeds env b with seed + b
    general = load_controller("residual_ppo", env, model="mix_residual_ppo")
    own = load_controller("residual_ppo", env)
    assert own.metadata["scenarios"] == ["crowd30"]
    for controller, solved in ((general, False), (own, True)):
        for m in (e.metrics for e in rollout(controller, env, seed=seeds)):
            assert bool(m["success"]) is solved, m
            if solved:
                assert not m["collision"] and m["min_distance_ratio"] > 0.5, m

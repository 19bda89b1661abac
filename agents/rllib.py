"""Training at scale: RLlib's PPO on Ray, with one policy shared by every robot.

When one machine is too small, rollouts run on Ray's env runners (any number of
processes on any number of nodes of a Ray cluster); this module only configures
RLlib, it adds no distributed machinery of its own. The env is
``formation_env.parallel_env`` wrapped in RLlib's ``ParallelPettingZooEnv``, with the
k-nearest observation so that one policy serves every team size; every agent maps to
the one policy ``"shared"`` (parameter sharing, as ``formation-train`` does).

One command (a local Ray, or ``--address auto`` on a cluster)::

    python -m agents.rllib --scenario triangle --num-env-runners 8 --iterations 200

The command goes through ``formation-train``'s configuration: ``--scenario`` and
``--env`` make a :class:`agents.train_config.TrainConfig` (its presets and checks), and
:func:`env_config` and :func:`ppo_settings` give RLlib the same training env (the
scenario with the preset's training ``env_kwargs``: coarser ``dt``, shaped rewards)
and the same learning rate, discount, epochs and seed as ``formation-train`` uses.

Needs ``pip install "formation-env[rllib]"`` (``ray[rllib]``). The result is an RLlib
checkpoint (``--out``), not a ``formation-train`` model: the benchmark's ``ppo`` and
``residual_ppo`` are trained with ``formation-train``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agents.suite import MIX
from agents.train_config import TrainConfig, make_train_config

__all__ = [
    "ENV_NAME",
    "make_env",
    "env_config",
    "ppo_settings",
    "build_config",
    "train",
    "main",
]

ENV_NAME = "formation_env_parallel"
"""The name the env is registered under in Ray's registry."""


def make_env(env_config: dict[str, Any]) -> Any:
    """RLlib's multi-agent env over ``formation_env.parallel_env(**env_config)``."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import formation_env

    return ParallelPettingZooEnv(formation_env.parallel_env(**env_config))


def env_config(cfg: TrainConfig) -> dict[str, Any]:
    """RLlib's ``env_config`` of a ``formation-train`` configuration.

    The scenario with the run's training ``env_kwargs``, on the k-nearest observation
    (``cfg.k_neighbours`` slots, or the env's default 6), as ``formation-train`` trains
    a k-nearest policy.

    Raises:
        ValueError: ``cfg`` is a ``mix`` run (one RLlib env is one scenario).
    """
    if cfg.scenario == MIX:
        raise ValueError(
            "the RLlib trainer runs one scenario; pass --scenario NAME, not 'mix'"
        )
    out = {"scenario": cfg.scenario, "observation": "k_nearest"}
    if cfg.k_neighbours is not None:
        out["k_neighbours"] = cfg.k_neighbours
    return out | dict(cfg.env_kwargs)


def ppo_settings(cfg: TrainConfig) -> dict[str, Any]:
    """:func:`build_config`'s learning settings from a ``formation-train`` config.

    The learning rate (constant in RLlib; ``formation-train`` anneals it to 10 %), the
    discount per env step, the epochs per batch and the seed.
    """
    return {
        "lr": cfg.learning_rate,
        "gamma": cfg.gamma,
        "num_epochs": cfg.n_epochs,
        "seed": cfg.seed,
    }


def _shared(agent_id: Any, *args: Any, **kwargs: Any) -> str:
    """Every robot acts with the one shared policy."""
    return "shared"


def build_config(
    env_config: dict[str, Any],
    num_env_runners: int = 2,
    train_batch_size: int = 4000,
    minibatch_size: int = 512,
    seed: int = 0,
    lr: float = 3e-4,
    gamma: float = 0.99,
    num_epochs: int = 5,
) -> Any:
    """A ``PPOConfig`` with one shared policy over ``formation_env`` robots.

    Args:
        env_config: env keyword arguments (JSON), e.g. ``{"scenario": "triangle"}``;
            ``observation="k_nearest"`` is added when not given.
        num_env_runners: Ray processes collecting rollouts (0: in the driver).
        train_batch_size: robot-steps per training iteration.
        minibatch_size: SGD minibatch [robot-steps].
        seed: RLlib's seed.
        lr: Adam step size.
        gamma: discount per env step.
        num_epochs: SGD passes over each training batch.

    Returns:
        The RLlib ``PPOConfig``.
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    env_config = {"observation": "k_nearest"} | dict(env_config)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .multi_agent(policies={"shared"}, policy_mapping_fn=_shared)
        .env_runners(num_env_runners=num_env_runners)
        .training(
            train_batch_size=train_batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
            lr=lr,
            gamma=gamma,
        )
        .debugging(seed=seed)
    )


def train(
    env_config: dict[str, Any],
    iterations: int = 1,
    out: str | None = None,
    **config_kwargs: Any,
) -> list[dict[str, Any]]:
    """Run ``iterations`` PPO iterations; return one small summary per iteration.

    Args:
        env_config: env keyword arguments (see :func:`build_config`).
        iterations: training iterations.
        out: folder for the final RLlib checkpoint (``None``: none written).
        **config_kwargs: passed to :func:`build_config`.
    """
    algo = build_config(env_config, **config_kwargs).build_algo()
    rows = []
    try:
        for _ in range(int(iterations)):
            result = algo.train()
            runners = result.get("env_runners", {})
            rows.append(
                {
                    "iteration": int(result.get("training_iteration", len(rows) + 1)),
                    "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
                    "episode_return_mean": runners.get("episode_return_mean"),
                }
            )
        if out is not None:
            Path(out).mkdir(parents=True, exist_ok=True)
            algo.save_to_path(str(Path(out).resolve()))
    finally:
        algo.stop()
    return rows


def main(argv: list[str] | None = None) -> int:
    """``python -m agents.rllib``: RLlib PPO on a local Ray or a cluster."""
    parser = argparse.ArgumentParser(prog="python -m agents.rllib", description=__doc__)
    parser.add_argument("--scenario", default="triangle")
    parser.add_argument("--env", type=json.loads, default={}, metavar="JSON")
    parser.add_argument("--num-env-runners", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--train-batch-size", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--address", default=None, help="Ray cluster (e.g. auto)")
    parser.add_argument("--out", default=None, help="checkpoint folder")
    args = parser.parse_args(argv)
    try:
        cfg = make_train_config(
            args.scenario, "ppo", env_kwargs=args.env, seed=args.seed
        )
        config = env_config(cfg)
        make_env(config).close()  # bad env settings fail here, before Ray starts
    except (ValueError, KeyError) as error:
        parser.error(str(error))
    import ray

    ray.init(address=args.address)
    rows = train(
        config,
        iterations=args.iterations,
        out=args.out,
        num_env_runners=args.num_env_runners,
        train_batch_size=args.train_batch_size,
        **ppo_settings(cfg),
    )
    for row in rows:
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

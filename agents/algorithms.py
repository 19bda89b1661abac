"""The learning algorithms of ``formation-train``: a registry of SB3 classes.

An ``--algo`` value is an algorithm's name (:data:`ALGORITHMS`), optionally with the
``residual_`` prefix: ``residual_ppo`` is PPO whose policy learns a bounded residual
over the ``vector_field`` base controller (:mod:`agents.residual`). The residual is
a property of the env and of the policy's input, not of the algorithm, so it
combines with any registered algorithm.

Each :class:`Algorithm` names its SB3 class, the action spaces it supports and its
hyperparameters from a :class:`agents.train_config.TrainConfig`. Today PPO is the one
algorithm: the model file's schema and the safe loader (:mod:`agents.model_file`,
:mod:`agents.controller`) know PPO's ``ActorCriticPolicy`` only, so an algorithm is
added here together with its loader.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

__all__ = [
    "ALGORITHMS",
    "RESIDUAL_PREFIX",
    "Algorithm",
    "algo_names",
    "build_model",
    "split_algo",
]

RESIDUAL_PREFIX = "residual_"
"""An ``--algo`` value with this prefix learns a residual over the base controller."""


@dataclass(frozen=True)
class Algorithm:
    """One SB3 algorithm ``formation-train`` can run.

    Attributes:
        name: the ``--algo`` value (without :data:`RESIDUAL_PREFIX`).
        class_path: ``module:Class`` of the SB3 algorithm, imported on use.
        hyperparameters: ``f(cfg) -> kwargs`` of the class from a ``TrainConfig``.
        action_spaces: gymnasium space classes the algorithm acts in (the env's is
            a ``Box``: the front point's velocity).
    """

    name: str
    class_path: str
    hyperparameters: Callable[[Any], dict[str, Any]]
    action_spaces: tuple[str, ...] = ("Box",)

    @property
    def sb3_class(self) -> type:
        """The SB3 class (imports stable-baselines3 and torch)."""
        module, _, name = self.class_path.partition(":")
        return getattr(importlib.import_module(module), name)


def _ppo(cfg: Any) -> dict[str, Any]:
    """PPO's settings; the learning rate anneals linearly to 10 % of its start."""
    lr = cfg.learning_rate
    return {
        "learning_rate": lambda progress: lr * (0.1 + 0.9 * progress),
        "n_steps": cfg.n_steps,
        "batch_size": cfg.batch_size,
        "n_epochs": cfg.n_epochs,
        "gamma": cfg.gamma,
        "gae_lambda": cfg.gae_lambda,
        "clip_range": cfg.clip_range,
        "ent_coef": cfg.ent_coef,
        "vf_coef": cfg.vf_coef,
        "max_grad_norm": cfg.max_grad_norm,
        "target_kl": cfg.target_kl,
    }


ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm("ppo", "stable_baselines3:PPO", _ppo),
}
"""The registered algorithms by name."""


def algo_names() -> list[str]:
    """Every valid ``--algo`` value: each algorithm, plain then residual."""
    return [*ALGORITHMS, *(RESIDUAL_PREFIX + name for name in ALGORITHMS)]


def split_algo(algo: str) -> tuple[str, bool]:
    """``"residual_ppo"`` -> ``("ppo", True)``; ``"ppo"`` -> ``("ppo", False)``.

    Raises:
        ValueError: not a registered algorithm, with or without the prefix.
    """
    residual = isinstance(algo, str) and algo.startswith(RESIDUAL_PREFIX)
    name = algo[len(RESIDUAL_PREFIX) :] if residual else algo
    if name not in ALGORITHMS:
        known = " or ".join(repr(n) for n in algo_names())
        raise ValueError(f"algo must be {known}, got {algo!r}")
    return name, residual


def build_model(cfg: Any, env: Any) -> Any:
    """A fresh SB3 model of ``cfg.algo`` for ``env`` (a ``FormationVecEnv``).

    The policy is :func:`agents.policy_spec.policy_spec` of ``cfg``: the fixed
    normalisation of :mod:`agents.features`, then tanh MLPs of ``cfg.net_arch`` for
    the Gaussian policy and the value function. Seeds torch globally with
    ``cfg.seed`` (the only place that does).

    Raises:
        ValueError: the algorithm does not act in the env's action space.
    """
    from agents.policy_spec import policy_spec

    algorithm = ALGORITHMS[split_algo(cfg.algo)[0]]
    space = type(env.action_space).__name__
    if space not in algorithm.action_spaces:
        raise ValueError(
            f"--algo {cfg.algo} acts in {algorithm.action_spaces}, the env's actions "
            f"are a {space}; pick another --algo"
        )
    n_agents = env.n_agents if cfg.k_neighbours is None else None
    # The network is SB3's ActorCriticPolicy for every registered algorithm; the spec
    # tells a residual one by the model file's algo names (ppo, residual_ppo).
    network = replace(cfg, algo=RESIDUAL_PREFIX + "ppo" if cfg.residual else "ppo")
    return algorithm.sb3_class(
        "MlpPolicy",
        env,
        **algorithm.hyperparameters(cfg),
        policy_kwargs=policy_spec(network, n_agents=n_agents).policy_kwargs(),
        tensorboard_log=str(cfg.run_dir / "tb") if cfg.tensorboard else None,
        seed=cfg.seed,
        device="cpu",
        verbose=cfg.verbose,
    )

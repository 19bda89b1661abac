"""The training configuration of ``formation-train`` and its presets.

:class:`TrainConfig` holds every setting of a run (each field documented, with
units); :data:`TRAIN_PRESETS` holds the settings known to work per
``(scenario, algo)``, and :func:`make_train_config` applies them. The command line
(:mod:`agents.train_cli`) and the curricula (:mod:`agents.curriculum`) build their
runs here; :func:`agents.trainer.train` runs one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from agents.algorithms import algo_names, split_algo

__all__ = [
    "RESUMABLE",
    "TrainConfig",
    "TRAIN_PRESETS",
    "TRAIN_SEED_BASE",
    "make_train_config",
    "refuse_changed_settings",
]

TRAIN_SEED_BASE = 1_000_000
"""Training teams are seeded at or above this; evaluation seeds stay below it."""


@dataclass
class TrainConfig:
    """Everything a training run needs; ``formation-train`` exposes every field."""

    scenario: str = "triangle"
    """Scenario to train on (``formation_env.SCENARIOS``), or ``mix`` for several at
    once (``--scenarios``; a k-nearest policy for any team size)."""
    scenarios: list = field(default_factory=list)
    """``mix`` only: ``NAME[:TEAMS]`` entries, the scenarios trained together and the
    teams of each in the batch (``num_teams`` is then unused)."""
    k_neighbours: int | None = None
    """Neighbour slots of the k-nearest policy input (DeepSets over them); ``None``:
    the full observation and an MLP, tied to the team size (required for ``mix``)."""
    features_width: int = 64
    """k-nearest policies: features per neighbour slot of the DeepSets extractor."""
    distill_from: str | None = None
    """Before PPO, fit the policy to this teacher by DAgger (``agents.distill``): a
    model file (``.zip``) or a controller name (e.g. ``residual_ppo``, the shipped
    model of each scenario). A residual policy fits the residual that takes its base
    to the teacher's action."""
    distill_rounds: int = 4
    """``--distill-from``: DAgger rounds after the teacher's own rollouts."""
    obstacle_slots: int = 0
    """k-nearest policies: obstacle slots the policy reads (the nearest discs,
    ``formation_env.obstacles``; 4 = every slot the env observes; 0: none), through
    a second DeepSets branch."""
    algo: str = "ppo"
    """``ppo`` (from scratch) or ``residual_ppo`` (vector field + bounded residual)."""
    total_timesteps: int = 2_000_000
    """Training budget [robot-steps]: one transition of one robot slot each. With
    ``--distill-from``, 0 keeps the DAgger fit without PPO (the final evaluation still
    runs)."""
    seed: int = 0
    """Seed of torch, the policy's sampling and the training starts."""
    out: str = "runs"
    """Folder that holds the run folder."""
    run_name: str | None = None
    """Run folder; default ``<scenario>__<algo>__<seed>`` (stable for resuming)."""
    resume: bool = False
    """Continue the run folder's latest checkpoint instead of starting over."""
    init_from: str | None = None
    """Start from the weights of this model file (a ``model.zip`` of the same scenario
    and algo) instead of random ones; optimiser, step count and history start fresh."""
    num_teams: int = 32
    """Environments stepped together; the batch holds ``num_teams * n`` robot slots."""
    env_kwargs: dict = field(default_factory=dict)
    """Training env keyword arguments (JSON), e.g. ``{"dt": 0.05, "max_cycles": 400}``
    [units of ``EnvConfig``]; evaluation always uses the scenario's defaults."""
    n_steps: int = 128
    """Steps per slot per rollout (a rollout: ``n_steps * num_teams * n`` samples)."""
    batch_size: int = 4096
    """Minibatch size [samples]."""
    n_epochs: int = 10
    """Passes over each rollout."""
    learning_rate: float = 3e-4
    """Adam step size (linearly annealed to 10 % of it)."""
    gamma: float = 0.99
    """Discount per env step (per ``dt`` of the training env)."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO ratio clip."""
    ent_coef: float = 0.0
    """Entropy bonus weight."""
    vf_coef: float = 0.5
    """Value-loss weight."""
    max_grad_norm: float = 0.5
    """Gradient clip (global norm)."""
    target_kl: float | None = None
    """Stop an update early above this KL (``None``: never)."""
    net_arch: list = field(default_factory=lambda: [64, 64])
    """Hidden layer sizes of the policy and of the value network (tanh MLPs)."""
    log_std_init: float = -0.5
    """Initial log standard deviation of the Gaussian policy [log of action units]."""
    residual_scale: float = 0.5
    """residual_ppo only: bound of the learned residual per component [u_max]."""
    base: str = "vector_field"
    """residual_ppo only: the base controller, a registered name (``vector_field``,
    ``khatib``, ...); the model's metadata names it, and acting rebuilds it."""
    base_params: dict = field(default_factory=dict)
    """residual_ppo only: parameters of the base (JSON), e.g. ``{"epsilon": 4.0}``
    [units of the base's parameters, ``VectorFieldParams`` by default]; empty: its
    defaults (Exp. 2's gains). The model's metadata keeps every parameter of its
    base."""
    eval_every: int = 250_000
    """Evaluate every this many robot-steps (0: only at the end)."""
    eval_episodes: int = 100
    """Episodes per periodic evaluation (validation seeds)."""
    eval_seed: int = 100_000
    """First validation seed (periodic evaluations and model selection)."""
    final_episodes: int = 200
    """Episodes of the final evaluation written to ``model.json``."""
    final_seed: int = 0
    """First seed of the final evaluation (the benchmark's default seeds)."""
    checkpoint_every: int = 500_000
    """Write a checkpoint every this many robot-steps (and on Ctrl-C, on an
    exception and at the end)."""
    torch_threads: int = 1
    """Torch CPU threads (1 is fastest for small MLPs on few cores)."""
    progress_bar: bool = True
    """Show a progress bar (tqdm + rich)."""
    tensorboard: bool = True
    """Write TensorBoard logs to ``<run>/tb``."""
    verbose: int = 0
    """SB3 verbosity (0 quiet, 1 prints training tables)."""

    def __post_init__(self) -> None:
        if self.algo not in algo_names():
            known = " or ".join(repr(name) for name in algo_names())
            raise ValueError(f"algo must be {known}, got {self.algo!r}")
        for name in (
            "total_timesteps",
            "num_teams",
            "n_steps",
            "batch_size",
            "n_epochs",
            "torch_threads",
        ):
            value = getattr(self, name)
            # A distilled policy may skip PPO: --total-timesteps 0 keeps the DAgger fit.
            least = 0 if name == "total_timesteps" and self.distill_from else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(
                    f"{name} must be an integer >= {least}, got {value!r}"
                    + (" (0 needs --distill-from)" if name == "total_timesteps" else "")
                )
        self._check_intervals()
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(
                f"env_kwargs must be a dict (JSON object), got {self.env_kwargs!r}"
            )
        if "scenario" in self.env_kwargs:
            raise ValueError("give the scenario as scenario=..., not inside env_kwargs")
        self._check_base_params()
        self._check_mix()
        if self.seed < 0 or self.eval_seed + self.eval_episodes > TRAIN_SEED_BASE:
            raise ValueError(
                f"seed must be >= 0 and evaluation seeds below {TRAIN_SEED_BASE} (the "
                f"training seeds start there), got seed={self.seed}, "
                f"eval_seed={self.eval_seed}"
            )

    def _check_base_params(self) -> None:
        """The base and its parameters are a residual run's, declared by that base."""
        from formation_env.policy import check_params

        if not isinstance(self.base_params, dict):
            raise ValueError(
                f"base_params must be a dict (JSON object), got {self.base_params!r}"
            )
        changed = [
            f"--{name.replace('_', '-')}"
            for name, default in (("base", "vector_field"), ("base_params", {}))
            if getattr(self, name) != default
        ]
        if changed and not self.residual:
            raise ValueError(
                f"{' and '.join(changed)} applies to residual_ppo only "
                f"(algo={self.algo!r} has no base); drop it or use --algo residual_ppo"
            )
        if self.residual:
            # An unknown name, a parameter it does not declare, a wrong type.
            check_params(self.base, self.base_params)

    def base_factory(self) -> Any:
        """``f(task) -> base controller`` of a residual run (``None`` otherwise)."""
        if not self.residual:
            return None
        from agents.residual import make_base

        name, params = self.base, dict(self.base_params)
        return lambda task: make_base(task, name, **params)

    def _check_mix(self) -> None:
        """A ``mix`` run names its scenarios and uses the k-nearest input."""
        from agents.suite import MIX, parse_scenarios

        if self.scenario == MIX:
            parse_scenarios(self.scenarios)
            if self.k_neighbours is None:
                raise ValueError(
                    "scenario 'mix' needs --k-neighbours K (one policy for every team "
                    "size reads the K nearest robots)"
                )
        elif self.scenarios:
            raise ValueError("--scenarios applies to --scenario mix only")
        k = self.k_neighbours
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
            raise ValueError(f"k_neighbours must be a positive integer, got {k!r}")
        self._check_obstacle_slots()
        self._check_distill()

    def _check_distill(self) -> None:
        if self.distill_from is None:
            return
        rounds = self.distill_rounds
        if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 0:
            raise ValueError(f"distill_rounds must be an integer >= 0, got {rounds!r}")

    def _check_obstacle_slots(self) -> None:
        from formation_env.obstacles import OBSERVED_OBSTACLES

        slots = self.obstacle_slots
        if slots in (0, OBSERVED_OBSTACLES) and not isinstance(slots, bool):
            if slots and self.k_neighbours is None:
                raise ValueError(
                    f"--obstacle-slots {slots} needs --k-neighbours K (the full "
                    f"observation holds the task's obstacles already)"
                )
            return
        raise ValueError(
            f"obstacle_slots must be 0 or {OBSERVED_OBSTACLES} (the obstacles every "
            f"env observes), got {slots!r}"
        )

    @property
    def scenario_names(self) -> list[str]:
        """The scenarios of the run (one, or those of ``mix``)."""
        from agents.suite import MIX, parse_scenarios

        if self.scenario != MIX:
            return [self.scenario]
        return [name for name, _ in parse_scenarios(self.scenarios)]

    def _check_intervals(self) -> None:
        """Evaluation and checkpoint intervals that mean what they say."""

        def integer(name: str, low: int, fix: str) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(
                    f"{name.replace('_', '-')} must be an integer >= {low}, got "
                    f"{value!r}; {fix}"
                )

        integer("eval_every", 0, "0 evaluates only at the end (robot-steps)")
        integer(
            "checkpoint_every",
            1,
            "give an interval in robot-steps, e.g. 500000 (the last checkpoint is "
            "always written at the end)",
        )
        integer("eval_episodes", 1, "an evaluation needs at least one episode")
        integer("final_episodes", 1, "the final evaluation needs at least one episode")
        integer("eval_seed", 0, "seeds are non-negative")
        integer("final_seed", 0, "seeds are non-negative")
        integer("seed", 0, "seeds are non-negative")

    @property
    def algorithm(self) -> str:
        """The SB3 algorithm's name in :data:`agents.algorithms.ALGORITHMS`."""
        return split_algo(self.algo)[0]

    @property
    def residual(self) -> bool:
        """The policy learns a bounded residual over the ``vector_field`` base."""
        return split_algo(self.algo)[1]

    @property
    def name(self) -> str:
        """The run folder's name."""
        return self.run_name or f"{self.scenario}__{self.algo}__{self.seed}"

    @property
    def run_dir(self) -> Path:
        """The run folder."""
        return Path(self.out) / self.name


# Training-time env settings and PPO settings known to work, per (scenario, algo).
# * A coarser dt (0.05 s instead of 0.01 s) makes an episode of the same length in
#   seconds five times shorter in steps, which shortens the credit-assignment horizon;
#   the policy is a velocity field, so it transfers to the evaluation's dt = 0.01 s
#   (checked by the periodic evaluation, which always runs the scenario's defaults).
# * Reward shaping: with the env's first default weights the control cost (0.01 |a|^2
#   per step) was of the order of the progress reward per step and PPO learnt to creep;
#   five times the progress weight, a tenth of the control cost and a five times larger
#   collision penalty learn the pair in under 0.5 M robot-steps (with the old weights,
#   none of 50 validation episodes succeeded after 1.25 M robot-steps). The env's
#   defaults are now these weights; the presets still spell them out.
_SHAPING = {
    "dt": 0.05,
    "reward_progress": 5.0,
    "reward_control": 0.001,
    "reward_collision": 50.0,
}
_COMMON = {"learning_rate": 1e-3, "num_teams": 64}
TRAIN_PRESETS: dict[tuple[str, str], dict[str, Any]] = {
    ("pair", "ppo"): _COMMON
    | {
        "env_kwargs": _SHAPING | {"max_cycles": 300},
        "total_timesteps": 1_000_000,
    },
    ("pair", "residual_ppo"): _COMMON
    | {
        "env_kwargs": _SHAPING | {"max_cycles": 300},
        "total_timesteps": 500_000,
    },
    # Collisions are the hard part of the tight triangle: five times the penalty for
    # entering another robot's circle d lowers them (3.5 % -> 1-2 % of 200 episodes),
    # and 200 validation episodes are needed to tell 0 % from 2 % when selecting.
    ("triangle", "ppo"): _COMMON
    | {
        "env_kwargs": _SHAPING | {"max_cycles": 400, "reward_distance": 5.0},
        "total_timesteps": 6_000_000,
        "eval_episodes": 200,
    },
    ("triangle", "residual_ppo"): _COMMON
    | {
        "env_kwargs": _SHAPING | {"max_cycles": 400},
        "total_timesteps": 1_500_000,
    },
}
# One k-nearest policy for the whole standard suite (paper_exp1/2 aside: their single
# fixed starts add nothing to pair). Teams per scenario are sized so that the
# scenarios the vector field fails on (tight polygons, line, crowd10) fill most of the
# batch; crowd30 is a small share (its 30-robot teams are expensive per episode).
_MIX_SCENARIOS = [
    "pair:12",
    "saddle_trap:8",
    "pseudo_saddle:8",
    "triangle:32",
    "triangle_loose:8",
    "square:24",
    "pentagon:20",
    "hexagon:16",
    "line:24",
    "swap:16",
    "crowd10:10",
    "crowd30:2",
]
_MIX = {
    "scenarios": _MIX_SCENARIOS,
    "k_neighbours": 6,
    "env_kwargs": dict(_SHAPING),
    "eval_every": 2_000_000,
    "eval_episodes": 12,
    "final_episodes": 48,
    "checkpoint_every": 2_000_000,
    "learning_rate": 5e-4,
}
TRAIN_PRESETS[("mix", "residual_ppo")] = _MIX | {"total_timesteps": 6_000_000}
TRAIN_PRESETS[("mix", "ppo")] = _MIX | {"total_timesteps": 6_000_000}
"""Overrides of :class:`TrainConfig` defaults per ``(scenario, algo)``."""


def make_train_config(
    scenario: str = "triangle", algo: str = "ppo", **overrides: Any
) -> TrainConfig:
    """A :class:`TrainConfig` from the preset of ``(scenario, algo)`` plus overrides.

    Scenarios without a preset get the shared settings (coarse ``dt``, shaped rewards).

    Args:
        scenario: scenario name.
        algo: ``"ppo"`` or ``"residual_ppo"`` (:func:`agents.algorithms.algo_names`).
        **overrides: field values that win over the preset; ``env_kwargs`` given here
            are merged into the preset's.
    """
    preset = dict(
        TRAIN_PRESETS.get((scenario, algo), _COMMON | {"env_kwargs": dict(_SHAPING)})
    )
    env_kwargs = dict(preset.pop("env_kwargs", {}))
    env_kwargs.update(overrides.pop("env_kwargs", None) or {})
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(TrainConfig)})
    if unknown:
        raise ValueError(f"unknown TrainConfig field(s) {unknown}")
    return TrainConfig(
        scenario=scenario, algo=algo, env_kwargs=env_kwargs, **(preset | overrides)
    )


# Settings a resumed run may change: they do not alter the training trajectory.
RESUMABLE = {
    "resume",
    "total_timesteps",
    "final_episodes",
    "final_seed",
    "progress_bar",
    "tensorboard",
    "verbose",
    "torch_threads",
    "out",
    "checkpoint_every",
}


def refuse_changed_settings(
    saved: dict[str, Any], cfg: TrainConfig, where: str
) -> None:
    """Refuse to resume with a setting outside :data:`RESUMABLE` changed.

    Args:
        saved: the settings the run was started with (``asdict`` of its config).
        cfg: the settings of the resuming call.
        where: where ``saved`` was read, for the message.

    Raises:
        ValueError: naming each changed setting, old and new value.
    """
    mine = asdict(cfg)
    changed = [
        f"{k}: {saved[k]!r} -> {mine[k]!r}"
        for k in sorted(mine)
        if k in saved and k not in RESUMABLE and saved[k] != mine[k]
    ]
    if changed:
        raise ValueError(
            f"--resume: {cfg.run_dir} was started with other settings "
            f"({'; '.join(changed)}); resume with the run's settings (see {where}) or "
            f"start a new --run-name"
        )

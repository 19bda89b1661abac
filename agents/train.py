"""``formation-train``: PPO and residual PPO with parameter sharing over robots.

CleanRL-clear, SB3 underneath. One :class:`TrainConfig` holds every setting (each field
documented, with units); :func:`train` runs it and is what the tests call; :func:`main`
is the command line (``formation-train --help``), built from the same dataclass.

What a run does, top to bottom:

1. build the training env: :class:`agents.vec_env.FormationVecEnv` over
   ``formation_env.vector_env`` (one slot per robot, shared policy), with the
   preset's training kwargs (a coarser ``dt``, shaped rewards; see :data:`PRESETS`);
   residual PPO adds the ``vector_field`` base controller;
2. build PPO with :class:`agents.features.FormationFeatures` (fixed normalisation by
   ``d`` inside the policy) and a small tanh MLP;
3. learn, with a progress bar, TensorBoard logs (``<run>/tb``), periodic evaluation on
   fixed validation seeds logged next to the ``vector_field`` baseline on the same
   seeds (``<run>/evaluations.jsonl``), the best model by validation score saved as
   ``<run>/model.zip``, and checkpoints every ``checkpoint_every`` steps
   (``<run>/checkpoints/``), also written on Ctrl-C and when the run stops on an exception;
4. evaluate the saved model on the final seeds with the scenario's *default* env
   kwargs (as the benchmark does) and write ``model.json`` beside ``model.zip``.

Seeds. Evaluation episodes use seeds below :data:`TRAIN_SEED_BASE`; training teams are
seeded from ``TRAIN_SEED_BASE + 10_000 * seed`` upwards, so no training start is an
evaluation start.

Faults. Every file of a run is written atomically (:mod:`agents.runstate`), so a kill
-9 at any instant leaves each file whole, old or new. Evaluations and checkpoints
happen at rollout boundaries; a checkpoint holds the weights, the optimiser, the
training env (every team mid-episode) and the random streams of Python, NumPy and
torch, so ``--resume`` continues the newest complete checkpoint (skipping torn ones,
with a warning) exactly where it was taken: the resumed run's ``evaluations.jsonl``
equals an uninterrupted run's (timings aside). Ctrl-C writes the latest boundary as a
checkpoint; a torn or corrupt line of ``evaluations.jsonl`` is skipped with a warning.
``--resume`` refuses settings that would change the trajectory (anything but the
budget, the final evaluation and the output options).

Torch runs on one thread by default: with two cores and a small MLP it is fastest.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import io
import json
import os
import re
import sys
import time
import warnings
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.runstate import (
    atomic_write,
    find_checkpoints,
    pickle_state,
    read_jsonl,
    restore_random_state,
    sha256_bytes,
    sha256_file,
    write_checkpoint,
)

__all__ = [
    "TrainConfig",
    "PRESETS",
    "TRAIN_SEED_BASE",
    "make_config",
    "build_model",
    "train",
    "main",
    "RunResult",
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
    """``ppo`` only: before PPO, fit the policy to this teacher by DAgger
    (``agents.distill``): a model file (``.zip``) or a controller name (e.g.
    ``residual_ppo``, the shipped model of each scenario)."""
    distill_rounds: int = 4
    """``--distill-from``: DAgger rounds after the teacher's own rollouts."""
    obstacle_slots: int = 0
    """k-nearest policies: obstacle slots the policy reads (the nearest discs,
    ``formation_env.obstacles``; 4 = every slot the env observes; 0: none), through
    a second DeepSets branch."""
    algo: str = "ppo"
    """``ppo`` (from scratch) or ``residual_ppo`` (vector field + bounded residual)."""
    total_timesteps: int = 2_000_000
    """Training budget [robot-steps]: one transition of one robot slot each."""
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
        if self.algo not in ("ppo", "residual_ppo"):
            raise ValueError(f"algo must be 'ppo' or 'residual_ppo', got {self.algo!r}")
        for name in (
            "total_timesteps",
            "num_teams",
            "n_steps",
            "batch_size",
            "n_epochs",
            "torch_threads",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self._check_intervals()
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(
                f"env_kwargs must be a dict (JSON object), got {self.env_kwargs!r}"
            )
        if "scenario" in self.env_kwargs:
            raise ValueError("give the scenario as scenario=..., not inside env_kwargs")
        self._check_mix()
        if self.seed < 0 or self.eval_seed + self.eval_episodes > TRAIN_SEED_BASE:
            raise ValueError(
                f"seed must be >= 0 and evaluation seeds below {TRAIN_SEED_BASE} (the "
                f"training seeds start there), got seed={self.seed}, "
                f"eval_seed={self.eval_seed}"
            )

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
        if self.algo != "ppo":
            raise ValueError(
                f"--distill-from fits a plain policy; it needs --algo ppo, not "
                f"{self.algo!r} (a residual policy starts from its base already)"
            )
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
PRESETS: dict[tuple[str, str], dict[str, Any]] = {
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
PRESETS[("mix", "residual_ppo")] = _MIX | {"total_timesteps": 6_000_000}
PRESETS[("mix", "ppo")] = _MIX | {"total_timesteps": 6_000_000}
"""Overrides of :class:`TrainConfig` defaults per ``(scenario, algo)``."""


def make_config(
    scenario: str = "triangle", algo: str = "ppo", **overrides: Any
) -> TrainConfig:
    """A :class:`TrainConfig` from the preset of ``(scenario, algo)`` plus overrides.

    Scenarios without a preset get the shared settings (coarse ``dt``, shaped rewards).

    Args:
        scenario: scenario name.
        algo: ``"ppo"`` or ``"residual_ppo"``.
        **overrides: field values that win over the preset; ``env_kwargs`` given here
            are merged into the preset's.
    """
    preset = dict(
        PRESETS.get((scenario, algo), _COMMON | {"env_kwargs": dict(_SHAPING)})
    )
    env_kwargs = dict(preset.pop("env_kwargs", {}))
    env_kwargs.update(overrides.pop("env_kwargs", None) or {})
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(TrainConfig)})
    if unknown:
        raise ValueError(f"unknown TrainConfig field(s) {unknown}")
    return TrainConfig(
        scenario=scenario, algo=algo, env_kwargs=env_kwargs, **(preset | overrides)
    )


@dataclass
class RunResult:
    """What :func:`train` returns."""

    model_path: Path
    """The selected model ``<run>/model.zip`` (its metadata is ``model.json``)."""
    metadata: dict
    """The content of ``model.json``."""
    model: Any
    """The final SB3 ``PPO`` object (last weights, not necessarily the selected)."""


# ----------------------------------------------------------------------------- helpers
def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import formation_env

    return {
        "formation_env": formation_env.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
    }


def _command(cfg: TrainConfig) -> str:
    """The ``formation-train`` command line that reproduces ``cfg`` from its preset."""
    preset = make_config(cfg.scenario, cfg.algo)
    parts = ["formation-train", f"--scenario {cfg.scenario}", f"--algo {cfg.algo}"]
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("scenario", "algo", "resume", "progress_bar", "verbose", "out"):
            continue
        value = getattr(cfg, f.name)
        if value == getattr(preset, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + f.name.replace("_", "-"))
        elif isinstance(value, dict):
            parts.append(f"{flag} '{json.dumps(value)}'")
        elif isinstance(value, list):
            parts.append(flag + " " + " ".join(map(str, value)))
        else:
            parts.append(f"{flag} {value}")
    return " ".join(parts)


def _score(summary: dict[str, Any]) -> float:
    # Collisions weigh five times a lost success: safety first when picking a model;
    # an episode inside 0.98 d (a violation) weighs as much as a lost success.
    return (
        summary["success_rate"]
        - 5.0 * summary["collision_rate"]
        - summary["violation_rate"]
    )


def _metadata(
    cfg: TrainConfig, task: Any, extra: dict[str, Any], base: Any = None
) -> dict[str, Any]:
    from agents.model_file import FORMAT

    residual = cfg.algo == "residual_ppo"
    return {
        "format": FORMAT,
        "algo": cfg.algo,
        "scenario": cfg.scenario,
        **_task_fields(cfg, task),
        "residual_scale": cfg.residual_scale if residual else None,
        "base": "vector_field" if residual else None,
        "base_params": _base_params(base) if residual else None,
        "train_config": asdict(cfg),
        "command": _command(cfg),
        "init_from_sha256": _sha256(cfg.init_from) if cfg.init_from else None,
        "versions": _versions(),
    } | extra


def _task_fields(cfg: TrainConfig, task: Any) -> dict[str, Any]:
    """What a model is checked against on loading (the task, or a k-nearest family)."""
    from agents.model_file import FAMILY_KEYS, task_record
    from formation_env.neighbours import knn_layout

    if cfg.k_neighbours is None:
        # The scenario's defaults, on which it is validated (the training env may use
        # a coarser dt, see PRESETS; that is in train_config.env_kwargs).
        return {
            "n_agents": task.n_agents,
            "obs_dim": task.obs_dim,
            "task": task_record(task),
        }
    from agents.suite import scenario_task

    families = {
        name: {key: task_record(scenario_task(name))[key] for key in FAMILY_KEYS}
        for name in cfg.scenario_names
    }
    first = next(iter(families.values()))
    return {
        "n_agents": None,
        "obs_dim": knn_layout(cfg.k_neighbours, obstacles=cfg.obstacle_slots).size,
        "observation": {"kind": "k_nearest", "k": cfg.k_neighbours}
        | ({"obstacles": cfg.obstacle_slots} if cfg.obstacle_slots else {}),
        "scenarios": cfg.scenario_names,
        # What every covered scenario shares, and each one's own family (the paper's
        # experiments have another d than the rest of the suite).
        "task": {
            key: value
            for key, value in first.items()
            if all(f[key] == value for f in families.values())
        },
        "tasks": families,
    }


def _base_params(base: Any) -> dict[str, Any]:
    """Every parameter of the residual's base controller, as it can be rebuilt."""
    if base is None:
        return {}
    law = getattr(base, "law_params", None)
    if law is not None and dataclasses.is_dataclass(law):
        return asdict(law)
    return {k: v for k, v in getattr(base, "params", {}).items() if k != "d_used"}


def _sha256(path: str | Path) -> str:
    """SHA-256 of a file (identifies the model a fine-tuning run started from)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _load_init_weights(model: Any, path: str | Path, cfg: TrainConfig) -> None:
    """Copy the policy weights of the model file ``path`` into ``model``.

    The file goes through the safe model loader (:func:`agents.controller.load_model`):
    its metadata must fit the schema and its zip the metadata's hash, its weights must
    be finite, and nothing is unpickled.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file fails the loader's checks
            (:class:`agents.model_file.ModelLoadError`), or is not a model of
            ``cfg``'s scenario and algo (another observation layout or network).
    """
    from agents.controller import load_model
    from agents.model_file import ModelLoadError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--init-from: no model file {path}")
    try:
        saved, meta = load_model(path)
    except ModelLoadError as error:
        raise ModelLoadError(f"--init-from: {error}") from None
    try:
        if meta["algo"] != cfg.algo:
            raise TypeError(f"it is a {meta['algo']} model")
        fresh = model.policy.state_dict()
        model.policy.load_state_dict(_widen(saved.policy.state_dict(), fresh))
    except (KeyError, RuntimeError, TypeError) as error:
        raise ValueError(
            f"--init-from: {path} is not a {cfg.scenario} {cfg.algo} model with "
            f"net_arch {cfg.net_arch}: {error}"
        ) from None
    if cfg.algo == "residual_ppo":
        _rescale_residual_head(model, meta["residual_scale"], cfg.residual_scale)


def _distill(model: Any, cfg: TrainConfig) -> dict[str, Any]:
    from agents.distill import distill

    return distill(model, cfg)


def _widen(saved: dict[str, Any], fresh: dict[str, Any]) -> dict[str, Any]:
    """``saved`` weights laid into a network with more inputs (``--obstacle-slots``).

    A k-nearest network with obstacle slots appends its obstacle features after the
    features of the same network without them, so an old model's first policy and
    value layers become the left columns of the new ones and the new columns start
    at zero: the widened policy acts exactly as the old one until training moves
    them. The obstacle branch keeps its fresh initialisation. Any other mismatch is
    left to ``load_state_dict`` to report.
    """
    widened = any(".phi_obstacles." in name for name in fresh) and not any(
        ".phi_obstacles." in name for name in saved
    )
    if not widened:
        return saved
    out = dict(saved)
    for name, tensor in fresh.items():
        old = saved.get(name)
        if old is None and ".phi_obstacles." in name:
            out[name] = tensor
        elif (
            old is not None
            and old.ndim == 2
            and tensor.ndim == 2
            and old.shape[0] == tensor.shape[0]
            and old.shape[1] < tensor.shape[1]
        ):
            wide = tensor.new_zeros(tensor.shape)
            wide[:, : old.shape[1]] = old
            out[name] = wide
    return out


def _rescale_residual_head(model: Any, saved: float | None, scale: float) -> None:
    """Keep a loaded residual policy's behaviour under a new ``--residual-scale``.

    The applied residual is ``scale * clip(a, -1, 1)`` with ``a`` the Gaussian action.
    Multiplying the action head (mean weights and bias) by ``saved / scale`` and
    shifting its log-std by ``log(saved / scale)`` gives the same distribution of
    applied residuals wherever the old mean and noise stayed inside the clip; with a
    larger scale the policy can then learn to use the new authority.
    """
    import torch

    if saved is None or saved == scale:
        return
    factor = saved / scale
    policy = model.policy
    with torch.no_grad():
        policy.action_net.weight.mul_(factor)
        policy.action_net.bias.mul_(factor)
        policy.log_std.add_(float(np.log(factor)))


def _model_bytes(model: Any) -> bytes:
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()


def _save_model(model: Any, path: Path, metadata: dict[str, Any]) -> None:
    """Write ``<path>.zip`` and its ``.json`` atomically, the json naming the zip's hash.

    The json goes first: after a crash between the two, the old zip no longer matches
    the new json's hash, which loading reports (and a resumed run rewrites both).
    """
    from agents.model_file import write_metadata

    payload = _model_bytes(model)
    write_metadata(path, dict(metadata, sha256=sha256_bytes(payload)))
    atomic_write(path, payload)


class _Run:
    """What the training callback needs beside SB3's state (one run)."""

    def __init__(self, cfg: Any, env: Any, task: Any, state: dict, base: Any) -> None:
        self.cfg, self.env, self.task, self.state, self.base = (
            cfg,
            env,
            task,
            state,
            base,
        )


def _boundary(cb: Any, run: _Run, final: bool = False) -> None:
    """Evaluate and checkpoint where due (always both when ``final``)."""
    cfg, state = run.cfg, run.state
    t = int(cb.num_timesteps)
    last = state.get("last_eval_timesteps")
    if (cfg.eval_every and t >= cb.next_eval) or (final and last != t):
        cb.evaluate()
    while cfg.eval_every and cb.next_eval <= t:
        cb.next_eval += cfg.eval_every
    due = final or t >= cb.next_ckpt
    while cb.next_ckpt <= t:
        cb.next_ckpt += cfg.checkpoint_every
    cb.capture = cb.take()
    if due:
        cb.write()


def _evaluate_and_select(cb: Any, run: _Run) -> dict[str, Any]:
    """One evaluation: logged, appended to ``evaluations.jsonl``, best model kept."""
    cfg, state = run.cfg, run.state
    summary, row = _evaluate_now(cfg, run.task, cb.model, state, run.base, cb)
    cb.logger.dump(cb.num_timesteps)
    with (cfg.run_dir / "evaluations.jsonl").open("a") as fh:
        fh.write(json.dumps(row) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    if _score(summary) >= state["best_score"]:
        state["best_score"] = _score(summary)
        state["best_timesteps"] = int(cb.num_timesteps)
        meta = _metadata(cfg, run.task, {"timesteps": row["timesteps"]}, run.base)
        _save_model(cb.model, cfg.run_dir / "model.zip", meta | {"validation": row})
    if cb.verbose or cfg.verbose:
        print(json.dumps(row))
    return summary


def _take(cb: Any, run: _Run) -> tuple[int, bytes, bytes, dict]:
    """The training state now: model bytes, env + random state, bookkeeping."""
    state, env = run.state, run.env
    info = dict(
        state,
        next_eval=cb.next_eval,
        next_ckpt=cb.next_ckpt,
        wall_time_s=cb.elapsed(),
        env_time_s=state["env_time_s"] + env.env_time_s - cb.env_start_env,
        base_time_s=state["base_time_s"] + env.base_time_s - cb.base_start,
    )
    info = json.loads(json.dumps(info))  # a copy, frozen now
    blob = pickle_state(env)
    return int(cb.num_timesteps), _model_bytes(cb.model), blob, info


def _make_callback(
    cfg: TrainConfig, env: Any, task: Any, state: dict[str, Any], base: Any
) -> Any:
    """The SB3 callback: training metrics, evaluations, selection, checkpoints.

    Evaluations and checkpoints happen at rollout boundaries (before a rollout is
    collected, after the previous update), at the first boundary at or after each
    multiple of ``eval_every`` / ``checkpoint_every``. There the whole training state
    is small and consistent (no half-filled rollout buffer), so a checkpoint resumes
    the run exactly; the latest boundary is kept in memory for Ctrl-C.
    """
    from stable_baselines3.common.callbacks import BaseCallback

    run = _Run(cfg, env, task, state, base)

    class FormationCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.window: list[dict[str, Any]] = []
            self.next_eval = state["next_eval"]
            self.next_ckpt = state["next_ckpt"]
            self.learn_start = time.perf_counter()
            self.env_start_env = env.env_time_s
            self.base_start = env.base_time_s
            self.capture: tuple[int, bytes, bytes, dict] | None = None
            self.written: int | None = None

        def elapsed(self) -> float:
            return state["wall_time_s"] + time.perf_counter() - self.learn_start

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                team = info.get("formation_episode")
                if team is not None:
                    self.window.append(team)
            return True

        def _on_rollout_start(self) -> None:
            self.boundary()

        def boundary(self, final: bool = False) -> None:
            _boundary(self, run, final)

        def _on_rollout_end(self) -> None:
            if self.window:
                for key in ("success", "collision", "violation", "trapped"):
                    rate = float(np.mean([w[key] for w in self.window]))
                    self.logger.record(f"train/{key}_rate", rate)
                self.window = self.window[-200:]
            self.logger.record("time/env_share", self.env_fraction())
            self.logger.record("time/base_share", self.base_fraction())

        def env_fraction(self) -> float:
            env_time = state["env_time_s"] + env.env_time_s - self.env_start_env
            return env_time / max(self.elapsed(), 1e-9)

        def base_fraction(self) -> float:
            base_time = state["base_time_s"] + env.base_time_s - self.base_start
            return base_time / max(self.elapsed(), 1e-9)

        def evaluate(self) -> dict[str, Any]:
            return _evaluate_and_select(self, run)

        def take(self) -> tuple[int, bytes, bytes, dict]:
            return _take(self, run)

        def write(self) -> Path | None:
            """Write the latest boundary's state as a checkpoint (once)."""
            if self.capture is None:
                return None
            t, payload, blob, info = self.capture
            path = write_checkpoint(cfg.run_dir / "checkpoints", t, payload, blob, info)
            self.written = t
            return path

    return FormationCallback()


def _evaluate_now(
    cfg: TrainConfig, task: Any, model: Any, state: dict, base: Any, callback: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Evaluate the current weights on the validation seeds; log and return the row."""
    from agents.controller import LearnedController

    t = int(model.num_timesteps)
    meta = _metadata(cfg, task, {"timesteps": t}, base)
    start = time.perf_counter()
    summary = _evaluate_cfg(
        cfg,
        lambda env: LearnedController(env, model, meta),
        cfg.eval_episodes,
        cfg.eval_seed,
    )
    state["eval_time_s"] += time.perf_counter() - start
    state["last_eval_timesteps"] = t
    row = {
        "timesteps": t,
        "wall_time_s": round(callback.elapsed(), 1),
        **{k: v for k, v in summary.items() if k != "seeds"},
        "vector_field": {
            k: state["baseline"][k]
            for k in ("success_rate", "collision_rate", "violation_rate")
        },
    }
    for key in ("success_rate", "collision_rate", "violation_rate", "trapped_rate"):
        callback.logger.record(f"eval/{key}", summary[key])
        callback.logger.record(f"eval/vector_field_{key}", state["baseline"][key])
    callback.logger.record("eval/final_error_m", summary["final_error_m"])
    return summary, row


def _evaluate_cfg(
    cfg: TrainConfig, factory: Any, episodes: int, seed: int
) -> dict[str, Any]:
    """Evaluate ``factory(env) -> controller`` on the run's scenario(s)."""
    from agents.evaluation import evaluate
    from agents.suite import MIX, evaluate_suite

    if cfg.scenario == MIX:
        return evaluate_suite(cfg.scenario_names, factory, episodes, seed)
    return evaluate(factory, episodes, seed, scenario=cfg.scenario)


# ----------------------------------------------------------------------------- train
def build_model(cfg: TrainConfig, env: Any) -> Any:
    """A fresh SB3 ``PPO`` for ``env`` (a :class:`~agents.vec_env.FormationVecEnv`).

    The policy is :class:`~agents.features.FormationFeatures` (fixed normalisation) then
    tanh MLPs of ``cfg.net_arch`` for the Gaussian policy and the value function. Seeds
    torch globally with ``cfg.seed`` (the only place that does).
    """
    from stable_baselines3 import PPO
    from torch import nn

    from agents.features import FormationFeatures, NeighbourSetFeatures

    lr = cfg.learning_rate
    if cfg.k_neighbours is None:
        extractor = FormationFeatures
        extractor_kwargs = {"n_agents": env.n_agents, "extra": env.extra}
    else:
        extractor = NeighbourSetFeatures
        extractor_kwargs = {
            "k": cfg.k_neighbours,
            "extra": env.extra,
            "width": cfg.features_width,
        } | ({"obstacles": cfg.obstacle_slots} if cfg.obstacle_slots else {})
    return PPO(
        "MlpPolicy",
        env,
        learning_rate=lambda progress: lr * (0.1 + 0.9 * progress),
        n_steps=cfg.n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef,
        max_grad_norm=cfg.max_grad_norm,
        target_kl=cfg.target_kl,
        policy_kwargs={
            "features_extractor_class": extractor,
            "features_extractor_kwargs": extractor_kwargs,
            "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
            "activation_fn": nn.Tanh,
            "log_std_init": cfg.log_std_init,
        },
        tensorboard_log=str(cfg.run_dir / "tb") if cfg.tensorboard else None,
        seed=cfg.seed,
        device="cpu",
        verbose=cfg.verbose,
    )


_ROLLOUT_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs")


def export_model(source: Path, target: Path) -> Path:
    """Copy a saved SB3 model for shipping, without the run's local paths.

    SB3 stores the TensorBoard folder of the run (an absolute local path) and the
    last rollout's observations in the model's ``data`` entry; a shipped model
    should not carry them, and loading never needs them.

    Args:
        source: the run's ``model.zip``.
        target: where to write the copy.

    Returns:
        ``target``.
    """
    buffer = io.BytesIO()
    with (
        zipfile.ZipFile(source) as zin,
        zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zout,
    ):
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data["tensorboard_log"] = None
                # The last rollout's observations (pickled, 170 kB for the mix) are
                # training state, not model: SB3 resets the env when they are None.
                for key in _ROLLOUT_STATE:
                    if key in data:
                        data[key] = None
                payload = json.dumps(data, indent=4).encode()
            zout.writestr(item, payload)
    atomic_write(target, buffer.getvalue())
    return target


def train(cfg: TrainConfig) -> RunResult:
    """Run one training run end to end (see the module docstring).

    Args:
        cfg: the configuration (:func:`make_config` applies the scenario presets).

    Returns:
        The selected model's path and metadata, and the final SB3 model.

    Raises:
        FileExistsError: the run folder holds a finished or started run and
            ``resume`` is false (pick another ``run_name`` or pass ``--resume``).
        FileNotFoundError: ``resume`` with no run folder (or an empty one).
        ValueError: ``resume`` with settings other than the run's.
    """
    import torch

    from agents.residual import make_base
    from agents.suite import MIX, make_env, scenario_task
    from agents.vec_env import FormationVecEnv

    torch.set_num_threads(cfg.torch_threads)
    task = scenario_task(cfg.scenario_names[0])
    residual = cfg.algo == "residual_ppo"
    if cfg.scenario == MIX:
        env = make_env(cfg, make_base if residual else None)
        base = env.parts[0].base
    else:
        base = make_base(task) if residual else None
        env = FormationVecEnv(
            cfg.num_teams,
            base=base,
            residual_scale=cfg.residual_scale,
            k_neighbours=cfg.k_neighbours,
            obstacle_slots=cfg.obstacle_slots,
            scenario=cfg.scenario,
            **cfg.env_kwargs,
        )
    cfg = _round_budget(cfg, env.num_envs)
    run_dir = cfg.run_dir
    _check_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    model, state = _resume(cfg, env) if cfg.resume else (None, None)
    resumed = model is not None
    if model is None:
        state = _fresh_state(cfg, task)
        model = build_model(cfg, env)
        if cfg.init_from:
            _load_init_weights(model, cfg.init_from, cfg)
        if cfg.distill_from:
            state["distill"] = _distill(model, cfg)
        # PPO(seed=...) seeded the env with `seed` (team b -> seed + b), which would
        # reuse evaluation seeds; the training teams start at TRAIN_SEED_BASE instead.
        env.seed(TRAIN_SEED_BASE + 10_000 * cfg.seed)
        atomic_write(run_dir / "evaluations.jsonl", "")
    atomic_write(run_dir / "config.json", json.dumps(asdict(cfg), indent=2) + "\n")
    state["baseline_vector_field"] = state["baseline"]

    callback = _make_callback(cfg, env, task, state, base)
    start = time.perf_counter()
    try:
        model.learn(
            max(0, cfg.total_timesteps - model.num_timesteps),
            callback=callback,
            progress_bar=cfg.progress_bar,
            reset_num_timesteps=not resumed,
            tb_log_name="ppo",
        )
    except BaseException as error:  # Ctrl-C, or a crash (an evaluation, the env)
        _checkpoint_on_failure(callback, error)
        raise
    learn_time = time.perf_counter() - start
    callback.boundary(final=True)
    atomic_write(run_dir / "last_model.zip", _model_bytes(model))
    meta = _finish(cfg, task, state, callback, env, learn_time)
    env.close()
    return RunResult(run_dir / "model.zip", meta, model)


def _checkpoint_on_failure(callback: Any, error: BaseException) -> None:
    """Keep the weights of a run that stops on Ctrl-C or an exception, and say so.

    Only the rollout in progress is lost: ``--resume`` continues from the checkpoint.
    A failure to write it is reported without hiding the original error.
    """
    try:
        path = callback.write()
        where = f"checkpoint {path}" if path else "no checkpoint yet"
    except Exception as failure:  # noqa: BLE001 - the original error matters more
        where = f"no checkpoint (writing it failed: {failure})"
    what = (
        "interrupted"
        if isinstance(error, KeyboardInterrupt)
        else f"stopped by {type(error).__name__}: {error}"
    )
    print(f"\n{what}; {where}; continue with --resume", file=sys.stderr)


def _round_budget(cfg: TrainConfig, slots: int) -> TrainConfig:
    """Round ``total_timesteps`` up to whole rollouts (what SB3 runs), with a note."""
    rollout = cfg.n_steps * slots
    rounded = -(-cfg.total_timesteps // rollout) * rollout
    if rounded == cfg.total_timesteps:
        return cfg
    print(
        f"formation-train: note: --total-timesteps {cfg.total_timesteps} rounded up "
        f"to {rounded}, a whole number of rollouts of n_steps * robot slots "
        f"= {cfg.n_steps} * {slots} = {rollout} robot-steps",
        file=sys.stderr,
    )
    return dataclasses.replace(cfg, total_timesteps=rounded)


# Settings a resumed run may change: they do not alter the training trajectory.
_RESUMABLE = {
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


def _check_run_dir(cfg: TrainConfig) -> None:
    run_dir = cfg.run_dir
    started = run_dir.is_dir() and any(run_dir.iterdir())
    if not cfg.resume:
        if started:
            raise FileExistsError(
                f"run folder {run_dir} is not empty; pass --resume to continue it, or "
                f"choose another --run-name / --out"
            )
        return
    if not started:
        if run_dir.is_dir():
            return  # a run killed before its first file: nothing to lose, start over
        raise FileNotFoundError(
            f"--resume: no run in {run_dir}; start the run without --resume (or check "
            f"--out / --run-name)"
        )
    try:
        saved = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        return  # torn or missing: the checkpoint decides
    mine = asdict(cfg)
    changed = [
        f"{k}: {saved[k]!r} -> {mine[k]!r}"
        for k in sorted(mine)
        if k in saved and k not in _RESUMABLE and saved[k] != mine[k]
    ]
    if changed:
        raise ValueError(
            f"--resume: {run_dir} was started with other settings ({'; '.join(changed)})"
            f"; resume with the run's settings (see its config.json) or start a new "
            f"--run-name"
        )


def _fresh_state(cfg: TrainConfig, task: Any) -> dict[str, Any]:
    from agents.residual import make_base

    baseline = _evaluate_cfg(cfg, make_base, cfg.eval_episodes, cfg.eval_seed)
    return {
        "timesteps": 0,
        "next_eval": cfg.eval_every,
        "next_ckpt": cfg.checkpoint_every,
        "best_score": -np.inf,
        "best_timesteps": None,
        "wall_time_s": 0.0,
        "env_time_s": 0.0,
        "base_time_s": 0.0,
        "eval_time_s": 0.0,
        "baseline": baseline,
    }


def _resume(cfg: TrainConfig, env: Any) -> tuple[Any, dict[str, Any] | None]:
    """Load the newest complete, loadable checkpoint into ``env``.

    Returns ``(None, None)`` when there is none (the run then starts over, warned).
    """
    from stable_baselines3 import PPO

    run_dir = cfg.run_dir
    found, skipped = find_checkpoints(run_dir)
    for line in skipped:
        warnings.warn(f"--resume: skipping {line}", RuntimeWarning, stacklevel=3)
    for ckpt in found:
        try:
            model = PPO.load(
                ckpt.zip_path,
                env=env,
                device="cpu",
                print_system_info=False,
                force_reset=ckpt.state_path is None,
            )
            extra = ckpt.load_state()
        except Exception as error:  # zipfile, torch, pickle: any means unusable
            warnings.warn(
                f"--resume: skipping {ckpt.zip_path.name}: cannot load it "
                f"({type(error).__name__}: {error})",
                RuntimeWarning,
                stacklevel=3,
            )
            continue
        if extra is not None:
            # The env exactly as it was (poses, episode clocks, generators) and the
            # global random streams: the run goes on as if never stopped.
            env.__dict__.update(extra["env"].__dict__)
            restore_random_state(extra["random"])
        else:  # format 1: fresh starts after the resume point
            env.seed(TRAIN_SEED_BASE + 10_000 * cfg.seed + ckpt.timesteps % 9_000)
        state = {
            k: v
            for k, v in ckpt.info.items()
            if k not in ("format", "zip_sha256", "state_sha256")
        }
        _truncate_evaluations(run_dir / "evaluations.jsonl", ckpt.timesteps)
        print(f"formation-train: resuming from {ckpt.zip_path}", file=sys.stderr)
        return model, state
    warnings.warn(
        f"--resume: no complete checkpoint in {run_dir / 'checkpoints'}; starting "
        f"the run over",
        RuntimeWarning,
        stacklevel=3,
    )
    return None, None


def _finish(
    cfg: TrainConfig,
    task: Any,
    state: dict[str, Any],
    callback: Any,
    env: Any,
    learn_time: float,
) -> dict[str, Any]:
    """Final evaluation of the selected model; write the complete ``model.json``."""
    from agents.controller import LearnedController
    from agents.model_file import write_metadata
    from agents.residual import make_base

    run_dir = cfg.run_dir
    wall = callback.elapsed()
    env_time = state["env_time_s"] + env.env_time_s - callback.env_start_env
    base_time = state["base_time_s"] + env.base_time_s - callback.base_start
    path = run_dir / "model.zip"
    final = _evaluate_cfg(
        cfg,
        lambda env: LearnedController(env, path),
        cfg.final_episodes,
        cfg.final_seed,
    )
    vf_final = _evaluate_cfg(cfg, make_base, cfg.final_episodes, cfg.final_seed)
    meta = dict(LearnedController(task, path).metadata)
    meta.update(
        {
            "timesteps": meta.get("timesteps"),
            "total_timesteps": int(callback.num_timesteps),
            "train_wall_time_s": round(wall, 1),
            "env_steps_per_s": round(callback.num_timesteps / max(wall, 1e-9), 1),
            "learn_wall_time_s_this_session": round(learn_time, 1),
            "env_time_s": round(env_time, 2),
            "env_share": round(env_time / wall, 4),
            "base_controller_share": round(base_time / wall, 4),
            "eval_time_s": round(state["eval_time_s"], 1),
            "evaluation": final | {"env_kwargs": {"scenario": cfg.scenario}},
            "evaluation_vector_field": vf_final,
            # Validation evaluations over training (also in evaluations.jsonl), so the
            # learning curve travels with the model.
            "history": read_jsonl(run_dir / "evaluations.jsonl", "evaluation"),
        }
        | ({"distill": state["distill"]} if state.get("distill") else {})
    )
    write_metadata(path, meta)
    return meta


def _truncate_evaluations(path: Path, timesteps: int) -> None:
    """Drop evaluation rows written after the checkpoint a run resumes from.

    Torn or corrupt lines are dropped with a warning (:func:`read_jsonl`); the file is
    rewritten atomically.
    """
    if not path.exists():
        return
    rows = read_jsonl(path, "evaluation")
    kept = [
        row
        for row in rows
        if isinstance(row.get("timesteps"), int) and row["timesteps"] <= timesteps
    ]
    atomic_write(path, "".join(json.dumps(row) + "\n" for row in kept))


# ----------------------------------------------------------------------------- CLI
def _field_docs() -> dict[str, str]:
    """Attribute docstrings of :class:`TrainConfig` (the CLI's help texts)."""
    try:
        tree = ast.parse(inspect.getsource(TrainConfig))
    except (OSError, TypeError):  # source unavailable (frozen install)
        return {}
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _preset_values() -> dict[str, TrainConfig]:
    """The configuration each preset runs, labelled; the CLI default comes first."""
    default = f"{TrainConfig.scenario} {TrainConfig.algo}"
    out = {default: make_config(TrainConfig.scenario, TrainConfig.algo)}
    for scenario, algo in PRESETS:
        out.setdefault(f"{scenario} {algo}", make_config(scenario, algo))
    # Any scenario without a preset (its algo only changes `algo`).
    other = next(name for name in _scenario_names() if (name, "ppo") not in PRESETS)
    out["other scenarios"] = make_config(other, "ppo")
    return out


def _scenario_names() -> list[str]:
    from formation_env.scenarios import SCENARIOS

    return list(SCENARIOS)


def _show(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (dict, list)) else repr(value)


_METAVARS = {
    "scenario": "NAME",
    "scenarios": "NAME[:TEAMS]",
    "distill_from": "SOURCE",
    "out": "DIR",
    "run_name": "NAME",
    "init_from": "ZIP",
}

_SHORT = {
    "scenarios": "mix only: the scenarios as NAME[:TEAMS] entries",
    "total_timesteps": "Training budget [robot-steps]",
    "features_width": "k-nearest: DeepSets features per neighbour slot",
    "distill_from": "ppo only: DAgger from this teacher first (.zip or name)",
    "distill_rounds": "DAgger rounds after the teacher's own rollouts",
    "obstacle_slots": "k-nearest: obstacle slots the policy reads (0 or 4)",
    "resume": "Continue the run folder's latest checkpoint",
    "init_from": "Start from this model's weights (same scenario, algo)",
    "env_kwargs": "Training env keyword arguments, e.g. '{\"dt\": 0.05}'",
    "log_std_init": "Initial log std of the Gaussian policy [log action units]",
    "residual_scale": "residual_ppo only: residual bound per component [u_max]",
}
"""One-line summaries where a field's first clause is longer than a help line (the
full text, with units, is the field's docstring in :class:`TrainConfig`)."""

_CLAUSE_END = re.compile(r"(?<!e\.g)\. |; ")


def _summary(name: str, doc: str) -> str:
    """An option's help summary: its doc's first clause, or its entry in _SHORT."""
    if name in _SHORT:
        return _SHORT[name]
    text = doc.replace("``", "")
    for _ in range(2):  # parentheses, nested ones too
        text = re.sub(r"\s*\([^()]*\)", "", text)
    return _CLAUSE_END.split(text)[0].rstrip(".")


def _help_for(name: str, doc: str, runs: dict[str, TrainConfig]) -> str:
    """An option's one-line help: its summary and the default all presets share."""
    values = [getattr(cfg, name) for cfg in runs.values()]
    shown = _show(values[0])
    if any(v != values[0] for v in values) or len(shown) > 16:
        tail = "[per preset]"
    else:
        tail = f"[{shown}]"
    return f"{_summary(name, doc)} {tail}".replace("%", "%%")  # argparse formats %


def _preset_diff(cfg: TrainConfig) -> dict[str, Any]:
    defaults = asdict(TrainConfig())
    return {
        k: v
        for k, v in asdict(cfg).items()
        if k not in ("scenario", "algo") and defaults[k] != v
    }


def presets_markdown() -> str:
    """The presets as a markdown table (docs/training.md, "Options and presets").

    Returns:
        One row per option that some preset sets, one column per preset (the bare
        command's first); a blank cell is ``TrainConfig``'s default, beside it.
    """
    runs = _preset_values()
    diffs = {label: _preset_diff(cfg) for label, cfg in runs.items()}
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    rows = [n for n in names if any(n in d for d in diffs.values())]
    defaults = asdict(TrainConfig())
    head = ["option", "default", *(f"`{label}`" for label in runs)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in rows:
        cells = [f"`--{name.replace('_', '-')}`", f"`{_show(defaults[name])}`"]
        cells += [f"`{_show(d[name])}`" if name in d else "" for d in diffs.values()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def options_markdown() -> str:
    """Every option of ``formation-train`` as a markdown table (docs/training.md).

    Returns:
        One row per :class:`TrainConfig` field: the flag, its full docstring (with
        units) and ``TrainConfig``'s default (the presets' values: :func:`presets_markdown`).
    """
    docs = _field_docs()
    defaults = asdict(TrainConfig())
    lines = ["| option | meaning | default |", "|---|---|---|"]
    for name in (f.name for f in dataclasses.fields(TrainConfig)):
        text = docs.get(name, "").replace("``", "`").replace("|", "\\|")
        flag = f"`--{name.replace('_', '-')}`"
        if isinstance(defaults[name], bool):
            flag += f", `--no-{name.replace('_', '-')}`"
        lines.append(f"| {flag} | {text} | `{_show(defaults[name])}` |")
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    runs = _preset_values()
    parser = argparse.ArgumentParser(
        prog="formation-train",
        description=(
            "Train PPO or residual PPO (parameter sharing over robots) on a "
            "formation_env scenario. Unset options take the preset of the scenario "
            "and algo ([per preset]: the presets differ; their table and each "
            "option's full text with units are in docs/training.md). Budgets and "
            "intervals are in robot-steps."
        ),
        formatter_class=lambda prog: argparse.HelpFormatter(prog, max_help_position=30),
        argument_default=argparse.SUPPRESS,
    )
    docs = _field_docs()
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = _help_for(f.name, docs.get(f.name, ""), runs)
        kind = {int: "N", float: "X"}.get(type(default), "TEXT")
        named = {"help": help_text, "metavar": _METAVARS.get(f.name, kind)}
        if isinstance(default, bool):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, help=help_text
            )
        elif isinstance(default, dict):
            parser.add_argument(flag, type=json.loads, **(named | {"metavar": "JSON"}))
        elif f.name == "scenarios":
            parser.add_argument(flag, type=str, nargs="+", **named)
        elif isinstance(default, list):
            parser.add_argument(flag, type=int, nargs="+", **(named | {"metavar": "N"}))
        elif f.name == "k_neighbours":
            parser.add_argument(flag, type=int, **(named | {"metavar": "K"}))
        elif f.name == "target_kl":
            parser.add_argument(flag, type=float, **(named | {"metavar": "X"}))
        elif f.name in ("run_name", "init_from", "distill_from"):
            parser.add_argument(flag, type=str, **named)
        else:
            parser.add_argument(flag, type=type(default), **named)
    parser.add_argument(
        "--curriculum",
        metavar="NAME",
        help="Run a curriculum's stages (" + ", ".join(_curricula()) + ")",
    )
    parser.add_argument(
        "--export",
        metavar="FOLDER",
        help="Copy the model to FOLDER/<scenario>_<algo>.zip/.json",
    )
    return parser


_CURRICULUM_COMMON = (
    "out",
    "seed",
    "progress_bar",
    "tensorboard",
    "torch_threads",
    "verbose",
)


def _run_from_args(args: dict[str, Any]) -> tuple[TrainConfig, RunResult]:
    """One run, or every stage of ``--curriculum`` (the last stage's result)."""
    curriculum = args.pop("curriculum", None)
    scenario = args.pop("scenario", TrainConfig.scenario)
    algo = args.pop("algo", TrainConfig.algo)
    if curriculum is None:
        cfg = make_config(scenario, algo, **args)
        return cfg, train(cfg)
    from agents.curriculum import run_curriculum, stage_configs

    other = sorted(set(args) - set(_CURRICULUM_COMMON))
    if other:
        raise ValueError(
            f"--curriculum sets every stage's options itself; drop "
            f"{', '.join('--' + o.replace('_', '-') for o in other)} (only "
            f"{', '.join('--' + c.replace('_', '-') for c in _CURRICULUM_COMMON)} "
            f"apply)"
        )
    last = stage_configs(curriculum, **args)[-1]
    return last, run_curriculum(curriculum, **args)


def _curricula() -> list[str]:
    from agents.curriculum import CURRICULA

    return sorted(CURRICULA)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point of ``formation-train``."""
    args = vars(_parser().parse_args(argv))
    export = args.pop("export", None)
    try:
        cfg, result = _run_from_args(args)
    except (FileExistsError, FileNotFoundError, ValueError) as error:
        print(f"formation-train: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    meta = result.metadata
    ev, vf = meta["evaluation"], meta["evaluation_vector_field"]
    print(
        f"{cfg.scenario} {cfg.algo}: success {ev['success_rate']:.1%}, collisions "
        f"{ev['collision_rate']:.1%}, violations {ev['violation_rate']:.1%} on seeds "
        f"{ev['seeds']} (vector_field: {vf['success_rate']:.1%} / "
        f"{vf['collision_rate']:.1%}); trained {meta['total_timesteps']} robot-steps "
        f"in {meta['train_wall_time_s']:.0f} s ({meta['env_steps_per_s']:.0f} "
        f"robot-steps/s) "
        f"(env share {meta['env_share']:.1%}); model {result.model_path}"
    )
    if export:
        from agents.model_file import write_metadata

        dest = Path(export)
        dest.mkdir(parents=True, exist_ok=True)
        stem = dest / f"{cfg.scenario}_{cfg.algo}"
        export_model(result.model_path, stem.with_suffix(".zip"))
        # The output folder is a local path; a shipped model should not carry it.
        exported = dict(
            meta,
            train_config=dict(meta["train_config"], out="runs"),
            sha256=sha256_file(stem.with_suffix(".zip")),
        )
        write_metadata(stem.with_suffix(".zip"), exported)
        print(f"exported to {stem.with_suffix('.zip')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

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
   (``<run>/checkpoints/``), also written on Ctrl-C;
4. evaluate the saved model on the final seeds with the scenario's *default* env
   kwargs (as the benchmark does) and write ``model.json`` beside ``model.zip``.

Seeds. Evaluation episodes use seeds below :data:`TRAIN_SEED_BASE`; training teams are
seeded from ``TRAIN_SEED_BASE + 10_000 * seed`` upwards, so no training start is an
evaluation start. ``--resume`` continues the run folder's latest checkpoint (weights,
optimiser, step count, evaluation history); the rollout in progress at the interrupt is
lost and the env restarts from fresh seeded starts, so a resumed run is close to, not
bit-identical with, an uninterrupted one.

Torch runs on one thread by default: with two cores and a small MLP it is fastest.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import sys
import time
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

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
    """Scenario to train on (``formation_env.SCENARIOS``)."""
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
    """Write a checkpoint every this many robot-steps (and on Ctrl-C and at the end)."""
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
        if not isinstance(self.env_kwargs, dict):
            raise ValueError(
                f"env_kwargs must be a dict (JSON object), got {self.env_kwargs!r}"
            )
        if "scenario" in self.env_kwargs:
            raise ValueError("give the scenario as scenario=..., not inside env_kwargs")
        if self.seed < 0 or self.eval_seed + self.eval_episodes > TRAIN_SEED_BASE:
            raise ValueError(
                f"seed must be >= 0 and evaluation seeds below {TRAIN_SEED_BASE} (the "
                f"training seeds start there), got seed={self.seed}, "
                f"eval_seed={self.eval_seed}"
            )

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
    # Collisions weigh five times a lost success: safety first when picking a model.
    return summary["success_rate"] - 5.0 * summary["collision_rate"]


def _metadata(cfg: TrainConfig, task: Any, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "format": 1,
        "algo": cfg.algo,
        "scenario": cfg.scenario,
        "n_agents": task.n_agents,
        "obs_dim": task.obs_dim,
        "residual_scale": cfg.residual_scale if cfg.algo == "residual_ppo" else None,
        "base": "vector_field" if cfg.algo == "residual_ppo" else None,
        "base_params": {},
        "train_config": asdict(cfg),
        "command": _command(cfg),
        "init_from_sha256": _sha256(cfg.init_from) if cfg.init_from else None,
        "versions": _versions(),
    } | extra


def _sha256(path: str | Path) -> str:
    """SHA-256 of a file (identifies the model a fine-tuning run started from)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _load_init_weights(model: Any, path: str | Path, cfg: TrainConfig) -> None:
    """Copy the policy weights of the model file ``path`` into ``model``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a model of ``cfg``'s scenario and algo (another
            observation layout or network).
    """
    from stable_baselines3.common.save_util import load_from_zip_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--init-from: no model file {path}")
    _, params, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
    try:
        model.policy.load_state_dict(params["policy"])
    except (KeyError, RuntimeError, TypeError) as error:
        raise ValueError(
            f"--init-from: {path} is not a {cfg.scenario} {cfg.algo} model with "
            f"net_arch {cfg.net_arch}: {error}"
        ) from None


def _save_model(model: Any, path: Path, metadata: dict[str, Any]) -> None:
    model.save(path)
    path.with_suffix(".json").write_text(json.dumps(metadata, indent=2) + "\n")


def _latest_checkpoint(run_dir: Path) -> Path | None:
    ckpts = sorted(
        (run_dir / "checkpoints").glob("ckpt_*.zip"),
        key=lambda p: int(p.stem.split("_")[1]),
    )
    return ckpts[-1] if ckpts else None


def _make_callback(cfg: TrainConfig, env: Any, task: Any, state: dict[str, Any]) -> Any:
    """The SB3 callback: training metrics, evaluations, selection, checkpoints."""
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.controller import LearnedController
    from agents.evaluation import evaluate

    run_dir = cfg.run_dir

    class FormationCallback(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.window: list[dict[str, Any]] = []
            self.next_eval = state["next_eval"]
            self.next_ckpt = state["next_ckpt"]
            self.learn_start = time.perf_counter()
            self.env_start_env = env.env_time_s
            self.base_start = env.base_time_s

        def elapsed(self) -> float:
            return state["wall_time_s"] + time.perf_counter() - self.learn_start

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                team = info.get("formation_episode")
                if team is not None:
                    self.window.append(team)
            t = self.num_timesteps
            if cfg.eval_every and t >= self.next_eval:
                self.evaluate()
                self.next_eval += cfg.eval_every
            if t >= self.next_ckpt:
                self.checkpoint()
                self.next_ckpt += cfg.checkpoint_every
            return True

        def _on_rollout_end(self) -> None:
            if self.window:
                for key in ("success", "collision", "violation", "trapped"):
                    self.logger.record(
                        f"train/{key}_rate",
                        float(np.mean([w[key] for w in self.window])),
                    )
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
            meta = _metadata(cfg, task, {"timesteps": int(self.num_timesteps)})
            controller = LearnedController(task, self.model, meta)
            start = time.perf_counter()
            summary = evaluate(
                controller, cfg.eval_episodes, cfg.eval_seed, scenario=cfg.scenario
            )
            state["eval_time_s"] += time.perf_counter() - start
            state["last_eval_timesteps"] = int(self.num_timesteps)
            row = {
                "timesteps": int(self.num_timesteps),
                "wall_time_s": round(self.elapsed(), 1),
                **{k: v for k, v in summary.items() if k != "seeds"},
                "vector_field": {
                    k: state["baseline"][k]
                    for k in ("success_rate", "collision_rate", "violation_rate")
                },
            }
            for key in (
                "success_rate",
                "collision_rate",
                "violation_rate",
                "trapped_rate",
            ):
                self.logger.record(f"eval/{key}", summary[key])
                self.logger.record(f"eval/vector_field_{key}", state["baseline"][key])
            self.logger.record("eval/final_error_m", summary["final_error_m"])
            self.logger.dump(self.num_timesteps)
            with (run_dir / "evaluations.jsonl").open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            score = _score(summary)
            if score >= state["best_score"]:
                state["best_score"] = score
                state["best_timesteps"] = int(self.num_timesteps)
                _save_model(
                    self.model, run_dir / "model.zip", meta | {"validation": row}
                )
            if self.verbose or cfg.verbose:
                print(json.dumps(row))
            return summary

        def checkpoint(self) -> Path:
            ckpt_dir = run_dir / "checkpoints"
            ckpt_dir.mkdir(parents=True, exist_ok=True)
            path = ckpt_dir / f"ckpt_{self.num_timesteps}.zip"
            self.model.save(path)
            snapshot = dict(state)
            snapshot.update(
                timesteps=int(self.num_timesteps),
                next_eval=self.next_eval,
                next_ckpt=self.next_ckpt + cfg.checkpoint_every,
                wall_time_s=self.elapsed(),
                env_time_s=state["env_time_s"] + env.env_time_s - self.env_start_env,
                base_time_s=state["base_time_s"] + env.base_time_s - self.base_start,
            )
            path.with_suffix(".json").write_text(json.dumps(snapshot, indent=2) + "\n")
            return path

    return FormationCallback()


# ----------------------------------------------------------------------------- train
def build_model(cfg: TrainConfig, env: Any) -> Any:
    """A fresh SB3 ``PPO`` for ``env`` (a :class:`~agents.vec_env.FormationVecEnv`).

    The policy is :class:`~agents.features.FormationFeatures` (fixed normalisation) then
    tanh MLPs of ``cfg.net_arch`` for the Gaussian policy and the value function. Seeds
    torch globally with ``cfg.seed`` (the only place that does).
    """
    from stable_baselines3 import PPO
    from torch import nn

    from agents.features import FormationFeatures

    lr = cfg.learning_rate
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
            "features_extractor_class": FormationFeatures,
            "features_extractor_kwargs": {"n_agents": env.n_agents, "extra": env.extra},
            "net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)},
            "activation_fn": nn.Tanh,
            "log_std_init": cfg.log_std_init,
        },
        tensorboard_log=str(cfg.run_dir / "tb") if cfg.tensorboard else None,
        seed=cfg.seed,
        device="cpu",
        verbose=cfg.verbose,
    )


def export_model(source: Path, target: Path) -> Path:
    """Copy a saved SB3 model for shipping, without the run's local paths.

    SB3 stores the TensorBoard folder of the run (an absolute local path) in the
    model's ``data`` entry; a shipped model should not carry it, and loading never
    needs it.

    Args:
        source: the run's ``model.zip``.
        target: where to write the copy.

    Returns:
        ``target``.
    """
    with (
        zipfile.ZipFile(source) as zin,
        zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zout,
    ):
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data["tensorboard_log"] = None
                payload = json.dumps(data, indent=4).encode()
            zout.writestr(item, payload)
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
    """
    import torch
    from stable_baselines3 import PPO

    import formation_env
    from agents.controller import LearnedController
    from agents.evaluation import evaluate
    from agents.residual import make_base
    from agents.vec_env import FormationVecEnv

    torch.set_num_threads(cfg.torch_threads)
    run_dir = cfg.run_dir
    ckpt = _latest_checkpoint(run_dir) if cfg.resume else None
    if cfg.resume and ckpt is None:
        raise FileNotFoundError(
            f"--resume: no checkpoint in {run_dir / 'checkpoints'}; start the run "
            f"without --resume (or check --out / --run-name)"
        )
    if not cfg.resume and run_dir.exists() and any(run_dir.iterdir()):
        raise FileExistsError(
            f"run folder {run_dir} is not empty; pass --resume to continue it, or "
            f"choose another --run-name / --out"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")

    probe = formation_env.vector_env(1, scenario=cfg.scenario)
    task = probe.task
    base = make_base(task) if cfg.algo == "residual_ppo" else None
    env = FormationVecEnv(
        cfg.num_teams,
        base=base,
        residual_scale=cfg.residual_scale,
        scenario=cfg.scenario,
        **cfg.env_kwargs,
    )
    train_seed = TRAIN_SEED_BASE + 10_000 * cfg.seed

    if ckpt is not None:
        state = json.loads(ckpt.with_suffix(".json").read_text())
        model = PPO.load(ckpt, env=env, device="cpu", print_system_info=False)
        # Fresh starts after the resume point (seeded by the step count) instead of
        # replaying the first episodes of the run.
        env.seed(train_seed + state["timesteps"] % 9_000)
        _truncate_evaluations(run_dir / "evaluations.jsonl", state["timesteps"])
        remaining = max(0, cfg.total_timesteps - model.num_timesteps)
    else:
        baseline = evaluate(
            make_base(task), cfg.eval_episodes, cfg.eval_seed, scenario=cfg.scenario
        )
        state = {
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
        model = build_model(cfg, env)
        if cfg.init_from:
            _load_init_weights(model, cfg.init_from, cfg)
        # PPO(seed=...) seeded the env with `seed` (team b -> seed + b), which would
        # reuse evaluation seeds; the training teams start at TRAIN_SEED_BASE instead.
        env.seed(train_seed)
        remaining = cfg.total_timesteps
    state["baseline_vector_field"] = state["baseline"]

    callback = _make_callback(cfg, env, task, state)
    start = time.perf_counter()
    try:
        model.learn(
            remaining,
            callback=callback,
            progress_bar=cfg.progress_bar,
            reset_num_timesteps=ckpt is None,
            tb_log_name="ppo",
        )
    except KeyboardInterrupt:
        path = callback.checkpoint()
        print(
            f"\ninterrupted: checkpoint {path}; continue with --resume", file=sys.stderr
        )
        raise
    learn_time = time.perf_counter() - start
    callback.checkpoint()
    if state.get("last_eval_timesteps") != model.num_timesteps:
        callback.evaluate()  # the final weights compete for selection too
    wall = callback.elapsed()
    env_time = state["env_time_s"] + env.env_time_s - callback.env_start_env
    base_time = state["base_time_s"] + env.base_time_s - callback.base_start
    model.save(run_dir / "last_model.zip")

    # Final evaluation of the selected model with the scenario's defaults.
    controller = LearnedController(task, run_dir / "model.zip")
    final = evaluate(
        controller, cfg.final_episodes, cfg.final_seed, scenario=cfg.scenario
    )
    vf_final = evaluate(
        make_base(task), cfg.final_episodes, cfg.final_seed, scenario=cfg.scenario
    )
    meta = json.loads((run_dir / "model.json").read_text())
    meta.update(
        {
            "timesteps": meta.get("timesteps"),
            "total_timesteps": int(model.num_timesteps),
            "train_wall_time_s": round(wall, 1),
            "learn_wall_time_s_this_session": round(learn_time, 1),
            "env_time_s": round(env_time, 2),
            "env_share": round(env_time / wall, 4),
            "base_controller_share": round(base_time / wall, 4),
            "eval_time_s": round(state["eval_time_s"], 1),
            "evaluation": final | {"env_kwargs": {"scenario": cfg.scenario}},
            "evaluation_vector_field": vf_final,
            # Validation evaluations over training (also in evaluations.jsonl), so the
            # learning curve travels with the model.
            "history": [
                json.loads(line)
                for line in (run_dir / "evaluations.jsonl").read_text().splitlines()
                if line.strip()
            ],
        }
    )
    (run_dir / "model.json").write_text(json.dumps(meta, indent=2) + "\n")
    env.close()
    return RunResult(run_dir / "model.zip", meta, model)


def _truncate_evaluations(path: Path, timesteps: int) -> None:
    """Drop evaluation rows written after the checkpoint a run resumes from."""
    if not path.exists():
        return
    rows = [line for line in path.read_text().splitlines() if line.strip()]
    kept = [line for line in rows if json.loads(line)["timesteps"] <= timesteps]
    path.write_text("".join(line + "\n" for line in kept))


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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-train",
        description=(
            "Train PPO or residual PPO (parameter sharing over robots) on a "
            "formation_env scenario. Unset options take the scenario's preset "
            "(see agents.train.PRESETS)."
        ),
        argument_default=argparse.SUPPRESS,
    )
    docs = _field_docs()
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = docs.get(f.name, "") + f" (default without preset: {default!r})"
        help_text = help_text.replace("%", "%%")  # argparse formats help with %
        if isinstance(default, bool):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, help=help_text
            )
        elif isinstance(default, dict):
            parser.add_argument(flag, type=json.loads, metavar="JSON", help=help_text)
        elif isinstance(default, list):
            parser.add_argument(flag, type=int, nargs="+", help=help_text)
        elif f.name == "target_kl":
            parser.add_argument(flag, type=float, help=help_text)
        elif f.name in ("run_name", "init_from"):
            parser.add_argument(flag, type=str, help=help_text)
        else:
            parser.add_argument(flag, type=type(default), help=help_text)
    parser.add_argument(
        "--export",
        metavar="FOLDER",
        help="after training, copy model.zip/.json to "
        "FOLDER/<scenario>_<algo>.zip/.json "
        "(agents/pretrained holds the shipped ones)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point of ``formation-train``."""
    args = vars(_parser().parse_args(argv))
    export = args.pop("export", None)
    scenario = args.pop("scenario", TrainConfig.scenario)
    algo = args.pop("algo", TrainConfig.algo)
    try:
        cfg = make_config(scenario, algo, **args)
    except ValueError as error:
        print(f"formation-train: error: {error}", file=sys.stderr)
        return 2
    try:
        result = train(cfg)
    except (FileExistsError, FileNotFoundError) as error:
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
        f"in {meta['train_wall_time_s']:.0f} s "
        f"(env share {meta['env_share']:.1%}); model {result.model_path}"
    )
    if export:
        dest = Path(export)
        dest.mkdir(parents=True, exist_ok=True)
        stem = dest / f"{cfg.scenario}_{cfg.algo}"
        export_model(result.model_path, stem.with_suffix(".zip"))
        # The output folder is a local path; a shipped model should not carry it.
        exported = dict(meta, train_config=dict(meta["train_config"], out="runs"))
        stem.with_suffix(".json").write_text(json.dumps(exported, indent=2) + "\n")
        print(f"exported to {stem.with_suffix('.zip')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""One ``formation-train`` run, end to end (:func:`train`).

What a run does, top to bottom:

1. build the training env (:func:`agents.suite.training_env`): one slot per robot,
   shared policy, the preset's training kwargs; a residual ``algo`` adds the
   ``vector_field`` base controller;
2. build the model (:func:`agents.algorithms.build_model`), or resume the newest
   checkpoint (:mod:`agents.resume`), or start from another model's weights
   (:mod:`agents.surgery`) or from a teacher (:mod:`agents.distill`);
3. learn, with the callbacks of :mod:`agents.callbacks` (periodic evaluation,
   selection of ``model.zip``, checkpoints; one written on Ctrl-C and on an
   exception too);
4. evaluate the selected model on the final seeds with the scenario's *default* env
   kwargs (as the benchmark does) and write ``model.json`` beside ``model.zip``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from agents.algorithms import build_model
from agents.callbacks import BoundaryCallback, make_callbacks
from agents.distill import distill
from agents.distill_state import discard as discard_fit
from agents.resume import check_run_dir, fresh_state, resume_checkpoint
from agents.runstate import atomic_write, read_jsonl
from agents.suite import evaluate_config, scenario_task, training_env
from agents.surgery import load_init_weights
from agents.train_config import TRAIN_SEED_BASE, TrainConfig
from agents.train_meta import model_bytes

__all__ = ["RunResult", "train"]


@dataclass
class RunResult:
    """What :func:`train` returns."""

    model_path: Path
    """The selected model ``<run>/model.zip`` (its metadata is ``model.json``)."""
    metadata: dict
    """The content of ``model.json``."""
    model: Any
    """The final SB3 model (last weights, not necessarily the selected)."""


def train(cfg: TrainConfig) -> RunResult:
    """Run one training run end to end (see :mod:`agents.train`).

    Args:
        cfg: the configuration (:func:`agents.train_config.make_train_config`
            applies the scenario presets).

    Returns:
        The selected model's path and metadata, and the final SB3 model.

    Raises:
        FileExistsError: the run folder holds a finished or started run and
            ``resume`` is false (pick another ``run_name`` or pass ``--resume``).
        FileNotFoundError: ``resume`` with no run folder (or an empty one).
        ValueError: ``resume`` with settings other than the run's.
    """
    import torch

    torch.set_num_threads(cfg.torch_threads)
    task = scenario_task(cfg.scenario_names[0])
    _check_obstacles(cfg)
    env, base = training_env(cfg)
    cfg = _round_budget(cfg, env.num_envs)
    run_dir = cfg.run_dir
    check_run_dir(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    model, state = resume_checkpoint(cfg, env) if cfg.resume else (None, None)
    resumed = model is not None
    if model is None:
        state = fresh_state(cfg, task)
        model = _fresh_model(cfg, env, state)
    atomic_write(run_dir / "config.json", json.dumps(asdict(cfg), indent=2) + "\n")
    state["baseline_vector_field"] = state["baseline"]

    callbacks, boundary = make_callbacks(cfg, env, task, state, base)
    start = time.perf_counter()
    try:
        model.learn(
            max(0, cfg.total_timesteps - model.num_timesteps),
            callback=callbacks,
            progress_bar=cfg.progress_bar,
            reset_num_timesteps=not resumed,
            tb_log_name=cfg.algorithm,
        )
    except BaseException as error:  # Ctrl-C, or a crash (an evaluation, the env)
        _checkpoint_on_failure(boundary, error)
        raise
    learn_time = time.perf_counter() - start
    boundary.boundary(final=True)
    atomic_write(run_dir / "last_model.zip", model_bytes(model))
    meta = _finish(cfg, task, state, boundary, learn_time)
    discard_fit(run_dir)  # the run has ended: its DAgger samples are not needed
    env.close()
    return RunResult(run_dir / "model.zip", meta, model)


def _check_obstacles(cfg: TrainConfig) -> None:
    """Refuse a full-observation policy on a scenario whose robots observe discs.

    Its extractor reads the robots' fields only (:class:`agents.features.FormationFeatures`),
    so the obstacles would be invisible to it; the k-nearest one reads them.
    """
    if cfg.k_neighbours is not None:
        return
    for name in cfg.scenario_names:
        if "obstacles" in scenario_task(name).layout.slices:
            raise ValueError(
                f"scenario {name!r} has obstacles, which a full-observation policy "
                f"does not read; train a k-nearest one that sees them: --k-neighbours "
                f"K --obstacle-slots 4 (K <= the other robots; the general model uses "
                f"--k-neighbours 6 --obstacle-slots 4)"
            )


def _fresh_model(cfg: TrainConfig, env: Any, state: dict[str, Any]) -> Any:
    """A new run's model: fresh, from ``--init-from``'s weights, or distilled."""
    model = build_model(cfg, env)
    if cfg.init_from:
        load_init_weights(model, cfg.init_from, cfg)
    if cfg.distill_from:
        state["distill"] = distill(model, cfg)
    # SB3's seed=... seeded the env with `seed` (team b -> seed + b), which would
    # reuse evaluation seeds; the training teams start at TRAIN_SEED_BASE instead.
    env.seed(TRAIN_SEED_BASE + 10_000 * cfg.seed)
    atomic_write(cfg.run_dir / "evaluations.jsonl", "")
    return model


def _checkpoint_on_failure(boundary: BoundaryCallback, error: BaseException) -> None:
    """Keep the weights of a run that stops on Ctrl-C or an exception, and say so.

    Only the rollout in progress is lost: ``--resume`` continues from the checkpoint.
    A failure to write it is reported without hiding the original error.
    """
    try:
        path = boundary.write()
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


def _finish(
    cfg: TrainConfig,
    task: Any,
    state: dict[str, Any],
    boundary: BoundaryCallback,
    learn_time: float,
) -> dict[str, Any]:
    """Final evaluation of the selected model; write the complete ``model.json``."""
    from agents.controller import LearnedController
    from agents.model_file import write_metadata
    from agents.residual import make_base

    run_dir, clock = cfg.run_dir, boundary.clock
    wall, env_time, base_time = clock.elapsed(), clock.env_time(), clock.base_time()
    path = run_dir / "model.zip"
    final = evaluate_config(
        cfg,
        lambda env: LearnedController(env, path),
        cfg.final_episodes,
        cfg.final_seed,
    )
    base = cfg.base_factory() or make_base
    vf_final = evaluate_config(cfg, base, cfg.final_episodes, cfg.final_seed)
    meta = dict(LearnedController(task, path).metadata)
    steps = int(boundary.num_timesteps)
    meta.update(
        {
            "timesteps": meta.get("timesteps"),
            "total_timesteps": steps,
            "train_wall_time_s": round(wall, 1),
            "env_steps_per_s": round(steps / max(wall, 1e-9), 1),
            "learn_wall_time_s_this_session": round(learn_time, 1),
            "env_time_s": round(env_time, 2),
            "env_share": round(env_time / wall, 4),
            "base_controller_share": round(base_time / wall, 4),
            "eval_time_s": round(state["eval_time_s"], 1),
            "evaluation": final | {"env_kwargs": {"scenario": cfg.scenario}},
            # The key keeps its name in the file format; a residual run's is its base's.
            "evaluation_vector_field": vf_final,
            # Validation evaluations over training (also in evaluations.jsonl), so the
            # learning curve travels with the model.
            "history": read_jsonl(run_dir / "evaluations.jsonl", "evaluation"),
        }
        | ({"distill": state["distill"]} if state.get("distill") else {})
    )
    write_metadata(path, meta)
    return meta

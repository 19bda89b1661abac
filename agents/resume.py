"""Resuming a ``formation-train`` run: its folder, its state, its newest checkpoint.

A run folder holds ``config.json``, ``evaluations.jsonl``, ``model.zip`` and
``checkpoints/`` (:mod:`agents.runstate` writes each atomically). :func:`check_run_dir`
refuses to overwrite a started run and to resume one with settings that would change
its trajectory; :func:`resume_checkpoint` loads the newest complete checkpoint (model,
env mid-episode, random streams); :func:`fresh_state` is the bookkeeping of a new run.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from agents.algorithms import ALGORITHMS
from agents.distill_state import FOLDER as FIT_FOLDER
from agents.runstate import (
    atomic_write,
    find_checkpoints,
    read_jsonl,
    restore_random_state,
)
from agents.suite import evaluate_config
from agents.train_config import (
    RESUMABLE,
    TRAIN_SEED_BASE,
    TrainConfig,
    refuse_changed_settings,
)

__all__ = [
    "RESUMABLE",
    "check_run_dir",
    "fresh_state",
    "refuse_changed_settings",
    "resume_checkpoint",
    "truncate_evaluations",
]


def check_run_dir(cfg: TrainConfig) -> None:
    """Refuse to start over a started run, or to resume one with other settings.

    Raises:
        FileExistsError: the folder holds files and ``cfg.resume`` is false.
        FileNotFoundError: ``cfg.resume`` and no run folder.
        ValueError: ``cfg.resume`` with a setting outside :data:`RESUMABLE` changed.
    """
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
    refuse_changed_settings(saved, cfg, "its config.json")


def fresh_state(cfg: TrainConfig, task: Any) -> dict[str, Any]:
    """The bookkeeping of a new run, with the ``vector_field`` validation baseline."""
    from agents.residual import make_base

    baseline = evaluate_config(
        cfg, cfg.base_factory() or make_base, cfg.eval_episodes, cfg.eval_seed
    )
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


def resume_checkpoint(cfg: TrainConfig, env: Any) -> tuple[Any, dict[str, Any] | None]:
    """Load the newest complete, loadable checkpoint into ``env``.

    Returns ``(None, None)`` when there is none (the run then starts over, warned).
    """
    sb3_class = ALGORITHMS[cfg.algorithm].sb3_class
    run_dir = cfg.run_dir
    found, skipped = find_checkpoints(run_dir)
    for line in skipped:
        warnings.warn(f"--resume: skipping {line}", RuntimeWarning, stacklevel=3)
    for ckpt in found:
        try:
            model = sb3_class.load(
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
        truncate_evaluations(run_dir / "evaluations.jsonl", ckpt.timesteps)
        print(f"formation-train: resuming from {ckpt.zip_path}", file=sys.stderr)
        return model, state
    # A run stopped in its DAgger fit has no PPO checkpoint yet, but keeps its rounds.
    fit = (run_dir / FIT_FOLDER / "progress.json").is_file()
    warnings.warn(
        f"--resume: no complete checkpoint in {run_dir / 'checkpoints'}; "
        + ("the DAgger fit goes on from its last complete round" if fit else
           "starting the run over"),
        RuntimeWarning,
        stacklevel=3,
    )  # fmt: skip
    return None, None


def truncate_evaluations(path: Path, timesteps: int) -> None:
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

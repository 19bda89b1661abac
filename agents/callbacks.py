"""The SB3 callbacks of a ``formation-train`` run, composed with SB3's ``CallbackList``.

* :class:`TrainingMetricsCallback` logs the training episodes' rates and the share
  of wall time spent in the env and in the base controller;
* :class:`BoundaryCallback` evaluates on the validation seeds, keeps the best model
  (``model.zip``) and writes checkpoints.

Evaluations and checkpoints happen at rollout boundaries (before a rollout is
collected, after the previous update), at the first boundary at or after each
multiple of ``eval_every`` / ``checkpoint_every``. There the whole training state is
small and consistent (no half-filled rollout buffer), so a checkpoint resumes the
run exactly; the latest boundary is kept in memory for Ctrl-C.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from agents.runstate import pickle_state, write_checkpoint
from agents.suite import evaluate_config
from agents.train_meta import model_bytes, model_metadata, save_model

__all__ = [
    "BoundaryCallback",
    "RunClock",
    "TrainingMetricsCallback",
    "make_callbacks",
    "score",
]


def score(summary: dict[str, Any]) -> float:
    """The validation score that selects the model (higher is better)."""
    # Collisions weigh five times a lost success: safety first when picking a model;
    # an episode inside 0.98 d (a violation) weighs as much as a lost success.
    return (
        summary["success_rate"]
        - 5.0 * summary["collision_rate"]
        - summary["violation_rate"]
    )


class RunClock:
    """Wall, env and base-controller time of a run, over its sessions [s].

    Args:
        state: the run's bookkeeping (``wall_time_s``, ``env_time_s`` and
            ``base_time_s`` of the sessions before this one).
        env: the training env (its ``env_time_s`` and ``base_time_s`` counters).
    """

    def __init__(self, state: dict[str, Any], env: Any) -> None:
        self.state, self.env = state, env
        self.learn_start = time.perf_counter()
        self.env_start_env = env.env_time_s
        self.base_start = env.base_time_s

    def elapsed(self) -> float:
        """Training wall time of the run so far [s]."""
        return self.state["wall_time_s"] + time.perf_counter() - self.learn_start

    def env_time(self) -> float:
        """Time spent stepping the env so far [s]."""
        return self.state["env_time_s"] + self.env.env_time_s - self.env_start_env

    def base_time(self) -> float:
        """Time spent in the residual's base controller so far [s]."""
        return self.state["base_time_s"] + self.env.base_time_s - self.base_start


class TrainingMetricsCallback(BaseCallback):
    """Rates of the training episodes and time shares, logged per rollout."""

    def __init__(self, clock: RunClock) -> None:
        super().__init__()
        self.clock = clock
        self.window: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            team = info.get("formation_episode")
            if team is not None:
                self.window.append(team)
        return True

    def _on_rollout_end(self) -> None:
        if self.window:
            for key in ("success", "collision", "violation", "trapped"):
                rate = float(np.mean([w[key] for w in self.window]))
                self.logger.record(f"train/{key}_rate", rate)
            self.window = self.window[-200:]
        wall = max(self.clock.elapsed(), 1e-9)
        self.logger.record("time/env_share", self.clock.env_time() / wall)
        self.logger.record("time/base_share", self.clock.base_time() / wall)


class BoundaryCallback(BaseCallback):
    """Evaluations, model selection and checkpoints at rollout boundaries.

    Args:
        cfg: the run's :class:`agents.train_config.TrainConfig`.
        task: the ``TaskInfo`` of the run's (first) scenario.
        state: the run's bookkeeping (updated in place; saved in checkpoints).
        base: the residual's base controller, or ``None``.
        clock: the run's :class:`RunClock`.
    """

    def __init__(
        self, cfg: Any, task: Any, state: dict[str, Any], base: Any, clock: RunClock
    ) -> None:
        super().__init__()
        self.cfg, self.task, self.state, self.base = cfg, task, state, base
        self.clock = clock
        self.next_eval = state["next_eval"]
        self.next_ckpt = state["next_ckpt"]
        self.capture: tuple[int, bytes, bytes, dict] | None = None
        self.written: int | None = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        self.boundary()

    def boundary(self, final: bool = False) -> None:
        """Evaluate and checkpoint where due (always both when ``final``)."""
        cfg = self.cfg
        t = int(self.num_timesteps)
        last = self.state.get("last_eval_timesteps")
        if (cfg.eval_every and t >= self.next_eval) or (final and last != t):
            self.evaluate()
        while cfg.eval_every and self.next_eval <= t:
            self.next_eval += cfg.eval_every
        due = final or t >= self.next_ckpt
        while self.next_ckpt <= t:
            self.next_ckpt += cfg.checkpoint_every
        self.capture = self.take()
        if due:
            self.write()

    def evaluate(self) -> dict[str, Any]:
        """One evaluation: logged, appended to ``evaluations.jsonl``, best model kept."""
        cfg, state = self.cfg, self.state
        summary, row = self._evaluate_now()
        self.logger.dump(self.num_timesteps)
        with (cfg.run_dir / "evaluations.jsonl").open("a") as fh:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        if score(summary) >= state["best_score"]:
            state["best_score"] = score(summary)
            state["best_timesteps"] = int(self.num_timesteps)
            extra = {"timesteps": row["timesteps"]}
            meta = model_metadata(cfg, self.task, extra, self.base)
            save_model(
                self.model, cfg.run_dir / "model.zip", meta | {"validation": row}
            )
        if self.verbose or cfg.verbose:
            print(json.dumps(row))
        return summary

    def _evaluate_now(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The current weights on the validation seeds: the summary and its row."""
        from agents.controller import LearnedController

        cfg, state, model = self.cfg, self.state, self.model
        t = int(model.num_timesteps)
        meta = model_metadata(cfg, self.task, {"timesteps": t}, self.base)
        start = time.perf_counter()
        summary = evaluate_config(
            cfg,
            lambda env: LearnedController(env, model, meta),
            cfg.eval_episodes,
            cfg.eval_seed,
        )
        state["eval_time_s"] += time.perf_counter() - start
        state["last_eval_timesteps"] = t
        baseline = state["baseline"]
        row = {
            "timesteps": t,
            "wall_time_s": round(self.clock.elapsed(), 1),
            **{k: v for k, v in summary.items() if k != "seeds"},
            "vector_field": {
                k: baseline[k]
                for k in ("success_rate", "collision_rate", "violation_rate")
            },
        }
        for key in ("success_rate", "collision_rate", "violation_rate", "trapped_rate"):
            self.logger.record(f"eval/{key}", summary[key])
            self.logger.record(f"eval/vector_field_{key}", baseline[key])
        self.logger.record("eval/final_error_m", summary["final_error_m"])
        return summary, row

    def take(self) -> tuple[int, bytes, bytes, dict]:
        """The training state now: model bytes, env + random state, bookkeeping."""
        clock = self.clock
        info = dict(
            self.state,
            next_eval=self.next_eval,
            next_ckpt=self.next_ckpt,
            wall_time_s=clock.elapsed(),
            env_time_s=clock.env_time(),
            base_time_s=clock.base_time(),
        )
        info = json.loads(json.dumps(info))  # a copy, frozen now
        blob = pickle_state(clock.env)
        return int(self.num_timesteps), model_bytes(self.model), blob, info

    def write(self) -> Path | None:
        """Write the latest boundary's state as a checkpoint (once)."""
        if self.capture is None:
            return None
        t, payload, blob, info = self.capture
        path = write_checkpoint(
            self.cfg.run_dir / "checkpoints", t, payload, blob, info
        )
        self.written = t
        return path


def make_callbacks(
    cfg: Any, env: Any, task: Any, state: dict[str, Any], base: Any
) -> tuple[CallbackList, BoundaryCallback]:
    """The run's callbacks as one ``CallbackList``, and its :class:`BoundaryCallback`.

    The clock starts now: call this right before ``learn``.

    Returns:
        ``(callbacks, boundary)``: pass ``callbacks`` to ``learn``; ``boundary``
        takes the final evaluation and the checkpoint on a failure.
    """
    clock = RunClock(state, env)
    boundary = BoundaryCallback(cfg, task, state, base, clock)
    return CallbackList([TrainingMetricsCallback(clock), boundary]), boundary

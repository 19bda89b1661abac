"""Behaviour cloning with DAgger: a plain policy that starts from a teacher's behaviour.

PPO from scratch on the tight triangle learns to cut inside ``d`` (and collides in 2 %
of fresh episodes), and a plain ``mix`` policy from scratch did not learn within an
hour. ``formation-train --algo ppo --distill-from TEACHER`` first fits the fresh
policy to a teacher controller on the run's scenarios, DAgger-style (Ross, Gordon and
Bagnell, "A reduction of imitation learning and structured prediction to no-regret
online learning", 2011):

* round 0 rolls out the teacher and records, every ``STRIDE`` steps, each robot's
  policy input and the teacher's action;
* each later round rolls out the student (its deterministic action) and labels the
  states *it* visits with the teacher's action, so the student learns to recover
  from its own mistakes;
* after every round the policy's mean action is refit (mean squared error, Adam) on
  all samples so far.

The rollouts use each scenario's own settings (``dt = 0.01 s``, the benchmark's
task), on seeds from :data:`DISTILL_SEED_BASE` (apart from every evaluation and
training seed). PPO then trains on from the fitted policy. A plain student
(``--algo ppo``) runs no base controller at acting time; a residual student
(``--algo residual_ppo``) fits the residual that takes its own base to the teacher's
action (:func:`residual_target`): the way to copy a residual model into a smaller
network (``--features-width``, ``--net-arch``). The teacher is a model file
(``.zip``, e.g. a residual PPO model, given with or without its suffix) or any
controller name (``residual_ppo``: the shipped model of each scenario).
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

from agents.distill_state import resume_fit, save_round
from agents.train_meta import model_metadata

__all__ = ["DISTILL_SEED_BASE", "STRIDE", "distill", "residual_target", "teacher_file"]

DISTILL_SEED_BASE = 5_000_000
"""First seed of the distillation rollouts (training starts at 1 000 000 + 10 000 x seed,
evaluation seeds are below 1 000 000)."""

STRIDE = 5
"""Record every ``STRIDE``-th step of a rollout (consecutive steps are near copies)."""

EPOCHS = 8
"""Passes over all samples after each round."""

MINIBATCH = 2048
"""Samples per gradient step of the fit."""

LEARNING_RATE = 1e-3
"""Adam step size of the fit."""


def teacher_file(source: str) -> Any:
    """The model ``.zip`` a ``--distill-from`` value names, or ``None`` for a name.

    A path with or without its ``.zip`` suffix is a file (as for
    :func:`agents.controller.load_model`); an installed controller name is a name
    even where a file of that name lies beside.
    """
    from agents.model_file import model_zip
    from formation_env.policy import available_controllers

    if str(source).endswith(".zip"):
        return model_zip(source)
    return None if source in available_controllers() else model_zip(source)


def residual_target(
    target: np.ndarray,
    base: np.ndarray,
    scale: float,
    weight: np.ndarray | None = None,
) -> np.ndarray:
    """The residual output that takes ``base`` to the teacher's action ``target``.

    A residual student acts ``clip(base + w scale * clip(r, -1, 1), -1, 1)``, so it
    fits ``r = (target - base) / (w scale)``, clipped to the residual's range
    ``[-1, 1]`` (beyond it the action cannot follow the teacher anyway); ``w`` is the
    settle's weight (:func:`agents.residual.fade_weight`), and where it is 0 the
    action does not depend on ``r``, whose label is then 0.

    Args:
        target: ``(..., 2)`` the teacher's normalised actions.
        base: ``(..., 2)`` the student's base actions.
        scale: the student's residual bound [``u_max``], positive.
        weight: ``(..., 1)`` the student's residual weights, or ``None`` (1).

    Raises:
        ValueError: ``scale`` is not a positive finite number.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(
            f"scale must be a positive finite residual bound [u_max], got {scale!r}; "
            f"a residual model's is its metadata's residual_scale (e.g. 0.5)"
        )
    residual = np.asarray(target, np.float64) - base
    if weight is None:
        residual = residual / scale
    else:
        bound = weight * scale
        residual = np.divide(
            residual, bound, out=np.zeros_like(residual), where=bound > 0.0
        )
    return np.clip(residual, -1.0, 1.0).astype(np.float32)


def _teacher(source: str, env: Any) -> Any:
    """The teacher controller of ``env``: a model file or a controller name."""
    from formation_env.policy import load_controller

    path = teacher_file(source)
    if path is not None:
        from agents.controller import LearnedController

        return LearnedController(env, path, check_task=False)
    return load_controller(source, env)


class _Recorder:
    """Acts for one rollout and records ``(policy input, teacher action)`` pairs.

    Args:
        env: the rollout's ``vector_env`` (finished environments are not recorded).
        teacher: the teacher controller.
        student: the policy being fitted, as a
            :class:`agents.controller.LearnedController` (the acting pipeline: its
            input, its clipped deterministic action).
        acts: the student acts (else the teacher does).
    """

    def __init__(self, env: Any, teacher: Any, student: Any, acts: bool) -> None:
        self.env, self.teacher, self.student, self.acts = env, teacher, student, acts
        self.inputs: list[np.ndarray] = []
        self.targets: list[np.ndarray] = []
        self._calls = 0

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Teacher's labels recorded; the student's (or teacher's) actions returned."""
        target = np.asarray(self.teacher.act_batch(observations), np.float32)
        inputs, base = self.student.policy_input(observations)
        weight = self.student.fade(observations)
        if self._calls % STRIDE == 0:
            label = target
            if base is not None:  # a residual student fits its residual's output
                scale = self.student.residual_scale
                label = residual_target(target, base, scale, weight)
            live = ~np.asarray(self.env.done, bool)
            self.inputs.append(inputs[live].reshape(-1, inputs.shape[-1]))
            self.targets.append(label[live].reshape(-1, 2))
        self._calls += 1
        return self.student.act_input(inputs, base, weight) if self.acts else target


def _collect(
    cfg: Any,
    model: Any,
    meta: dict[str, Any],
    round_: int,
    teams: list[tuple[str, int]],
) -> Any:
    """One round over every scenario: samples and the success rate per scenario."""
    import formation_env
    from agents.controller import LearnedController
    from formation_env.rollout import rollout

    inputs, targets, success = [], [], {}
    for index, (name, count) in enumerate(teams):
        env = formation_env.vector_env(count, scenario=name, autoreset=False)
        student = LearnedController(env, model, meta, check_task=False)
        recorder = _Recorder(env, _teacher(cfg.distill_from, env), student, round_ > 0)
        seed = DISTILL_SEED_BASE + 100_000 * round_ + 1_000 * index + 10 * cfg.seed
        episodes = rollout(recorder, env, seed=seed)
        success[name] = float(np.mean([bool(e.metrics["success"]) for e in episodes]))
        inputs += recorder.inputs
        targets += recorder.targets
    return np.concatenate(inputs), np.concatenate(targets), success


def _fit(policy: Any, inputs: np.ndarray, targets: np.ndarray, seed: int) -> float:
    """Refit the policy's mean action on all samples; returns the last epoch's MSE."""
    import torch

    x, y = torch.as_tensor(inputs), torch.as_tensor(targets)
    params = [
        p
        for name, p in policy.named_parameters()
        if not name.startswith(("value_net", "mlp_extractor.value_net"))
        and name != "log_std"
    ]
    optimiser = torch.optim.Adam(params, lr=LEARNING_RATE)
    generator = torch.Generator().manual_seed(seed)
    loss_sum = 0.0
    for _ in range(EPOCHS):
        order = torch.randperm(len(x), generator=generator)
        loss_sum, batches = 0.0, 0
        for start in range(0, len(x), MINIBATCH):
            pick = order[start : start + MINIBATCH]
            mean = policy.action_net(
                policy.mlp_extractor.forward_actor(policy.extract_features(x[pick]))
            )
            loss = torch.mean((mean - y[pick]) ** 2)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            loss_sum, batches = loss_sum + loss.item(), batches + 1
        loss_sum /= max(1, batches)
    return loss_sum


def distill(model: Any, cfg: Any) -> dict[str, Any]:
    """Fit ``model``'s policy to the teacher ``cfg.distill_from`` (DAgger rounds).

    Args:
        model: the fresh SB3 PPO model (plain, or residual: then the samples'
            targets are :func:`residual_target`'s, over the student's own base).
        cfg: the :class:`agents.train_config.TrainConfig` (``distill_from``,
            ``distill_rounds``, the scenarios and their teams, the input layout).
            Each round is kept in the run folder; with ``cfg.resume`` a fit kept
            there goes on after its last complete round (:mod:`agents.distill_state`).

    Returns:
        A record for the model's metadata: teacher, samples, the fit's mean squared
        error per round, and the teacher's (round 0) and the student's (later
        rounds) success rate per scenario on the rollouts, and the fit's wall time
        (``wall_time_s`` [s]).
    """
    from agents.suite import MIX, parse_scenarios
    from agents.suite import scenario_task as get_task_of

    teams = (
        parse_scenarios(cfg.scenarios)
        if cfg.scenario == MIX
        else [(cfg.scenario, cfg.num_teams)]
    )
    meta = model_metadata(cfg, get_task_of(teams[0][0]), {})
    policy = model.policy
    policy.set_training_mode(True)
    started = time.perf_counter()
    kept = resume_fit(cfg, policy)
    if kept is None:
        inputs = np.empty((0, policy.observation_space.shape[0]), np.float32)
        targets = np.empty((0, 2), np.float32)
        record, first, before = _new_record(cfg), 0, 0.0
    else:  # a resumed run: go on after its last complete round
        inputs, targets, record = kept.inputs, kept.targets, kept.record
        first, before = kept.round + 1, kept.elapsed_s
        print(
            f"formation-train: DAgger resumes after round {kept.round}", file=sys.stderr
        )
    for round_ in range(first, cfg.distill_rounds + 1):
        x, y, success = _collect(cfg, model, meta, round_, teams)
        inputs, targets = np.concatenate([inputs, x]), np.concatenate([targets, y])
        mse = _fit(policy, inputs, targets, cfg.seed + round_)
        actor = "teacher" if round_ == 0 else "student"
        record["rounds"].append(
            {
                "actor": actor,
                "success": success,
                "samples": int(len(inputs)),
                "mse": mse,
            }
        )
        # PPO's clock starts after the fit: the fit's own time is kept here.
        record["wall_time_s"] = round(before + time.perf_counter() - started, 1)
        save_round(cfg, policy, round_, (x, y), record)
        # A round takes minutes on a mixture: say where the fit is.
        print(
            f"formation-train: DAgger round {round_}/{cfg.distill_rounds} ({actor}'s "
            f"rollouts): mean success {np.mean(list(success.values())):.2f}, "
            f"{len(inputs)} samples, fit MSE {mse:.2e}",
            file=sys.stderr,
            flush=True,
        )
    policy.set_training_mode(False)
    return record


def _new_record(cfg: Any) -> dict[str, Any]:
    """The record of a fit that starts: its teacher (and the teacher file's hash)."""
    record: dict[str, Any] = {"teacher": cfg.distill_from, "rounds": []}
    path = teacher_file(cfg.distill_from)
    if path is not None:
        from agents.runstate import sha256_file

        # The file may be replaced later (a newer shipped model): keep which it was.
        record["teacher_sha256"] = sha256_file(path)
    return record

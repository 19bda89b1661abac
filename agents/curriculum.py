"""Staged training: a curriculum is a list of runs, each starting from the last one.

``formation-train --curriculum NAME`` runs the stages of :data:`CURRICULA` ``[NAME]``
in order. Stage ``i`` is an ordinary run (its folder ``<out>/<NAME>__<seed>__<i>_<stage>``
holds the model, evaluations, TensorBoard logs and checkpoints) whose weights start
from the previous stage's selected model (``--init-from``). The stages change what
one fixed mixture cannot: the scenarios and their weights, the reward, the residual's
authority, the learning rate, and, for a plain policy, a behaviour-cloning start
(``--distill-from``, :mod:`agents.distill`).

A stopped curriculum continues where it stopped: finished stages (their
``model.json`` holds the final evaluation) are skipped, a started one resumes from its
latest checkpoint. The shipped general models are the last stages of these
curricula; each stage's exact settings are in its ``model.json`` (``command``,
``train_config``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from agents.model_file import ModelLoadError, read_metadata
from agents.train_config import TrainConfig, make_train_config
from agents.trainer import RunResult, train

__all__ = [
    "Stage",
    "Curriculum",
    "CURRICULA",
    "run_curriculum",
    "stage_configs",
    "stage_dirs",
]


@dataclass(frozen=True)
class Stage:
    """One run of a curriculum.

    Attributes:
        name: short label (part of the run folder).
        overrides: :class:`agents.train_config.TrainConfig` fields over the preset of the
            curriculum's ``(scenario, algo)``.
        from_previous: start from the previous stage's selected model.
        previous_as: how the previous model is used: ``"init_from"`` (its weights,
            the same network) or ``"distill_from"`` (the teacher of a DAgger fit,
            any network: a smaller copy).
    """

    name: str
    overrides: dict[str, Any] = field(default_factory=dict)
    from_previous: bool = True
    previous_as: str = "init_from"

    def __post_init__(self) -> None:
        if self.previous_as not in ("init_from", "distill_from"):
            raise ValueError(
                f"Stage {self.name!r}: previous_as must be 'init_from' or "
                f"'distill_from', got {self.previous_as!r}"
            )


@dataclass(frozen=True)
class Curriculum:
    """Stages of one ``(scenario, algo)``, run in order."""

    name: str
    scenario: str
    algo: str
    stages: tuple[Stage, ...]
    doc: str = ""


# The sixteen scenarios of the standard suite, weighted towards those the vector field
# fails (robot slots: teams x n).
_SUITE = [
    "pair:6",
    "paper_exp1:2",
    "paper_exp2:2",
    "saddle_trap:4",
    "pseudo_saddle:4",
    "triangle:24",
    "triangle_loose:4",
    "square:24",
    "pentagon:20",
    "hexagon:16",
    "line:32",
    "swap:8",
    "crowd10:12",
    "crowd30:3",
    "corridor:12",
    "obstacle_field:8",
]
_HALF_SUITE = [
    f"{entry.split(':')[0]}:{max(1, int(entry.split(':')[1]) // 2)}" for entry in _SUITE
]
# Faster convergence pays: a larger bonus per step in formation, a longer horizon.
_STAGE2_ENV = {"reward_formation": 0.5}
_SUITE_STAGE = {
    "scenarios": _SUITE,
    "obstacle_slots": 4,
    "env_kwargs": _STAGE2_ENV,
    "gamma": 0.995,
    "learning_rate": 2e-4,
    "total_timesteps": 8_000_000,
    "eval_episodes": 16,
    "checkpoint_every": 1_000_000,
}

# The general models ship as copies into a DeepSets branch half as wide (32 features
# a slot): DAgger from the previous stage's model on the whole suite, no PPO after it.
# The copy acts in about 0.7 of the time (the speed target of docs/speed.md), with the
# same fresh-seed results within noise (docs/training.md).
_SMALL_STAGE = {
    "scenarios": _SUITE,
    "obstacle_slots": 4,
    "features_width": 32,
    "distill_rounds": 4,
    "total_timesteps": 0,
}

CURRICULA: dict[str, Curriculum] = {
    c.name: c
    for c in (
        Curriculum(
            "mix_residual_ppo",
            "mix",
            "residual_ppo",
            (
                Stage("mixture", {}, from_previous=False),
                Stage("suite", _SUITE_STAGE),
                Stage("small", _SMALL_STAGE, previous_as="distill_from"),
            ),
            "The general residual model: the 12-scenario mixture from scratch (the "
            "mix preset), then the whole suite with obstacle slots and a "
            "faster-convergence reward, then a copy into a half-width DeepSets "
            "branch (DAgger).",
        ),
        Curriculum(
            "mix_ppo",
            "mix",
            "ppo",
            (
                Stage(
                    "distill",
                    _SUITE_STAGE
                    | {
                        "scenarios": _HALF_SUITE,
                        "distill_from": "residual_ppo",
                        "log_std_init": -1.5,
                        "env_kwargs": _STAGE2_ENV | {"reward_distance": 5.0},
                        "total_timesteps": 3_000_000,
                        "eval_every": 1_000_000,
                    },
                    from_previous=False,
                ),
                Stage("small", _SMALL_STAGE, previous_as="distill_from"),
            ),
            "The general plain model: DAgger from the shipped residual models "
            "(residual_ppo of each scenario), then PPO on the whole suite, then a "
            "copy into a half-width DeepSets branch (DAgger).",
        ),
        Curriculum(
            "triangle_ppo",
            "triangle",
            "ppo",
            (
                Stage(
                    "distill",
                    {
                        "distill_from": "residual_ppo",
                        "distill_rounds": 8,
                        "log_std_init": -1.5,
                        "learning_rate": 3e-4,
                        "total_timesteps": 2_000_000,
                    },
                    from_previous=False,
                ),
                Stage(
                    "distance",
                    {
                        "env_kwargs": {"reward_distance": 20.0},
                        "learning_rate": 2e-4,
                        "total_timesteps": 4_000_000,
                    },
                ),
            ),
            "Plain PPO on the triangle: DAgger from the shipped residual model, "
            "then PPO with a 20x penalty for entering d.",
        ),
    )
}
"""The curricula by name (``formation-train --curriculum NAME``)."""


def stage_dirs(name: str, out: str | Path = "runs", seed: int = 0) -> list[Path]:
    """The run folders of a curriculum's stages, in order."""
    cur = _get(name)
    return [
        Path(out) / f"{cur.name}__{seed}__{i}_{stage.name}"
        for i, stage in enumerate(cur.stages)
    ]


def _get(name: str) -> Curriculum:
    if name not in CURRICULA:
        raise ValueError(f"unknown curriculum {name!r}; known: {sorted(CURRICULA)}")
    return CURRICULA[name]


def _finished(run_dir: Path) -> bool:
    """A stage whose ``model.json`` holds the final evaluation ended."""
    try:
        return "evaluation" in read_metadata(run_dir / "model.zip")
    except ModelLoadError:  # missing or torn: the stage runs (or resumes) again
        return False


def stage_configs(name: str, **common: Any) -> list[TrainConfig]:
    """The :class:`agents.train_config.TrainConfig` of every stage, in order.

    ``init_from`` (or ``distill_from``, see :class:`Stage`) of a stage that starts
    from the previous one points at that stage's ``model.zip``.

    Args:
        name: a key of :data:`CURRICULA`.
        **common: fields applied to every stage (``out``, ``seed``, ``progress_bar``,
            ``tensorboard``, ``torch_threads``, ``verbose``).
    """
    cur = _get(name)
    dirs = stage_dirs(name, common.get("out", "runs"), common.get("seed", 0))
    configs = []
    for i, stage in enumerate(cur.stages):
        overrides = dict(stage.overrides) | dict(common) | {"run_name": dirs[i].name}
        if stage.from_previous and i:
            overrides[stage.previous_as] = str(dirs[i - 1] / "model.zip")
        configs.append(make_train_config(cur.scenario, cur.algo, **overrides))
    return configs


def run_curriculum(name: str, **common: Any) -> RunResult | None:
    """Run (or continue) every stage of a curriculum; returns the last stage's result.

    Args:
        name: a key of :data:`CURRICULA`.
        **common: see :func:`stage_configs`.

    Returns:
        The :class:`agents.trainer.RunResult` of the last stage (``None`` for a stage
        that had finished before, whose model is in its folder).
    """
    result = None
    for cfg in stage_configs(name, **common):
        if _finished(cfg.run_dir):
            meta = read_metadata(cfg.run_dir / "model.zip")
            result = RunResult(cfg.run_dir / "model.zip", meta, None)
            continue
        result = train(replace(cfg, resume=cfg.run_dir.exists()))
    return result

"""The ``ppo`` and ``residual_ppo`` controller presets (shipped pretrained models).

``ppo(env_or_task)`` and ``residual_ppo(env_or_task)`` load a model shipped in
``agents/pretrained/`` for the task:

1. ``<scenario>_<algo>.zip`` (with its ``.json``) when one is shipped for the task's
   scenario: a model shipped for one scenario wins over a general one;
2. else a general k-nearest model (``mix_<algo>.zip``) whose task family covers the
   task (:func:`agents.controller.family_problems`), whatever its scenario and team
   size: a registered scenario of your own, ``crowd64``, ``crowd100`` or
   ``parallel_env(n_agents=7)`` without a scenario;
3. else :class:`~agents.controller.NoPretrainedModel` (a ``LookupError``: the
   benchmark shows "not available"), naming why no shipped model covers the task.

``model=`` picks a model instead: a shipped name (``"mix_residual_ppo"``,
``"triangle_ppo"``, ...; see :func:`shipped`) or the path of a ``.zip`` saved by
``formation-train`` (an existing path wins over a shipped name). The benchmark finds
both presets through the ``formation_env.controllers`` entry points.

Loading a model unpickles nothing by default (see :mod:`agents.controller`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from agents.controller import (
    LearnedController,
    ModelLoadError,
    NoPretrainedModel,
    family_problems,
)
from agents.model_file import knn_slots
from agents.suite import MIX
from formation_env.policy import get_task

__all__ = [
    "PRETRAINED_DIR",
    "pretrained",
    "pretrained_path",
    "resolve_model",
    "shipped",
    "ppo",
    "residual_ppo",
]

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
"""Folder of the shipped models."""

ALGOS = ("residual_ppo", "ppo")
"""Suffixes of the shipped models' names (the longer first: ``mix_residual_ppo``)."""


def _metadata(path: Path) -> dict[str, Any]:
    """A shipped model's metadata for the lookup ({} when unreadable).

    Loading reads and checks it again and reports a broken file; the lookup only
    skips it.
    """
    try:
        meta = json.loads(path.with_suffix(".json").read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _covered(path: Path) -> list[str]:
    """Scenarios a general (k-nearest) model's metadata says it was trained on."""
    covered = _metadata(path).get("scenarios")
    if not isinstance(covered, list):
        return []
    return [s for s in covered if isinstance(s, str)]


def _split(path: Path) -> tuple[str, str] | None:
    """``mix_residual_ppo.zip`` -> ``("mix", "residual_ppo")`` (``None``: no algo)."""
    for algo in ALGOS:
        suffix = "_" + algo
        if path.stem.endswith(suffix):
            return path.stem[: -len(suffix)], algo
    return None


def shipped() -> dict[str, Path]:
    """The shipped models by name (the ``.zip``'s stem): ``"mix_ppo" -> path``."""
    return {p.stem: p for p in sorted(PRETRAINED_DIR.glob("*.zip")) if _split(p)}


def pretrained() -> dict[tuple[str, str], Path]:
    """The shipped models by the scenarios they were trained on.

    Returns:
        ``(scenario, algo) -> path of the .zip``: a scenario's own model, else the
        general model trained on it (a model shipped for one scenario wins). A
        general model covers more tasks than these (see :func:`pretrained_path`).
    """
    specific: dict[tuple[str, str], Path] = {}
    general: dict[tuple[str, str], Path] = {}
    for path in shipped().values():
        stem, algo = _split(path)
        if stem == MIX:
            for scenario in _covered(path):
                general[(scenario, algo)] = path
        else:
            specific[(stem, algo)] = path
    return general | specific


def _general(algo: str) -> list[Path]:
    """The shipped general (k-nearest) models of an algorithm."""
    return [
        path
        for path in shipped().values()
        if _split(path) == (MIX, algo) and knn_slots(_metadata(path)) is not None
    ]


def pretrained_path(env_or_task: Any, algo: str) -> Path:
    """The shipped model for a task: its scenario's own, else a general one covering it.

    Args:
        env_or_task: an env, its ``TaskInfo``, or a scenario name (``None``: a task
            without a scenario, at the defaults).
        algo: ``"ppo"`` or ``"residual_ppo"``.

    Raises:
        NoPretrainedModel: no shipped model covers the task (the message says why
            for each general model, and how to train one).
    """
    task = _task_of(env_or_task, algo)
    own = PRETRAINED_DIR / f"{task.scenario}_{algo}.zip"
    if task.scenario not in (None, MIX) and own.is_file():
        return own
    reasons = []
    for path in _general(algo):
        problems = family_problems(_metadata(path), task)
        if not problems:
            return path
        reasons.append(f"{path.stem}: {'; '.join(problems)}")
    why = f": {' | '.join(reasons)}" if reasons else ""
    raise NoPretrainedModel(
        f"no pretrained {algo} model for scenario {task.scenario!r} "
        f"({task.n_agents} robots), none shipped covers it{why}; train one with "
        f"`formation-train --scenario {task.scenario or '<name>'} --algo {algo}` "
        f"and pass model=<run folder>/model.zip"
    )


def _task_of(env_or_task: Any, algo: str) -> Any:
    """The ``TaskInfo`` of an env, a task or a scenario name (at its defaults)."""
    if env_or_task is not None and not isinstance(env_or_task, str):
        return get_task(env_or_task)
    import formation_env

    kwargs = {"scenario": env_or_task} if env_or_task else {}
    try:
        return formation_env.vector_env(1, **kwargs).task
    except ValueError as error:
        raise NoPretrainedModel(
            f"no pretrained {algo} model for scenario {env_or_task!r} ({error})"
        ) from None


def resolve_model(model: str | os.PathLike) -> Path:
    """The ``.zip`` a ``model=`` value names: an existing path, else a shipped name.

    Args:
        model: a path (with or without ``.zip``) or a name of :func:`shipped`
            (``"mix_residual_ppo"``).

    Raises:
        ModelLoadError: neither a model file nor a shipped name.
    """
    path = Path(model)
    for candidate in (path, path.with_name(path.name + ".zip")):
        if candidate.is_file():
            return candidate
    names = shipped()
    name = path.stem if path.suffix == ".zip" else path.name
    if str(path.parent) == "." and name in names:
        return names[name]
    raise ModelLoadError(
        f"no model file at {model} and no shipped model of that name (shipped: "
        f"{sorted(names)}); pass one of those names or the path of a model.zip "
        f"written by formation-train"
    )


def _build(algo: str, env_or_task: Any, model: str | os.PathLike | None, **params: Any):
    task = get_task(env_or_task)
    path = resolve_model(model) if model is not None else pretrained_path(task, algo)
    controller = LearnedController(task, path, **params)
    if controller.algo != algo:
        raise ModelLoadError(
            f"model {path} is a {controller.algo} model, not {algo}; use the "
            f"{controller.algo!r} controller for it"
        )
    return controller


def ppo(
    env_or_task: Any, model: str | os.PathLike | None = None, **params: Any
) -> LearnedController:
    """PPO from scratch with parameter sharing (a shipped model for the task).

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        model: a shipped name (``"mix_ppo"``) or the path of a ``.zip`` saved by
            ``formation-train`` (default: the scenario's model, else the general
            model covering the task; see the module docstring).
        **params: ``name`` (table label), ``device`` or ``check_task`` of
            :class:`~agents.controller.LearnedController`.

    Returns:
        A deterministic controller.

    Raises:
        NoPretrainedModel: no shipped model covers the task (``model`` not given).
        ModelLoadError: a missing, corrupt or non-fitting model file.
    """
    return _build("ppo", env_or_task, model, **params)


def residual_ppo(
    env_or_task: Any, model: str | os.PathLike | None = None, **params: Any
) -> LearnedController:
    """Vector field plus a learned bounded residual (a shipped model for the task).

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        model: a shipped name (``"mix_residual_ppo"``) or the path of a ``.zip``
            saved by ``formation-train --algo residual_ppo`` (default: the
            scenario's model, else the general model covering the task).
        **params: ``name``, ``device`` or ``check_task`` of
            :class:`~agents.controller.LearnedController`.

    Returns:
        A deterministic controller.

    Raises:
        NoPretrainedModel: no shipped model covers the task (``model`` not given).
        ModelLoadError: a missing, corrupt or non-fitting model file.
    """
    return _build("residual_ppo", env_or_task, model, **params)

"""Task hooks: what a scenario may change about a task without editing the core.

A scenario carries a :class:`TaskHooks` instance (``Scenario.hooks``); the core calls
only the hooks a subclass overrides, so a task without hooks pays nothing. Every hook
is batched: it sees a :class:`StepView` of the whole batch and the mask of the
environments it concerns.

* :meth:`TaskHooks.start` - the start poses of one environment (default: the
  scenario's start distribution);
* :meth:`TaskHooks.observation_fields` / :meth:`TaskHooks.observe` - extra named
  fields appended to every robot's observation, and how to fill them;
* :meth:`TaskHooks.rewards` - change the rewards in place;
* :meth:`TaskHooks.terminations` - change the terminations in place.

Metrics are not hooks: they go in the registry (``formation_env.metrics``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from formation_env.task import TaskInfo

__all__ = [
    "TaskHooks",
    "StepView",
    "CompositeHooks",
    "overrides",
    "register_config_hooks",
    "task_hooks",
]


@dataclass(frozen=True)
class StepView:
    """Read-only view of a batch right after a step (or a reset) of the kernel.

    Attributes:
        task: the task.
        active: ``(B,)`` environments this step or reset concerns.
        poses: ``(B, n, 3)`` true poses ``[x, y, theta]`` [m, m, rad].
        front_points: ``(B, n, 2)`` true front points ``alpha`` [m].
        actions: ``(B, n, 2)`` the normalised actions (``None`` at a reset).
        commands: ``(B, n, 2)`` commanded front-point velocity ``u`` [m/s].
        applied: ``(B, n, 4)`` applied ``[v, omega, right, left]`` [m/s, rad/s,
            rad/s, rad/s].
        metrics: the step's info arrays (``formation_error``, ``min_distance``, ...),
            built on first access (a hook that does not read them pays nothing).
        t: ``(B,)`` steps taken in the current episode.
    """

    task: TaskInfo
    active: np.ndarray
    poses: np.ndarray
    front_points: np.ndarray
    actions: np.ndarray | None
    commands: np.ndarray
    applied: np.ndarray
    infos: Callable[[], dict[str, np.ndarray]] = field(repr=False)
    t: np.ndarray

    @cached_property
    def metrics(self) -> dict[str, np.ndarray]:
        """The step's info arrays, made by ``infos()`` once per view."""
        return self.infos()


class TaskHooks:
    """Base class of a scenario's hooks; override what the task changes."""

    def start(
        self, rng: np.random.Generator, task: TaskInfo, spawn_radius: float | None
    ) -> np.ndarray | None:
        """Start poses ``(n, 3)`` [m, m, rad] of one environment.

        ``None`` keeps the scenario's default distribution.
        """
        return None

    def observation_fields(self, task: TaskInfo) -> dict[str, tuple[int, ...]]:
        """Extra observation fields ``name -> shape`` appended to the layout."""
        return {}

    def observe(self, view: StepView, fields: dict[str, np.ndarray]) -> None:
        """Fill the extra fields in place, for the environments ``view.active``.

        ``fields[name]`` is a ``(B, n, *shape)`` float32 view of the observations.
        """

    def rewards(self, view: StepView, rewards: np.ndarray) -> None:
        """Change the ``(B, n)`` rewards in place (rows ``view.active``)."""

    def terminations(self, view: StepView, terminated: np.ndarray) -> None:
        """Change the ``(B,)`` terminations in place (rows ``view.active``)."""


def overrides(hooks: Any, name: str) -> bool:
    """Whether ``hooks`` overrides :class:`TaskHooks`'s method ``name``."""
    if hooks is None:
        return False
    return getattr(type(hooks), name) is not getattr(TaskHooks, name)


class CompositeHooks(TaskHooks):
    """Several hooks as one, applied in order (a scenario's, then the config's).

    ``start`` takes the first non-``None`` answer; observation fields are merged
    (names must differ); ``observe``, ``rewards`` and ``terminations`` run in turn.
    """

    def __init__(self, parts: list[TaskHooks]) -> None:
        self.parts = list(parts)

    def start(self, rng, task, spawn_radius):  # noqa: D102
        for part in self.parts:
            if overrides(part, "start"):
                poses = part.start(rng, task, spawn_radius)
                if poses is not None:
                    return poses
        return None

    def observation_fields(self, task):  # noqa: D102
        out: dict[str, tuple[int, ...]] = {}
        for part in self.parts:
            for name, shape in part.observation_fields(task).items():
                if name in out:
                    raise ValueError(f"two hooks add the observation field {name!r}")
                out[name] = shape
        return out

    def observe(self, view, fields):  # noqa: D102
        for part in self.parts:
            if overrides(part, "observe"):
                part.observe(view, fields)

    def rewards(self, view, rewards):  # noqa: D102
        for part in self.parts:
            if overrides(part, "rewards"):
                part.rewards(view, rewards)

    def terminations(self, view, terminated):  # noqa: D102
        for part in self.parts:
            if overrides(part, "terminations"):
                part.terminations(view, terminated)


ConfigHooks = Callable[[Any, "TaskInfo"], "TaskHooks | None"]
_CONFIG_HOOKS: list[ConfigHooks] = []


def register_config_hooks(factory: ConfigHooks) -> ConfigHooks:
    """Register ``factory(config, task) -> TaskHooks | None``, asked by every core.

    Env features that keyword arguments switch on (static obstacles, a k-nearest
    observation) add their hooks this way, so the core needs no change for them.
    """
    if factory not in _CONFIG_HOOKS:
        _CONFIG_HOOKS.append(factory)
    return factory


def task_hooks(
    scenario_hooks: TaskHooks | None, config: Any, task: TaskInfo
) -> TaskHooks | None:
    """The hooks of a task: the scenario's and those the config switches on."""
    parts = [scenario_hooks] if scenario_hooks is not None else []
    for factory in _CONFIG_HOOKS:
        hooks = factory(config, task)
        if hooks is not None:
            parts.append(hooks)
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else CompositeHooks(parts)

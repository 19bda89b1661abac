"""The controller protocol shared by analytic and learned controllers, and lookup by name.

Every controller is a :class:`BatchController`: built from an env (or its
:class:`~formation_env.task.TaskInfo`) plus parameters, it maps a batch of per-robot
observations ``(num_envs, n, obs_dim)`` to actions ``(num_envs, n, 2)``. The base class
derives from that the dict form for ``ParallelEnv`` (:meth:`BatchController.act`) and
an SB3-style :meth:`BatchController.predict`, so ``evaluate_policy`` works on the
registered gym envs too.

Controllers are found by name through the ``formation_env.controllers`` entry-point
group (``vector_field``, ``khatib``, ``cbf``, ``ppo``, ...), combinators of the
``formation_env.combinators`` group as ``"<combinator>:<rest>"`` (``shield:khatib``), or
as ``"module:attr"`` for a user's own; this keeps ``formation_env`` free of imports of
``baselines`` and ``agents``. :func:`resolve` is the one lookup. ``"module:attr"`` is
for names a user types (the CLI, Python); a name read from a file (a model's base
controller) goes through :func:`load_named`: installed names only, parameters checked
against what the controller declares.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from contextvars import ContextVar
from importlib import metadata
from typing import Any, Protocol, runtime_checkable

import numpy as np

from formation_env._entry_points import installed
from formation_env.task import TaskInfo

__all__ = [
    "Controller",
    "BatchController",
    "get_task",
    "available_controllers",
    "available_combinators",
    "check_params",
    "declared_params",
    "load_controller",
    "load_named",
    "resolve",
    "EntryPointError",
    "ENTRY_POINT_GROUP",
    "COMBINATOR_GROUP",
]

ENTRY_POINT_GROUP = "formation_env.controllers"
"""Entry points of the installed controllers."""

COMBINATOR_GROUP = "formation_env.combinators"
"""Entry points of controller combinators (``shield``): ``"<name>:<rest>"`` calls the
combinator ``<name>`` with ``inner=<rest>`` (a group of its own, so that the benchmark
does not list a bare combinator as a controller)."""


@runtime_checkable
class Controller(Protocol):
    """What the benchmark needs from a controller."""

    name: str
    params: dict

    def reset(self, seed: int | None = None) -> None:
        """Prepare for a new episode."""

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """``(num_envs, n, obs_dim)`` observations to ``(num_envs, n, 2)`` actions."""

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Dict form for a ``ParallelEnv``."""


# Optional methods the episode loop (formation_env.rollout) looks for:
# ``reset_envs(mask)`` (refilled batches: a finished environment starts the next
# episode while the others run) and ``compiled_loop(env)`` (the law and the env's step
# in one compiled call; contract in formation_env.fused).


def get_task(env_or_task: Any) -> TaskInfo:
    """The :class:`TaskInfo` of an env, a wrapped gym env, a vector env or a task."""
    if isinstance(env_or_task, TaskInfo):
        return env_or_task
    for candidate in (env_or_task, getattr(env_or_task, "unwrapped", None)):
        task = getattr(candidate, "task", None)
        if isinstance(task, TaskInfo):
            return task
    # PettingZoo AEC wrappers keep the parallel env a few levels down.
    inner = env_or_task
    for _ in range(8):
        inner = getattr(inner, "env", None) or getattr(inner, "aec_env", None)
        if inner is None:
            break
        task = getattr(inner, "task", None)
        if isinstance(task, TaskInfo):
            return task
    raise TypeError(
        f"cannot find the task of {type(env_or_task).__name__}; pass a formation_env "
        f"environment or its .task"
    )


class BatchController:
    """Base class of every controller.

    Subclasses implement :meth:`act_batch`; the dict, joint and SB3 forms follow.

    Args:
        env_or_task: an environment of this package (any shell) or its ``TaskInfo``.

    Attributes:
        name: label for tables.
        params: parameters as a JSON-able dict (logged by the benchmark).
        privileged: true if the controller reads more than its robot's observation.
    """

    name = "controller"
    privileged = False

    def __init__(self, env_or_task: Any) -> None:
        self.task = get_task(env_or_task)
        self.layout = self.task.layout
        self.agents = self.task.agents
        self.params: dict = {}

    def reset(self, seed: int | None = None) -> None:
        """Prepare for a new episode (stateless controllers do nothing)."""

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Map observations ``(num_envs, n, obs_dim)`` to actions ``(num_envs, n, 2)``."""
        raise NotImplementedError

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Actions for a ``ParallelEnv``: observations and actions keyed by agent."""
        missing = [a for a in self.agents if a not in observations]
        if missing:
            raise KeyError(
                f"observations lack agents {missing}; expected {self.agents}"
            )
        batch = np.stack([observations[a] for a in self.agents])[None]
        actions = self.act_batch(batch)[0]
        return {a: actions[i] for i, a in enumerate(self.agents)}

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style prediction on the centralised gym env.

        Args:
            observation: joint observation ``(n * obs_dim,)`` or a batch
                ``(B, n * obs_dim)``.
            state: recurrent state; unused (these controllers are stateless).
            episode_start: episode-start flags; unused.
            deterministic: accepted for SB3 compatibility; every controller of this
                package is deterministic (learned ones act on the distribution mean).

        Returns:
            ``(joint action (2 n,) or (B, 2 n), None)``.
        """
        if isinstance(observation, tuple):
            raise ValueError(
                "predict() got a tuple; with the Gymnasium API reset() returns "
                "(obs, info): pass obs only"
            )
        obs = np.asarray(observation, dtype=np.float32)
        n, dim = self.task.n_agents, self.task.obs_dim
        single = obs.ndim == 1
        if obs.shape[-1] != n * dim:
            raise ValueError(
                f"expected joint observations of size n * obs_dim = {n * dim}, got shape "
                f"{obs.shape}"
            )
        batch = obs.reshape(-1, n, dim)
        actions = self.act_batch(batch).reshape(-1, 2 * n)
        return (actions[0] if single else actions), None

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Same as :meth:`act_batch`."""
        return self.act_batch(observations)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params})"


def available_controllers() -> dict[str, metadata.EntryPoint]:
    """Installed controllers by name (the ``formation_env.controllers`` group)."""
    return installed(ENTRY_POINT_GROUP)


def available_combinators() -> dict[str, metadata.EntryPoint]:
    """Installed combinators by prefix (the ``formation_env.combinators`` group)."""
    return installed(COMBINATOR_GROUP)


class EntryPointError(ImportError):
    """An installed controller or combinator whose entry point fails to load."""


MAX_NESTING = 4
"""Controllers named in files built inside one another (a model's base that loads a
model ...) at most; deeper is refused instead of recursing without end."""

# Depth of builds from names read in files. While it is > 0, every lookup (also the
# nested ones a combinator makes) refuses ``module:attr``: a file is data.
_FROM_FILE: ContextVar[int] = ContextVar("formation_env_names_only", default=0)


def _load_entry_point(ep: metadata.EntryPoint) -> Callable[..., Any]:
    try:
        return ep.load()
    except Exception as error:  # noqa: BLE001 - any failure means "not available"
        raise EntryPointError(
            f"entry point {ep.value!r} failed to load ({type(error).__name__}: "
            f"{error})"
        ) from error


def _import_attr(name: str) -> Callable[..., Any]:
    """The factory of a user's ``"module:attr"``."""
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(
            f"cannot import {module_name!r} for controller {name!r}: {error}"
        ) from error
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ValueError(
            f"module {module_name!r} has no attribute {attr!r} (controller {name!r})"
        ) from None


def _combined(name: str, ep: metadata.EntryPoint) -> Callable[..., Any]:
    """The factory of ``"<prefix>:<rest>"``: the combinator, told ``inner=<rest>``."""
    rest = name.partition(":")[2]
    if not rest:
        raise ValueError(
            f"controller {name!r} names nothing after the colon; e.g. "
            f"'{ep.name}:vector_field'"
        )
    combinator = _load_entry_point(ep)

    def factory(env_or_task: Any, **params: Any) -> BatchController:
        return combinator(env_or_task, inner=rest, **params)

    factory.__wrapped__ = combinator  # type: ignore[attr-defined]
    return factory


def _unknown(name: str, installed: Mapping[str, Any], allow_module: bool) -> str:
    import difflib

    close = difflib.get_close_matches(name, list(installed), n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    prefixes = sorted(f"{p}:<name>" for p in available_combinators())
    own = (
        "; or give 'module:Class' for your own"
        if allow_module
        else "; a name read from a file resolves only among installed entry points, "
        "never as 'module:attr' (install the controller as an entry point of "
        f"{ENTRY_POINT_GROUP!r})"
    )
    return (
        f"unknown controller {name!r}.{hint} Installed: {sorted(installed)}, "
        f"combinators {prefixes}{own}"
    )


def resolve(
    name: str,
    *,
    load: bool = True,
    allow_module: bool = True,
    controllers: Mapping[str, metadata.EntryPoint] | None = None,
) -> Callable[..., BatchController] | None:
    """Find a controller's factory by name: the one lookup of every caller.

    In order: an installed name of the ``formation_env.controllers`` group;
    ``"<prefix>:<rest>"`` whose prefix is an installed combinator (the
    ``formation_env.combinators`` group, e.g. ``shield``), called as
    ``combinator(env_or_task, inner=rest, **params)`` (the combinator interprets
    ``rest``); else ``"module:attr"``, a user's own factory or class, where allowed.

    Args:
        name: the controller's name.
        load: return the factory; ``False`` only checks that the name is found and
            its code imports (nothing is built) and returns ``None``.
        allow_module: accept ``"module:attr"``; ``False`` for names read from files
            (also refused while a controller named in a file is being built).
        controllers: the controller entry points to look among (default: the
            installed ones).

    Returns:
        The factory, called as ``factory(env_or_task, **params)`` (``None`` when
        ``load`` is false).

    Raises:
        EntryPointError: an installed entry point fails to load (its package is
            missing or broken).
        ValueError: an unknown name, a ``"module:attr"`` that is not allowed or
            cannot be imported.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a controller name must be a non-empty string, got {name!r}")
    allow_module = allow_module and _FROM_FILE.get() == 0
    installed = available_controllers() if controllers is None else controllers
    prefix, colon, _ = name.partition(":")
    combinators = available_combinators() if colon else {}
    if name in installed:
        factory = _load_entry_point(installed[name])
    elif prefix in combinators:
        factory = _combined(name, combinators[prefix])
    elif colon and allow_module:
        factory = _import_attr(name)
    else:
        raise ValueError(_unknown(name, installed, allow_module))
    return factory if load else None


def declared_params(name: str) -> dict[str, Any]:
    """The parameters an installed controller declares, with their types.

    A factory declares its keyword parameters by its signature; one that takes
    ``**params`` and returns a class with a ``params_class`` dataclass (the analytic
    laws of ``baselines``) declares that dataclass's fields too. A combinator declares
    the keyword parameters of its own signature, ``inner`` aside.

    Args:
        name: an installed name or ``"<combinator>:<rest>"`` (never ``module:attr``).

    Returns:
        ``{parameter: type annotation}``.
    """
    factory = resolve(name, allow_module=False)
    target = getattr(factory, "__wrapped__", factory)
    hints = _hints(target)
    declared: dict[str, Any] = {}
    takes_more = False
    for param in list(inspect.signature(target).parameters.values())[1:]:
        if param.kind is param.VAR_KEYWORD:
            takes_more = True
        elif param.kind is not param.VAR_POSITIONAL and param.name != "inner":
            declared[param.name] = hints.get(param.name, param.annotation)
    params_class = getattr(hints.get("return"), "params_class", None)
    if takes_more and dataclasses.is_dataclass(params_class):
        types = _hints(params_class)
        for field in dataclasses.fields(params_class):
            declared[field.name] = types.get(field.name, field.type)
    return declared


def _hints(target: Any) -> dict[str, Any]:
    try:
        return typing.get_type_hints(target)
    except Exception:  # noqa: BLE001 - unresolvable hints: no type is trusted
        return {}


def _conforms(value: Any, hint: Any) -> bool:
    """Whether a JSON value fits a type annotation (finite numbers only)."""
    if hint is None or hint is type(None):
        return value is None
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, arg) for arg in typing.get_args(hint))
    if origin is typing.Literal:
        return any(
            type(value) is type(arg) and value == arg for arg in typing.get_args(hint)
        )
    if hint is bool or hint is str:
        return type(value) is hint
    if hint is int:
        return type(value) is int
    if hint is float:
        return type(value) in (int, float) and math.isfinite(value)
    return False  # a type a JSON value cannot be checked against


def check_params(name: str, params: Mapping[str, Any]) -> None:
    """Refuse parameters a controller does not declare, or of the wrong type.

    Args:
        name: an installed controller name (see :func:`declared_params`).
        params: JSON values by parameter name.

    Raises:
        ValueError: an unknown parameter, or a value that does not fit its declared
            type (numbers must be finite; a bool is not a number), naming it.
    """
    declared = declared_params(name)
    unknown = sorted(set(params) - set(declared))
    if unknown:
        raise ValueError(
            f"controller {name!r} declares no parameter(s) {unknown}; it takes "
            f"{sorted(declared)}"
        )
    for key, value in params.items():
        if not _conforms(value, declared[key]):
            raise ValueError(
                f"parameter {key} = {value!r} of controller {name!r} does not fit its "
                f"declared type {_type_name(declared[key])}; give a finite value of "
                f"that type"
            )


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _checked(name: str, controller: Any) -> BatchController:
    if not hasattr(controller, "act_batch"):
        raise TypeError(
            f"controller {name!r} built a {type(controller).__name__}, which has no "
            f"act_batch(); subclass formation_env.policy.BatchController"
        )
    return controller


def load_controller(name: str, env_or_task: Any, **params: Any) -> BatchController:
    """Build a controller by name for an env (a name the user gives).

    Args:
        name: an installed name (``"vector_field"``, ``"khatib"``, ``"cbf"``,
            ``"ppo"``, ...), ``"<combinator>:<rest>"`` such as ``"shield:<name>"``
            (controller ``<name>`` through the installed ``shield`` safety filter), or
            ``"module:attr"`` for a factory or class of your own, called as
            ``factory(env_or_task, **params)``. See :func:`resolve`.
        env_or_task: the env (any shell) or its ``TaskInfo``.
        **params: parameter overrides by name.
    """
    factory = resolve(name)
    return _checked(name, factory(env_or_task, **params))


def load_named(
    name: str, env_or_task: Any, params: Mapping[str, Any] | None = None
) -> BatchController:
    """Build a controller named inside a file (a model's base controller).

    A file is data: the name resolves only among installed entry points and
    combinators, never as ``"module:attr"`` (nor does any lookup made while the
    controller is built, e.g. by a combinator), and ``params`` must be parameters the
    controller declares, with values of their types (:func:`check_params`).

    Args:
        name: an installed name or ``"<combinator>:<rest>"``.
        env_or_task: the env (any shell) or its ``TaskInfo``.
        params: the controller's parameters (JSON values).

    Raises:
        ValueError: the name is not installed, a parameter is not declared or has
            the wrong type, or files name controllers more than
            :data:`MAX_NESTING` deep.
        EntryPointError: the entry point fails to load.
    """
    params = dict(params or {})
    depth = _FROM_FILE.get()
    if depth >= MAX_NESTING:
        raise ValueError(
            f"controller {name!r}: files name controllers more than {MAX_NESTING} "
            f"deep (a model whose base loads a model ...); a file may not refer to "
            f"itself"
        )
    factory = resolve(name, allow_module=False)
    check_params(name, params)
    token = _FROM_FILE.set(depth + 1)
    try:
        return _checked(name, factory(env_or_task, **params))
    finally:
        _FROM_FILE.reset(token)

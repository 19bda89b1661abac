"""The :class:`Dynamics` interface and the registry of dynamics models.

A model is found by name: first among the registered ones (the built-ins register on
import, a user's with :func:`register_dynamics`), then among the installed entry points
of the ``formation_env.dynamics`` group (``name = "package.module:Class"`` in a
package's ``pyproject.toml``), which :func:`get_dynamics` loads and registers on first
use.
"""

from __future__ import annotations

from importlib import metadata
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from formation_env._entry_points import installed
from formation_env.dynamics.params import Params

if TYPE_CHECKING:  # pragma: no cover
    from formation_env.config import EnvConfig
    from formation_env.task import TaskInfo

__all__ = [
    "Dynamics",
    "register_dynamics",
    "dynamics_models",
    "get_dynamics",
    "ENTRY_POINT_GROUP",
]

ENTRY_POINT_GROUP = "formation_env.dynamics"
"""The entry-point group whose names are dynamics models (each a :class:`Dynamics`
subclass)."""


class Dynamics:
    """Interface of a dynamics model (subclass it and :func:`register_dynamics`).

    Class attributes:
        name: the ``dynamics=`` value.
        point: ``True`` when the robot has no heading (front point = centre, the
            state is ``[x, y]``); ``False`` for unicycle-like robots (``[x, y,
            theta]`` and ``ell > 0``).
        extra_state: names of per-robot state beyond the pose, kept in the core's
            ``extra`` array ``(num_envs, n, len(extra_state))``.
        noise_width: standard normal draws per robot per step for actuation noise.
        config_params: env kwargs that only this model reads.
        Params: the model's parameters, a frozen
            :class:`formation_env.dynamics.params.Params` dataclass (units and
            bounds in its fields' metadata) whose ``pack`` writes the kernel's
            vector; ``None`` for a model that overrides :meth:`params` instead.
    """

    name: ClassVar[str] = ""
    point: ClassVar[bool] = False
    extra_state: ClassVar[tuple[str, ...]] = ()
    noise_width: ClassVar[int] = 2
    config_params: ClassVar[tuple[str, ...]] = ()
    """Env kwargs only this model reads (the env refuses them for other models)."""
    Params: ClassVar[type[Params] | None] = None

    def params(self, task: TaskInfo, config: EnvConfig) -> np.ndarray:
        """The float64 parameter vector the kernel reads (units as the config).

        By default ``Params.from_config(config).pack(...)`` with the task's ``dt``
        [s] and action type and the config's integrator.
        """
        if self.Params is None:
            raise NotImplementedError(
                f"{type(self).__qualname__} needs a Params class or a params method"
            )
        return self.Params.from_config(config).pack(
            dt=task.dt, action_type=task.action_type, integrator=config.integrator
        )

    def kernel(self, parallel: bool) -> Any:
        """The compiled step kernel (serial, or ``prange`` over environments).

        Signature ``kernel(active, actions, poses, extra, rs, delay, noise,
        params)``: for every environment ``b`` with ``active[b]``, read the raw
        actions ``(B, n, 2)``, update ``poses`` ``(B, n, 3)``, ``extra`` and the
        delay line ``(B, D, n, 2)`` in place, and write into the per-robot state
        ``rs`` ``(B, n, R_SIZE)`` the new heading's cos/sin (``R_COS``, ``R_SIN``:
        read them for the old heading first), the commanded front-point velocity
        (``R_U``, [m/s]) and the applied ``[v, omega, right wheel, left wheel]``
        (``R_APPLIED``, [m/s, rad/s, rad/s, rad/s]); ``_common.store`` does it.
        ``noise`` is ``(B, n, noise_width)`` standard normal draws, or ``(0, 0,
        0)`` without actuation noise.
        """
        raise NotImplementedError


_MODELS: dict[str, type[Dynamics]] = {}


_BUILTIN_MODELS = ("unicycle", "point", "unicycle_accel")
"""The models this package ships; :func:`register_dynamics` replaces them only when
asked (``replace=True``)."""


def register_dynamics(
    model: type[Dynamics] | None = None, *, replace: bool = False
) -> Any:
    """Register a dynamics class under ``model.name`` (usable as a decorator).

    ``@register_dynamics`` or ``@register_dynamics(replace=True)``.

    Args:
        model: a subclass of :class:`Dynamics` with a non-empty ``name`` that
            overrides ``kernel`` and either gives a ``Params`` class with a
            ``pack`` method or overrides ``params``.
        replace: allow replacing a registered model of the same name (the built-in
            ``unicycle``, ``point`` and ``unicycle_accel`` included).

    Raises:
        TypeError: ``model`` is not a :class:`Dynamics` subclass, it does not
            implement ``params`` (or ``Params.pack``) and ``kernel``, or its
            ``Params`` is no ``Params`` subclass.
        ValueError: an empty or non-identifier name, or a name taken (without
            ``replace``); the registry is unchanged.
    """
    if model is None:
        return lambda cls: register_dynamics(cls, replace=replace)
    if not (isinstance(model, type) and issubclass(model, Dynamics)):
        raise TypeError(
            f"register_dynamics takes a subclass of formation_env.Dynamics, got "
            f"{model!r}"
        )
    name = model.name
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(
            f"{model.__name__}.name must be a non-empty identifier, got {name!r}"
        )
    _check_methods(model)
    current = _MODELS.get(name)
    if current is not None and current is not model and not replace:
        what = "a built-in model" if name in _BUILTIN_MODELS else "registered already"
        raise ValueError(
            f"dynamics {name!r} is {what} ({current.__module__}."
            f"{current.__qualname__}); choose another name, or pass replace=True"
        )
    _MODELS[name] = model
    return model


def _check_methods(model: type[Dynamics]) -> None:
    """Refuse a model without a kernel or without a way to its parameter vector."""
    params = model.Params
    if params is not None and not (
        isinstance(params, type) and issubclass(params, Params)
    ):
        raise TypeError(
            f"{model.__name__}.Params must be a subclass of "
            f"formation_env.dynamics.params.Params, got {params!r}"
        )
    packs = params is not None and params.pack is not Params.pack
    missing = []
    if model.params is Dynamics.params and not packs:
        missing.append("params")
    if model.kernel is Dynamics.kernel:
        missing.append("kernel")
    if missing:
        raise TypeError(
            f"{model.__name__} must implement {missing} of Dynamics (a Params class "
            f"with a pack method stands for params)"
        )


def is_builtin(model: Dynamics | type[Dynamics]) -> bool:
    """Whether a model is one of this package's own (its kernel cannot fail)."""
    cls = model if isinstance(model, type) else type(model)
    return cls.__module__.startswith("formation_env.dynamics.")


def _installed() -> dict[str, metadata.EntryPoint]:
    """The installed entry points of :data:`ENTRY_POINT_GROUP`, by name."""
    return installed(ENTRY_POINT_GROUP)


def registered_dynamics() -> dict[str, type[Dynamics]]:
    """The models registered so far, by name (entry points not loaded yet excluded)."""
    return dict(_MODELS)


def dynamics_models() -> list[str]:
    """Names of the dynamics models (each works as ``dynamics=<name>``).

    The registered ones, then the installed entry points not loaded yet.
    """
    return _names(_installed())


def _names(installed: dict[str, metadata.EntryPoint]) -> list[str]:
    return list(_MODELS) + [name for name in installed if name not in _MODELS]


def _load(name: str) -> type[Dynamics]:
    """Load and register the entry point called ``name``."""
    installed = _installed()  # one scan of the installed packages (tens of ms)
    entry = installed.get(name)
    if entry is None:
        raise ValueError(
            f"dynamics must be one of {_names(installed)}, got dynamics = {name!r}"
        )
    try:
        model = entry.load()
    except Exception as error:  # a broken plug-in: say which and why
        raise ValueError(
            f"dynamics {name!r} (entry point {entry.value!r} of group "
            f"{ENTRY_POINT_GROUP!r}) failed to load: {type(error).__name__}: {error}; "
            f"fix or uninstall the package that declares it"
        ) from error
    if isinstance(model, type) and issubclass(model, Dynamics) and model.name != name:
        raise ValueError(
            f"entry point {name!r} = {entry.value!r} names a model called "
            f"{model.name!r}; the entry point's name and the class's name must agree"
        )
    if _MODELS.get(name) is not model:
        register_dynamics(model)
    return model


def get_dynamics(name: str) -> Dynamics:
    """A fresh instance of the model called ``name``.

    A name not registered yet is looked up among the installed entry points of
    :data:`ENTRY_POINT_GROUP`, loaded and registered.

    Raises:
        ValueError: unknown name (the message lists the known ones), or an entry
            point that fails to load or names another model.
        TypeError: an entry point that is no valid :class:`Dynamics` subclass.
    """
    try:
        model = _MODELS.get(name)
    except TypeError:  # unhashable: certainly no name
        model = None
    if model is None:
        if not isinstance(name, str):
            raise ValueError(
                f"dynamics must be one of {dynamics_models()}, got dynamics = {name!r}"
            )
        model = _load(name)
    return model()

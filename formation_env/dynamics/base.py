"""The :class:`Dynamics` interface and the registry of dynamics models."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from formation_env.config import EnvConfig
    from formation_env.task import TaskInfo

__all__ = ["Dynamics", "register_dynamics", "dynamics_models", "get_dynamics"]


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
    """

    name: ClassVar[str] = ""
    point: ClassVar[bool] = False
    extra_state: ClassVar[tuple[str, ...]] = ()
    noise_width: ClassVar[int] = 2
    config_params: ClassVar[tuple[str, ...]] = ()
    """Env kwargs only this model reads (the env refuses them for other models)."""

    def params(self, task: TaskInfo, config: EnvConfig) -> np.ndarray:
        """The float64 parameter vector the kernel reads (units as the config)."""
        raise NotImplementedError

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
            overrides ``params`` and ``kernel``.
        replace: allow replacing a registered model of the same name (the built-in
            ``unicycle``, ``point`` and ``unicycle_accel`` included).

    Raises:
        TypeError: ``model`` is not a :class:`Dynamics` subclass, or it does not
            implement ``params`` and ``kernel``.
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
    missing = [
        m for m in ("params", "kernel") if getattr(model, m) is getattr(Dynamics, m)
    ]
    if missing:
        raise TypeError(f"{model.__name__} must implement {missing} of Dynamics")
    current = _MODELS.get(name)
    if current is not None and current is not model and not replace:
        what = "a built-in model" if name in _BUILTIN_MODELS else "registered already"
        raise ValueError(
            f"dynamics {name!r} is {what} ({current.__module__}."
            f"{current.__qualname__}); choose another name, or pass replace=True"
        )
    _MODELS[name] = model
    return model


def is_builtin(model: Dynamics | type[Dynamics]) -> bool:
    """Whether a model is one of this package's own (its kernel cannot fail)."""
    cls = model if isinstance(model, type) else type(model)
    return cls.__module__.startswith("formation_env.dynamics.")


def dynamics_models() -> list[str]:
    """Names of the registered dynamics models (each works as ``dynamics=<name>``)."""
    return list(_MODELS)


def get_dynamics(name: str) -> Dynamics:
    """A fresh instance of the model called ``name``.

    Raises:
        ValueError: unknown name (the message lists the registered ones).
    """
    try:
        return _MODELS[name]()
    except KeyError:
        raise ValueError(
            f"dynamics must be one of {dynamics_models()}, got {name!r}"
        ) from None

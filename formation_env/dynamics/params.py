"""A dynamics model's own parameters: one frozen dataclass per model.

Each model declares its parameters as the fields of a :class:`Params` subclass, with
their unit and bounds in the field's metadata (:func:`param`), and packs them into the
float64 vector its compiled kernel reads (:meth:`Params.pack`). Constructing a
``Params`` checks every field, so a model's parameters are valid wherever they come
from: the env's keyword arguments (:meth:`Params.from_config`), or a direct call.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_env.checks import bounded, number

__all__ = ["Params", "param", "check_param", "param_fields", "MAX_RATE"]

MAX_RATE = 1000.0
"""Bound of the speed-like parameters: ``u_max`` [m/s] and ``wheel_speed_max``
[rad/s]."""

_DIMENSIONLESS = "-"


def param(
    default: float,
    *,
    unit: str,
    high: float,
    positive: bool = True,
    inf: bool = False,
    doc: str = "",
) -> Any:
    """A ``Params`` field with its unit and bounds in the field's metadata.

    Args:
        default: the value when none is given, in ``unit``.
        unit: ``"m"``, ``"m/s"``, ``"rad/s"``, ...; ``"-"`` for a pure number.
        high: the largest finite value allowed, in ``unit``.
        positive: the value must be ``> 0`` (else ``>= 0``).
        inf: ``inf`` is allowed too (it means "no limit").
        doc: one line on what the parameter is.

    Returns:
        A ``dataclasses.field`` whose metadata holds ``unit``, ``low`` (0),
        ``high``, ``positive``, ``inf`` and ``doc``.
    """
    return dataclasses.field(
        default=default,
        metadata={
            "unit": unit,
            "low": 0.0,
            "high": float(high),
            "positive": positive,
            "inf": inf,
            "doc": doc,
        },
    )


def check_param(field: dataclasses.Field, value: Any) -> float:
    """``value`` as a float within the field's bounds, else refuse it.

    Raises:
        ValueError: naming the parameter, the value, its bound and unit.
    """
    meta = field.metadata
    if meta.get("inf") and number(field.name, value) == float("inf"):
        return float("inf")  # allowed: no limit
    unit = meta["unit"]
    return bounded(
        field.name,
        value,
        positive=meta["positive"],
        upper=meta["high"],
        unit="" if unit == _DIMENSIONLESS else f" {unit}",
    )


def param_fields(cls: type[Params]) -> dict[str, dataclasses.Field]:
    """The fields of a ``Params`` class by name (each with a unit and bounds)."""
    return {f.name: f for f in dataclasses.fields(cls)}


@dataclass(frozen=True)
class Params:
    """Base of every dynamics model's parameters (frozen, checked when built).

    A subclass declares each parameter with :func:`param` and implements
    :meth:`pack`. A field named like an env keyword argument (``u_max``,
    ``wheel_speed_max``, ...) takes that argument's value in :meth:`from_config`.
    """

    def __post_init__(self) -> None:
        # Check every field before storing any: a refused call builds nothing.
        checked = {
            name: check_param(f, getattr(self, name))
            for name, f in param_fields(type(self)).items()
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @classmethod
    def from_config(cls, config: Any) -> Params:
        """The parameters an env config sets.

        A field the config lacks or leaves ``None`` takes its default.

        Args:
            config: an :class:`formation_env.config.EnvConfig` (or any object with
                the fields as attributes).
        """
        given = {}
        for name in param_fields(cls):
            value = getattr(config, name, None)
            if value is not None:
                given[name] = value
        return cls(**given)

    def pack(self, *, dt: float, action_type: str, integrator: str) -> np.ndarray:
        """The float64 vector the model's kernel reads.

        Args:
            dt: the env's sample period [s].
            action_type: ``"front_point"`` or ``"unicycle"``.
            integrator: a name of ``formation_env.kinematics.INTEGRATORS``.
        """
        raise NotImplementedError

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """One row per parameter: name, default, unit, bounds and meaning."""
        return [
            {"name": f.name, "default": f.default, **f.metadata}
            for f in param_fields(cls).values()
        ]

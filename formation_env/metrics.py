"""The metric registry: each metric of docs/environment.md, "Metrics", declared once.

A :class:`Metric` says what a metric is (name, unit, meaning), how an episode's value
is made from the steps (its accumulator) and how the benchmark aggregates the
episodes of a row (rate, median, worst). The env's infos
(``infos["formation_episode"]``), the benchmark's ``episodes.jsonl`` records and
``summary.json`` rows, and the renderer all read this registry, so adding a metric is
one :func:`register_metric` call:

>>> import numpy as np
>>> from formation_env.metrics import Metric, register_metric, unregister_metric
>>> register_metric(Metric(
...     "max_heading_spread", "largest spread of the headings", "rad",
...     aggregate="median", accumulate="max",
...     step=lambda view: np.ptp(view.poses[..., 2], axis=1)))
>>> unregister_metric("max_heading_spread")

The built-in metrics are computed inside the compiled kernel (``step=None``); a
registered metric with a ``step`` function is evaluated after each step on the
batch (a :class:`~formation_env.hooks.StepView`), reported in the step's infos
under its name, accumulated per episode and aggregated by the benchmark.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_env.schema import AGENT_INFO_KEYS, EPISODE_FIELDS, STEP_INFO_KEYS

__all__ = [
    "Metric",
    "register_metric",
    "unregister_metric",
    "episode_metrics",
    "get_metric",
    "user_metrics",
    "registry_version",
    "RESERVED_NAMES",
    "SUCCESS_TOLERANCE",
    "VIOLATION_RATIO",
    "TRAPPED_SPEED",
    "TAIL_FRACTION",
    "LIVELOCK_SPEED",
    "LIVELOCK_ERROR",
    "AGGREGATES",
    "ACCUMULATORS",
]

SUCCESS_TOLERANCE = 0.05
"""Formation reached when the formation error is at most this fraction of ``d``."""
VIOLATION_RATIO = 0.98
"""Violation when the minimum front-point distance falls below this fraction of ``d``
(the paper's minimum allowed distance, less a sampling allowance)."""
TAIL_FRACTION = 0.1
"""The end of an episode that ``trapped`` and ``livelock`` look at (last 10 %)."""
TRAPPED_SPEED = 0.01
"""Trapped when the mean front-point speed of the tail is below this times u_max."""
LIVELOCK_SPEED = 0.05
"""Livelock needs a mean front-point speed over the tail of at least this times
u_max: the team still moves (a trap is below ``TRAPPED_SPEED``)."""
LIVELOCK_ERROR = 2.0
"""Livelock needs the formation error to stay below this times ``d`` over the whole
tail: the team moves as a bounded, nearly formed group, not apart."""

AGGREGATES = ("rate", "mean", "median", "min", "max", "median_success", None)
"""How the benchmark aggregates a metric over a row's episodes: the fraction of
episodes where it holds (``rate``, with a Wilson 95 % interval), the mean (of a
per-episode fraction, such as the per-robot rates), the median, the
worst (``min`` or ``max``), the median over successful episodes (``None`` if there is
none), or not at all (``None``)."""
ACCUMULATORS = ("any", "min", "max", "sum", "mean", "last")
"""How a user metric's per-step values make the episode's value."""


@dataclass(frozen=True)
class Metric:
    """One metric: its meaning, its episode accumulator and its aggregation.

    Attributes:
        name: key in ``infos["formation_episode"]`` and in ``episodes.jsonl``.
        doc: one line that says what it measures.
        unit: SI unit, ``""`` for a flag or a ratio.
        aggregate: one of :data:`AGGREGATES` (benchmark rows).
        accumulate: one of :data:`ACCUMULATORS`; for built-ins, documentation of
            what the kernel does.
        step: ``f(view) -> (b,)`` per-step value of a user metric, ``view`` a
            :class:`~formation_env.hooks.StepView` of the environments stepped;
            ``None`` for the built-ins, which the compiled kernel computes.
        kind: ``"bool"``, ``"float"`` or ``"int"`` (dtype of the episode value).
    """

    name: str
    doc: str
    unit: str = ""
    aggregate: str | None = "median"
    accumulate: str = "last"
    step: Callable[[Any], np.ndarray] | None = None
    kind: str = "float"

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"metric name must be an identifier, got {self.name!r}")
        if self.aggregate not in AGGREGATES:
            raise ValueError(
                f"aggregate of {self.name!r} must be one of {AGGREGATES}, got "
                f"{self.aggregate!r}"
            )
        if self.accumulate not in ACCUMULATORS:
            raise ValueError(
                f"accumulate of {self.name!r} must be one of {ACCUMULATORS}, got "
                f"{self.accumulate!r}"
            )
        if self.kind not in ("bool", "float", "int"):
            raise ValueError(f"kind of {self.name!r} must be bool, float or int")

    @property
    def row_key(self) -> str | None:
        """Key in a benchmark row: ``<name>_rate`` for rates, else the name."""
        if self.aggregate is None:
            return None
        return f"{self.name}_rate" if self.aggregate == "rate" else self.name

    @property
    def dtype(self) -> np.dtype:
        """The numpy dtype of the episode value."""
        return np.dtype({"bool": bool, "float": np.float64, "int": np.int64}[self.kind])


_BUILTIN = tuple(
    Metric(f.key, f.doc, f.unit, f.aggregate, f.accumulate, kind=f.kind)
    for f in EPISODE_FIELDS
)
"""The built-in metrics: the kernel's episode quantities of ``schema.EPISODE_FIELDS``."""

_REGISTRY: dict[str, Metric] = {m.name: m for m in _BUILTIN}
_VERSION = [0]
"""Bumped by every change of the registry, so readers may cache what they derive."""


def registry_version() -> int:
    """A number that changes whenever a metric is registered or removed."""
    return _VERSION[0]


BUILTIN_NAMES = tuple(m.name for m in _BUILTIN)
"""Names of the metrics the compiled kernel computes, in record order."""
_BUILTIN_BY_NAME = {m.name: m for m in _BUILTIN}


RESERVED_NAMES = frozenset(
    STEP_INFO_KEYS
    + AGENT_INFO_KEYS
    + (
        # Gymnasium's and the wrappers' keys, the batched core's episode keys
        "episode", "final_obs", "final_info", "formation_episode",
        "formation_episode_done",
        # the benchmark's record fields besides the metrics
        "controller", "scenario", "seed", "n_agents", "config_id", "wall_s",
    )
)  # fmt: skip
"""Keys that belong to the env's infos or the benchmark's records: a metric of that
name would overwrite them, so :func:`register_metric` refuses them (built-in metric
names such as ``collision`` are also instant info keys: replacing one needs
``replace=True``)."""


def register_metric(metric: Metric, replace: bool = False) -> Metric:
    """Add a metric to the registry (envs created afterwards compute it).

    Args:
        metric: a :class:`Metric` with a ``step`` function.
        replace: allow replacing a metric of the same name, a built-in included (the
            ``step`` function then supplies the value the kernel computed; restore
            the built-in with :func:`unregister_metric`).

    Raises:
        TypeError: ``metric`` is not a :class:`Metric`.
        ValueError: the name is taken (without ``replace``), reserved for an info or
            record key, starts with ``_`` or ``formation_episode_``, or the metric
            has no ``step`` function; the registry is unchanged.
    """
    if not isinstance(metric, Metric):
        raise TypeError(
            f"register_metric takes a formation_env.metrics.Metric, got "
            f"{type(metric).__name__}"
        )
    name = metric.name
    builtin = name in BUILTIN_NAMES
    if (name in RESERVED_NAMES and not builtin) or name.startswith(
        ("_", "formation_episode")
    ):
        raise ValueError(
            f"metric name {name!r} is reserved: the env's infos or the benchmark's "
            f"records use it; choose another name"
        )
    if name in _REGISTRY and not replace:
        what = "a built-in metric" if builtin else "registered already"
        raise ValueError(
            f"a metric named {name!r} is {what}; choose another name, or pass "
            f"replace=True to replace it"
        )
    if metric.step is None:
        raise ValueError(
            f"metric {name!r} needs a step function f(view) -> (b,) values"
        )
    if not callable(metric.step):
        raise TypeError(f"metric {name!r}: step must be callable, got {metric.step!r}")
    _REGISTRY[name] = metric
    _VERSION[0] += 1
    return metric


def unregister_metric(name: str) -> None:
    """Remove a user metric; a replaced built-in gets its kernel value back."""
    if name in BUILTIN_NAMES:
        builtin = _BUILTIN_BY_NAME[name]
        if _REGISTRY[name] is not builtin:
            _REGISTRY[name] = builtin
            _VERSION[0] += 1
            return
        raise ValueError(f"{name!r} is a built-in metric and cannot be removed")
    if _REGISTRY.pop(name, None) is not None:
        _VERSION[0] += 1


def episode_metrics() -> tuple[Metric, ...]:
    """Every registered metric, built-ins first, in registration order."""
    return tuple(_REGISTRY.values())


def user_metrics() -> tuple[Metric, ...]:
    """The registered metrics with a ``step`` function (not computed by the kernel)."""
    return tuple(m for m in _REGISTRY.values() if m.step is not None)


def get_metric(name: str) -> Metric:
    """The registered metric called ``name``.

    Raises:
        KeyError: no such metric (the message lists the registered names).
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(
            f"no metric named {name!r}; registered: {sorted(_REGISTRY)}"
        ) from None

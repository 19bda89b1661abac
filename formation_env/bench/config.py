"""What a benchmark run is: :class:`BenchConfig`, the standard and quick suites.

A run is the product *controllers x scenarios x episodes*. Episode ``e`` of a scenario
starts from the seed ``seed + e`` for every controller, so all controllers face exactly
the same initial states. Episodes run in fixed chunks of ``batch_size`` on one
``vector_env`` each; the chunking depends on the configuration only (never on the
number of workers or the backend), which is what makes results identical however the
run is spread out.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from formation_env.scenarios import CANONICAL, get_scenario

__all__ = [
    "BenchConfig",
    "ControllerSpec",
    "PREFERRED_ORDER",
    "QUICK_SCENARIOS",
    "QUICK_EPISODES",
    "STANDARD_EPISODES",
    "STANDARD_BATCH_SIZE",
    "default_workers",
    "parse_controller",
    "parse_assignment",
    "fixed_start",
]

STANDARD_EPISODES = 32
"""Episodes per scenario of the standard suite (a rate resolves to 1/32 = 3 %)."""
STANDARD_BATCH_SIZE = 16
"""Episodes stepped together on one ``vector_env`` (one chunk of work)."""
QUICK_SCENARIOS = ("paper_exp2", "saddle_trap", "triangle")
"""``--quick``: the paper's experiment, Khatib's trap and a three-robot team."""
QUICK_EPISODES = 4
"""``--quick``: episodes per scenario."""
PREFERRED_ORDER = (
    "vector_field",
    "vector_field_eps0",
    "khatib",
    "khatib_printed",
    "cbf",
    "ppo",
    "residual_ppo",
)
"""Column order of the tables; other installed controllers follow, sorted."""

# Keyword arguments that make an episode random beyond its start.
_NOISE_KWARGS = ("position_noise", "heading_noise", "actuation_noise")


def default_workers() -> int:
    """Local worker processes by default: the CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ControllerSpec:
    """One benchmarked controller.

    Attributes:
        label: the row name in tables (``"vector_field"``, or a label of your own).
        target: what :func:`formation_env.policy.load_controller` resolves: an
            installed name or ``"module:attr"``.
        params: parameter overrides passed to the factory (JSON values).
    """

    label: str
    target: str
    params: dict = field(default_factory=dict)


def parse_controller(text: str) -> ControllerSpec:
    """Parse ``NAME``, ``module:attr`` or ``LABEL=TARGET`` into a ``ControllerSpec``.

    ``LABEL=TARGET`` runs the same controller twice under two labels, for example
    ``eps3=vector_field`` with ``--param eps3.epsilon=3``.
    """
    text = text.strip()
    if not text:
        raise ValueError("empty controller name")
    label, sep, target = text.partition("=")
    if not sep:
        return ControllerSpec(text, text)
    label, target = label.strip(), target.strip()
    if not label or not target:
        raise ValueError(
            f"controller {text!r} must be NAME, module:attr or LABEL=TARGET"
        )
    return ControllerSpec(label, target)


def _json_value(raw: str) -> Any:
    # JSON first (numbers, true/false, null, lists), so `epsilon=3` is a number;
    # anything else is a plain string (a model path, a mode name).
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def parse_assignment(text: str, dotted: bool) -> tuple[str | None, str, Any]:
    """Parse ``[LABEL.]KEY=VALUE`` into ``(label, key, value)``.

    Args:
        text: the option value, e.g. ``"vector_field.epsilon=3"``.
        dotted: whether a ``LABEL.`` prefix is required (``--param``) or absent
            (``--env``).

    Raises:
        ValueError: the text is not of that form.
    """
    lhs, sep, raw = text.partition("=")
    if not sep or not lhs.strip():
        form = "CONTROLLER.KEY=VALUE" if dotted else "KEY=VALUE"
        raise ValueError(f"expected {form}, got {text!r}")
    lhs = lhs.strip()
    if not dotted:
        return None, lhs, _json_value(raw.strip())
    label, dot, key = lhs.rpartition(".")
    if not dot or not label or not key:
        raise ValueError(
            f"expected CONTROLLER.KEY=VALUE (e.g. vector_field.epsilon=3), got {text!r}"
        )
    return label, key, _json_value(raw.strip())


def fixed_start(scenario: str, env_kwargs: Mapping[str, Any]) -> bool:
    """True when every episode of ``scenario`` is the same (fixed start, no noise).

    Such scenarios (the paper's two experiments) run a single episode: more would
    repeat it exactly and only inflate the counts.
    """
    spec = get_scenario(scenario)
    noisy = any(float(env_kwargs.get(key, 0.0) or 0.0) > 0 for key in _NOISE_KWARGS)
    return spec.start == "fixed" and not noisy


@dataclass(frozen=True)
class BenchConfig:
    """Everything that decides a benchmark run's results.

    Attributes:
        controllers: the controllers, in table order.
        scenarios: scenario names (see ``formation_env.SCENARIOS``).
        episodes: episodes per scenario (fixed-start scenarios run one).
        seed: base seed; episode ``e`` starts from ``seed + e``.
        batch_size: episodes per ``vector_env`` chunk.
        env: extra environment keyword arguments (JSON values), the same for all.
        trace_episodes: episodes per row whose trajectories are kept for plots.
    """

    controllers: tuple[ControllerSpec, ...]
    scenarios: tuple[str, ...] = CANONICAL
    episodes: int = STANDARD_EPISODES
    seed: int = 0
    batch_size: int = STANDARD_BATCH_SIZE
    env: dict = field(default_factory=dict)
    trace_episodes: int = 3

    def __post_init__(self) -> None:
        if not self.controllers:
            raise ValueError("no controllers to benchmark; pass --controllers NAME ...")
        labels = [c.label for c in self.controllers]
        duplicates = sorted({x for x in labels if labels.count(x) > 1})
        if duplicates:
            raise ValueError(
                f"controller labels must be unique, got {duplicates} twice; use "
                f"LABEL=TARGET to run one controller under two labels"
            )
        if not self.scenarios:
            raise ValueError("no scenarios to benchmark; pass --scenarios NAME ...")
        for name in self.scenarios:
            get_scenario(name)
        if len(set(self.scenarios)) != len(self.scenarios):
            raise ValueError(f"scenarios are listed twice: {list(self.scenarios)}")
        for name, low in (
            ("episodes", 1),
            ("batch_size", 1),
            ("seed", 0),
            ("trace_episodes", 0),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if "scenario" in self.env:
            raise ValueError("pick scenarios with --scenarios, not --env scenario=...")

    def episodes_for(self, scenario: str) -> int:
        """Episodes of one scenario: ``episodes``, or 1 for a fixed start."""
        return 1 if fixed_start(scenario, self.env) else self.episodes

    def controller(self, label: str) -> ControllerSpec:
        """The controller with this label."""
        for spec in self.controllers:
            if spec.label == label:
                return spec
        raise KeyError(label)

    def with_params(self, overrides: Sequence[tuple[str, str, Any]]) -> BenchConfig:
        """A copy with ``(label, key, value)`` parameter overrides applied.

        Raises:
            ValueError: a label that names no benchmarked controller.
        """
        params: dict[str, dict] = {c.label: dict(c.params) for c in self.controllers}
        for label, key, value in overrides:
            if label not in params:
                raise ValueError(
                    f"--param {label}.{key}=...: {label!r} is not among the "
                    f"benchmarked controllers {list(params)}"
                )
            params[label][key] = value
        return replace(
            self,
            controllers=tuple(
                replace(c, params=params[c.label]) for c in self.controllers
            ),
        )

    def to_json(self) -> dict[str, Any]:
        """The configuration as JSON values (written to ``config.json``)."""
        out = asdict(self)
        out["controllers"] = [asdict(c) for c in self.controllers]
        out["scenarios"] = list(self.scenarios)
        return out

    def resume_key(self) -> dict[str, Any]:
        """What must match for ``--resume`` to reuse recorded episodes."""
        return {"seed": self.seed, "batch_size": self.batch_size, "env": self.env}

"""What a benchmark run is: :class:`BenchConfig`, the standard and quick suites.

A run is the product *controllers x scenarios x episodes*. Episode ``e`` of a scenario
starts from the seed ``seed + e`` for every controller, so all controllers face exactly
the same initial states. Episodes run in fixed chunks of ``batch_size`` on one
``vector_env`` each; the chunking depends on the configuration only (never on the
number of workers or the backend), which is what makes results identical however the
run is spread out.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from formation_env._files import check_json
from formation_env.bench.layout import label_problem
from formation_env.scenarios import STANDARD_SUITE, get_scenario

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
    "settings_id",
    "MAX_EPISODES",
    "MAX_BATCH_SIZE",
]

STANDARD_EPISODES = 32
"""Episodes per scenario of the standard suite (a rate resolves to 1/32 = 3 %)."""
STANDARD_BATCH_SIZE = 16
"""Episodes stepped together on one ``vector_env`` (one chunk of work)."""
QUICK_SCENARIOS = ("paper_exp2", "saddle_trap", "triangle")
"""``--quick``: the paper's experiment, Khatib's trap and a three-robot team."""
QUICK_EPISODES = 4
"""``--quick``: episodes per scenario."""
MAX_EPISODES = 1_000_000
"""Most episodes per scenario of one run (a bound against typos such as ``1e9``)."""
MAX_BATCH_SIZE = 65_536
"""Most episodes stepped together: one ``vector_env`` of that many teams."""
MAX_SEED = 2**63 - 1
"""Largest seed of any episode (numpy's seed range)."""
PREFERRED_ORDER = (
    "vector_field",
    "vector_field_eps0",
    "khatib",
    "khatib_printed",
    "cbf",
    "orca",
    "hrvo",
    "social_force",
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
        batch_size: episodes per fixed group, for a controller whose actions depend
            on the batch around them (a learned one: part of the results' identity).
        refill_batch_size: environments stepped together for a controller that
            declares ``reset_envs`` (the analytic laws), whose finished environments
            start the row's next episode (``formation_env.rollout.rollout_seeds``):
            its records do not depend on it. None picks it by team size
            (``formation_env.bench.runner.default_batch_size``).
        env: extra environment keyword arguments (JSON values), the same for all.
        trace_episodes: episodes per row whose trajectories are kept for plots.
    """

    controllers: tuple[ControllerSpec, ...]
    scenarios: tuple[str, ...] = STANDARD_SUITE
    episodes: int = STANDARD_EPISODES
    seed: int = 0
    batch_size: int = STANDARD_BATCH_SIZE
    env: dict = field(default_factory=dict)
    trace_episodes: int = 3
    refill_batch_size: int | None = None

    def __post_init__(self) -> None:
        if not self.controllers:
            raise ValueError("no controllers to benchmark; pass --controllers NAME ...")
        for spec in self.controllers:
            label = getattr(spec, "label", None)
            problem = label_problem(label)
            if problem is not None:
                long = isinstance(label, str) and len(label) > 40
                shown = label[:40] + "..." if long else label
                raise ValueError(f"controller label {shown!r} {problem}")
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
        for name, low, high in (
            ("episodes", 1, MAX_EPISODES),
            ("batch_size", 1, MAX_BATCH_SIZE),
            ("seed", 0, MAX_SEED),
            ("trace_episodes", 0, MAX_EPISODES),
            ("refill_batch_size", 1, MAX_BATCH_SIZE),
        ):
            value = getattr(self, name)
            if name == "refill_batch_size" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
            if value > high:
                raise ValueError(f"{name} must be at most {high}, got {value}")
        if self.seed + self.episodes - 1 > MAX_SEED:
            raise ValueError(
                f"seed {self.seed} + {self.episodes - 1} episodes exceeds {MAX_SEED}; "
                f"pick a smaller --seed"
            )
        if not isinstance(self.env, dict):
            raise ValueError(
                f"env must be a dict of keyword arguments, got {self.env!r}"
            )
        if "scenario" in self.env:
            raise ValueError("pick scenarios with --scenarios, not --env scenario=...")
        check_json("env keyword arguments", self.env)
        for spec in self.controllers:
            check_json(f"parameters of {spec.label!r}", spec.params)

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

    def row_id(self, label: str, scenario: str, models: Sequence[str] = ()) -> str:
        """A fingerprint of everything that decides the episodes of one row.

        Each ``episodes.jsonl`` record carries it as ``config_id``, so that
        ``--resume`` can check every record against the settings even without
        ``config.json``: the resume key, the controller's target and parameters, the
        scenario and the SHA-256 of every model file the controller loads (the
        episode's seed is checked on its own).

        Args:
            label: the controller's label.
            scenario: scenario name.
            models: SHA-256 (hex) of each model file the row's controller loads.
        """
        return settings_id(self.resume_key(), self.controller(label), scenario, models)


def settings_id(
    resume_key: Mapping[str, Any],
    spec: ControllerSpec | Mapping[str, Any],
    scenario: str,
    models: Sequence[str] = (),
) -> str:
    """The ``config_id`` of :meth:`BenchConfig.row_id` (a 16-hex-digit SHA-256 prefix).

    Args:
        resume_key: :meth:`BenchConfig.resume_key`, or the same keys read from a
            ``config.json``.
        spec: the controller, or its ``config.json`` entry (``target``, ``params``).
        scenario: scenario name.
        models: SHA-256 of the model files the controller loads. A row without
            model files keeps the id it had before model hashes were part of it.
    """
    if isinstance(spec, ControllerSpec):
        spec = asdict(spec)
    key = {
        **{k: resume_key[k] for k in ("seed", "batch_size", "env")},
        "target": spec["target"],
        "params": spec["params"],
        "scenario": scenario,
    }
    if models:
        key["models"] = sorted(models)
    text = json.dumps(key, sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

"""The step-info schema: each quantity of an instant declared once.

Every instant quantity a step reports is one :class:`InfoField`: its public key, where
the compiled kernel writes it (a column of the team's ``env_out`` or the robots'
``agent_out``, or the step clock), its kind, unit and meaning. The core's info dicts,
the single-team shells' flat infos, the Gymnasium vector env's and TorchRL's info keys
and the metric registry's reserved names are all made from :data:`TEAM_FIELDS` and
:data:`AGENT_FIELDS`, so a new instant quantity is one kernel column and one line here.

Every episode quantity (a built-in metric) is one :class:`EpisodeField` of
:data:`EPISODE_FIELDS`: its public key, the kernel accumulator it is read from (or
``None`` where :class:`~formation_env.episode.EpisodeStats` derives it), dtype, how it
accumulates, how the benchmark aggregates it, whether it may be absent, and its
column in the benchmark's tables. The metric registry's built-ins
(:mod:`formation_env.metrics`), the core's ``infos["formation_episode"]``, every
shell's flat ``formation_episode_<key>`` infos, TorchRL's specs, the benchmark's
records and its tables are made from it.

"Absent" has one convention: a quantity that does not exist (a time that never came)
is NaN in the core (:data:`ABSENT_CORE`); the flat shell infos report it as ``+inf``
(:data:`ABSENT_FLAT`, the infimum of an empty set of times, equal to itself so that
PettingZoo's seed test passes) and the benchmark's JSON records as ``null``
(:data:`ABSENT_RECORD`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

import formation_env.kernel as kernel

__all__ = [
    "InfoField",
    "TEAM_FIELDS",
    "AGENT_FIELDS",
    "STEP_INFO_KEYS",
    "AGENT_INFO_KEYS",
    "team_arrays",
    "team_numbers",
    "agent_lists",
    "agent_rows",
    "robot_infos",
    "EpisodeField",
    "EPISODE_FIELDS",
    "EPISODE_KEYS",
    "ABSENT_KEYS",
    "ABSENT_CORE",
    "ABSENT_FLAT",
    "ABSENT_RECORD",
    "DISPLAY",
]


@dataclass(frozen=True)
class InfoField:
    """One quantity of an instant.

    Attributes:
        key: the public info key.
        source: ``"team"`` (a column of the kernel's ``env_out`` ``(B, M_SIZE)``),
            ``"agent"`` (a column of ``agent_out`` ``(B, n, 4)``) or ``"clock"`` (the
            step count times ``dt``).
        column: the kernel column (``kernel.M_*`` or the ``agent_out`` index).
        kind: ``"float"`` or ``"bool"`` (a flag the kernel writes as 0/1).
        unit: SI unit, ``""`` for flags and ratios.
        doc: one line that says what it is.
    """

    key: str
    source: str
    column: int
    kind: str
    unit: str
    doc: str


TEAM_FIELDS = (
    InfoField("formation_error", "team", kernel.M_ERROR, "float", "m",
              "max over graph edges of ||(alpha_j - alpha_i) - c_ij||"),
    InfoField("min_distance", "team", kernel.M_MIN_DISTANCE, "float", "m",
              "min front-point distance over all pairs"),
    InfoField("min_distance_ratio", "team", kernel.M_RATIO, "float", "",
              "min_distance / d"),
    InfoField("collision", "team", kernel.M_COLLISION, "bool", "",
              "two robot bodies (or a body and a disc) overlap"),
    InfoField("violation", "team", kernel.M_VIOLATION, "bool", "",
              "min front-point distance below 0.98 d"),
    InfoField("formation_reached", "team", kernel.M_REACHED, "bool", "",
              "formation error at most 0.05 d"),
    InfoField("obstacle_collision", "team", kernel.M_OBSTACLE_COLLISION, "bool", "",
              "a robot body touches an obstacle disc"),
    InfoField("obstacle_clearance_ratio", "team", kernel.M_OBSTACLE_CLEARANCE, "float",
              "", "min front-point distance to a disc's edge / d (inf: no disc)"),
    InfoField("time_s", "clock", 0, "float", "s", "time since the episode began"),
)  # fmt: skip
"""The team's quantities of an instant, in info order."""

AGENT_FIELDS = (
    InfoField("agent_error", "agent", 0, "float", "m",
              "the robot's largest graph-edge error"),
    InfoField("agent_min_distance", "agent", 1, "float", "m",
              "the robot's nearest other front point"),
    InfoField("agent_collision", "agent", 2, "bool", "",
              "the robot's body overlaps a robot or a disc"),
)  # fmt: skip
"""Each robot's own quantities of an instant."""

STEP_INFO_KEYS = tuple(f.key for f in TEAM_FIELDS)
"""Team metrics of the instant in every step's infos (besides the per-robot ones)."""
AGENT_INFO_KEYS = tuple(f.key for f in AGENT_FIELDS)
"""The per-robot keys of the instant."""

_FLAG_COLUMNS = [f.column for f in TEAM_FIELDS if f.source == "team" and f.kind == "bool"]
_FLAG_FIRST, _FLAG_LAST = min(_FLAG_COLUMNS), max(_FLAG_COLUMNS)


def team_arrays(
    env_out: np.ndarray, agent_out: np.ndarray, t: np.ndarray, dt: float
) -> dict[str, Any]:
    """The batched infos of an instant: ``(B,)`` team arrays and ``(B, n)`` robot ones.

    Floats are views of the kernel's arrays; flags come from one comparison.
    """
    # The whole contiguous array, then the columns: a compare over a column slice
    # costs numpy more than over every column.
    flags = (env_out != 0.0)[:, _FLAG_FIRST : _FLAG_LAST + 1]
    infos: dict[str, Any] = {}
    for f in TEAM_FIELDS:
        if f.source == "clock":
            infos[f.key] = t * dt
        elif f.kind == "bool":
            infos[f.key] = flags[:, f.column - _FLAG_FIRST]
        else:
            infos[f.key] = env_out[:, f.column]
    for f in AGENT_FIELDS:
        column = agent_out[..., f.column]
        infos[f.key] = column != 0.0 if f.kind == "bool" else column
    return infos


def _team_numbers_function() -> Any:
    """``team_numbers(env_row, steps, dt)``, written out for :data:`TEAM_FIELDS`.

    Generated from the table as :func:`robot_infos` is: a loop over the fields cost
    about 2 µs of a 40 µs single-team step.
    """
    sets = "".join(
        f"        {f.key!r}: "
        + (
            "steps * dt"
            if f.source == "clock"
            else f"env_row[{f.column}]" + (" != 0.0" if f.kind == "bool" else "")
        )
        + ",\n"
        for f in TEAM_FIELDS
    )
    source = (
        "def team_numbers(env_row, steps, dt):\n"
        "    return {\n" + sets + "    }\n"
    )
    namespace: dict[str, Any] = {}
    exec(compile(source, "<formation_env.schema.team_numbers>", "exec"), namespace)
    return namespace["team_numbers"]


team_numbers = _team_numbers_function()
team_numbers.__doc__ = """One team's instant as Python numbers, from its ``env_out`` row (a list).

Args:
    env_row: ``env_out[b].tolist()``.
    steps: the team's clock [steps].
    dt: the step [s] (``time_s = steps * dt``).

Returns:
    ``{key: value}`` for :data:`TEAM_FIELDS`, in their order: floats, and bools for
    the flags.
"""


_AGENT_KEYS_FLAGS = tuple((f.key, f.column, f.kind == "bool") for f in AGENT_FIELDS)


def agent_rows(agent_out_b: list[list[float]]) -> list[dict[str, Any]]:
    """Each robot's instant as a dict, from ``agent_out[b].tolist()`` (robot-major)."""
    return [
        {key: (row[c] != 0.0) if flag else row[c] for key, c, flag in _AGENT_KEYS_FLAGS}
        for row in agent_out_b
    ]


def _robot_infos_function() -> Any:
    """``robot_infos(team, agents, agent_out_b)``, written out for :data:`AGENT_FIELDS`.

    A loop over the fields inside the loop over robots cost a fifth of the per-robot
    infos of a 30-robot step; the function is generated from the table, as
    ``dataclasses`` writes ``__init__``, so the table stays the one definition.
    """
    sets = "".join(
        f"        info[{f.key!r}] = row[{f.column}]"
        + (" != 0.0\n" if f.kind == "bool" else "\n")
        for f in AGENT_FIELDS
    )
    source = (
        "def robot_infos(team, agents, agent_out_b):\n"
        "    out = {}\n"
        "    for agent, row in zip(agents, agent_out_b, strict=True):\n"
        "        info = team.copy()\n" + sets + "        out[agent] = info\n"
        "    return out\n"
    )
    namespace: dict[str, Any] = {}
    exec(compile(source, "<formation_env.schema.robot_infos>", "exec"), namespace)
    return namespace["robot_infos"]


robot_infos = _robot_infos_function()
robot_infos.__doc__ = """One info dict per robot: a copy of ``team`` plus the robot's own quantities.

Args:
    team: the team's flat info (Python numbers).
    agents: the robots' names, in robot order.
    agent_out_b: ``agent_out[b].tolist()`` (robot-major).

Returns:
    ``{agent: info}``. Each robot gets its own dict (PettingZoo's callers may keep
    or change theirs), with the robot's :data:`AGENT_FIELDS` written into the copy.
"""


def agent_lists(agent_rows: list[list[float]]) -> dict[str, list]:
    """Each robot's instant, from ``agent_out[b].T.tolist()``: key -> one value per robot."""
    return {
        f.key: [v != 0.0 for v in agent_rows[f.column]]
        if f.kind == "bool"
        else agent_rows[f.column]
        for f in AGENT_FIELDS
    }


ABSENT_CORE = float("nan")
"""The core's value of an episode quantity that does not exist (``EpisodeField.absent``)."""
ABSENT_FLAT = float("inf")
"""The same in the flat ``formation_episode_<key>`` shell infos (equal to itself)."""
ABSENT_RECORD = None
"""The same in the benchmark's JSON records (``null``)."""


@dataclass(frozen=True)
class EpisodeField:
    """One quantity of an episode (a built-in metric).

    Attributes:
        key: the public key (``infos["formation_episode"][key]``, the flat
            ``formation_episode_<key>``, the record field).
        doc: one line that says what it measures.
        unit: SI unit, ``""`` for flags and ratios.
        kind: ``"bool"``, ``"float"`` or ``"int"`` (dtype of the episode value).
        accumulate: how the steps make the episode's value (``any``, ``min``,
            ``max``, ``sum``, ``mean``, ``last``; what the kernel does).
        aggregate: how the benchmark aggregates a row's episodes
            (``formation_env.metrics.AGGREGATES``).
        column: the kernel accumulator read as is (``kernel.A_*``; a flag where
            ``kind`` is ``"bool"``), or ``None`` where ``EpisodeStats`` derives it.
        absent: the quantity may not exist (a time that never came): NaN in the
            core, ``+inf`` in flat infos, ``null`` in records.
        display: ``(header, scale, digits)`` of its column in the benchmark's tables,
            or ``None`` for a header made from the key and unit.
    """

    key: str
    doc: str
    unit: str
    kind: str
    accumulate: str
    aggregate: str | None
    column: int | None = None
    absent: bool = False
    display: tuple[str, float, int] | None = None

    @property
    def row_key(self) -> str | None:
        """Key in a benchmark row: ``<key>_rate`` for rates, else the key."""
        if self.aggregate is None:
            return None
        return f"{self.key}_rate" if self.aggregate == "rate" else self.key


_E = EpisodeField
EPISODE_FIELDS = (
    _E("success", "error <= 0.05 d at the end and no collision", "", "bool", "last", "rate"),
    _E("collision", "two robot bodies overlapped", "", "bool", "any", "rate",
       kernel.A_COLLISION),
    _E("violation", "front points came closer than 0.98 d", "", "bool", "any", "rate",
       kernel.A_VIOLATION),
    _E("trapped", "not successful, tail front-point speed below 1 % of u_max", "",
       "bool", "last", "rate"),
    _E("livelock", "not successful, not trapped, tail speed >= 5 % of u_max, error < "
       "2 d on the tail", "", "bool", "last", "rate"),
    _E("min_distance_ratio", "min front-point distance over d", "", "float", "min",
       "min", kernel.A_MIN_RATIO, display=("min dist / d [-]", 1.0, 3)),
    _E("obstacle_collision", "a robot body touched an obstacle disc (also counts as a "
       "collision)", "", "bool", "any", "rate", kernel.A_OBSTACLE_COLLISION),
    _E("obstacle_clearance_ratio", "min front-point distance to an obstacle's edge "
       "over d (inf: no obstacle)", "", "float", "min", "min",
       kernel.A_OBSTACLE_CLEARANCE),
    _E("safe_rate", "fraction of robots never unsafe (closer than 0.98 d or touching)",
       "", "float", "min", "mean", display=("robots safe [%]", 100.0, 1)),
    _E("finish_rate", "fraction of robots with their own error <= 0.05 d at the end",
       "", "float", "last", "mean", display=("robots finished [%]", 100.0, 1)),
    _E("robot_success_rate", "fraction of robots both safe and finished", "", "float",
       "last", "mean", display=("robot success [%]", 100.0, 1)),
    _E("final_error_m", "formation error at the end", "m", "float", "last", "median",
       display=("final error [mm]", 1000.0, 1)),
    _E("time_to_formation_s", "first time from which the error stays <= 0.05 d (NaN "
       "if never)", "s", "float", "last", "median_success", absent=True,
       display=("time to formation [s]", 1.0, 2)),
    _E("control_effort", "time integral of ||u||^2, mean over robots", "m^2/s",
       "float", "sum", "median", kernel.A_EFFORT,
       display=("control effort [m²/s]", 1.0, 4)),
    _E("chattering", "total variation of u per second over u_max", "1/s", "float",
       "sum", "median", display=("chattering [1/s]", 1.0, 2)),
    _E("path_length_m", "front-point path length, mean over robots", "m", "float",
       "sum", "median", kernel.A_PATH, display=("path [m]", 1.0, 3)),
    _E("length", "steps in the episode", "", "int", "sum", None),
    _E("duration_s", "episode duration", "s", "float", "sum", None),
    _E("return", "episode return, mean over robots", "", "float", "sum", None,
       kernel.A_RETURN),
)  # fmt: skip
"""The episode quantities (built-in metrics), in record order."""

EPISODE_KEYS = tuple(f.key for f in EPISODE_FIELDS)
"""The built-in episode keys, in record order."""
ABSENT_KEYS = frozenset(f.key for f in EPISODE_FIELDS if f.absent)
"""Episode keys whose value may not exist (NaN in the core, ``+inf`` flat)."""
DISPLAY = {f.row_key: f.display for f in EPISODE_FIELDS if f.display is not None}
"""Benchmark row key -> ``(header, scale, digits)`` of its table column."""

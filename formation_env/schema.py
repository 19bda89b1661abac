"""The step-info schema: each quantity of an instant declared once.

Every instant quantity a step reports is one :class:`InfoField`: its public key, where
the compiled kernel writes it (a column of the team's ``env_out`` or the robots'
``agent_out``, or the step clock), its kind, unit and meaning. The core's info dicts,
the single-team shells' flat infos, the Gymnasium vector env's and TorchRL's info keys
and the metric registry's reserved names are all made from :data:`TEAM_FIELDS` and
:data:`AGENT_FIELDS`, so a new instant quantity is one kernel column and one line here.
The episode quantities are declared in :mod:`formation_env.metrics`.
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
    flags = env_out[:, _FLAG_FIRST : _FLAG_LAST + 1] != 0.0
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


_NUMBER_PLAN = tuple(
    (f.key, f.column, {"clock": 0, "bool": 1}.get(f.source, 1 if f.kind == "bool" else 2))
    for f in TEAM_FIELDS
)  # (key, column, 0 clock / 1 flag / 2 float): resolved once, read every step


def team_numbers(env_row: list[float], steps: int, dt: float) -> dict[str, Any]:
    """One team's instant as Python numbers, from its ``env_out`` row (a list)."""
    out: dict[str, Any] = {}
    for key, column, how in _NUMBER_PLAN:
        if how == 2:
            out[key] = env_row[column]
        elif how == 1:
            out[key] = env_row[column] != 0.0
        else:
            out[key] = steps * dt
    return out


_AGENT_KEYS_FLAGS = tuple((f.key, f.column, f.kind == "bool") for f in AGENT_FIELDS)


def agent_rows(agent_out_b: list[list[float]]) -> list[dict[str, Any]]:
    """Each robot's instant as a dict, from ``agent_out[b].tolist()`` (robot-major)."""
    return [
        {key: (row[c] != 0.0) if flag else row[c] for key, c, flag in _AGENT_KEYS_FLAGS}
        for row in agent_out_b
    ]


def agent_lists(agent_rows: list[list[float]]) -> dict[str, list]:
    """Each robot's instant, from ``agent_out[b].T.tolist()``: key -> one value per robot."""
    return {
        f.key: [v != 0.0 for v in agent_rows[f.column]]
        if f.kind == "bool"
        else agent_rows[f.column]
        for f in AGENT_FIELDS
    }

"""Environment configuration: flat JSON keyword arguments in, validated dataclass out.

Every shell (``parallel_env``, ``env``, ``vector_env``, the gym envs) takes the same
keyword arguments and passes them through :func:`make_config`, so a typo or a bad
value fails the same way everywhere, before any state exists.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from formation_env.formation import GRAPHS, SHAPES, FormationSpec
from formation_env.kinematics import INTEGRATORS
from formation_env.scenarios import DEFAULT_D, Scenario, get_scenario
from formation_env.task import TaskInfo

__all__ = ["EnvConfig", "make_config", "RENDER_MODES"]

RENDER_MODES = ("human", "rgb_array")


@dataclass(frozen=True)
class EnvConfig:
    """All keyword arguments of the environment, with units.

    Attributes:
        scenario: a scenario name (see ``formation_env.SCENARIOS``); ``None`` builds a
            task from ``n_agents`` / ``formation``.
        n_agents: team size (at least 2) when no scenario is given; default 3.
        formation: shape name (``"polygon"``, ``"line"``, ``"wedge"``, ``"grid"``) or a
            list of ``[x, y]`` offsets [m]; default ``"polygon"``.
        spacing: slot spacing [m] for a shape; default ``d``.
        graph: neighbour graph (``"complete"``, ``"ring"``, ``"path"``, ``"nearest"``).
        d: minimum allowed distance [m]; default the scenario's, else 0.2.
        dynamics: ``"unicycle"`` (eq. 19, default) or ``"point"`` (eq. 1).
        action_type: ``"front_point"`` (world-frame front-point velocity over ``u_max``,
            default) or ``"unicycle"`` (``[v / v_max, omega / omega_max]``).
        integrator: ``"exact"`` (arcs, default), ``"euler"`` or ``"rk4"``.
        dt: sample period [s]; default 0.01 (the paper's 100 Hz camera loop).
        max_cycles: steps per episode; default the scenario's.
        terminate_on_collision: end the episode when two bodies overlap (default true).
        terminate_on_success: end the episode once the formation is reached.
        render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
        u_max: front-point speed per unit action [m/s]; default 0.1 (the paper's ``mu``).
        ell: front-point offset [m]; default 0.028 (YSR-A).
        wheel_radius: [m]; default 0.022 (YSR-A).
        axle_length: distance between the wheels [m]; default 0.0712 (YSR-A).
        wheel_speed_max: wheel-speed limit [rad/s]; default 10.5, above the largest
            wheel speed any in-range front-point action asks for (10.4 rad/s), so
            the limit never changes a front-point command and the paper's experiments
            (peak about 7.4 rad/s) never saturate.
        body_radius: robot body radius [m]; default 0.0375 (a 7.5 cm YSR-A body).
        spawn_radius: radius of the start disc [m]; default the scenario's.
        position_noise: std of the measured positions [m] (camera noise).
        heading_noise: std of the measured headings [rad].
        actuation_noise: relative std of each wheel's speed per step [-].
        command_delay: commands take effect this many steps late.
        reward_progress: weight of the decrease of the robot's error, per ``d``. The
            defaults (5, 1, 50, 0.001, 0.1) train PPO; with a control cost of the order
            of the progress reward per step, PPO learns to stand still.
        reward_distance: weight of the penalty for entering another robot's circle
            ``d`` (per unit of relative depth).
        reward_collision: penalty per step for a robot whose body overlaps another's.
        reward_control: weight of the squared normalised action.
        reward_formation: team bonus per step while the formation error is at most
            ``0.05 d``.
    """

    scenario: str | None = None
    n_agents: int | None = None
    formation: Any = None
    spacing: float | None = None
    graph: str | None = None
    d: float | None = None
    dynamics: str = "unicycle"
    action_type: str = "front_point"
    integrator: str = "exact"
    dt: float = 0.01
    max_cycles: int | None = None
    terminate_on_collision: bool = True
    terminate_on_success: bool = False
    render_mode: str | None = None
    u_max: float = 0.1
    ell: float = 0.028
    wheel_radius: float = 0.022
    axle_length: float = 0.0712
    wheel_speed_max: float = 10.5
    body_radius: float = 0.0375
    spawn_radius: float | None = None
    position_noise: float = 0.0
    heading_noise: float = 0.0
    actuation_noise: float = 0.0
    command_delay: int = 0
    reward_progress: float = 5.0
    reward_distance: float = 1.0
    reward_collision: float = 50.0
    reward_control: float = 0.001
    reward_formation: float = 0.1

    def to_kwargs(self) -> dict[str, Any]:
        """The non-default keyword arguments (JSON values)."""
        default = EnvConfig()
        return {k: v for k, v in asdict(self).items() if getattr(default, k) != v}


_FIELDS = {f.name for f in fields(EnvConfig)}


def _positive(name: str, value: Any, fix: str = "") -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(
            f"{name} must be positive and finite, got {name} = {value}{fix}"
        )
    return value


def _non_negative(name: str, value: Any) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be >= 0 and finite, got {name} = {value}")
    return value


def _choice(name: str, value: Any, options: tuple) -> Any:
    if value not in options:
        raise ValueError(
            f"{name} must be one of {list(options)}, got {name} = {value!r}"
        )
    return value


def _integer(name: str, value: Any, low: int) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, np.integer))
        or value < low
    ):
        raise ValueError(f"{name} must be an integer >= {low}, got {name} = {value!r}")
    return int(value)


def make_config(**kwargs: Any) -> EnvConfig:
    """Validate keyword arguments into an :class:`EnvConfig`.

    Raises:
        ValueError: for an unknown keyword (with the closest known one) or a bad value;
            the message names the value and the fix.
    """
    unknown = sorted(set(kwargs) - _FIELDS)
    if unknown:
        hints = []
        for key in unknown:
            close = difflib.get_close_matches(key, _FIELDS, n=1)
            hints.append(
                f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
            )
        raise ValueError(
            f"unknown keyword argument(s) {', '.join(hints)}; valid ones are "
            f"{sorted(_FIELDS)}"
        )
    cfg = EnvConfig(**kwargs)
    if cfg.scenario is not None:
        get_scenario(cfg.scenario)
        if cfg.formation is not None:
            raise ValueError(
                f"pass either scenario={cfg.scenario!r} or formation={cfg.formation!r}, "
                f"not both"
            )
    if cfg.n_agents is not None:
        _integer("n_agents", cfg.n_agents, 2)
    for name in (
        "dt",
        "u_max",
        "ell",
        "wheel_radius",
        "axle_length",
        "wheel_speed_max",
        "body_radius",
    ):
        _positive(name, getattr(cfg, name))
    for name in ("d", "spacing", "spawn_radius"):
        if getattr(cfg, name) is not None:
            _positive(name, getattr(cfg, name))
    for name in (
        "position_noise",
        "heading_noise",
        "actuation_noise",
        "reward_progress",
        "reward_distance",
        "reward_collision",
        "reward_control",
        "reward_formation",
    ):
        _non_negative(name, getattr(cfg, name))
    _integer("command_delay", cfg.command_delay, 0)
    if cfg.max_cycles is not None:
        _integer("max_cycles", cfg.max_cycles, 1)
    _choice("dynamics", cfg.dynamics, ("unicycle", "point"))
    _choice("action_type", cfg.action_type, ("front_point", "unicycle"))
    if cfg.dynamics == "point" and cfg.action_type == "unicycle":
        raise ValueError(
            "point robots (dynamics='point') take front-point velocities only; use "
            "action_type='front_point' or dynamics='unicycle'"
        )
    _choice("integrator", cfg.integrator, INTEGRATORS)
    _choice("render_mode", cfg.render_mode, (None,) + RENDER_MODES)
    if cfg.graph is not None:
        _choice("graph", cfg.graph, GRAPHS)
    if isinstance(cfg.formation, str):
        _choice("formation", cfg.formation, SHAPES)
    for name in ("terminate_on_collision", "terminate_on_success"):
        if not isinstance(getattr(cfg, name), (bool, np.bool_)):
            raise ValueError(
                f"{name} must be true or false, got {getattr(cfg, name)!r}"
            )
    if cfg.dt > 1.0:
        raise ValueError(f"dt is in seconds and must be at most 1, got dt = {cfg.dt}")
    return cfg


def build_task(cfg: EnvConfig) -> tuple[TaskInfo, Scenario | None]:
    """Resolve the scenario and formation of a config into a :class:`TaskInfo`."""
    scenario = get_scenario(cfg.scenario) if cfg.scenario is not None else None
    if scenario is not None:
        if cfg.n_agents is not None and cfg.n_agents != scenario.n_agents:
            raise ValueError(
                f"scenario {scenario.name!r} has {scenario.n_agents} robots, got "
                f"n_agents = {cfg.n_agents}; drop n_agents or pick another scenario"
            )
        formation = scenario.formation(cfg.d)
        if cfg.spacing is not None or cfg.graph is not None:
            formation = FormationSpec.shape(
                scenario.shape if isinstance(scenario.shape, str) else "polygon",
                scenario.n_agents,
                formation.d,
                spacing=cfg.spacing or formation.spacing,
                graph=cfg.graph,
            )
        max_cycles = cfg.max_cycles or scenario.max_cycles
    else:
        d = DEFAULT_D if cfg.d is None else float(cfg.d)
        if cfg.formation is None or isinstance(cfg.formation, str):
            n = 3 if cfg.n_agents is None else cfg.n_agents
            formation = FormationSpec.shape(
                cfg.formation or "polygon", n, d, spacing=cfg.spacing, graph=cfg.graph
            )
        else:
            formation = FormationSpec.from_offsets(
                cfg.formation, d, graph=cfg.graph or "complete"
            )
            if cfg.n_agents is not None and cfg.n_agents != formation.n:
                raise ValueError(
                    f"formation has {formation.n} offsets but n_agents = {cfg.n_agents}"
                )
        max_cycles = cfg.max_cycles or 2000
    v_max = cfg.wheel_speed_max * cfg.wheel_radius
    omega_max = 2.0 * cfg.wheel_radius * cfg.wheel_speed_max / cfg.axle_length
    point = cfg.dynamics == "point"
    task = TaskInfo(
        formation=formation,
        scenario=cfg.scenario,
        dynamics=cfg.dynamics,
        action_type="front_point" if point else cfg.action_type,
        dt=float(cfg.dt),
        u_max=float(cfg.u_max),
        ell=0.0 if point else float(cfg.ell),
        v_max=v_max,
        omega_max=omega_max,
        wheel_radius=cfg.wheel_radius,
        axle_length=cfg.axle_length,
        wheel_speed_max=cfg.wheel_speed_max,
        body_radius=cfg.body_radius,
        max_cycles=int(max_cycles),
    )
    if 2 * cfg.body_radius >= formation.spacing:
        raise ValueError(
            f"robot bodies (diameter {2 * cfg.body_radius:.3g} m) do not fit the "
            f"formation's spacing {formation.spacing:.3g} m; lower body_radius"
        )
    return task, scenario

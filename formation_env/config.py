"""Environment configuration: flat JSON keyword arguments in, validated dataclass out.

Every shell (``parallel_env``, ``env``, ``vector_env``, the gym envs) takes the same
keyword arguments and passes them through :func:`make_config`, so a typo or a bad
value fails the same way everywhere, before any state exists.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

import formation_env.neighbours  # noqa: F401 - registers the k-nearest hook
from formation_env.checks import (
    MAX_WEIGHT,
    bounded,
    check_actions,
    check_initial_state,
    integer,
    number,
    real_array,
    validate_seed,
)
from formation_env.checks import choice as _choice
from formation_env.dynamics import get_dynamics
from formation_env.dynamics.base import registered_dynamics
from formation_env.dynamics.params import MAX_RATE, check_param, param_fields
from formation_env.dynamics.unicycle import UnicycleParams
from formation_env.formation import GRAPHS, SHAPES, FormationSpec
from formation_env.kinematics import INTEGRATORS
from formation_env.obstacles import check_goal, check_obstacles, first_overlap
from formation_env.scenarios import (
    DEFAULT_D,
    MAX_LENGTH,
    Scenario,
    check_start_room,
    get_scenario,
)
from formation_env.task import TaskInfo

__all__ = [
    "EnvConfig",
    "make_config",
    "RENDER_MODES",
    "UnknownKeywordError",
    "MAX_AGENTS",
    "MAX_CYCLES",
    "MAX_LENGTH",
    "validate_seed",
    "check_actions",
    "check_initial_state",
    "real_array",
    "MAX_RATE",
    "MAX_WEIGHT",
]

RENDER_MODES = ("human", "rgb_array")


@dataclass(frozen=True)
class EnvConfig:
    """All keyword arguments of the environment, with units.

    The dynamics models' parameters (``u_max``, ``ell``, the wheels',
    ``actuation_noise``, ``wheel_accel_max``) are fields of the models' own ``Params``
    dataclasses (``formation_env.dynamics.unicycle.UnicycleParams``, ...): their
    defaults here are the models', and each is checked by that field's bounds.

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
        continuous_actions: ``Box(-1, 1, (2,))`` actions (default) or, when false,
            ``Discrete(9)``: stop or full speed towards one of eight compass
            directions (``formation_env.actions.DISCRETE_ACTIONS``), as MPE2's and
            VMAS's discrete actions.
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
        wheel_accel_max: wheel acceleration limit [rad/s^2] of
            ``dynamics="unicycle_accel"`` (default 200; ``inf`` for none).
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
        observation: ``"full"`` (every other robot, the default; what the analytic
            controllers read) or ``"k_nearest"`` (only the ``k_neighbours`` nearest,
            padded and masked: the size does not depend on ``n``; see
            ``formation_env.neighbours``).
        k_neighbours: neighbour slots of ``observation="k_nearest"`` (default 6).
        obstacles: static discs, a list of ``[x, y, radius]`` [m]; default the
            scenario's (none for most). Body contact is a collision; no disc may
            overlap a start or goal slot (random starts are drawn clear of them).
        goal: world position ``[x, y]`` [m] of the formation centre, which anchors
            the formation (robot ``i``'s goal slot ``goal + offset_i`` is one more
            edge of the formation error); default the scenario's (``None``: free in
            position).
    """

    scenario: str | None = None
    n_agents: int | None = None
    formation: Any = None
    spacing: float | None = None
    graph: str | None = None
    d: float | None = None
    dynamics: str = "unicycle"
    action_type: str = "front_point"
    continuous_actions: bool = True
    integrator: str = "exact"
    dt: float = 0.01
    max_cycles: int | None = None
    terminate_on_collision: bool = True
    terminate_on_success: bool = False
    render_mode: str | None = None
    # The dynamics models' parameters: their defaults are the models' own
    # (formation_env.dynamics.params); None keeps unicycle_accel's for the others.
    u_max: float = UnicycleParams.u_max
    ell: float = UnicycleParams.ell
    wheel_radius: float = UnicycleParams.wheel_radius
    axle_length: float = UnicycleParams.axle_length
    wheel_speed_max: float = UnicycleParams.wheel_speed_max
    wheel_accel_max: float | None = None
    body_radius: float = 0.0375
    spawn_radius: float | None = None
    position_noise: float = 0.0
    heading_noise: float = 0.0
    actuation_noise: float = UnicycleParams.actuation_noise
    command_delay: int = 0
    reward_progress: float = 5.0
    reward_distance: float = 1.0
    reward_collision: float = 50.0
    reward_control: float = 0.001
    reward_formation: float = 0.1
    observation: str = "full"
    k_neighbours: int | None = None
    obstacles: Any = None
    goal: Any = None

    def to_kwargs(self) -> dict[str, Any]:
        """The non-default keyword arguments (JSON values)."""
        default = EnvConfig()
        return {k: v for k, v in asdict(self).items() if getattr(default, k) != v}


_FIELDS = {f.name for f in fields(EnvConfig)}
_DEFAULT_VALUES = {f.name: f.default for f in fields(EnvConfig)}

MAX_AGENTS = 1000
"""Largest team. Each robot observes every other one (``obs_dim`` about ``7 n`` floats
per robot, ``ObsLayout``) and the metrics use every pair, so one environment holds
``O(n^2)`` numbers: about 28 MB of observations alone at ``n = 1000``, 2.8 GB at
``n = 10000``. Checked before anything is allocated."""

MAX_CYCLES = 1_000_000
"""Longest episode [steps] (2.8 h at ``dt = 0.01`` s). Each environment keeps the
front-point speeds of the last ``ceil(0.1 max_cycles)`` steps (the ``trapped`` metric),
8 bytes each: 800 kB per environment at this bound."""

MAX_COMMAND_DELAY = 1000
"""Longest command delay [steps] (a buffer of ``delay * n * 2`` floats per env)."""

# Bounds and units of the env-level numbers. A dynamics model's parameters (u_max,
# ell, the wheels, actuation_noise, wheel_accel_max, ...) are its Params' fields,
# checked by their metadata (formation_env.dynamics.params).
_LENGTHS = ("body_radius",)
_OPTIONAL_LENGTHS = ("d", "spacing", "spawn_radius")
_WEIGHTS = (
    "reward_progress",
    "reward_distance",
    "reward_collision",
    "reward_control",
    "reward_formation",
    "heading_noise",
)
_UPPER = {"dt": 1.0}
_UPPER.update(dict.fromkeys(_LENGTHS + _OPTIONAL_LENGTHS, MAX_LENGTH))
_UPPER.update(dict.fromkeys(_WEIGHTS, MAX_WEIGHT), position_noise=MAX_LENGTH)
_UNITS = dict.fromkeys(_LENGTHS + _OPTIONAL_LENGTHS + ("position_noise",), " m")
_UNITS.update(dt=" s", heading_noise=" rad")


class UnknownKeywordError(TypeError, ValueError):
    """An unknown keyword argument.

    A ``TypeError``, as Python raises for an unexpected keyword (wrappers such as
    TorchRL's ``GymEnv`` rely on it), and a ``ValueError`` for callers that caught the
    earlier ``ValueError``.
    """


def _offsets(value: Any) -> list[list[float]]:
    """Explicit formation offsets: at most MAX_AGENTS finite ``[x, y]`` pairs [m]."""
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ValueError(
            f"formation must be a shape name {list(SHAPES)} or a list of [x, y] "
            f"offsets in m, got {value!r}"
        )
    if len(value) > MAX_AGENTS:
        raise ValueError(
            f"formation has {len(value)} offsets; at most MAX_AGENTS = {MAX_AGENTS} "
            f"robots are supported (memory grows with n^2)"
        )
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, (list, tuple, np.ndarray)) or len(row) != 2:
            raise ValueError(
                f"formation offset {i} must be an [x, y] pair in m, got {row!r}"
            )
        x, y = (number(f"formation[{i}]", v) for v in row)
        if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > (
            MAX_LENGTH
        ):
            raise ValueError(
                f"formation offset {i} must be finite and within +-{MAX_LENGTH:g} m, "
                f"got {list(row)!r}"
            )
        rows.append([x, y])
    return rows


def _unknown(kwargs: dict[str, Any]) -> None:
    unknown = sorted(set(kwargs) - _FIELDS)
    if unknown:
        hints = []
        for key in unknown:
            close = difflib.get_close_matches(key, _FIELDS, n=1)
            # Python's own wording: TorchRL's GymEnv retries without a kwarg when the
            # message says "unexpected keyword argument '<name>'".
            hints.append(
                f"unexpected keyword argument {key!r}"
                + (f" (did you mean {close[0]!r}?)" if close else "")
            )
        raise UnknownKeywordError(
            f"{'; '.join(hints)}; valid ones are {sorted(_FIELDS)}"
        )


def _bounded(name: str, value: Any, positive: bool) -> float:
    """An env-level number within its bound, with its unit in errors."""
    return bounded(name, value, positive, _UPPER[name], _UNITS.get(name, ""))


def _dynamics_fields(dynamics: Any) -> dict[str, dataclasses.Field]:
    """The ``Params`` field that checks each env kwarg a dynamics model reads.

    The chosen model's own field wins; a kwarg it does not read is checked by the
    registered model that does (so ``ell`` is checked with ``dynamics="point"`` too,
    as every kwarg is).
    """
    models = list(registered_dynamics().values())
    if isinstance(dynamics, str):
        try:
            models.append(type(get_dynamics(dynamics)))
        except (TypeError, ValueError):
            pass  # an unknown model: make_config refuses the name below
    table: dict[str, dataclasses.Field] = {}
    for model in models:
        if model.Params is not None:
            table.update(param_fields(model.Params))
    return {name: f for name, f in table.items() if name in _FIELDS}


def _normalise(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Checked kwargs with numbers as Python floats and ints (JSON values)."""
    out = dict(kwargs)
    if "dt" in out:
        out["dt"] = _bounded("dt", out["dt"], positive=True)
    for name, f in _dynamics_fields(out.get("dynamics", "unicycle")).items():
        # None stands for "the model's default" where the config's default is None.
        if name in out and not (out[name] is None and _DEFAULT_VALUES[name] is None):
            out[name] = check_param(f, out[name])
    for name in _LENGTHS:
        if name in out:
            out[name] = _bounded(name, out[name], positive=True)
    for name in _OPTIONAL_LENGTHS:
        if out.get(name) is not None:
            out[name] = _bounded(name, out[name], positive=True)
    for name in _WEIGHTS + ("position_noise",):
        if name in out:
            out[name] = _bounded(name, out[name], positive=False)
    if out.get("n_agents") is not None:
        out["n_agents"] = integer("n_agents", out["n_agents"], 2, MAX_AGENTS)
    if out.get("max_cycles") is not None:
        out["max_cycles"] = integer("max_cycles", out["max_cycles"], 1, MAX_CYCLES)
    if "command_delay" in out:
        out["command_delay"] = integer(
            "command_delay", out["command_delay"], 0, MAX_COMMAND_DELAY
        )
    if out.get("k_neighbours") is not None:
        out["k_neighbours"] = integer(
            "k_neighbours", out["k_neighbours"], 1, MAX_AGENTS
        )
    for name in (
        "terminate_on_collision",
        "terminate_on_success",
        "continuous_actions",
    ):
        if name in out and not isinstance(out[name], (bool, np.bool_)):
            raise ValueError(f"{name} must be true or false, got {out[name]!r}")
        if name in out:
            out[name] = bool(out[name])
    formation = out.get("formation")
    if formation is not None and not isinstance(formation, str):
        out["formation"] = _offsets(formation)
    if "obstacles" in out:
        out["obstacles"] = check_obstacles(out["obstacles"])
    if "goal" in out:
        out["goal"] = check_goal(out["goal"])
    return out


def _check_model_kwargs(cfg: EnvConfig) -> None:
    """Refuse a kwarg that only another dynamics model reads (it would be ignored)."""
    mine = set(get_dynamics(cfg.dynamics).config_params)
    models = registered_dynamics()
    for model in models.values():
        for key in model.config_params:
            if key not in mine and getattr(cfg, key, None) is not None:
                readers = sorted(
                    name for name, m in models.items() if key in m.config_params
                )
                raise ValueError(
                    f"{key}={getattr(cfg, key)!r} applies only to dynamics "
                    f"{readers}, not {cfg.dynamics!r}, which would ignore it; drop "
                    f"{key} or pass dynamics={readers[0]!r}"
                )


def make_config(**kwargs: Any) -> EnvConfig:
    """Validate keyword arguments into an :class:`EnvConfig`.

    Numbers must be real numbers (``dt="0.01"`` and ``dt=True`` are refused), finite
    and within the documented bounds (:data:`MAX_LENGTH`, :data:`MAX_AGENTS`,
    :data:`MAX_CYCLES`, ...); they are stored as Python ``float``/``int``.

    Raises:
        UnknownKeywordError: (a ``TypeError``) for an unknown keyword, with the closest
            known one.
        ValueError: for a bad value; the message names the value and the fix.
    """
    _unknown(kwargs)
    cfg = EnvConfig(**_normalise(kwargs))
    if cfg.scenario is not None:
        scenario = get_scenario(cfg.scenario)
        if cfg.formation is not None:
            raise ValueError(
                f"pass either scenario={cfg.scenario!r} or formation={cfg.formation!r}, "
                f"not both"
            )
        if not isinstance(scenario.shape, str):
            for name in ("spacing", "graph"):
                if getattr(cfg, name) is not None:
                    raise ValueError(
                        f"scenario {cfg.scenario!r} has fixed offsets (the paper's "
                        f"geometry), so {name}={getattr(cfg, name)!r} cannot apply; "
                        f"drop {name}, or pass formation=<offsets> without a scenario"
                    )
    model = get_dynamics(cfg.dynamics)  # refuses an unknown name, listing the known
    _choice("action_type", cfg.action_type, ("front_point", "unicycle"))
    if model.point and cfg.action_type == "unicycle":
        raise ValueError(
            "point robots (dynamics='point') take front-point velocities only; use "
            "action_type='front_point' or dynamics='unicycle'"
        )
    _check_model_kwargs(cfg)
    _choice("integrator", cfg.integrator, INTEGRATORS)
    _check_observation(cfg)
    _choice("render_mode", cfg.render_mode, (None,) + RENDER_MODES)
    if cfg.graph is not None:
        _choice("graph", cfg.graph, GRAPHS)
    if isinstance(cfg.formation, str):
        _choice("formation", cfg.formation, SHAPES)
    return cfg


def _check_observation(cfg: EnvConfig) -> None:
    """The k-nearest option: a known kind, slots only with it, no measurement noise."""
    _choice("observation", cfg.observation, ("full", "k_nearest"))
    if cfg.observation == "full" and cfg.k_neighbours is not None:
        raise ValueError(
            f"k_neighbours={cfg.k_neighbours} applies to observation='k_nearest' only; "
            f"add observation='k_nearest' or drop k_neighbours"
        )
    if cfg.observation == "k_nearest" and (cfg.position_noise or cfg.heading_noise):
        # The neighbour slots are computed from the true poses (a hook), so noise
        # would reach only part of the observation.
        raise ValueError(
            "observation='k_nearest' does not support position_noise or heading_noise "
            "yet; use observation='full' with noise"
        )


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
        if cfg.spawn_radius is not None:
            # The kwarg replaces the scenario's start disc (the reset option
            # spawn_radius still wins for one reset).
            scenario = dataclasses.replace(scenario, spawn_radius=cfg.spawn_radius)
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
        if cfg.spawn_radius is not None:
            # A task without a scenario samples random starts like a scenario with
            # this start disc (the same draw as the core's own default start).
            scenario = Scenario(
                "custom",
                "formation from keyword arguments",
                formation.n,
                spawn_radius=cfg.spawn_radius,
            )
    wheels = UnicycleParams.from_config(cfg)  # the task reports them for any model
    point = get_dynamics(cfg.dynamics).point
    task = TaskInfo(
        formation=formation,
        scenario=cfg.scenario,
        dynamics=cfg.dynamics,
        action_type="front_point" if point else cfg.action_type,
        continuous_actions=bool(cfg.continuous_actions),
        dt=float(cfg.dt),
        u_max=float(cfg.u_max),
        ell=0.0 if point else float(cfg.ell),
        v_max=wheels.v_max,
        omega_max=wheels.omega_max,
        wheel_radius=cfg.wheel_radius,
        axle_length=cfg.axle_length,
        wheel_speed_max=cfg.wheel_speed_max,
        body_radius=cfg.body_radius,
        max_cycles=int(max_cycles),
        observe_others=cfg.observation == "full",
        **_world(cfg, scenario),
    )
    if 2 * cfg.body_radius >= formation.spacing:
        raise ValueError(
            f"robot bodies (diameter {2 * cfg.body_radius:.3g} m) do not fit the "
            f"formation's spacing {formation.spacing:.3g} m; lower body_radius"
        )
    _check_spawn_room(cfg, formation, scenario)
    _check_obstacle_room(task, scenario)
    return task, scenario


def _world(cfg: EnvConfig, scenario: Scenario | None) -> dict[str, Any]:
    """The task's obstacles and goal: the kwargs', else the scenario's."""
    obstacles = cfg.obstacles
    if obstacles is None and scenario is not None:
        obstacles = scenario.obstacles
    goal = cfg.goal
    if goal is None and scenario is not None:
        goal = scenario.goal
    return {
        "obstacles": tuple(tuple(float(v) for v in o) for o in obstacles or ()),
        "goal": None if goal is None else (float(goal[0]), float(goal[1])),
    }


def _check_obstacle_room(task: TaskInfo, scenario: Scenario | None) -> None:
    """Refuse obstacles on a fixed start or a goal slot (at construction)."""
    if not task.obstacles:
        return
    discs = np.asarray(task.obstacles)
    body = task.body_radius
    if scenario is not None and scenario.start == "fixed":
        poses = np.asarray(scenario.initial_state, dtype=np.float64)
        hit = first_overlap(poses[:, :2], discs, body)
        if hit is not None:
            i, k, gap = hit
            raise ValueError(
                f"obstacle {k} = {list(task.obstacles[k])} overlaps the start of "
                f"robot_{i} at {poses[i, :2].tolist()} (centre {gap:.3g} m away, "
                f"less than radius + body radius); move or shrink the obstacle"
            )
    if task.goal is not None:
        slots = np.asarray(task.goal) + task.formation.offsets
        # A goal slot must leave room for the body and its front point.
        hit = first_overlap(slots, discs, body + task.ell)
        if hit is not None:
            i, k, gap = hit
            raise ValueError(
                f"obstacle {k} = {list(task.obstacles[k])} overlaps the goal slot of "
                f"robot_{i} at {slots[i].tolist()} ({gap:.3g} m from its centre); "
                f"move the obstacle or the goal"
            )


def _check_spawn_room(
    cfg: EnvConfig, formation: FormationSpec, scenario: Scenario | None
) -> None:
    """Refuse a random-start disc that cannot hold the team (at construction)."""
    if scenario is not None and scenario.start != "random":
        return
    if scenario is not None:
        radius = scenario.spawn_radius
    else:
        radius = max(0.5, 2.0 * float(np.abs(formation.offsets).max()))
    check_start_room(formation.n, formation.d, radius)

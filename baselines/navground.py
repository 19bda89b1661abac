"""navground's navigation behaviours (ORCA, HRVO, social force) as formation controllers.

`navground <https://idsia-robotics.github.io/navground/>`_ ships the navigation field's
standard collision-avoidance behaviours in C++. Here each robot runs one navground
``Behavior`` on *its own observation* only, every step:

- **robot**: the robot's front point ``alpha_i``, a disc of radius ``d / 2`` with
  navground's holonomic (``Omni``) kinematics of top speed ``u_max``. The front point
  of our two-wheeled robot is fully actuated (eq. (22): ``[v, w] = A^-1(th) u``), so a
  holonomic front point is exact; it is navground's own "effective centre" idea for
  differential drives. Two discs of radius ``d / 2`` touch at the paper's minimum
  distance ``d``, so a behaviour that keeps the discs apart keeps ``r_ij >= d``.
- **target velocity**: the paper's attraction, normalised as its Sec. 5,
  ``mu k phi_i / sqrt(||k phi_i||^2 + eps_n)``, from the ``formation_error`` field
  (no repulsion: avoiding the others is navground's job).
- **neighbours**: the other robots' front points (``relative_positions``), discs of
  radius ``d / 2``; their velocities are estimated by finite differences of the
  relative positions plus the robot's own last command (``neighbour_velocity=
  "estimated"``, zero on an episode's first step) or taken as zero
  (``neighbour_velocity="zero"``). Only those within ``horizon`` of the robot's disc
  are passed (a cost bound; the behaviours ignore far ones anyway).
- **obstacles**: the observed discs (``obstacles``, ``obstacle_mask``) as navground
  ``Disc`` static obstacles, when the env has them.
- **command**: navground's velocity of the front point [m/s], world frame (zero where
  navground returns a non-finite one, which HRVO does when inflated discs overlap),
  mapped to the action by :func:`formation_env.kinematics.front_point_velocity_to_action`
  (``/ u_max`` for front-point actions, ``A^-1(th)`` then ``/ v_max``, ``/ omega_max``
  for ``action_type="unicycle"``) and clipped to ``[-1, 1]``.

The robot's own velocity, given to the behaviour, is its last command: social force
integrates an acceleration from it, ORCA and HRVO use it for reciprocity. That is the
controller's only state; :meth:`NavgroundController.reset` clears it, so the same
observations after a reset give the same actions.

Not included: navground's ``HL`` (human-like) behaviour works too
(``NavgroundController(env, "HL")``) but is not a registered name, and ``Dummy``
ignores obstacles. navground is imported when a controller is built, so
``import baselines`` works without it; install it with ``pip install
'formation-env[navground]'``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.geometry import normalise
from baselines.vector_field import check_gains
from formation_env.kinematics import front_point_velocity_to_action
from formation_env.policy import BatchController

__all__ = [
    "BEHAVIORS",
    "NEIGHBOUR_VELOCITIES",
    "NavgroundController",
    "NavgroundMissing",
    "NavgroundParams",
    "PRESETS",
    "hrvo",
    "orca",
    "social_force",
]

BEHAVIORS = {"orca": "ORCA", "hrvo": "HRVO", "social_force": "SocialForce"}
"""Registered controller name to navground's behaviour type."""

NEIGHBOUR_VELOCITIES = ("estimated", "zero")
"""How the other robots' velocities are given to the behaviour."""


class NavgroundMissing(ImportError):
    """navground is not installed; the benchmark reports the controller unavailable."""

    unavailable = True


@dataclass(frozen=True)
class NavgroundParams:
    """Parameters of a navground behaviour as a formation controller."""

    k: float = 0.2
    """[1/s] k: gain of the attraction ``k phi_i`` (the vector field's, eq. (10))."""
    mu: float = 0.1
    """[m/s] mu: target speed of the Sec. 5 normalisation ``mu F / sqrt(||F||^2 +
    eps_n)``."""
    eps_n: float = 1e-4
    """[m^2/s^2] eps_n: regulariser of the normalisation (the paper's 0.0001)."""
    d: float | None = None
    """[m] d: every robot is a disc of radius ``d / 2``; None takes the task's ``d``."""
    safety_margin: float = 0.0
    """[m] navground's ``safety_margin``: extra clearance kept from others and discs."""
    horizon: float = 0.5
    """[m] navground's ``horizon``: neighbours and discs farther than this from the
    robot's disc (edge to edge) are not passed to the behaviour."""
    neighbour_velocity: str = "estimated"
    """``"estimated"`` (finite differences) or ``"zero"``: the others' velocities."""
    properties: dict[str, Any] = field(default_factory=dict)
    """navground properties of the behaviour type by name (e.g. ORCA's
    ``time_horizon`` [s]); checked against the type when the controller is built."""

    def __post_init__(self) -> None:
        check_gains(self, positive=("k", "mu", "eps_n", "horizon"))
        check_gains(self, non_negative=("safety_margin",))
        if self.neighbour_velocity not in NEIGHBOUR_VELOCITIES:
            raise ValueError(
                f"neighbour_velocity must be one of {NEIGHBOUR_VELOCITIES}, got "
                f"neighbour_velocity = {self.neighbour_velocity!r}"
            )
        if not isinstance(self.properties, dict):
            raise ValueError(
                f"properties must be a dict of navground properties by name, got "
                f"properties = {self.properties!r}"
            )


PRESETS: dict[str, NavgroundParams] = {
    # ORCA's default 10 s horizon lets two discs close a gap g at about g / 10 s: a
    # tight formation (side d, discs touching) would take minutes to settle.
    "orca": NavgroundParams(properties={"time_horizon": 1.0}),
    "hrvo": NavgroundParams(),
    # navground's social-force length scales (0.3 m for neighbours, 0.2 m for
    # obstacles) are a pedestrian's; at d = 0.2 m they hold a formation of side d
    # apart at about 1.6 d. 0.02 m lets the formation close (and costs violations).
    "social_force": NavgroundParams(properties={"v_r": 0.02, "u_r": 0.02}),
}
"""Parameters of each registered name."""


def _import_navground() -> Any:
    """``navground.core``, or :class:`NavgroundMissing` naming the extra."""
    try:
        import navground.core as core
    except ImportError as error:
        raise NavgroundMissing(
            f"the navground controllers need navground 0.7 ({error}); install it with "
            f"pip install 'formation-env[navground]'"
        ) from error
    return core


def _check_properties(core: Any, kind: str, properties: dict[str, Any]) -> dict:
    """The behaviour's navground properties, type-checked, as plain values.

    Raises:
        ValueError: an unknown name (listing the valid ones) or a value of the
            wrong type.
    """
    known = core.Behavior.type_properties.get(kind, {})
    out = {}
    for name, value in properties.items():
        if name not in known:
            raise ValueError(
                f"navground behaviour {kind!r} has no property {name!r}; its "
                f"properties are {sorted(known)}"
            )
        default = known[name].default_value
        kinds = (bool,) if isinstance(default, bool) else (int, float)
        if isinstance(default, int) and not isinstance(default, bool):
            kinds = (int,)
        ok = isinstance(value, kinds) and (
            isinstance(default, bool) or not isinstance(value, bool)
        )
        if ok and isinstance(value, float):
            ok = math.isfinite(value)
        if not ok:
            raise ValueError(
                f"navground property {kind}.{name} must be a finite "
                f"{type(default).__name__} like its default {default!r}, got "
                f"{name} = {value!r}"
            )
        out[name] = value
    return out


class NavgroundController(BatchController):
    """One navground behaviour per robot, on each robot's own observation.

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        behavior: navground's behaviour type (``"ORCA"``, ``"HRVO"``,
            ``"SocialForce"``, ``"HL"``).
        params: :class:`NavgroundParams` (default: its defaults).
        name: label for tables.

    Raises:
        NavgroundMissing: navground is not installed.
        ValueError: an unknown behaviour or property, or an observation without
            the other robots' relative positions.
    """

    def __init__(
        self,
        env_or_task: Any,
        behavior: str = "ORCA",
        params: NavgroundParams | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(env_or_task)
        params = NavgroundParams() if params is None else params
        if not isinstance(params, NavgroundParams):
            raise TypeError(
                f"NavgroundController takes NavgroundParams, got "
                f"{type(params).__name__}"
            )
        self._core = _import_navground()
        types = [t for t in self._core.Behavior.types if t not in ("", "PyDummy")]
        if behavior not in types:
            raise ValueError(
                f"unknown navground behaviour {behavior!r}; the installed navground "
                f"has {types}"
            )
        if "relative_positions" not in self.layout.slices:
            raise ValueError(
                "the navground controllers need the relative_positions observation "
                "field; build the env with the other robots observed (the default)"
            )
        self.behavior = behavior
        self.law_params = params
        self.properties = _check_properties(self._core, behavior, params.properties)
        self.name = name or behavior
        self.d = float(params.d) if params.d is not None else float(self.task.d)
        self.radius = 0.5 * self.d
        self.obstacles = "obstacles" in self.layout.slices
        self.params = dataclasses.asdict(params) | {
            "behavior": behavior,
            "d_used": self.d,
            "radius": self.radius,
        }
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Forget the last commands and observations (a new episode)."""
        self._agents: list[list[tuple[Any, Any]]] = []
        self._last_rel: np.ndarray | None = None
        self._last_u: np.ndarray | None = None

    def _make_agent(self) -> tuple[Any, Any]:
        """One navground behaviour with this controller's settings, and its state.

        Its position and orientation stay 0: every observed position is relative to
        the robot's front point, in world axes, and a holonomic front point has no
        heading of its own, so navground's commands come in world axes.
        """
        core = self._core
        agent = core.Behavior.make_type(self.behavior)
        agent.kinematics = core.kinematics.OmnidirectionalKinematics(
            max_speed=float(self.task.u_max)
        )
        agent.radius = self.radius
        agent.position = (0.0, 0.0)
        agent.safety_margin = float(self.law_params.safety_margin)
        agent.horizon = float(self.law_params.horizon)
        agent.optimal_speed = float(self.law_params.mu)
        for key, value in self.properties.items():
            agent.set(key, value)
        return agent, agent.environment_state

    def _field(self, observations: np.ndarray, name: str) -> np.ndarray:
        """One named observation field as float64."""
        return self.layout.get(observations, name).astype(np.float64)

    def target_velocity(self, formation_error: np.ndarray) -> np.ndarray:
        """``mu k phi / sqrt(||k phi||^2 + eps_n)`` [m/s], ``(..., 2)``, world frame."""
        p = self.law_params
        return normalise(p.k * formation_error, p.mu, p.eps_n)

    def neighbour_velocities(self, rel: np.ndarray) -> np.ndarray:
        """Estimated velocities [m/s] ``(B, n, n-1, 2)`` of the other front points.

        ``v_j = (r_ij(t) - r_ij(t - dt)) / dt + u_i(t - dt)``: the change of the
        relative position plus the robot's own last command; zero without a last
        step or with ``neighbour_velocity="zero"``.
        """
        if (
            self.law_params.neighbour_velocity == "zero"
            or self._last_rel is None
            or self._last_rel.shape != rel.shape
        ):
            return np.zeros_like(rel)
        return (rel - self._last_rel) / self.task.dt + self._last_u[..., None, :]

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Actions ``(B, n, 2)`` float32 in ``[-1, 1]`` for ``(B, n, obs_dim)`` observations."""
        obs = np.asarray(observations)
        n, dim = self.task.n_agents, self.task.obs_dim
        if obs.ndim != 3 or obs.shape[1:] != (n, dim):
            raise ValueError(
                f"observations must have shape (num_envs, {n}, {dim}), got {obs.shape}"
            )
        if len(self._agents) != obs.shape[0]:
            self.reset()
            self._agents = [
                [self._make_agent() for _ in range(n)] for _ in range(obs.shape[0])
            ]
        rel = self._field(obs, "relative_positions")
        heading = self._field(obs, "heading")
        target = self.target_velocity(self._field(obs, "formation_error"))
        last = np.zeros_like(target) if self._last_u is None else self._last_u
        # Plain lists once per step: navground takes Python sequences, and indexing
        # numpy arrays per robot would cost more than the behaviour itself.
        world = {
            "velocity": last.tolist(),
            "target": target.tolist(),
            **self._neighbours(rel),
            **self._discs(obs),
        }
        u = np.zeros_like(target)
        for b, team in enumerate(self._agents):
            for i, (agent, state) in enumerate(team):
                seen = {k: v[b][i] for k, v in world.items()}
                u[b, i] = self._command(agent, state, seen)
        # navground's HRVO can return NaN when inflated discs overlap (seen with a
        # safety_margin); such a robot stops for the step rather than failing.
        u[~np.isfinite(u).all(axis=-1)] = 0.0
        self._last_rel, self._last_u = rel, u
        action = front_point_velocity_to_action(u, heading, self.task)
        return np.clip(action, -1.0, 1.0)

    def _neighbours(self, rel: np.ndarray) -> dict[str, list]:
        """The other front points within ``horizon``: positions, velocities, flags."""
        reach = self.law_params.horizon + 2.0 * self.radius
        near = np.einsum("...k,...k->...", rel, rel) < reach * reach
        return {
            "rel": rel.tolist(),
            "speeds": self.neighbour_velocities(rel).tolist(),
            "near": near.tolist(),
        }

    def _discs(self, obs: np.ndarray) -> dict[str, list]:
        """The observed discs within ``horizon`` as ``[x, y, radius]`` lists."""
        if not self.obstacles:
            return {}
        discs = self._field(obs, "obstacles")
        real = self._field(obs, "obstacle_mask") != 0
        gap = np.hypot(discs[..., 0], discs[..., 1]) - discs[..., 2] - self.radius
        keep = real & (discs[..., 2] > 0) & (gap < self.law_params.horizon)
        return {
            "discs": [
                [disc[keep[b, i]].tolist() for i, disc in enumerate(team)]
                for b, team in enumerate(discs)
            ]
        }

    def _command(self, agent: Any, state: Any, seen: dict[str, Any]) -> np.ndarray:
        """One robot's navground command [m/s], world frame.

        Args:
            agent: the robot's navground behaviour (at the origin, orientation 0).
            state: its ``environment_state``.
            seen: the robot's last command ``velocity`` [m/s],
                ``target`` velocity [m/s], the others' ``rel`` positions [m],
                ``speeds`` [m/s] and ``near`` flags, and ``discs`` when the env has
                obstacles.
        """
        core = self._core
        agent.velocity = seen["velocity"]
        agent.target = core.Target.Velocity(seen["target"])
        radius = self.radius
        rel, speeds = seen["rel"], seen["speeds"]
        state.neighbors = [
            core.Neighbor(rel[k], radius, speeds[k], k)
            for k, near in enumerate(seen["near"])
            if near
        ]
        if "discs" in seen:
            state.static_obstacles = [
                core.Disc(disc[:2], disc[2]) for disc in seen["discs"]
            ]
        # Orientation 0: the command's relative frame is the world's.
        return agent.compute_cmd(self.task.dt).velocity


def _build(name: str, env_or_task: Any, overrides: dict[str, Any]) -> NavgroundController:
    """The controller of a registered name with parameter overrides.

    Overrides that are not :class:`NavgroundParams` fields are navground properties of
    the behaviour (``time_horizon=2.0`` for ORCA), so ``--param orca.time_horizon=2``
    works from the benchmark's command line.
    """
    names = {f.name for f in dataclasses.fields(NavgroundParams)}
    base = PRESETS[name]
    own = {k: v for k, v in overrides.items() if k in names}
    extra = {k: v for k, v in overrides.items() if k not in names}
    properties = dict(base.properties) | dict(own.pop("properties", {}) or {}) | extra
    params = dataclasses.replace(base, properties=properties, **own)
    return NavgroundController(env_or_task, BEHAVIORS[name], params, name)


def orca(env_or_task: Any, **params: Any) -> NavgroundController:
    """Navground's ORCA (optimal reciprocal collision avoidance) per robot.

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: :class:`NavgroundParams` fields, or ORCA properties of navground
            (``time_horizon`` [s], ``static_time_horizon`` [s], ``max_neighbors``,
            ``effective_center``, ``treat_obstacles_as_agents``).

    Returns:
        The controller.
    """
    return _build("orca", env_or_task, params)


def hrvo(env_or_task: Any, **params: Any) -> NavgroundController:
    """Navground's HRVO (hybrid reciprocal velocity obstacles) per robot.

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: :class:`NavgroundParams` fields, or HRVO properties of navground
            (``max_neighbors``, ``uncertainty_offset``).

    Returns:
        The controller.
    """
    return _build("hrvo", env_or_task, params)


def social_force(env_or_task: Any, **params: Any) -> NavgroundController:
    """Navground's social force model (Helbing and Molnar) per robot.

    Args:
        env_or_task: env or ``TaskInfo``.
        **params: :class:`NavgroundParams` fields, or social-force properties of
            navground (``tau`` [s] relaxation time, ``v_a`` neighbours' potential
            amplitude [m^2/s^2], ``v_r`` its length scale [m], ``u_a``, ``u_r``
            obstacles', ``phi`` [rad] field of sight, ``c``, ``step_duration`` [s]).

    Returns:
        The controller.
    """
    return _build("social_force", env_or_task, params)


# Opt-in rows: one navground call per robot and step costs 0.1-4 ms (social force is
# navground's Python implementation), which would multiply the standard suite's time;
# `formation-bench --controllers orca hrvo social_force` runs them.
for _factory in (orca, hrvo, social_force):
    _factory.standard_suite = False

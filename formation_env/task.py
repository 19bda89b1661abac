"""What a controller may know about a task: :class:`TaskInfo`."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

from formation_env.formation import FormationSpec
from formation_env.observation import ObsLayout

__all__ = ["TaskInfo"]


@dataclass(frozen=True, eq=False)
class TaskInfo:
    """The public description of an environment that controllers are built from.

    Every shell (``parallel_env``, ``env``, ``vector_env`` and the gym envs'
    ``unwrapped``) exposes one as ``.task``.

    Attributes:
        formation: the desired formation (offsets, graph, ``d``).
        scenario: scenario name, or ``None`` for a custom task.
        dynamics: a registered dynamics model (``formation_env.dynamics_models()``).
        action_type: ``"front_point"`` or ``"unicycle"``.
        dt: sample period [s].
        u_max: front-point speed per unit action [m/s] (the paper's ``mu``).
        ell: front-point offset ``ell`` [m].
        v_max: linear speed per unit action for ``action_type="unicycle"`` [m/s].
        omega_max: angular speed per unit action for ``action_type="unicycle"`` [rad/s].
        wheel_radius: ``r`` [m].
        axle_length: ``L`` [m].
        wheel_speed_max: wheel-speed limit [rad/s].
        body_radius: robot body radius [m]; bodies closer than twice it collide.
        max_cycles: steps per episode.
        obs_fields: extra observation fields of the task's hooks,
            ``((name, shape), ...)``.
        observe_others: the observation holds the per-other-robot fields (the
            default); false when a hook observes the others instead (k nearest).
        obstacles: static discs ``((x, y, radius), ...)`` [m]; the robots observe
            the nearest ones (``formation_env.obstacles``).
        goal: world position ``(x, y)`` [m] of the formation centre when the task
            anchors the formation (robot ``i``'s goal slot is ``goal + offset_i``,
            an edge of the formation error), or ``None`` for a formation free in
            position.
        continuous_actions: ``Box`` actions (true) or ``Discrete(9)`` indices of
            ``formation_env.actions.DISCRETE_ACTIONS`` (false).
    """

    formation: FormationSpec
    scenario: str | None
    dynamics: str
    action_type: str
    dt: float
    u_max: float
    ell: float
    v_max: float
    omega_max: float
    wheel_radius: float
    axle_length: float
    wheel_speed_max: float
    body_radius: float
    max_cycles: int
    obs_fields: tuple[tuple[str, tuple[int, ...]], ...] = ()
    observe_others: bool = True
    obstacles: tuple[tuple[float, float, float], ...] = ()
    goal: tuple[float, float] | None = None
    continuous_actions: bool = True

    @property
    def n_agents(self) -> int:
        """Team size ``n``."""
        return self.formation.n

    @property
    def point(self) -> bool:
        """Whether the robots have no heading (``dynamics="point"`` and the like)."""
        from formation_env.dynamics import get_dynamics

        return get_dynamics(self.dynamics).point

    @property
    def d(self) -> float:
        """Minimum allowed distance ``d`` [m]."""
        return self.formation.d

    @cached_property
    def layout(self) -> ObsLayout:
        """Named slices of each robot's observation."""
        return ObsLayout(self.formation.n, self.obs_fields, self.observe_others)

    @property
    def obs_dim(self) -> int:
        """Length of each robot's observation vector."""
        return self.layout.size

    @property
    def agents(self) -> list[str]:
        """Agent names ``robot_0 ... robot_{n-1}``."""
        return [f"robot_{i}" for i in range(self.formation.n)]

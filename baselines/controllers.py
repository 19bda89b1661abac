"""The analytic laws as controllers of the shared protocol (:class:`BatchController`).

Each controller decodes *its own robot's* observation through the env's named layout
(the paper's law is decentralised: robot ``i`` uses its formation error, the other
robots' relative front points and its desired relative positions, nothing global),
evaluates a pure law of :mod:`baselines.vector_field`, :mod:`baselines.khatib` or
:mod:`baselines.cbf` on the whole batch at once, and converts the front-point velocity
into the env's actions with
:func:`formation_env.kinematics.front_point_velocity_to_action` (``A^-1(th)`` of eq.
(22) for ``action_type="unicycle"``, a division by ``u_max`` for front-point actions).
No state, no randomness: the same observations always give the same actions.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from baselines.cbf import CBFParams, cbf_control
from baselines.khatib import KhatibParams, khatib_control, physical_eta, physical_etas
from baselines.vector_field import VectorFieldParams, vector_field_control
from formation_env.kinematics import front_point_velocity_to_action
from formation_env.policy import BatchController

__all__ = [
    "CBFController",
    "KhatibController",
    "LawController",
    "VectorFieldController",
    "make_params",
]


def make_params(cls: type, base: Any = None, **overrides: Any) -> Any:
    """Build a parameter dataclass from a preset and overrides by name.

    Args:
        cls: the parameter dataclass.
        base: a preset instance to start from (default: the class defaults).
        **overrides: field values.

    Returns:
        The parameters.

    Raises:
        ValueError: an override names no field (the message lists the valid names).
    """
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {unknown} for {cls.__name__}; "
            f"valid names are {names}"
        )
    base = cls() if base is None else base
    return dataclasses.replace(base, **overrides)


class LawController(BatchController):
    """A decentralised law ``u_i = f(observation_i)`` as a batch controller.

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        params: the law's parameter dataclass.
        name: label for tables (the preset name).
    """

    params_class: ClassVar[type]

    def __init__(self, env_or_task: Any, params: Any = None, name: str | None = None):
        super().__init__(env_or_task)
        if params is None:
            params = self.params_class()
        if not isinstance(params, self.params_class):
            raise TypeError(
                f"{type(self).__name__} takes {self.params_class.__name__}, got "
                f"{type(params).__name__}"
            )
        self.law_params = params
        self.name = name or type(self).__name__
        self.n_agents = self.task.n_agents
        self.obs_dim = self.task.obs_dim
        if not self.task.continuous_actions:
            raise ValueError(
                f"{self.name} outputs continuous actions; this env takes discrete ones "
                f"(continuous_actions=False): build it with continuous_actions=True"
            )
        if not self.task.observe_others:
            raise ValueError(
                f"{self.name} reads every other robot's relative position and desired "
                f"offset (the paper's law sums over the graph and every robot closer "
                f"than d); this env observes only the k nearest "
                f"(observation='k_nearest'): build it with observation='full' (the "
                f"default) for analytic controllers"
            )
        # The layout's named slices, resolved once: decoding is on the hot path.
        self._fields = {
            key: (self.layout.slices[key], self.layout.fields[key])
            for key in (
                "heading",
                "formation_error",
                "relative_positions",
                "desired_relative_positions",
                "neighbour_mask",
            )
        }
        # Static obstacles, when the env observes them (formation_env.obstacles): the
        # law reads the nearest discs from the robot's own observation, as a
        # learned policy does, never the task's map.
        if "obstacles" in self.layout.slices:
            for key in ("obstacles", "obstacle_mask"):
                self._fields[key] = (self.layout.slices[key], self.layout.fields[key])
        self.d = float(params.d) if params.d is not None else float(self.task.d)
        self.params = dataclasses.asdict(params) | {"d_used": self.d}

    def velocity(
        self,
        formation_error: np.ndarray,
        rel: np.ndarray,
        desired: np.ndarray,
        **obstacles: np.ndarray,
    ) -> np.ndarray:
        """Front-point velocity ``(..., 2)`` [m/s] from decoded observation fields.

        ``obstacles`` holds the ``obstacles`` and ``obstacle_mask`` fields when the
        env has obstacles.
        """
        raise NotImplementedError

    def field(self, observations: np.ndarray, name: str) -> np.ndarray:
        """One named observation field, float64, for observations ``(..., obs_dim)``.

        Same result as ``task.layout.get(observations, name)``.
        """
        index, shape = self._fields[name]
        obs = observations[..., index]
        return obs.reshape(obs.shape[:-1] + shape).astype(np.float64)

    def front_point_velocity(self, observations: np.ndarray) -> np.ndarray:
        """Front-point velocities ``(..., n, 2)`` [m/s] from observations."""
        obs = np.asarray(observations)
        fe = self.field(obs, "formation_error")
        rel = self.field(obs, "relative_positions")
        des = self.field(obs, "desired_relative_positions")
        world = {}
        if "obstacles" in self._fields:
            world = {k: self.field(obs, k) for k in ("obstacles", "obstacle_mask")}
        return self.velocity(fe, rel, des, **world)

    def reset_envs(self, mask: np.ndarray) -> None:
        """Forget the environments where ``mask`` is true: a law keeps nothing.

        Declaring it tells the benchmark's runner that a finished environment of a
        batch may start its row's next episode while the others run
        (:func:`formation_env.rollout.refills`): the law is stateless, and its
        actions for one environment depend on that environment's observation alone,
        to the last bit (the compiled kernels loop over robots; the numpy forms are
        elementwise over the batch), whatever the batch around it.
        """

    def compiled_loop(self, env: Any) -> tuple[Any, tuple] | None:
        """``(loop, law)`` that runs this law and ``env`` in compiled code, or ``None``.

        :mod:`formation_env.fused`'s contract (``formation_env.rollout`` uses it):
        the loop's actions are :meth:`act_batch`'s, bit for bit. ``None`` for a
        subclass that changes how the law is evaluated, or observations of another
        shape. As :meth:`act_batch`, the law reads this controller's task (its ``d``,
        its action scaling) and the env's observations.
        """
        kind = self._loop_kind()
        task = getattr(env, "task", None)
        if kind is None or task is None:
            return None
        if (task.n_agents, task.obs_dim) != (self.n_agents, self.obs_dim):
            return None  # act_batch refuses these observations
        from baselines._loops import law_loop

        return law_loop, self._law_tuple(kind)

    def _loop_kind(self) -> int | None:
        """The :mod:`baselines._loops` law of this class, if its methods are its own."""
        from baselines import _loops

        kinds = {
            VectorFieldController: _loops.VECTOR_FIELD,
            KhatibController: _loops.KHATIB,
            CBFController: _loops.CBF,
        }
        for cls, kind in kinds.items():
            if isinstance(self, cls):
                own = all(
                    getattr(type(self), name) is getattr(cls, name)
                    for name in ("act_batch", "front_point_velocity", "velocity", "field")
                )
                return kind if own else None
        return None

    def _law_tuple(self, kind: int) -> tuple:
        from baselines import _kernels, _loops

        p, d = self.law_params, self.d
        if kind == _loops.VECTOR_FIELD:
            return _loops.law_tuple(
                kind, self.task, vector_field=_kernels.vector_field_gains(p, d),
                degree_normalised=p.degree_normalised,
            )  # fmt: skip
        if kind == _loops.KHATIB:
            gains = _kernels.khatib_gains(p, d, *physical_etas(p, d))
            return _loops.law_tuple(kind, self.task, khatib=gains, variant=p.variant)
        return _loops.law_tuple(kind, self.task, cbf=_kernels.cbf_gains(p, d))

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Actions ``(B, n, 2)`` float32 for observations ``(B, n, obs_dim)``."""
        obs = np.asarray(observations)
        if obs.ndim < 2 or obs.shape[-2:] != (self.n_agents, self.obs_dim):
            raise ValueError(
                f"observations must have shape (num_envs, {self.n_agents}, "
                f"{self.obs_dim}), got {obs.shape}"
            )
        u = self.front_point_velocity(obs)
        heading = self.field(obs, "heading")
        return front_point_velocity_to_action(u, heading, self.task)


class VectorFieldController(LawController):
    """The paper's vector field, eqs. (9), (10), (22) (see ``vector_field``)."""

    params_class = VectorFieldParams

    def velocity(
        self,
        formation_error: np.ndarray,
        rel: np.ndarray,
        desired: np.ndarray,
        **obstacles: np.ndarray,
    ) -> np.ndarray:
        """See :func:`baselines.vector_field.vector_field_control`."""
        return vector_field_control(
            formation_error, rel, desired, self.law_params, self.d, **obstacles
        )

    def front_point_velocity(self, observations: np.ndarray) -> np.ndarray:
        """Front-point velocities ``(..., n, 2)`` [m/s] from observations.

        With ``degree_normalised`` the law also reads the ``neighbour_mask`` field.
        """
        if not self.law_params.degree_normalised:
            return super().front_point_velocity(observations)
        obs = np.asarray(observations)
        world = {}
        if "obstacles" in self._fields:
            world = {k: self.field(obs, k) for k in ("obstacles", "obstacle_mask")}
        return vector_field_control(
            self.field(obs, "formation_error"),
            self.field(obs, "relative_positions"),
            self.field(obs, "desired_relative_positions"),
            self.law_params,
            self.d,
            **world,
            neighbour_mask=self.field(obs, "neighbour_mask"),
        )


class KhatibController(LawController):
    """Khatib's potential field, eqs. (3)-(8) (:mod:`baselines.khatib`)."""

    params_class = KhatibParams

    def __init__(self, env_or_task: Any, params: Any = None, name: str | None = None):
        super().__init__(env_or_task, params, name)
        self.params["eta_physical"] = physical_eta(self.law_params, self.d)

    def velocity(
        self,
        formation_error: np.ndarray,
        rel: np.ndarray,
        desired: np.ndarray,
        **obstacles: np.ndarray,
    ) -> np.ndarray:
        """See :func:`baselines.khatib.khatib_control`."""
        return khatib_control(
            formation_error, rel, desired, self.law_params, self.d, **obstacles
        )


class CBFController(LawController):
    """Barrier-certificate filter over the attractive law (:mod:`baselines.cbf`)."""

    params_class = CBFParams

    def velocity(
        self,
        formation_error: np.ndarray,
        rel: np.ndarray,
        desired: np.ndarray,
        **obstacles: np.ndarray,
    ) -> np.ndarray:
        """See :func:`baselines.cbf.cbf_control`."""
        return cbf_control(
            formation_error, rel, desired, self.law_params, self.d, **obstacles
        )

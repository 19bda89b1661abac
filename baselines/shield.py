"""A safety shield for any controller: the CBF filter over its output.

``ShieldController(env, inner)`` asks any controller of the protocol (analytic or
learned, by name or as an object) for its actions, turns them into front-point
velocities ``u_i = u_max a_i`` and passes each through the barrier-certificate QP of
:func:`baselines.cbf.cbf_filter` (Wang, Ames and Egerstedt 2017): the smallest change
of ``u_i`` such that, for every other robot ``j``,
``-2 (alpha_j - alpha_i)^T u_i <= (gamma / 2) (||alpha_j - alpha_i||^2 - d^2)``
(each robot of a pair takes half of the pair's barrier condition), and for every
observed obstacle disc (centre ``o``, radius ``rho``, which does not move, so the robot
takes the whole condition) ``-2 (alpha_i - o)^T u_i <= gamma (||alpha_i - o||^2 -
(rho + m_o)^2)``, as the ``cbf`` controller does. The filtered velocity is scaled back
into the action box, direction kept, which keeps every constraint whose right-hand
side is non-negative (the origin satisfies them).

Deadlock resolution (:func:`baselines.cbf.unstall_nominal`): where the filter keeps
less than ``stall`` of the inner controller's speed (the inner pushes into a barrier
it cannot cross), the nominal gets a tangential term, ``turn ||u_nom||`` along the
counter-clockwise tangents of the active barriers, and is filtered again. Like the
paper's unstable focus (the jump ``epsilon`` of Prop. 2 makes robots slide around
each other's circles, counter-clockwise), it turns a head-on stop into a pass on the
same side; the barriers are kept as before, since the turned nominal goes through
the same filter. A robot within ``settled`` of its slot (``||phi_i|| <= settled``, or
its worst edge in a formed team: :mod:`baselines.settle`) is never turned: there the
barrier it presses on is a neighbour at its own slot, and circling it keeps a tight
formation moving (a livelock: 41 % of the triangle's episodes of
``shield:residual_ppo`` with every robot turned, none with the gate).
No state and no randomness: same observations, same actions.

What it guarantees, and under which dynamics:

* **Point robots** (``dynamics="point"``, ``alpha_i(t + dt) = alpha_i + dt u_i``, every
  robot shielded, no noise or delay): if all pairs start at least ``d`` apart and
  ``gamma dt <= 1``, no pair ever gets closer than ``d``. One step gives
  ``h(t + dt) = h + 2 dt p^T (u_i - u_j) + dt^2 ||u_i - u_j||^2 >= (1 - gamma dt) h``,
  with ``p = alpha_i - alpha_j`` and ``h = ||p||^2 - d^2``, so ``h >= 0`` is kept by
  induction. The tests check it on adversarial inner controllers.
* **Unicycles** (the default dynamics): the front point is a single integrator only
  in continuous time (eq. 21). With commands held over a sample period the front point
  follows an arc, not the commanded straight line, so the barrier holds up to a small
  sampling error: about ``0.9986 d`` is the closest approach measured for the CBF
  controller on unicycles (``docs/paper_findings.md``), below ``d`` but above the
  ``0.98 d`` violation threshold. ``margin`` (added to ``d`` in the barriers) absorbs it.
* **Not guaranteed**: with position or heading noise, command delay, actuation noise
  or wheel-acceleration limits (``dynamics="unicycle_accel"``) the applied velocity is
  not the filtered one; with ``action_type="unicycle"`` the shield does not apply
  (refused); on a k-nearest observation only the ``K`` observed robots are
  constrained, and only the ``K_obs`` nearest discs; and robots that start inside
  ``d`` are only kept from getting closer. The deadlock resolution makes stops rarer,
  not impossible (a robot boxed in on all sides stays), and the shield can undo what
  a learned policy relies on.
* **Discs**: a disc's barrier keeps the front point ``m_o`` (default ``d / 2``) off
  its edge, which keeps the body off it when ``m_o >= body_radius + ell`` (0.066 m
  for the default robot; ``d / 2`` is 0.1 m) under the same conditions as the pairs.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from baselines.cbf import cbf_filter
from baselines.settle import slot_errors
from formation_env.policy import BatchController, get_task, load_controller

__all__ = ["ShieldController", "shield", "shield_ppo", "shield_residual_ppo"]

_FAR = 1e6
"""[d] where padding slots of a k-nearest observation are put (no constraint)."""


class ShieldController(BatchController):
    """Any controller's actions through the CBF safety filter.

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        inner: the controller to shield: a registered name (``"ppo"``,
            ``"khatib"``, ...) or a :class:`~formation_env.policy.BatchController`.
        gamma: [1/s] class-K gain of the barriers (``gamma dt <= 1`` for the
            point-robot guarantee).
        margin: [m] added to ``d`` in the barriers (absorbs sampling on unicycles).
        obstacle_margin: [m] ``m_o``: clearance kept between the front point and a
            disc's edge; None takes ``d / 2`` (as ``cbf``).
        turn: [-] tangential term for stalled robots, as a multiple of the inner
            controller's speed (0: no deadlock resolution).
        stall: [-] a robot is stalled when the filter keeps less than this fraction
            of its inner controller's speed.
        settled: [m] a robot whose formation error ``||phi_i||``, or in a formed team
            whose worst edge (:mod:`baselines.settle`), is at most this is never
            turned (it is at its slot; 0: turn every stalled robot).
        name: label for tables (default ``shield:<inner>``).
        **inner_params: parameters of the inner controller, when given by name.

    Raises:
        ValueError: ``action_type="unicycle"`` (the shield filters front-point
            velocities), or a negative ``margin`` / ``turn`` / ``settled``, a non-positive
            ``gamma`` / ``obstacle_margin``, a ``stall`` outside ``[0, 1]``.
    """

    def __init__(
        self,
        env_or_task: Any,
        inner: str | BatchController = "ppo",
        gamma: float = 2.0,
        margin: float = 0.0,
        obstacle_margin: float | None = None,
        turn: float = 1.0,
        stall: float = 0.25,
        settled: float = 0.02,
        name: str | None = None,
        **inner_params: Any,
    ) -> None:
        super().__init__(env_or_task)
        task = self.task
        if task.action_type != "front_point":
            raise ValueError(
                f"the shield filters front-point velocities; this env has "
                f"action_type={task.action_type!r}; use action_type='front_point'"
            )
        _check_gains(gamma, margin, obstacle_margin, turn, stall, settled)
        if gamma * task.dt > 1.0:
            warnings.warn(
                f"gamma * dt = {gamma * task.dt:.3g} > 1: the discrete-time barrier "
                f"guarantee needs gamma <= 1 / dt = {1 / task.dt:.3g} 1/s",
                RuntimeWarning,
                stacklevel=2,
            )
        if isinstance(inner, str):
            inner_name = inner
            inner = load_controller(inner, task, **inner_params)
        else:
            inner_name = getattr(inner, "name", type(inner).__name__)
        self.inner = inner
        # The filter is per robot and stateless, so the shield may be refilled in a
        # batch exactly when its inner controller may (formation_env.rollout.refills).
        if callable(getattr(inner, "reset_envs", None)):
            self.reset_envs = inner.reset_envs
        self.gamma, self.margin = float(gamma), float(margin)
        self.d = float(task.d) + self.margin
        self.obstacle_margin = float(obstacle_margin or 0.5 * task.d)
        self.turn, self.stall = float(turn), float(stall)
        self.settled = float(settled)
        self.name = name or f"shield:{inner_name}"
        self.privileged = bool(getattr(inner, "privileged", False))
        self.params = {
            "inner": inner_name,
            "inner_params": dict(getattr(inner, "params", {}) or {}),
            "gamma": self.gamma,
            "margin": self.margin,
            "obstacle_margin": self.obstacle_margin,
            "turn": self.turn,
            "stall": self.stall,
            "settled": self.settled,
        }
        # The benchmark hashes a learned inner controller's model file.
        model = self.params["inner_params"].get("model")
        if model is not None:
            self.params["model"] = model

    def reset(self, seed: int | None = None) -> None:
        """Reset the inner controller."""
        self.inner.reset(seed)

    def _others(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Relative positions and ``c_ij`` ``(B, n, m, 2)`` [m] of the observed others."""
        layout = self.layout
        if self.task.observe_others:
            return (
                layout.get(obs, "relative_positions").astype(np.float64),
                layout.get(obs, "desired_relative_positions").astype(np.float64),
            )
        rel = layout.get(obs, "neighbour_positions").astype(np.float64)
        valid = layout.get(obs, "neighbour_valid")[..., None] > 0
        rel = np.where(valid, rel, _FAR * self.task.d)
        return rel, layout.get(obs, "neighbour_desired").astype(np.float64)

    def _discs(self, obs: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The observed discs ``(B, n, K, 3)`` [m] and their mask, or ``None``."""
        if "obstacles" not in self.layout.slices:
            return None, None
        return (
            self.layout.get(obs, "obstacles").astype(np.float64),
            self.layout.get(obs, "obstacle_mask").astype(np.float64),
        )

    def filter(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Filter actions ``(B, n, 2)`` for observations ``(B, n, obs_dim)``.

        Returns:
            ``(B, n, 2)`` float32 actions in ``[-1, 1]``.
        """
        u_max = self.task.u_max
        u = np.clip(np.asarray(actions, np.float64), -1.0, 1.0) * u_max
        obs = np.asarray(observations)
        rel, desired = self._others(obs)
        discs, mask = self._discs(obs)
        # At its slot by phi_i, or by its worst edge in a formed team
        # (baselines.settle: phi_i sums over the edges).
        slot = slot_errors(self.layout, obs, self.settled, 0.0)
        far = np.minimum(slot[..., 0], slot[..., 1]) > self.settled
        safe = cbf_filter(
            u, rel, desired, self.d, self.gamma, discs, mask,
            obstacle_margin=self.obstacle_margin, turn=np.where(far, self.turn, 0.0),
            stall=self.stall,
        ) / u_max  # fmt: skip
        # Scale (never clip per component) back into the box: a scaled vector keeps
        # every half-plane constraint through the origin's side.
        scale = np.maximum(1.0, np.abs(safe).max(axis=-1, keepdims=True))
        return (safe / scale).astype(np.float32)

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """The inner controller's actions, filtered; ``(B, n, 2)`` float32."""
        obs = np.asarray(observations)
        return self.filter(obs, self.inner.act_batch(obs))


def _check_gains(
    gamma: float,
    margin: float,
    obstacle_margin: float | None,
    turn: float,
    stall: float,
    settled: float,
) -> None:
    """Refuse gains of the wrong sign or range, naming each and its fix."""
    bad = []
    if not (np.isfinite(gamma) and gamma > 0):
        bad.append(f"gamma must be > 0 [1/s], got gamma={gamma!r}")
    if not (np.isfinite(margin) and margin >= 0):
        bad.append(f"margin must be >= 0 [m], got margin={margin!r}")
    if obstacle_margin is not None and not (
        np.isfinite(obstacle_margin) and obstacle_margin > 0
    ):
        bad.append(
            f"obstacle_margin must be > 0 [m] or None (d / 2), got "
            f"obstacle_margin={obstacle_margin!r}"
        )
    if not (np.isfinite(turn) and turn >= 0):
        bad.append(f"turn must be >= 0 (0: no deadlock resolution), got turn={turn!r}")
    if not (np.isfinite(stall) and 0 <= stall <= 1):
        bad.append(f"stall must lie in [0, 1], got stall={stall!r}")
    if not (np.isfinite(settled) and settled >= 0):
        bad.append(
            f"settled must be >= 0 [m] (0: turn every stalled robot), got "
            f"settled={settled!r}"
        )
    if bad:
        raise ValueError("; ".join(bad))


def shield(env_or_task: Any, inner: str = "ppo", **params: Any) -> ShieldController:
    """The ``shield`` preset: ``load_controller("shield:<inner>", env)`` builds it.

    Args:
        env_or_task: an env of ``formation_env`` or its ``TaskInfo``.
        inner: the inner controller's registered name.
        **params: ``gamma``, ``margin``, ``obstacle_margin``, ``turn``, ``stall``,
            ``name`` of :class:`ShieldController`, and the inner controller's
            parameters.
    """
    return ShieldController(get_task(env_or_task), inner, **params)


def shield_ppo(env_or_task: Any, **params: Any) -> ShieldController:
    """``shield:ppo``: the shipped PPO model of the scenario through the shield."""
    return shield(env_or_task, "ppo", **params)


def shield_residual_ppo(env_or_task: Any, **params: Any) -> ShieldController:
    """``shield:residual_ppo``: the shipped residual PPO model through the shield."""
    return shield(env_or_task, "residual_ppo", **params)

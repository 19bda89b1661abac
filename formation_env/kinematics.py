"""Unicycle kinematics controlled through the front point (eqs. 19-22 of the paper).

Everything here is a pure function over arrays with any number of leading batch axes,
in SI units: positions in m, angles in rad, linear velocities in m/s, angular
velocities in rad/s. Poses are ``(..., 3)`` ``[x, y, theta]``; unicycle commands are
``(..., 2)`` ``[v, omega]``; front-point velocities are ``(..., 2)`` in the world frame.

Paper map:

* eq. (19) unicycle ``x' = v cos th, y' = v sin th, th' = w``: :func:`unicycle_rhs`,
  integrated by :func:`step_unicycle` (exact arcs for zero-order-hold inputs by
  default, Euler and RK4 kept for comparison).
* eq. (20) front point ``alpha = (x + ell cos th, y + ell sin th)``: :func:`front_point`.
* eq. (21) decoupling matrix ``A(th) = [[cos, -ell sin], [sin, ell cos]]``:
  :func:`decoupling_matrix`, and its inverse :func:`decoupling_inverse`, the pair used
  by the environment, the controllers and the tests alike.
* eq. (22) ``[v, w] = A^-1(th) F``: :func:`front_point_velocity_to_unicycle`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from formation_env.task import TaskInfo

__all__ = [
    "wrap_angle",
    "front_point",
    "decoupling_matrix",
    "decoupling_inverse",
    "front_point_velocity_to_unicycle",
    "unicycle_to_front_point_velocity",
    "unicycle_rhs",
    "step_unicycle",
    "step_point",
    "wheel_speeds",
    "wheel_speeds_to_unicycle",
    "limit_wheel_speeds",
    "front_point_velocity_to_action",
    "INTEGRATORS",
]

INTEGRATORS = ("exact", "euler", "rk4")


def wrap_angle(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``.

    Args:
        theta: angles [rad], any shape.

    Returns:
        The same angles [rad] in ``[-pi, pi)``.
    """
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi


def front_point(
    poses: np.ndarray,
    ell: float,
    *,
    cos: np.ndarray | None = None,
    sin: np.ndarray | None = None,
) -> np.ndarray:
    """Front point ``alpha`` of eq. (20).

    Args:
        poses: ``(..., 3)`` ``[x, y, theta]`` [m, m, rad].
        ell: ``ell`` [m], distance of the front point ahead of the wheel axle.
        cos: ``cos(theta)`` of the poses' headings, ``(...)``, when the caller
            already has it (the env reuses it; pass both or neither).
        sin: ``sin(theta)``, likewise.

    Returns:
        ``(..., 2)`` front-point positions [m].
    """
    if cos is None or sin is None:
        theta = poses[..., 2]
        cos, sin = np.cos(theta), np.sin(theta)
    out = np.empty(poses.shape[:-1] + (2,))
    out[..., 0] = poses[..., 0] + ell * cos
    out[..., 1] = poses[..., 1] + ell * sin
    return out


def decoupling_matrix(theta: np.ndarray | float, ell: float) -> np.ndarray:
    """Decoupling matrix ``A(theta)`` of eq. (21): ``alpha' = A(theta) [v, omega]``.

    Args:
        theta: headings [rad], shape ``(...)``.
        ell: ``ell`` [m].

    Returns:
        ``(..., 2, 2)`` matrices (columns in m/s per m/s and m/s per rad/s).
    """
    c, s = np.cos(theta), np.sin(theta)
    return np.stack((np.stack((c, -ell * s), -1), np.stack((s, ell * c), -1)), -2)


def decoupling_inverse(theta: np.ndarray | float, ell: float) -> np.ndarray:
    """Inverse of the decoupling matrix, ``A^-1(theta)`` (eq. 22).

    ``A`` is a rotation times ``diag(1, ell)``, so its inverse is
    ``diag(1, 1/ell) R(theta)^T``; it exists for every ``ell > 0``.

    Args:
        theta: headings [rad], shape ``(...)``.
        ell: ``ell`` [m], must be positive.

    Returns:
        ``(..., 2, 2)`` matrices.
    """
    c, s = np.cos(theta), np.sin(theta)
    return np.stack((np.stack((c, s), -1), np.stack((-s / ell, c / ell), -1)), -2)


def front_point_velocity_to_unicycle(
    u: np.ndarray,
    theta: np.ndarray | None,
    ell: float,
    *,
    cos: np.ndarray | None = None,
    sin: np.ndarray | None = None,
) -> np.ndarray:
    """Map a world-frame front-point velocity to unicycle commands, ``A^-1(theta) u``.

    Written out instead of a matrix product because it is on the env's hot path.

    Args:
        u: ``(..., 2)`` desired front-point velocity [m/s].
        theta: ``(...)`` headings [rad]; may be ``None`` when ``cos`` and ``sin``
            are given.
        ell: ``ell`` [m].
        cos: ``cos(theta)`` when the caller already has it (pass both or neither).
        sin: ``sin(theta)``, likewise.

    Returns:
        ``(..., 2)`` ``[v, omega]`` [m/s, rad/s].
    """
    if cos is None or sin is None:
        c, s = np.cos(theta), np.sin(theta)
    else:
        c, s = cos, sin
    ux, uy = u[..., 0], u[..., 1]
    # Written into one buffer rather than np.stack: this runs every env step.
    if np.shape(c) == u.shape[:-1]:
        out = np.empty(
            u.shape
        )  # the env's case; np.broadcast_shapes costs microseconds
    else:
        out = np.empty(np.broadcast_shapes(u.shape, np.shape(c) + (2,)))
    out[..., 0] = c * ux + s * uy
    out[..., 1] = (c * uy - s * ux) * (1.0 / ell)
    return out


def unicycle_to_front_point_velocity(
    commands: np.ndarray, theta: np.ndarray, ell: float
) -> np.ndarray:
    """Front-point velocity produced by unicycle commands, ``A(theta) [v, omega]``.

    Args:
        commands: ``(..., 2)`` ``[v, omega]`` [m/s, rad/s].
        theta: ``(...)`` headings [rad].
        ell: ``ell`` [m].

    Returns:
        ``(..., 2)`` front-point velocity [m/s], world frame.
    """
    c, s = np.cos(theta), np.sin(theta)
    v, omega = commands[..., 0], commands[..., 1]
    out = np.empty(np.broadcast_shapes(commands.shape, np.shape(theta) + (2,)))
    out[..., 0] = c * v - ell * s * omega
    out[..., 1] = s * v + ell * c * omega
    return out


def unicycle_rhs(poses: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """Right-hand side of eq. (19).

    Args:
        poses: ``(..., 3)`` [m, m, rad].
        commands: ``(..., 2)`` ``[v, omega]`` [m/s, rad/s].

    Returns:
        ``(..., 3)`` pose derivative [m/s, m/s, rad/s].
    """
    theta = poses[..., 2]
    v = commands[..., 0]
    return np.stack((v * np.cos(theta), v * np.sin(theta), commands[..., 1]), axis=-1)


def step_unicycle(
    poses: np.ndarray, commands: np.ndarray, dt: float, method: str = "exact"
) -> np.ndarray:
    """Advance unicycle poses by one sample period with commands held constant.

    Args:
        poses: ``(..., 3)`` ``[x, y, theta]`` [m, m, rad].
        commands: ``(..., 2)`` ``[v, omega]`` [m/s, rad/s], held over the step.
        dt: sample period [s].
        method: ``"exact"`` (closed-form circular arc, the default), ``"euler"`` or
            ``"rk4"``.

    Returns:
        ``(..., 3)`` poses after ``dt``, heading wrapped to ``[-pi, pi)``.
    """
    if method == "exact":
        theta = poses[..., 2]
        v, omega = commands[..., 0], commands[..., 1]
        half = (0.5 * dt) * omega
        # The chord of the arc is v dt sin(h)/h, h = omega dt / 2; sin(h)/h -> 1 as
        # omega -> 0 (a straight segment), and sin(h)/h is accurate for tiny h != 0.
        ratio = np.divide(np.sin(half), half, out=np.ones_like(half), where=half != 0.0)
        chord = (v * dt) * ratio
        mid = theta + half
        if poses.shape[:-1] == commands.shape[:-1]:
            out = np.empty(poses.shape)  # the env's case; np.broadcast_shapes costs µs
        else:
            out = np.empty(np.broadcast_shapes(poses.shape, commands.shape[:-1] + (3,)))
        out[..., 0] = poses[..., 0] + chord * np.cos(mid)
        out[..., 1] = poses[..., 1] + chord * np.sin(mid)
        out[..., 2] = wrap_angle(theta + omega * dt)
        return out
    if method == "euler":
        out = poses + dt * unicycle_rhs(poses, commands)
    elif method == "rk4":
        k1 = unicycle_rhs(poses, commands)
        k2 = unicycle_rhs(poses + 0.5 * dt * k1, commands)
        k3 = unicycle_rhs(poses + 0.5 * dt * k2, commands)
        k4 = unicycle_rhs(poses + dt * k3, commands)
        out = poses + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    else:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {method!r}")
    out[..., 2] = wrap_angle(out[..., 2])
    return out


def step_point(positions: np.ndarray, velocities: np.ndarray, dt: float) -> np.ndarray:
    """Advance point robots ``z' = u`` (eq. 1) by one sample period.

    Args:
        positions: ``(..., 2)`` [m].
        velocities: ``(..., 2)`` [m/s], held over the step.
        dt: sample period [s].

    Returns:
        ``(..., 2)`` positions [m] after ``dt`` (exact for constant velocity).
    """
    return positions + dt * velocities


def wheel_speeds(
    commands: np.ndarray, wheel_radius: float, axle_length: float
) -> np.ndarray:
    """Wheel angular speeds of a differential drive.

    Args:
        commands: ``(..., 2)`` ``[v, omega]`` [m/s, rad/s].
        wheel_radius: ``r`` [m] (YSR-A: 0.022).
        axle_length: ``L`` [m], distance between the wheels (YSR-A: 0.0712).

    Returns:
        ``(..., 2)`` ``[right, left]`` wheel speeds [rad/s].
    """
    v, omega = commands[..., 0], commands[..., 1]
    half = 0.5 * axle_length * omega
    return np.stack(((v + half) / wheel_radius, (v - half) / wheel_radius), axis=-1)


def wheel_speeds_to_unicycle(
    wheels: np.ndarray, wheel_radius: float, axle_length: float
) -> np.ndarray:
    """Inverse of :func:`wheel_speeds`.

    Args:
        wheels: ``(..., 2)`` ``[right, left]`` [rad/s].
        wheel_radius: ``r`` [m].
        axle_length: ``L`` [m].

    Returns:
        ``(..., 2)`` ``[v, omega]`` [m/s, rad/s].
    """
    right, left = wheels[..., 0], wheels[..., 1]
    return np.stack(
        (
            0.5 * wheel_radius * (right + left),
            wheel_radius * (right - left) / axle_length,
        ),
        axis=-1,
    )


def limit_wheel_speeds(
    commands: np.ndarray,
    wheel_radius: float,
    axle_length: float,
    wheel_speed_max: float,
) -> np.ndarray:
    """Saturate unicycle commands at the wheel-speed limit, keeping the curvature.

    Both wheels are scaled by the same factor, as a motor driver that preserves the
    commanded path would do, so the robot slows down along the same arc.

    Args:
        commands: ``(..., 2)`` ``[v, omega]`` [m/s, rad/s].
        wheel_radius: ``r`` [m].
        axle_length: ``L`` [m].
        wheel_speed_max: largest wheel speed [rad/s]; ``inf`` disables the limit.

    Returns:
        ``(..., 2)`` commands [m/s, rad/s] whose wheel speeds are within the limit.
    """
    if not np.isfinite(wheel_speed_max):
        return commands
    peak = (np.abs(commands[..., 0]) + 0.5 * axle_length * np.abs(commands[..., 1])) * (
        1.0 / wheel_radius
    )
    if peak.size == 0 or peak.max() <= wheel_speed_max:
        return commands  # the common case: nothing saturates
    scale = np.minimum(1.0, wheel_speed_max / np.maximum(peak, 1e-300))
    return commands * scale[..., None]


def front_point_velocity_to_action(
    u: np.ndarray, heading: np.ndarray, task: TaskInfo
) -> np.ndarray:
    """Turn desired front-point velocities into the env's normalised actions.

    This is the one place where controllers convert physical commands into actions,
    for either ``action_type``. The env clips actions to ``[-1, 1]`` itself.

    Args:
        u: ``(..., 2)`` desired front-point velocity [m/s], world frame.
        heading: ``(..., 2)`` ``[cos theta, sin theta]`` as in the observation.
        task: the env's :class:`~formation_env.task.TaskInfo`.

    Returns:
        ``(..., 2)`` float32 actions in the env's scaling (not clipped).
    """
    u = np.asarray(u, dtype=np.float64)
    if task.action_type == "front_point" or task.dynamics == "point":
        return (u / task.u_max).astype(np.float32)
    c, s = heading[..., 0], heading[..., 1]
    v = c * u[..., 0] + s * u[..., 1]
    omega = (c * u[..., 1] - s * u[..., 0]) / task.ell
    return np.stack((v / task.v_max, omega / task.omega_max), axis=-1).astype(
        np.float32
    )

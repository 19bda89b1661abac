"""Compiled building blocks shared by the dynamics models (one robot at a time).

Each function works on scalars of one robot so that a model's kernel can fuse the
whole action pipeline (clip, ``A^-1``, delay, limits, noise, integration) into one
pass over the robots of an environment, with no temporary arrays.
"""

from __future__ import annotations

import math

from numba import njit

from formation_env._columns import Columns

__all__ = [
    "clip_unit",
    "inverse_decoupling",
    "decoupling",
    "limit_wheels",
    "wheels_of",
    "unicycle_of",
    "arc_step",
    "sincos",
    "euler_step",
    "rk4_step",
    "wrap",
    "integrate",
    "delay_command",
    "store",
    "move",
    "R_COS",
    "R_SIN",
    "R_ALPHA",
    "R_ALPHA_PREV",
    "R_ERR_PREV",
    "R_U",
    "R_U_PREV",
    "R_MEAS",
    "R_APPLIED",
    "R_UNSAFE",
    "R_SIZE",
    "EXACT",
    "EULER",
    "RK4",
]

# Columns of the per-robot state ``rs`` (B, n, R_SIZE) that the dynamics kernels and
# the task kernel share, in order. Dynamics never touch R_UNSAFE (the task kernel's).
_r = Columns()
R_COS = _r()  # heading cos
R_SIN = _r()  # heading sin
R_ALPHA = _r(2)  # front point x, y [m]
R_ALPHA_PREV = _r(2)  # its value one step earlier
R_ERR_PREV = _r()  # the previous step's error
R_U = _r(2)  # commanded front-point velocity x, y [m/s]
R_U_PREV = _r(2)  # its value one step earlier
R_MEAS = _r(4)  # measured front point x, y and heading cos, sin
R_APPLIED = _r(4)  # applied v, omega, right, left [m/s, rad/s, rad/s, rad/s]
R_UNSAFE = _r()  # 1 once the robot came closer than 0.98 d or touched anything
R_SIZE = _r.size

EXACT, EULER, RK4 = 0, 1, 2
"""Integrator codes (the order of ``formation_env.kinematics.INTEGRATORS``)."""

_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always", error_model="numpy")
def clip_unit(a: float) -> float:
    """Clip a normalised action component to ``[-1, 1]``."""
    return min(max(a, -1.0), 1.0)


@njit(cache=True, inline="always", error_model="numpy")
def wrap(theta: float) -> float:
    """Wrap an angle to ``[-pi, pi)`` [rad] (Python's float modulo, as numpy's).

    ``a % 2 pi`` is ``a`` itself, bit for bit, for ``0 <= a < 2 pi``: the usual
    heading skips the modulo's libm call (about 10 % of a unicycle step's kernel).
    """
    a = theta + math.pi
    if not (0.0 <= a < _TWO_PI):  # NaN included: the modulo keeps it NaN
        a = a % _TWO_PI
    return a - math.pi


@njit(cache=True, inline="always", error_model="numpy")
def inverse_decoupling(ux, uy, c, s, ell):
    """``[v, omega] = A^-1(theta) u`` (eq. 22) from ``cos``/``sin`` of the heading."""
    return c * ux + s * uy, (c * uy - s * ux) * (1.0 / ell)


@njit(cache=True, inline="always", error_model="numpy")
def decoupling(v, omega, c, s, ell):
    """Front-point velocity ``A(theta) [v, omega]`` (eq. 21) [m/s]."""
    return c * v - ell * s * omega, s * v + ell * c * omega


@njit(cache=True, inline="always", error_model="numpy")
def wheels_of(v, omega, r, axle):
    """``[right, left]`` wheel speeds [rad/s] of unicycle commands."""
    half = 0.5 * axle * omega
    return (v + half) / r, (v - half) / r


@njit(cache=True, inline="always", error_model="numpy")
def unicycle_of(right, left, r, axle):
    """Unicycle commands ``[v, omega]`` of wheel speeds (inverse of ``wheels_of``)."""
    return 0.5 * r * (right + left), r * (right - left) / axle


@njit(cache=True, inline="always", error_model="numpy")
def limit_wheels(v, omega, r, axle, wheel_max):
    """Scale ``[v, omega]`` so that no wheel exceeds ``wheel_max``, keeping the arc."""
    peak = (abs(v) + 0.5 * axle * abs(omega)) * (1.0 / r)
    if peak <= wheel_max:
        return v, omega
    scale = min(1.0, wheel_max / max(peak, 1e-300))
    return v * scale, omega * scale


@njit(cache=True, inline="always", error_model="numpy")
def sincos(h):
    """``(sin h, cos h)`` [-]: Taylor polynomials for ``|h| < 0.1`` rad, libm beyond.

    The polynomials err by less than 1e-17 (relative) there and cost far less than
    two libm calls.
    """
    if abs(h) >= 0.1:
        return math.sin(h), math.cos(h)
    h2 = h * h
    sin_h = h * (
        1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0 * (1.0 - h2 / 72.0)))
    )
    cos_h = 1.0 - h2 / 2.0 * (
        1.0 - h2 / 12.0 * (1.0 - h2 / 30.0 * (1.0 - h2 / 56.0 * (1.0 - h2 / 90.0)))
    )
    return sin_h, cos_h


@njit(cache=True, inline="always", error_model="numpy")
def arc_step(x, y, theta, c, s, v, omega, dt):
    """Exact pose after ``dt`` with ``[v, omega]`` held (a circular arc or a segment).

    ``c, s`` are ``cos, sin`` of ``theta``; the headings of the chord (``theta +
    omega dt / 2``) and of the new pose come from them by the addition formulas, so
    a step costs one ``sincos`` of the half turn instead of five trig calls. Returns
    ``(x, y, theta, cos, sin)`` of the new pose (the pair renormalised, so it cannot
    drift off the unit circle over long episodes).
    """
    half = (0.5 * dt) * omega
    sh, ch = sincos(half)
    # The chord of the arc is v dt sin(h)/h; sin(h)/h -> 1 as omega -> 0.
    ratio = sh / half if half != 0.0 else 1.0
    chord = (v * dt) * ratio
    cm, sm = c * ch - s * sh, s * ch + c * sh
    cn, sn = cm * ch - sm * sh, sm * ch + cm * sh
    norm = 1.0 / math.sqrt(cn * cn + sn * sn)
    return (
        x + chord * cm,
        y + chord * sm,
        wrap(theta + omega * dt),
        cn * norm,
        sn * norm,
    )


@njit(cache=True, inline="always", error_model="numpy")
def euler_step(x, y, theta, v, omega, dt):
    """One explicit Euler step of eq. (19)."""
    return (
        x + dt * (v * math.cos(theta)),
        y + dt * (v * math.sin(theta)),
        wrap(theta + dt * omega),
    )


@njit(cache=True, inline="always", error_model="numpy")
def rk4_step(x, y, theta, v, omega, dt):
    """One classical Runge-Kutta step of eq. (19) (commands held)."""
    k1x, k1y = v * math.cos(theta), v * math.sin(theta)
    t2 = theta + 0.5 * dt * omega
    k2x, k2y = v * math.cos(t2), v * math.sin(t2)
    k3x, k3y = k2x, k2y  # theta' does not depend on x, y: stage 3 equals stage 2
    t4 = theta + dt * omega
    k4x, k4y = v * math.cos(t4), v * math.sin(t4)
    return (
        x + dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
        y + dt / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y),
        wrap(theta + dt / 6.0 * (6.0 * omega)),
    )


@njit(cache=True, inline="always", error_model="numpy")
def integrate(method, x, y, theta, c, s, v, omega, dt):
    """Dispatch on the integrator code; returns ``(x, y, theta, cos, sin)``."""
    if method == EXACT:
        return arc_step(x, y, theta, c, s, v, omega, dt)
    if method == EULER:
        x, y, theta = euler_step(x, y, theta, v, omega, dt)
    else:
        x, y, theta = rk4_step(x, y, theta, v, omega, dt)
    return x, y, theta, math.cos(theta), math.sin(theta)


@njit(cache=True, inline="always", error_model="numpy")
def delay_command(delay, b, i, c0, c1):
    """Push ``[c0, c1]`` into robot ``i``'s delay line; return the command due now."""
    steps = delay.shape[1]
    if steps == 0:
        return c0, c1
    out0, out1 = delay[b, 0, i, 0], delay[b, 0, i, 1]
    for k in range(steps - 1):
        delay[b, k, i, 0] = delay[b, k + 1, i, 0]
        delay[b, k, i, 1] = delay[b, k + 1, i, 1]
    delay[b, steps - 1, i, 0] = c0
    delay[b, steps - 1, i, 1] = c1
    return out0, out1


@njit(cache=True, inline="always", error_model="numpy")
def store(b, i, rs, c, s, ux, uy, v, omega, right, left):
    """Write robot ``i``'s new heading, commanded ``u`` and applied commands."""
    rs[b, i, R_COS], rs[b, i, R_SIN] = c, s
    rs[b, i, R_U], rs[b, i, R_U + 1] = ux, uy
    rs[b, i, R_APPLIED], rs[b, i, R_APPLIED + 1] = v, omega
    rs[b, i, R_APPLIED + 2], rs[b, i, R_APPLIED + 3] = right, left


@njit(cache=True, inline="always", error_model="numpy")
def move(b, i, poses, rs, method, dt, ux, uy, v, omega, right, left):
    """Integrate robot ``i`` with the applied ``[v, omega]``; store the step's state."""
    x, y, theta, c, s = integrate(
        method, poses[b, i, 0], poses[b, i, 1], poses[b, i, 2], rs[b, i, R_COS], rs[b, i, R_SIN], v, omega, dt
    )  # fmt: skip
    poses[b, i, 0], poses[b, i, 1], poses[b, i, 2] = x, y, theta
    store(b, i, rs, c, s, ux, uy, v, omega, right, left)

"""``dynamics="unicycle"``: eq. (19), driven through the front point (eqs. 20-22).

Per robot and step: clip the action to ``[-1, 1]``; front-point actions become
``u = mu a`` and ``[v, omega] = A^-1(theta) u``, unicycle actions ``[v, omega] =
[v_max, omega_max] a`` (and ``u = A(theta) [v, omega]``); then the delay line, the
wheel-speed limit (both wheels scaled alike, so the arc is kept), multiplicative
wheel noise, and the integrator (exact arc by default).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange

from formation_env.dynamics._common import (
    R_COS,
    R_SIN,
    clip_unit,
    decoupling,
    delay_command,
    inverse_decoupling,
    limit_wheels,
    move,
    unicycle_of,
    wheels_of,
)
from formation_env.dynamics.base import Dynamics, register_dynamics
from formation_env.dynamics.params import MAX_RATE, param, param_fields
from formation_env.dynamics.point import PointParams
from formation_env.kinematics import INTEGRATORS
from formation_env.scenarios import MAX_LENGTH

__all__ = ["Unicycle", "UnicycleParams", "PACKED"]

PACKED = (
    "dt",
    "u_max",
    "ell",
    "v_max",
    "omega_max",
    "wheel_radius",
    "axle_length",
    "wheel_speed_max",
    "actuation_noise",
    "integrator",
    "front_point",
    "limit",
)
"""The kernel's parameter vector, in order (:meth:`UnicycleParams.pack` writes it)."""

# numba reads module-level ints; unpacking fails at import if the names and PACKED
# disagree in length.
(
    P_DT,
    P_UMAX,
    P_ELL,
    P_VMAX,
    P_OMAX,
    P_R,
    P_AXLE,
    P_WMAX,
    P_NOISE,
    P_INT,
    P_FP,
    P_LIM,
) = range(len(PACKED))


@njit(cache=True, inline="always", error_model="numpy")
def command(b, i, actions, rs, delay, params):
    """Commanded front-point velocity and the ``[v, omega]`` due now (after delay)."""
    ax = clip_unit(actions[b, i, 0])
    ay = clip_unit(actions[b, i, 1])
    c, s, ell = rs[b, i, R_COS], rs[b, i, R_SIN], params[P_ELL]
    if params[P_FP] != 0.0:
        ux, uy = ax * params[P_UMAX], ay * params[P_UMAX]
        v, omega = inverse_decoupling(ux, uy, c, s, ell)
    else:
        v, omega = ax * params[P_VMAX], ay * params[P_OMAX]
        ux, uy = decoupling(v, omega, c, s, ell)
    v, omega = delay_command(delay, b, i, v, omega)
    return ux, uy, v, omega


@njit(cache=True, inline="always", error_model="numpy")
def actuate(b, i, v, omega, noise, params):
    """Wheel limit and noise: the applied ``[v, omega, right, left]``."""
    r, axle = params[P_R], params[P_AXLE]
    if params[P_LIM] != 0.0:
        v, omega = limit_wheels(v, omega, r, axle, params[P_WMAX])
    right, left = wheels_of(v, omega, r, axle)
    if noise.shape[0] > 0:
        sigma = params[P_NOISE]
        right = right * (1.0 + sigma * noise[b, i, 0])
        left = left * (1.0 + sigma * noise[b, i, 1])
        v, omega = unicycle_of(right, left, r, axle)
    return v, omega, right, left


@njit(cache=True, inline="always", error_model="numpy")
def advance_env(b, actions, poses, rs, delay, noise, params):
    """One step of every robot of environment ``b``."""
    method, dt = int(params[P_INT]), params[P_DT]
    for i in range(poses.shape[1]):
        ux, uy, v, omega = command(b, i, actions, rs, delay, params)
        v, omega, right, left = actuate(b, i, v, omega, noise, params)
        move(b, i, poses, rs, method, dt, ux, uy, v, omega, right, left)


# A serial and a prange loop over the same per-environment code: two module-level
# functions (not one factory), because numba caches compiled code per function.
# No reference counting in the serial loop (``_nrt=False``, as the task kernel's
# ``SERIAL``): numba counts every inlined helper's array arguments in and out per
# environment otherwise, which tripled its cost at small batches; the bits are equal.
@njit(cache=True, error_model="numpy", _nrt=False)
def advance_serial(active, actions, poses, extra, rs, delay, noise, params):  # noqa: D103
    for b in range(poses.shape[0]):
        if active[b]:
            advance_env(b, actions, poses, rs, delay, noise, params)


@njit(cache=True, parallel=True, error_model="numpy", _nrt=False)
def advance_parallel(active, actions, poses, extra, rs, delay, noise, params):  # noqa: D103
    for b in prange(poses.shape[0]):
        if active[b]:
            advance_env(b, actions, poses, rs, delay, noise, params)


@dataclass(frozen=True)
class UnicycleParams(PointParams):
    """Parameters of ``dynamics="unicycle"``: the front point's and the wheels'.

    A unicycle is driven through its front point, so it has the point's ``u_max``
    and ``actuation_noise`` (there: relative noise on each wheel's speed).
    """

    ell: float = param(
        0.028, unit="m", high=MAX_LENGTH, doc="front-point offset (YSR-A)"
    )
    wheel_radius: float = param(0.022, unit="m", high=MAX_LENGTH, doc="r (YSR-A)")
    axle_length: float = param(
        0.0712, unit="m", high=MAX_LENGTH, doc="L, between the wheels (YSR-A)"
    )
    wheel_speed_max: float = param(
        10.5,
        unit="rad/s",
        high=MAX_RATE,
        doc="wheel-speed limit, above the 10.4 rad/s any in-range front-point "
        "action asks for",
    )

    @property
    def v_max(self) -> float:
        """Linear speed per unit ``action_type="unicycle"`` action [m/s]."""
        return self.wheel_speed_max * self.wheel_radius

    @property
    def omega_max(self) -> float:
        """Angular speed per unit ``action_type="unicycle"`` action [rad/s]."""
        return 2.0 * self.wheel_radius * self.wheel_speed_max / self.axle_length

    def limit_binds(self, front_point: bool) -> bool:
        """Whether the wheel-speed limit can change a command (else it is skipped)."""
        # Front-point actions in [-1, 1] ask for at most sqrt(2) u_max, so wheel
        # speeds of at most sqrt(2) u_max sqrt(1 + (L / 2 ell)^2) / r; a limit above
        # that never binds, and the saturation (an identity then) is skipped.
        peak = (
            np.sqrt(2.0)
            * self.u_max
            * np.hypot(1.0, 0.5 * self.axle_length / self.ell)
            / self.wheel_radius
        )
        return not (front_point and self.wheel_speed_max >= peak * (1 + 1e-9))

    def pack(self, *, dt: float, action_type: str, integrator: str) -> np.ndarray:
        """The vector of :data:`PACKED` (``dt`` [s]; the rest in the fields' units)."""
        front_point = action_type == "front_point"
        values = {
            **{name: getattr(self, name) for name in param_fields(type(self))},
            "dt": dt,
            "v_max": self.v_max,
            "omega_max": self.omega_max,
            "integrator": INTEGRATORS.index(integrator),
            "front_point": 1.0 if front_point else 0.0,
            "limit": 1.0 if self.limit_binds(front_point) else 0.0,
        }
        return np.array([values[name] for name in PACKED], dtype=np.float64)


@register_dynamics
class Unicycle(Dynamics):
    """Differential-drive robot (eq. 19) with wheel-speed limits and wheel noise."""

    name = "unicycle"
    Params = UnicycleParams

    def kernel(self, parallel: bool) -> Any:  # noqa: D102
        return advance_parallel if parallel else advance_serial

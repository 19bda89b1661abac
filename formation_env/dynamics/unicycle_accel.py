"""``dynamics="unicycle_accel"``: a unicycle whose wheels have an acceleration limit.

Real differential-drive robots cannot change wheel speed at once: their motors bound
the wheel acceleration. This model keeps each wheel's speed as state and moves it
towards the commanded speed by at most ``wheel_accel_max * dt`` per step; the robot
then moves on the arc of the wheel speeds reached (the commands are the
``unicycle`` model's: ``A^-1(theta)``, delay, wheel-speed limit; the noise acts on
the reached speeds). With ``wheel_accel_max = inf`` it is the ``unicycle`` model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange

from formation_env.dynamics._common import (
    limit_wheels,
    move,
    unicycle_of,
    wheels_of,
)
from formation_env.dynamics.base import Dynamics, register_dynamics
from formation_env.dynamics.params import param
from formation_env.dynamics.unicycle import (
    P_AXLE,
    P_DT,
    P_INT,
    P_LIM,
    P_NOISE,
    P_R,
    P_WMAX,
    UnicycleParams,
    command,
)
from formation_env.dynamics.unicycle import PACKED as UNICYCLE_PACKED

__all__ = ["UnicycleAccel", "UnicycleAccelParams", "DEFAULT_WHEEL_ACCEL_MAX", "PACKED"]

DEFAULT_WHEEL_ACCEL_MAX = 200.0
"""Default wheel acceleration limit [rad/s^2]: a small robot's motor reaches the
10.5 rad/s wheel-speed limit from rest in about 0.05 s (five steps)."""

PACKED = UNICYCLE_PACKED + ("wheel_accel_max",)
"""The kernel's parameter vector: the unicycle's, then the acceleration limit."""

P_ACCEL = PACKED.index("wheel_accel_max")


@dataclass(frozen=True)
class UnicycleAccelParams(UnicycleParams):
    """Parameters of ``dynamics="unicycle_accel"``.

    The unicycle's, and the wheels' acceleration limit.
    """

    wheel_accel_max: float = param(
        DEFAULT_WHEEL_ACCEL_MAX,
        unit="rad/s^2",
        high=1e6,
        inf=True,
        doc="wheel acceleration limit (inf: none, the unicycle model)",
    )

    def pack(self, *, dt: float, action_type: str, integrator: str) -> np.ndarray:
        """The vector of :data:`PACKED`."""
        head = super().pack(dt=dt, action_type=action_type, integrator=integrator)
        return np.append(head, self.wheel_accel_max)


@njit(cache=True, inline="always", error_model="numpy")
def _toward(current, target, step):
    """``target``, or ``current`` moved towards it by at most ``step``."""
    return min(max(target, current - step), current + step)


@njit(cache=True, inline="always", error_model="numpy")
def advance_env(b, actions, poses, extra, rs, delay, noise, params):
    """One step of every robot of environment ``b``."""
    method, dt = int(params[P_INT]), params[P_DT]
    r, axle, reach = params[P_R], params[P_AXLE], params[P_ACCEL] * dt
    for i in range(poses.shape[1]):
        ux, uy, v, omega = command(b, i, actions, rs, delay, params)
        if params[P_LIM] != 0.0:
            v, omega = limit_wheels(v, omega, r, axle, params[P_WMAX])
        want_right, want_left = wheels_of(v, omega, r, axle)
        right = _toward(extra[b, i, 0], want_right, reach)
        left = _toward(extra[b, i, 1], want_left, reach)
        extra[b, i, 0], extra[b, i, 1] = right, left
        if noise.shape[0] > 0:
            right = right * (1.0 + params[P_NOISE] * noise[b, i, 0])
            left = left * (1.0 + params[P_NOISE] * noise[b, i, 1])
        v, omega = unicycle_of(right, left, r, axle)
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
            advance_env(b, actions, poses, extra, rs, delay, noise, params)


@njit(cache=True, parallel=True, error_model="numpy", _nrt=False)
def advance_parallel(active, actions, poses, extra, rs, delay, noise, params):  # noqa: D103
    for b in prange(poses.shape[0]):
        if active[b]:
            advance_env(b, actions, poses, extra, rs, delay, noise, params)


@register_dynamics
class UnicycleAccel(Dynamics):
    """Unicycle with wheel-speed *and* wheel-acceleration limits (extra state: wheels).

    Reads ``wheel_accel_max`` [rad/s^2] from the env config (default
    :data:`DEFAULT_WHEEL_ACCEL_MAX`); robots start at rest.
    """

    name = "unicycle_accel"
    extra_state = ("right_wheel_speed", "left_wheel_speed")
    config_params = ("wheel_accel_max",)
    Params = UnicycleAccelParams

    def kernel(self, parallel: bool) -> Any:  # noqa: D102
        return advance_parallel if parallel else advance_serial

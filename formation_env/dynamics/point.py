"""``dynamics="point"``: the paper's point robots ``z' = u`` (eq. 1).

The front point is the robot itself (``ell = 0``, no heading); the action times
``mu`` is the velocity, delayed, perturbed by relative noise per axis, and integrated
exactly (constant velocity over the step).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange

from formation_env.checks import MAX_WEIGHT
from formation_env.dynamics._common import clip_unit, delay_command, store
from formation_env.dynamics.base import Dynamics, register_dynamics
from formation_env.dynamics.params import MAX_RATE, Params, param

__all__ = ["Point", "PointParams", "PACKED"]

PACKED = ("dt", "u_max", "actuation_noise")
"""The kernel's parameter vector, in order (:meth:`PointParams.pack` writes it)."""

P_DT, P_UMAX, P_NOISE = range(len(PACKED))


@dataclass(frozen=True)
class PointParams(Params):
    """Parameters of ``dynamics="point"``."""

    u_max: float = param(
        0.1,
        unit="m/s",
        high=MAX_RATE,
        doc="front-point speed per unit action (the paper's mu)",
    )
    actuation_noise: float = param(
        0.0,
        unit="-",
        high=MAX_WEIGHT,
        positive=False,
        doc="relative std of each applied velocity component per step",
    )

    def pack(self, *, dt: float, action_type: str, integrator: str) -> np.ndarray:
        """The vector of :data:`PACKED` (exact integration: no integrator code)."""
        values = {
            "dt": dt,
            "u_max": self.u_max,
            "actuation_noise": self.actuation_noise,
        }
        return np.array([values[name] for name in PACKED], dtype=np.float64)


@njit(cache=True, inline="always", error_model="numpy")
def advance_env(b, actions, poses, rs, delay, noise, params):
    """One step of every robot of environment ``b``."""
    dt, u_max = params[P_DT], params[P_UMAX]
    for i in range(poses.shape[1]):
        ux = clip_unit(actions[b, i, 0]) * u_max
        uy = clip_unit(actions[b, i, 1]) * u_max
        vx, vy = delay_command(delay, b, i, ux, uy)
        if noise.shape[0] > 0:
            vx = vx * (1.0 + params[P_NOISE] * noise[b, i, 0])
            vy = vy * (1.0 + params[P_NOISE] * noise[b, i, 1])
        poses[b, i, 0] += dt * vx
        poses[b, i, 1] += dt * vy
        # A point robot has no heading and no wheels: the applied command is its
        # velocity, the wheel speeds are NaN.
        store(b, i, rs, 1.0, 0.0, ux, uy, vx, vy, np.nan, np.nan)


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


@register_dynamics
class Point(Dynamics):
    """Holonomic point robots (eq. 1): the applied command is ``[vx, vy]``."""

    name = "point"
    point = True
    Params = PointParams

    def kernel(self, parallel: bool) -> Any:  # noqa: D102
        return advance_parallel if parallel else advance_serial

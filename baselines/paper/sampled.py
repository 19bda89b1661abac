"""Sampled-data simulation of two point robots, as a digital controller runs the laws.

The controller samples the relative position every ``dt`` and holds its output until the
next sample (zero-order hold), so the point robots move by ``dt u`` per period: exactly
the forward-Euler map of the closed loop. Across the switching circle of Prop. 2 this
produces the chattering of the paper's Exp. 2 instead of the ideal Filippov sliding.
Many initial conditions are simulated at once (batch-first arrays).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.paper.two_robot import PairSystem

__all__ = ["SampledResult", "simulate_sampled"]


@dataclass
class SampledResult:
    """Sampled trajectories of the relative position.

    Attributes:
        t: ``(T + 1,)`` [s] sampling instants.
        z: ``(T + 1, B, 2)`` [m] relative positions ``z_1 - z_2``.
        u: ``(T, B, 2)`` [m/s] relative velocity held over each period.
    """

    t: NDArray[np.float64]
    z: NDArray[np.float64]
    u: NDArray[np.float64]

    @property
    def distance(self) -> NDArray[np.float64]:
        """``(T + 1, B)`` [m] inter-robot distance."""
        return np.linalg.norm(self.z, axis=-1)


def simulate_sampled(
    system: PairSystem,
    z0: ArrayLike,
    t_end: float,
    dt: float = 0.01,
    normalised: bool = True,
) -> SampledResult:
    """Run the implemented law under zero-order hold from a batch of initial conditions.

    Args:
        system: the pair (its law and gains).
        z0: ``(B, 2)`` or ``(2,)`` [m] initial relative positions.
        t_end: [s] duration.
        dt: [s] sampling period (the paper's camera runs at 100 Hz).
        normalised: apply the law's Sec. 5 normalisation, as on the robots.

    Returns:
        The sampled trajectories.
    """
    z = np.atleast_2d(np.asarray(z0, np.float64)).copy()
    steps = int(round(t_end / dt))
    zs = np.empty((steps + 1,) + z.shape)
    us = np.empty((steps,) + z.shape)
    zs[0] = z
    for i in range(steps):
        u = system.law_field(z, normalised=normalised)
        z = z + dt * u
        us[i] = u
        zs[i + 1] = z
    return SampledResult(np.arange(steps + 1) * dt, zs, us)

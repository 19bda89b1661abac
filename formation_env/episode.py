"""Episode metrics: the kernel's accumulators (and user metrics) made into episodes.

:class:`EpisodeStats` turns the accumulators the task kernel keeps per environment
into the metrics of the registry (``formation_env.metrics``) when episodes end, and
accumulates the registry's user metrics step by step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

import formation_env.kernel as kernel
from formation_env.dynamics._common import R_UNSAFE
from formation_env.episode_kernel import robot_rates, tail_stats
from formation_env.metrics import (
    LIVELOCK_ERROR,
    LIVELOCK_SPEED,
    SUCCESS_TOLERANCE,
    TAIL_FRACTION,
    TRAPPED_SPEED,
    episode_metrics,
)
from formation_env.schema import ABSENT_CORE, EPISODE_FIELDS

if TYPE_CHECKING:  # pragma: no cover
    from formation_env.core import FormationCore

__all__ = ["EpisodeStats"]

_INIT = {
    "any": 0.0,
    "sum": 0.0,
    "mean": 0.0,
    "last": np.nan,
    "min": np.inf,
    "max": -np.inf,
}


class EpisodeStats:
    """Episode metrics of a core's environments.

    Args:
        core: the core whose accumulators to read.
    """

    def __init__(self, core: FormationCore) -> None:
        self.core = core
        self.metrics = episode_metrics()
        self.user = [m for m in self.metrics if m.step is not None]
        B = core.num_envs
        self._user_acc = {m.name: np.zeros(B) for m in self.user}
        groups: dict[np.dtype, list[str]] = {}
        for m in self.metrics:
            groups.setdefault(m.dtype, []).append(m.name)
        self._groups = list(groups.items())

    def start(self, mask: np.ndarray) -> None:
        """New episodes began in the environments ``mask``."""
        for m in self.user:
            self._user_acc[m.name][mask] = _INIT[m.accumulate]

    def user_step(
        self, active: np.ndarray, values: dict[str, np.ndarray], start: bool
    ) -> None:
        """Accumulate this instant's user-metric values for ``active``."""
        t = self.core.t
        for m in self.user:
            acc, value = self._user_acc[m.name], values[m.name]
            if start and m.accumulate in ("sum", "mean"):
                continue  # a sum over steps: the start instant is no step
            a = active
            if m.accumulate == "any":
                acc[a] = np.maximum(acc[a], value[a] != 0)
            elif m.accumulate == "min":
                acc[a] = np.minimum(acc[a], value[a])
            elif m.accumulate == "max":
                acc[a] = np.maximum(acc[a], value[a])
            elif m.accumulate == "sum":
                acc[a] += value[a]
            elif m.accumulate == "mean":
                acc[a] += (value[a] - acc[a]) / np.maximum(t[a], 1)
            else:
                acc[a] = value[a]

    def _tail(
        self, envs: np.ndarray, T: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean speed [m/s], max and first error [m] over the last ``ceil(0.1 T)`` steps."""
        return tail_stats(self.core._ring, envs, T, TAIL_FRACTION)

    def _per_robot(self, envs: np.ndarray) -> dict[str, np.ndarray]:
        """The per-robot rates of GCBF+ (safe, finished, both), mean over robots.

        A robot is unsafe once it came closer than the violation distance to another
        front point or touched a robot or a disc (the kernel's ``R_UNSAFE`` flag);
        it finished when its own formation error is at most ``0.05 d`` at the end.
        """
        core = self.core
        safe, done, both = robot_rates(
            core._rs[envs, :, R_UNSAFE],
            core._agent_out[envs, :, 0],
            SUCCESS_TOLERANCE * core.task.d,
        )
        return {"safe_rate": safe, "finish_rate": done, "robot_success_rate": both}

    def finish(self, envs: np.ndarray) -> dict[str, np.ndarray]:
        """Metrics of the episodes ending in ``envs``, as ``(num_envs,)`` arrays.

        Other environments hold NaN, zero or false.
        """
        core = self.core
        task = core.task
        dt, u_max, d = task.dt, task.u_max, task.d
        acc = core._acc[envs]
        T = core.t[envs]
        final_error = core._env_out[envs, kernel.M_ERROR]
        collision = acc[:, kernel.A_COLLISION] != 0.0
        success = (final_error <= SUCCESS_TOLERANCE * d) & ~collision
        speed, tail_max, tail_first = self._tail(envs, T)
        trapped = ~success & (speed < TRAPPED_SPEED * u_max)
        # Moving, bounded, and not converging: the tight-triangle rotation.
        livelock = (
            ~success & ~trapped & (speed >= LIVELOCK_SPEED * u_max) & (tail_max <= LIVELOCK_ERROR * d)
            & (final_error >= 0.5 * tail_first)
        )  # fmt: skip
        duration = T * dt
        # The quantities the schema marks as derived (column None); the others are
        # the kernel's accumulators as they are.
        values = {
            "success": success,
            "trapped": trapped,
            "livelock": livelock,
            **self._per_robot(envs),
            "final_error_m": final_error,
            "time_to_formation_s": np.where(
                success, (acc[:, kernel.A_LAST_BAD] + 1) * dt, ABSENT_CORE
            ),
            "chattering": acc[:, kernel.A_TV] / np.maximum(duration, 1e-300) / u_max,
            "length": T,
            "duration_s": duration,
        }
        for f in EPISODE_FIELDS:
            if f.column is not None:
                column = acc[:, f.column]
                values[f.key] = column != 0.0 if f.kind == "bool" else column
        for m in self.user:
            values[m.name] = self._user_acc[m.name][envs]
        return self._spread(envs, values)

    def _spread(
        self, envs: np.ndarray, values: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """The metrics as ``(num_envs,)`` arrays: ``values`` at ``envs``, NaN or 0 elsewhere.

        One block per dtype, filled and scattered at once, with one row per metric:
        one array per metric cost a batch of 8192 teams 0.27 ms at every step that
        ended an episode, most of it numpy's per-call overhead.
        """
        rows: dict[str, np.ndarray] = {}
        for dtype, names in self._groups:
            fill = np.nan if dtype.kind == "f" else 0
            block = np.full((len(names), self.core.num_envs), fill, dtype=dtype)
            block[:, envs] = [values[name] for name in names]
            rows.update(zip(names, block, strict=True))
        return {m.name: rows[m.name] for m in self.metrics}

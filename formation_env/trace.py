"""The trajectories of a rollout's traced environments: every ``stride`` steps and at the end.

:func:`formation_env.rollout.rollout` and :func:`~formation_env.rollout.rollout_seeds`
keep, for each traced environment, the instant after the reset, every ``stride``-th
step and the last instant of its episode. In Python steps, :meth:`Trace.sample` reads
them off the env after each step. On the fused path (:mod:`formation_env.fused`) the
compiled loop writes the same samples into :meth:`Trace.loop_buffers` as it steps, up
to :data:`LOOP_SAMPLES` per traced environment and call, and :meth:`Trace.flush`
appends them; a loop used to hand back to Python for every sample, which cost a
32-triangle row of the benchmark about 40 % of its stepping time.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = ["Trace", "LOOP_SAMPLES"]

LOOP_SAMPLES = 64
"""Samples per traced environment that one fused call may write."""

NO_LIMIT = 1 << 30
"""A horizon with nothing to sample [steps]."""


class Trace:
    """Samples of the traced environments, every ``stride`` steps and at the end.

    Args:
        envs: the environments to trace.
        stride: steps between samples [steps] (and always the first and last instant).
        commands: also keep the applied commands (``env.applied``); such a trace is
            sampled in Python only.
    """

    def __init__(self, envs: Iterable[int], stride: int, commands: bool) -> None:
        self.envs = sorted(set(int(b) for b in envs))
        self.stride = max(1, int(stride))
        self.commands = commands
        self.samples: dict[int, dict[str, list]] = {
            b: {} for b in self.envs
        }  # fmt: skip
        self._buffers: tuple | None = None

    def sample(self, env: Any, infos: dict, finished: np.ndarray | None) -> None:
        """Sample the traced environments due one: ending, or at a multiple of ``stride``."""
        if not self.envs:
            return
        state, applied = None, None
        for b in self.envs:
            steps = int(env.t[b])
            ended = finished is not None and bool(finished[b])
            if not (ended or (not env.done[b] and steps % self.stride == 0)):
                continue
            store = self.samples[b]
            if store.get("time_s") and store["time_s"][-1] == steps * env.task.dt:
                continue  # the fused loop took this one
            if state is None:
                state, front = env.state(), env.front_points
                applied = env.applied if self.commands else None
            row = {
                "time_s": steps * env.task.dt,
                "poses": state[b].copy(),
                "front_points": front[b].copy(),
                "formation_error": float(infos["formation_error"][b]),
                "min_distance": float(infos["min_distance"][b]),
            }
            if applied is not None:
                row.update({k: v[b] for k, v in applied.items()})
            self._append(store, row)

    @staticmethod
    def _append(store: dict[str, list], row: dict[str, Any]) -> None:
        for key, value in row.items():
            store.setdefault(key, []).append(value)

    def _looped(self) -> bool:
        return bool(self.envs) and not self.commands

    def horizon(self, env: Any) -> int:
        """Steps a fused call may take before a sample overflows or is missed [steps].

        Python steps: until the first running traced environment is due a sample. A
        fused call that writes the samples itself (:meth:`loop_buffers`) may go on
        until ``LOOP_SAMPLES`` of them are taken.
        """
        due = [
            self.stride - int(env.t[b]) % self.stride
            for b in self.envs
            if not env.done[b]
        ]
        if not due:
            return NO_LIMIT
        if self._looped():
            return min(due) + self.stride * (LOOP_SAMPLES - 1)
        return min(due)

    def loop_buffers(self, env: Any) -> tuple | None:
        """Empty ``E_TRACE`` buffers of this call, the traced environments' slots set.

        ``None`` when nothing is traced or the commands are (Python samples those).
        """
        if not self._looped():
            return None
        from formation_env.fused import trace_buffers

        buffers = self._buffers
        if buffers is None or buffers[2].shape[0] < len(self.envs):
            pose_dim = env.state().shape[-1]
            buffers = trace_buffers(
                env.num_envs, env.n_agents, pose_dim, len(self.envs), LOOP_SAMPLES,
                self.stride,
            )  # fmt: skip
            self._buffers = buffers
        slot, counts = buffers[0], buffers[2]
        slot[:] = -1
        slot[self.envs] = np.arange(len(self.envs))
        counts[:] = 0
        return buffers

    def flush(self, env: Any, buffers: tuple | None) -> None:
        """Append the samples a fused call wrote into ``buffers``, in step order."""
        if buffers is None:
            return
        _, _, counts, times, poses, front, error, least = buffers
        dt = env.task.dt
        for k, b in enumerate(self.envs):
            store = self.samples[b]
            for c in range(int(counts[k])):
                row = {
                    "time_s": int(times[k, c]) * dt,
                    "poses": poses[k, c].copy(),
                    "front_points": front[k, c].copy(),
                    "formation_error": float(error[k, c]),
                    "min_distance": float(least[k, c]),
                }
                self._append(store, row)

    def arrays(self, b: int) -> dict[str, np.ndarray] | None:
        """Environment ``b``'s samples as arrays, or ``None`` if it is not traced."""
        if b not in self.samples:
            return None
        return {k: np.asarray(v) for k, v in self.samples[b].items()}

    def restart(self, b: int, traced: bool) -> None:
        """Environment ``b`` starts a new episode: trace it from scratch, or not."""
        self.samples.pop(b, None)
        if traced:
            self.samples[b] = {}
        self.envs = sorted(self.samples)

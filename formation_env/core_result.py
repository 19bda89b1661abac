"""The arrays of one step of the batched core, before any info dict is built."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from formation_env.schema import agent_lists, agent_rows, team_numbers

__all__ = ["StepResult"]


@dataclasses.dataclass
class StepResult:
    """The arrays of one step, before any info dict is built.

    Attributes:
        obs: ``(B, n, obs_dim)`` float32 observations (after any autoreset).
        rewards: ``(B, n)`` rewards.
        terminated: ``(B,)`` team terminations.
        truncated: ``(B,)`` team truncations.
        env_out: ``(B, M_SIZE)`` team metrics of the instant (``kernel.M_*``).
        agent_out: ``(B, n, 4)`` per-robot error, nearest distance, collision, depth.
        t: ``(B,)`` steps of the episodes at this instant.
        user: the registry's user-metric values of the instant, or ``None``.
        episode: metrics of the episodes that ended (``(B,)`` arrays), or ``None``.
        finished: ``(B,)`` mask of the episodes that ended, or ``None``.
        final_obs: the last observations before an autoreset, or ``None``.
    """

    obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    env_out: np.ndarray
    agent_out: np.ndarray
    t: np.ndarray
    user: dict | None = None
    episode: dict | None = None
    finished: np.ndarray | None = None
    final_obs: np.ndarray | None = None

    def team(self, b: int, dt: float) -> dict[str, Any]:
        """Environment ``b``'s metrics of the instant as Python numbers.

        ``STEP_INFO_KEYS`` and the user metrics; ``dt`` [s] gives ``time_s``.
        """
        out = team_numbers(self.env_out[b].tolist(), int(self.t[b]), dt)
        if self.user:
            out.update({k: float(v[b]) for k, v in self.user.items()})
        return out

    def agents(self, b: int) -> dict[str, list]:
        """Environment ``b``'s per-robot quantities: ``AGENT_INFO_KEYS`` -> lists."""
        return agent_lists(self.agent_out[b].T.tolist())

    def robots(self, b: int) -> list[dict[str, Any]]:
        """Environment ``b``'s per-robot quantities, one dict per robot."""
        return agent_rows(self.agent_out[b].tolist())

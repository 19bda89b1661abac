"""The arrays of one step of the batched core, and the info dicts made from them.

:class:`StepResult` holds a step's arrays before any dict is built (the single-team
shells read Python numbers straight from them); :class:`ResultsMixin` makes the
batched infos and the Gymnasium-style return of
:meth:`~formation_env.core.FormationCore.step` from one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from formation_env.autoreset import core_final
from formation_env.schema import agent_lists, agent_rows, team_arrays, team_numbers

__all__ = ["StepResult", "ResultsMixin"]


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


class ResultsMixin:
    """The infos of :class:`~formation_env.core.FormationCore` (see there)."""

    def result_infos(self, r: StepResult) -> dict[str, Any]:
        """The infos of a :class:`StepResult` as arrays, without the ``final_*`` entries.

        The instant's metrics (``STEP_INFO_KEYS``, ``AGENT_INFO_KEYS``, the user
        metrics) and, on a step that ended episodes, ``infos["formation_episode"]``
        masked by ``infos["_formation_episode"]``.
        """
        infos = self._infos_of(r.env_out, r.agent_out, r.t, r.user)
        if r.finished is not None:
            infos["formation_episode"] = r.episode
            infos["_formation_episode"] = r.finished
        return infos

    def _public(self, r: StepResult) -> tuple:
        """The Gymnasium-style return of :meth:`step` from a :class:`StepResult`."""
        infos = self.result_infos(r)
        if r.final_obs is not None:
            infos.update(core_final(r.final_obs, infos, r.finished))
        # repeat, not a broadcast assignment: a third of the time at small n.
        shape, n = (self.num_envs, self.n_agents), self.n_agents
        term_n = np.repeat(r.terminated, n).reshape(shape)
        trunc_n = np.repeat(r.truncated, n).reshape(shape)
        return r.obs, r.rewards, term_n, trunc_n, infos

    def current_result(self) -> StepResult:
        """The current instant as a :class:`StepResult` (after a reset: no episode)."""
        user = dict(self._user_step) if self._user else None
        zeros = np.zeros(self.num_envs, dtype=bool)
        return StepResult(
            self._obs, self._rewards, zeros, zeros, self._env_out, self._agent_out, self.t, user
        )  # fmt: skip

    def current_infos(self) -> dict[str, Any]:
        """The metrics of the current instant as arrays (as a reset returns them)."""
        return self._step_infos()

    def _step_infos(self) -> dict[str, Any]:
        """The metrics of the current instant as arrays (views of fresh arrays)."""
        user = self._user_step if self._user else None
        return self._infos_of(self._env_out, self._agent_out, self.t, user)

    def _infos_of(self, env_out, agent_out, t, user) -> dict[str, Any]:
        infos = team_arrays(env_out, agent_out, t, self.task.dt)
        if user:
            infos.update(user)
        return infos


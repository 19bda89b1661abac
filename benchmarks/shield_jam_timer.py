"""A measured and rejected deadlock resolution: a stall timer that strengthens the turn.

The shield's filter is stateless: one step's observations give one step's actions.
This variant keeps one counter per robot of the consecutive steps in which the
shield (its ``turn``, default 1, included) keeps less than ``stall`` of the inner
controller's speed. After ``jam_steps`` such steps the robot's turn becomes
``jam_turn`` for the next ``jam_hold`` steps; a step in which it moves sets the
counter back to 0. The counters are the only state; ``reset`` clears them, and a
batch of another shape starts new ones. The idea: a jam lasts, a stall on the way
into a formation does not, so only jams get the strong turn. It frees the
standard suite's cyclic triangle jam into a livelock and adds traps on ``line``;
``docs/training.md`` gives the figures. Run from the repository root::

    PYTHONPATH=benchmarks formation-bench \\
        --controllers j=shield_jam_timer:residual jp=shield_jam_timer:ppo \\
        --no-plots --out shield-jam-timer
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.shield import ShieldController
from formation_env.policy import get_task

__all__ = ["JamTimerShield", "residual", "ppo"]


class JamTimerShield(ShieldController):
    """:class:`ShieldController` whose turn grows for robots stalled for long.

    Args:
        env_or_task: an env of ``formation_env`` or its ``TaskInfo``.
        inner: the inner controller's registered name.
        jam_steps: [steps] consecutive stalled steps after which the turn grows
            (100: 1 s at the default ``dt``).
        jam_turn: [-] the grown turn, a multiple of the inner speed.
        jam_hold: [steps] how long the grown turn lasts.
        **params: :class:`ShieldController`'s parameters.
    """

    def __init__(
        self,
        env_or_task: Any,
        inner: str,
        jam_steps: int = 100,
        jam_turn: float = 4.0,
        jam_hold: int = 100,
        **params: Any,
    ) -> None:
        if not (int(jam_steps) >= 1 and int(jam_hold) >= 1 and jam_turn > 0.0):
            raise ValueError(
                f"jam_steps and jam_hold must be >= 1 step and jam_turn > 0, got "
                f"jam_steps={jam_steps!r}, jam_hold={jam_hold!r}, jam_turn={jam_turn!r}"
            )
        super().__init__(env_or_task, inner, **params)
        self.jam_steps, self.jam_hold = int(jam_steps), int(jam_hold)
        self.jam_turn = float(jam_turn)
        self.params.update(
            jam_steps=self.jam_steps, jam_turn=self.jam_turn, jam_hold=self.jam_hold
        )
        self._count: np.ndarray | None = None
        self._hold: np.ndarray | None = None
        # Its actions depend on what it kept of earlier steps, so it must not be
        # refilled in a batch without clearing that: run it in fixed batches.
        self.__dict__.pop("reset_envs", None)

    def reset(self, seed: int | None = None) -> None:
        """Reset the inner controller and forget every robot's stall counter."""
        super().reset(seed)
        self._count = self._hold = None

    def filter(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The shield's actions, with ``jam_turn`` for robots in a lasting stall."""
        lead = np.shape(actions)[:-1]
        if self._count is None or self._count.shape != lead:
            self._count = np.zeros(lead, np.int64)
            self._hold = np.zeros(lead, np.int64)
        turn = self.turn
        self.turn = np.where(self._hold > 0, self.jam_turn, turn)
        try:
            out = super().filter(observations, actions)
        finally:
            self.turn = turn
        u = np.clip(np.asarray(actions, np.float64), -1.0, 1.0)
        speed = np.linalg.norm(u, axis=-1)
        kept = np.linalg.norm(out.astype(np.float64), axis=-1)
        stalled = (speed > 0.0) & (kept < self.stall * speed)
        self._count = np.where(stalled, self._count + 1, 0)
        start = self._count >= self.jam_steps
        self._hold = np.where(start, self.jam_hold, np.maximum(self._hold - 1, 0))
        self._count[start] = 0
        return out


def residual(env_or_task: Any, **params: Any) -> JamTimerShield:
    """The shipped residual PPO model through the stall-timer shield."""
    return JamTimerShield(get_task(env_or_task), "residual_ppo", **params)


def ppo(env_or_task: Any, **params: Any) -> JamTimerShield:
    """The shipped PPO model through the stall-timer shield."""
    return JamTimerShield(get_task(env_or_task), "ppo", **params)

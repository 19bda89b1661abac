"""A measured and rejected deadlock resolution: a second, stronger turn of the shield.

Where the shield's tangential turn (``turn``, default 1) leaves a robot stalled (the
filter keeps less than ``stall`` of the inner controller's speed), this variant
filters again with ``turn = second`` (default 8) for that robot. It frees the cyclic
jams of the standard suite but makes formed tight teams circle; ``docs/training.md``
gives the figures. Run from the repository root::

    PYTHONPATH=benchmarks formation-bench \\
        --controllers r2=shield_second_turn:residual p2=shield_second_turn:ppo \\
        --no-plots --out shield-second-turn
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.shield import ShieldController
from formation_env.policy import get_task

__all__ = ["SecondTurnShield", "residual", "ppo"]


class SecondTurnShield(ShieldController):
    """:class:`ShieldController` with a second turn of ``second`` for stalled robots.

    Args:
        env_or_task: an env of ``formation_env`` or its ``TaskInfo``.
        inner: the inner controller's registered name.
        second: [-] the second tangential term, a multiple of the inner speed (> 0).
        **params: :class:`ShieldController`'s parameters.
    """

    def __init__(
        self, env_or_task: Any, inner: str, second: float = 8.0, **params: Any
    ) -> None:
        if not second > 0.0:
            raise ValueError(f"second must be > 0 (a turn), got second={second!r}")
        super().__init__(env_or_task, inner, **params)
        self.second = float(second)

    def filter(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The shield's actions; stalled robots filtered again with ``turn = second``."""
        first = super().filter(observations, actions)
        u = np.clip(np.asarray(actions, np.float64), -1.0, 1.0)
        speed = np.linalg.norm(u, axis=-1)
        kept = np.linalg.norm(first.astype(np.float64), axis=-1)
        still = (speed > 0.0) & (kept < self.stall * speed)
        if not still.any():
            return first
        turn, self.turn = self.turn, self.second
        try:
            again = super().filter(observations, actions)
        finally:
            self.turn = turn
        return np.where(still[..., None], again, first)


def residual(env_or_task: Any, **params: Any) -> SecondTurnShield:
    """The shipped residual PPO model through the second-turn shield."""
    return SecondTurnShield(get_task(env_or_task), "residual_ppo", **params)


def ppo(env_or_task: Any, **params: Any) -> SecondTurnShield:
    """The shipped PPO model through the second-turn shield."""
    return SecondTurnShield(get_task(env_or_task), "ppo", **params)

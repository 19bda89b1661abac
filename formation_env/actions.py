"""Action spaces and the one conversion of discrete actions, for every shell.

With ``continuous_actions=True`` (the default) a robot's action is ``Box(-1, 1, (2,))``
(see ``action_type``). With ``continuous_actions=False`` it is ``Discrete(9)``, as
MPE2's and VMAS's discrete actions are: a fixed set of normalised actions,
:data:`DISCRETE_ACTIONS`, index 0 standing still and 1-8 full speed towards the eight
compass directions (east, north-east, north, ...: ``(cos k pi/4, sin k pi/4)`` for
``k = index - 1``). For ``action_type="front_point"`` these are front-point
velocities of ``u_max`` in the world frame; for ``action_type="unicycle"`` the same
pairs are ``(v, omega)`` over their limits. The core maps indices to these pairs
before anything else, so the physics, the metrics and the batched core are the same
for both kinds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from formation_env.config import real_array

__all__ = [
    "DISCRETE_ACTIONS",
    "N_DISCRETE",
    "robot_action_space",
    "joint_action_space",
    "action_shape",
    "to_continuous",
]

DISCRETE_ACTIONS = np.array(
    [[0.0, 0.0]]
    + [[math.cos(k * math.pi / 4.0), math.sin(k * math.pi / 4.0)] for k in range(8)]
)
"""``(9, 2)`` normalised actions of the discrete action set (row = index)."""
N_DISCRETE = len(DISCRETE_ACTIONS)


def robot_action_space(task: Any) -> spaces.Space:
    """One robot's space: ``Box(-1, 1, (2,), float32)`` or ``Discrete(9)``."""
    if task.continuous_actions:
        return spaces.Box(-1.0, 1.0, (2,), np.float32)
    return spaces.Discrete(N_DISCRETE)


def joint_action_space(task: Any) -> spaces.Space:
    """The team's space: ``Box(-1, 1, (2 n,))`` or ``MultiDiscrete([9] * n)``."""
    n = task.n_agents
    if task.continuous_actions:
        return spaces.Box(-1.0, 1.0, (2 * n,), np.float32)
    return spaces.MultiDiscrete(np.full(n, N_DISCRETE))


def action_shape(task: Any) -> tuple[int, ...]:
    """The shape of one robot's action: ``(2,)`` or ``()`` (an index)."""
    return (2,) if task.continuous_actions else ()


def to_continuous(actions: Any, num_envs: int, n_agents: int) -> np.ndarray:
    """Discrete action indices ``(num_envs, n)`` as normalised actions ``(.., n, 2)``.

    Args:
        actions: integers in ``[0, 9)``, shape ``(num_envs, n)`` (``(n,)`` when
            ``num_envs == 1``).
        num_envs: number of environments.
        n_agents: robots per environment.

    Returns:
        float64 ``(num_envs, n, 2)`` rows of :data:`DISCRETE_ACTIONS`.

    Raises:
        ValueError: not integers in range, or the wrong shape, naming the robot.
    """
    arr = real_array(actions, "discrete actions")
    if arr.shape == (n_agents,) and num_envs == 1:
        arr = arr[None]
    if arr.shape != (num_envs, n_agents):
        raise ValueError(
            f"discrete actions must have shape ({num_envs}, {n_agents}) (one index "
            f"per robot), got {arr.shape}"
        )
    bad = ~np.isfinite(arr) | (arr != np.floor(arr)) | (arr < 0) | (arr >= N_DISCRETE)
    if bad.any():
        b, i = np.argwhere(bad)[0]
        raise ValueError(
            f"action of robot_{i} (environment {b}) is {arr[b, i].item():g}; discrete "
            f"actions are integers 0..{N_DISCRETE - 1} (see "
            f"formation_env.actions.DISCRETE_ACTIONS)"
        )
    return DISCRETE_ACTIONS[arr.astype(np.int64)]

"""Residual control: the analytic vector field plus a learned, bounded correction.

``action = clip(base(obs) + scale * residual, -1, 1)`` with ``residual`` in
``[-1, 1]^2`` (the policy's clipped output), so the learned part can move each action
component by at most ``scale`` (in units of ``u_max``). The base is the paper's vector
field (``baselines.presets.vector_field``) unless told otherwise; it keeps guarding
safety while the policy learns what the field cannot do, such as breaking the deadlocks
of the tight triangle. The policy sees the base action too: it is appended to each
robot's observation (a function of that observation, so information stays equal).

Training (:class:`agents.vec_env.FormationVecEnv`) and acting
(:class:`agents.controller.LearnedController`) both go through :func:`augment` and
:func:`compose`, so the two cannot drift apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.policy import BatchController, get_task, load_named

__all__ = ["BASE_DIM", "augment", "compose", "make_base"]

BASE_DIM = 2
"""Entries appended to each robot's observation: the base action ``(ax, ay)``."""


def make_base(
    env_or_task: Any, name: str = "vector_field", **params: Any
) -> BatchController:
    """Build the base controller by its registered name (default: the paper's field).

    The name and parameters come from a model's metadata too, so they are data: the
    name resolves only among installed entry points (never ``module:attr``) and each
    parameter must be one the controller declares, of its type
    (:func:`formation_env.policy.load_named`).

    Args:
        env_or_task: an env of ``formation_env`` or its ``TaskInfo``.
        name: a controller name of the ``formation_env.controllers`` group (or a
            combinator's ``"<prefix>:<rest>"``).
        **params: parameter overrides of that controller.

    Returns:
        The controller.

    Raises:
        ValueError: an unknown name, an undeclared parameter or a value of the wrong
            type.
    """
    return load_named(name, get_task(env_or_task), params)


def augment(observations: np.ndarray, base_actions: np.ndarray) -> np.ndarray:
    """Append the base action to each robot's observation.

    Args:
        observations: ``(..., n, obs_dim)``.
        base_actions: ``(..., n, 2)`` normalised base actions.

    Returns:
        ``(..., n, obs_dim + 2)`` float32.
    """
    return np.concatenate(
        (np.asarray(observations, np.float32), np.asarray(base_actions, np.float32)),
        axis=-1,
    )


def compose(base_actions: np.ndarray, residual: np.ndarray, scale: float) -> np.ndarray:
    """Base action plus the bounded residual, clipped to the action box.

    Args:
        base_actions: ``(..., 2)`` normalised base actions.
        residual: ``(..., 2)`` policy outputs; clipped to ``[-1, 1]`` here too.
        scale: bound of the residual per component [u_max].

    Returns:
        ``(..., 2)`` float32 actions in ``[-1, 1]``.
    """
    residual = np.clip(np.asarray(residual, np.float64), -1.0, 1.0)
    out = np.asarray(base_actions, np.float64) + scale * residual
    return np.clip(out, -1.0, 1.0).astype(np.float32)

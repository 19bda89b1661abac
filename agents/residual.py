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

**The settle** (acting only, :func:`fade_weight`): within ``residual_fade`` of its slot
(default :data:`RESIDUAL_FADE`) a robot's residual fades linearly to zero, so the base's
attraction, which has no bias at the slot, settles it. A learned residual keeps a bias
of about 1 % of ``u_max`` there: on ``corridor`` the general model's balanced the
field's pull 1.1-1.2 cm from the slots, above the success tolerance (0.05 ``d`` = 1 cm),
in every shielded episode. Near another robot (closer than :data:`FADE_CLEARANCE`
``d``) the residual keeps its full weight, since there it is what makes a settled robot
yield, unless the team is formed (every observed robot in place; the robot is then
measured by its worst edge: :mod:`baselines.settle`), as a tight formation's is at its
end.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from baselines.settle import slot_columns, slot_error
from formation_env.policy import BatchController, get_task, load_named

__all__ = [
    "BASE_DIM",
    "FADE_CLEARANCE",
    "RESIDUAL_FADE",
    "augment",
    "check_fade",
    "compose",
    "fade_weight",
    "make_base",
]

BASE_DIM = 2
"""Entries appended to each robot's observation: the base action ``(ax, ay)``."""

RESIDUAL_FADE = 0.02
"""[m] Default radius of the settle: the shield's ``settled`` radius too."""

FADE_CLEARANCE = 1.25
"""[d] A robot this close keeps the residual whole unless the team is formed (between
the tight formations' slot spacing, ``d``, and the loose ones', ``1.5 d``)."""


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


def check_fade(residual_fade: float) -> float:
    """``residual_fade`` as a float [m], or a ValueError naming the value and the fix."""
    try:
        value = float(residual_fade)
    except (TypeError, ValueError):
        value = float("nan")  # refused below, with the value as given
    if isinstance(residual_fade, bool) or not (np.isfinite(value) and value >= 0.0):
        raise ValueError(
            f"residual_fade must be a finite radius >= 0 [m] (0: no settle), got "
            f"{residual_fade!r}; the default is {RESIDUAL_FADE}"
        )
    return value


def fade_weight(
    layout: Any, observations: np.ndarray, residual_fade: float, d: float
) -> np.ndarray | None:
    """The residual's weight per robot for the settle (see the module docstring).

    ``w_i = min(1, ||phi_i|| / residual_fade)`` while no observed robot is within
    ``FADE_CLEARANCE d`` (``relative_positions`` of the full observation, or the
    valid ``neighbour_positions`` of a k-nearest one). With one within, ``w_i = 1``
    unless every observed robot is in place (within ``2 residual_fade`` of ``c_ij``;
    a k-nearest observation knows ``c_ij`` of graph neighbours only, so a close other
    robot is out of place): then ``e_i / residual_fade``, where ``e_i`` is the larger
    of the worst observed edge and what of ``phi_i`` the observed edges leave (a goal
    slot, unobserved neighbours).

    Args:
        layout: the env's :class:`~formation_env.observation.ObsLayout`.
        observations: ``(..., n, obs_dim)`` as the env returns them.
        residual_fade: [m] radius within which the residual fades (0: none).
        d: [m] the task's minimum distance.

    Returns:
        ``(..., n, 1)`` float64 weights in ``[0, 1]``, or ``None`` for full weight
        everywhere (``residual_fade`` is 0, or no robot is within it of its slot).
    """
    if residual_fade <= 0.0:
        return None
    obs = np.asarray(observations)
    flat = obs.reshape(-1, obs.shape[-1])
    out = np.empty(flat.shape[0])
    # One compiled pass: a dozen numpy calls on a batch of 16 small teams took
    # 65 us a step, 12 % of a residual model's act_batch.
    if not _fade_rows(
        flat, *slot_columns(layout), residual_fade, FADE_CLEARANCE * d, out
    ):
        return None
    return out.reshape(obs.shape[:-1] + (1,))


@njit(cache=True, error_model="numpy")
def _fade_rows(
    obs, phi, rel, desired, m, graph, valid, known, radius, clearance, out
):  # pragma: no cover
    """:func:`fade_weight` on flat rows into ``out``; true if any weight is below 1."""
    faded = False
    for r in range(obs.shape[0]):
        norm, worst, near = slot_error(
            obs, r, phi, rel, desired, m, graph, valid, known, radius, clearance
        )
        # Near another robot only a formed team settles (worst is inf otherwise).
        w = min(1.0, (worst if near > 0.0 else norm) / radius)
        out[r] = w
        faded |= w < 1.0
    return faded


def compose(
    base_actions: np.ndarray,
    residual: np.ndarray,
    scale: float,
    weight: np.ndarray | None = None,
) -> np.ndarray:
    """Base action plus the bounded residual, clipped to the action box.

    Args:
        base_actions: ``(..., 2)`` normalised base actions.
        residual: ``(..., 2)`` policy outputs; clipped to ``[-1, 1]`` here too.
        scale: bound of the residual per component [u_max].
        weight: ``(..., 1)`` the settle's weights (:func:`fade_weight`), or ``None``
            for full weight.

    Returns:
        ``(..., 2)`` float32 actions in ``[-1, 1]``.
    """
    residual = np.clip(np.asarray(residual, np.float64), -1.0, 1.0)
    if weight is not None:
        residual = weight * residual
    out = np.asarray(base_actions, np.float64) + scale * residual
    return np.clip(out, -1.0, 1.0).astype(np.float32)

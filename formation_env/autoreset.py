"""Autoreset: when a finished environment of a batch starts its next episode.

One policy object for every batched shell, with Gymnasium's three modes
(``gymnasium.vector.AutoresetMode``, https://farama.org/Vector-Autoreset-Mode):

* ``NextStep``: the step after an episode ended resets that environment; its action
  is ignored, and the step returns its first observation and info with reward 0 and
  both flags false.
* ``SameStep``: the ending step resets the environment at once; the returned
  observation is the next episode's first, the finished episode's last one is kept
  under ``final_obs`` (and its info under ``final_info``).
* ``Disabled``: a finished environment stays frozen until
  ``reset(options={"reset_mask": mask})``.

:class:`Autoreset` says which environments reset at which moment;
:func:`check_reset_mask` is the one check of a ``reset_mask``; :func:`final_obs` and
:func:`final_info` make Gymnasium's ``final_*`` entries, and :func:`core_final` the
batched core's (an ``(B, n, obs_dim)`` array and copies of the step's info arrays).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

__all__ = [
    "AutoresetMode",
    "Autoreset",
    "autoreset_mode",
    "check_reset_mask",
    "final_obs",
    "final_info",
    "core_final",
]


def autoreset_mode(value: Any) -> AutoresetMode:
    """``value`` as an :class:`AutoresetMode`.

    Args:
        value: an ``AutoresetMode``, its value (``"NextStep"``, ``"SameStep"``,
            ``"Disabled"``), or a bool (the core's ``autoreset``: true is
            ``SameStep``, false ``Disabled``).

    Raises:
        ValueError: any other value (the message lists the modes).
    """
    if isinstance(value, AutoresetMode):
        return value
    if isinstance(value, (bool, np.bool_)):
        return AutoresetMode.SAME_STEP if value else AutoresetMode.DISABLED
    try:
        return AutoresetMode(value)
    except ValueError:
        names = [m.value for m in AutoresetMode]
        raise ValueError(
            f"autoreset_mode must be one of {names} (or a gymnasium.vector.AutoresetMode), "
            f"got {value!r}"
        ) from None


def check_reset_mask(mask: Any, num_envs: int, first: bool) -> np.ndarray:
    """A ``reset_mask`` checked: a copy of the ``(num_envs,)`` bool array.

    Args:
        mask: the option's value.
        num_envs: batch size.
        first: whether no reset has happened yet (the first must reset everything).

    Raises:
        ValueError: not a bool array of that shape, or no environment selected.
        RuntimeError: a partial mask before the first full reset.
    """
    arr = np.asarray(mask)
    if arr.shape != (num_envs,) or arr.dtype != bool:
        raise ValueError(
            f"reset_mask must be a bool array of shape ({num_envs},), got {arr.dtype} {arr.shape}"
        )
    if not arr.any():
        raise ValueError(
            "reset_mask selects no environment; set at least one entry to True"
        )
    if first and not arr.all():
        raise RuntimeError(
            "the first reset() must reset every environment; drop reset_mask"
        )
    return arr.copy()


class Autoreset:
    """Which environments of a batch reset at which moment, in one mode.

    Args:
        mode: an :class:`AutoresetMode` or what :func:`autoreset_mode` takes.
        num_envs: batch size.
    """

    def __init__(self, mode: Any, num_envs: int) -> None:
        self.mode = autoreset_mode(mode)
        self.pending = np.zeros(num_envs, dtype=bool)
        """``NextStep``: the environments whose episode ended on the last step."""
        self._due = False  # pending.any(), kept: a step reads it (numpy's any costs)

    def before_step(self) -> np.ndarray | None:
        """The environments to reset instead of stepping them (``NextStep``), or ``None``.

        Their action is ignored; the step reports their first instant with reward 0
        and both flags false.
        """
        if not self._due:
            return None
        return self.pending.copy()

    def after_step(self, finished: np.ndarray, ended: bool) -> np.ndarray | None:
        """The environments to reset at the end of this step (``SameStep``), or ``None``.

        Args:
            finished: the step's ``terminated | truncated``; in ``NextStep`` mode it
                becomes the set :meth:`before_step` resets next.
            ended: ``finished.any()`` (the caller has it already).
        """
        if self.mode is AutoresetMode.NEXT_STEP:
            if ended or self._due:
                self.pending = np.array(finished, dtype=bool)
                self._due = bool(ended)
            return None
        if ended and self.mode is AutoresetMode.SAME_STEP:
            return finished
        return None

    def cleared(self, mask: np.ndarray | None) -> None:
        """A reset of the environments ``mask`` (``None``: all) happened."""
        if mask is None:
            self.pending[:] = False
        else:
            self.pending[np.asarray(mask, dtype=bool)] = False
        self._due = bool(self.pending.any())


def final_obs(obs: np.ndarray, finished: np.ndarray) -> np.ndarray:
    """Gymnasium's ``final_obs``: an object array, the last observation where finished.

    Args:
        obs: ``(B, ...)`` the observations of the ending step, before any reset.
        finished: ``(B,)`` bool.

    Returns:
        ``(B,)`` object array: a copy of ``obs[b]`` where ``finished[b]``, else ``None``.
    """
    out = np.full(len(finished), None, dtype=object)
    for b in np.flatnonzero(finished):
        out[b] = obs[b].copy()
    return out


def final_info(infos: dict[str, Any], finished: np.ndarray) -> dict[str, Any]:
    """Gymnasium's ``final_info``: the ending step's infos where finished, zero elsewhere.

    Each key of ``infos`` (masks ``_key`` excepted) comes with its ``_key`` mask.
    """
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if not key.startswith("_"):
            out[key] = np.where(finished, value, np.zeros_like(value))
            out["_" + key] = finished.copy()
    return out


def core_final(
    obs: np.ndarray, infos: dict[str, Any], finished: np.ndarray
) -> dict[str, Any]:
    """The batched core's ``final_*`` entries of a same-step autoreset.

    ``final_obs`` is a ``(B, n, obs_dim)`` array holding the ending step's
    observations of the finished environments and zeros elsewhere (the returned
    observations are another array), ``_final`` the finished mask and
    ``final_info`` copies of the step's info arrays and of ``_final`` (the core's step
    infos are the ending instant's, as SB3 reads them), with ``final_obs`` itself:
    copying the largest array of the step as well cost a batch of 8192 teams of ten
    more than the step's kernels.
    """
    out: dict[str, Any] = {"final_obs": obs, "_final": finished}
    arrays = {**infos, "_final": finished}
    final = {k: v.copy() for k, v in arrays.items() if isinstance(v, np.ndarray)}
    out["final_info"] = {**final, "final_obs": obs}
    return out

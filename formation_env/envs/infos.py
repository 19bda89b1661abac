"""The info convention of the shells: flat, numeric, the same keys from ``reset`` on.

Every client of the ecosystem reads infos its own way, and the strictest set the rules:

* TorchRL's ``PettingZooWrapper`` (and BenchMARL through it) builds its specs from the
  infos of the first ``reset`` and turns every value into a tensor: a nested dict, a
  ``None`` or a key that appears later breaks it.
* PettingZoo's ``parallel_seed_test`` compares two runs' infos with ``==``: a NaN
  anywhere fails it (``nan != nan``).
* ``info["episode"]`` belongs to the wrappers (Gymnasium ``RecordEpisodeStatistics``,
  SB3 ``Monitor``), which refuse or overwrite it.

So a single-team shell's info (PettingZoo, AEC, ``gym.make``) is a flat dict of Python
numbers with the same keys at every step, ``reset`` included:

* the instant's metrics (``formation_error`` [m], ``min_distance`` [m], ``collision``, ...);
* ``formation_episode_done``: true on the step that ends the episode;
* ``formation_episode_<metric>`` for every episode metric (``formation_episode_success``,
  ``formation_episode_time_to_formation_s``, ...): the finished episode's values on that
  step, zero (``False``, ``0``, ``0.0``) on every other step.

A time that does not exist is ``inf``, not NaN: ``formation_episode_time_to_formation_s``
of an episode that never reached (and held) the formation is ``+inf``, the infimum of an
empty set of times, which compares equal to itself, so the seed test passes.
:func:`episode_from_info` turns a flat info back into the episode's dict.

The batched core (:func:`formation_env.vector_env`) keeps Gymnasium's vector convention
instead: ``infos["formation_episode"]`` is a dict of ``(num_envs,)`` arrays masked by
``infos["_formation_episode"]``.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from formation_env.metrics import episode_metrics as registered_metrics
from formation_env.metrics import registry_version
from formation_env.schema import ABSENT_FLAT, ABSENT_KEYS

__all__ = [
    "EPISODE_DONE_KEY",
    "EPISODE_PREFIX",
    "episode_info_keys",
    "episode_from_info",
    "episode_metrics",
]

EPISODE_PREFIX = "formation_episode_"
"""Prefix of the flat keys of a finished episode's metrics."""
EPISODE_DONE_KEY = "formation_episode_done"
"""Flat key that is true on the step that ends an episode."""

_NEVER = ABSENT_KEYS
"""Quantities that may not exist: ``ABSENT_FLAT`` (``inf``) then (``schema.EpisodeField``)."""


_CACHE: dict[str, Any] = {"version": None}


def _derived() -> dict[str, Any]:
    """Kinds and zeros of the registry's metrics, rebuilt only when it changed."""
    version = registry_version()
    if _CACHE["version"] != version:
        kinds = {
            m.name: {"bool": bool, "int": int}.get(m.kind, float)
            for m in registered_metrics()
        }
        zeros = {EPISODE_DONE_KEY: False} | {
            EPISODE_PREFIX + key: kind(0) for key, kind in kinds.items()
        }
        _CACHE.update(version=version, kinds=kinds, zeros=zeros)
    return _CACHE


def _kinds() -> dict[str, type]:
    """Episode metric name -> Python type, from the metric registry (in order).

    Register metrics before making envs: a core fixes its metrics when it is made.
    """
    return _derived()["kinds"]


def _kind(key: str) -> type:
    return _kinds().get(key, float)


def episode_info_keys() -> tuple[str, ...]:
    """The flat episode keys of a shell's info, ``formation_episode_done`` first."""
    return (EPISODE_DONE_KEY,) + tuple(EPISODE_PREFIX + key for key in _kinds())


def _zeros() -> dict[str, Any]:
    """The entries of a step that ends no episode (shared: do not modify)."""
    return _derived()["zeros"]


def _flat(episode: dict[str, Any], b: int) -> dict[str, Any]:
    """Environment ``b``'s entries of a finished episode (``(B,)`` arrays)."""
    out: dict[str, Any] = {EPISODE_DONE_KEY: True}
    for key, kind in _kinds().items():
        values = episode.get(key)
        value = kind(0) if values is None else kind(values[b].item())
        if key in _NEVER and value != value:  # NaN: the time does not exist
            value = ABSENT_FLAT
        out[EPISODE_PREFIX + key] = value
    return out


def team_episode(core_infos: dict[str, Any], b: int) -> dict[str, Any]:
    """The flat episode entries of environment ``b`` of the core's infos.

    Args:
        core_infos: infos of :meth:`FormationCore.step` or ``reset``.
        b: environment index.

    Returns:
        ``formation_episode_done`` and the ``formation_episode_<metric>`` values as
        Python numbers (zero while the episode runs). Do not modify: the zeros are
        shared.
    """
    mask = core_infos.get("_formation_episode")
    if mask is None or not mask[b]:
        return _zeros()
    return _flat(core_infos["formation_episode"], b)


def result_episode(result: Any, b: int) -> dict[str, Any]:
    """:func:`team_episode` from a core's :class:`~formation_env.core.StepResult`."""
    if result.finished is None or not result.finished[b]:
        return _zeros()
    return _flat(result.episode, b)


def batched_episode(core_infos: dict[str, Any], num_envs: int) -> dict[str, np.ndarray]:
    """The flat episode entries of every environment, as ``(num_envs,)`` arrays.

    Args:
        core_infos: infos of :meth:`FormationCore.step` or ``reset``.
        num_envs: batch size.

    Returns:
        ``formation_episode_done`` and ``formation_episode_<metric>`` arrays (bool,
        int64 or float64), zero where the episode did not end on this step.
    """
    mask = core_infos.get("_formation_episode")
    done = np.zeros(num_envs, dtype=bool) if mask is None else np.asarray(mask, bool)
    out: dict[str, np.ndarray] = {EPISODE_DONE_KEY: done.copy()}
    episode = core_infos.get("formation_episode", {})
    for key, py_kind in _kinds().items():
        kind = np.dtype(py_kind)
        if key in episode and done.any():
            value = np.asarray(episode[key])
            if key in _NEVER:
                value = np.where(np.isnan(value), ABSENT_FLAT, value)
            value = np.where(done, value, 0).astype(kind)
        else:
            value = np.zeros(num_envs, dtype=kind)
        out[EPISODE_PREFIX + key] = value
    return out


def episode_from_info(info: dict[str, Any]) -> dict[str, Any] | None:
    """The finished episode's metrics from a flat shell info, or ``None`` mid-episode.

    Args:
        info: one robot's info of ``parallel_env().step`` (or the info of a
            ``gym.make`` env's ``step``).

    Returns:
        ``{"success": ..., "time_to_formation_s": ..., ...}`` (the names of the batched
        core's ``infos["formation_episode"]``) on the step that ended the episode,
        else ``None``.

    Example:
        >>> import formation_env
        >>> env = formation_env.parallel_env(scenario="pair", max_cycles=3)
        >>> _ = env.reset(seed=0)
        >>> for _ in range(3):
        ...     *_, infos = env.step({a: [0.0, 0.0] for a in env.agents})
        >>> formation_env.episode_from_info(infos["robot_0"])["length"]
        3
    """
    if not info.get(EPISODE_DONE_KEY, False):
        return None
    n = len(EPISODE_PREFIX)
    return {
        key[n:]: value
        for key, value in info.items()
        if key.startswith(EPISODE_PREFIX) and key != EPISODE_DONE_KEY
    }


def episode_metrics(info: dict[str, Any]) -> dict[str, Any] | None:
    """Deprecated name of :func:`episode_from_info` (same arguments and result).

    ``formation_env.metrics.episode_metrics()`` lists the metric registry; this reader
    of a flat info is now called :func:`episode_from_info`.
    """
    warnings.warn(
        "formation_env.episode_metrics(info) is now formation_env.episode_from_info(info) "
        "(formation_env.metrics.episode_metrics() lists the registered metrics)",
        DeprecationWarning,
        stacklevel=2,
    )
    return episode_from_info(info)

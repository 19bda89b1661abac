"""The k-nearest observation: the other robots as ``K`` padded, masked slots.

With ``observation="k_nearest"`` (and ``k_neighbours=K``) each robot observes only the
``K`` other robots whose front points are nearest its own, so the observation size
does not depend on the team size (one policy for any ``n``; partial observability).
The four per-other-robot fields of the full layout are left out
(``TaskInfo.observe_others = False``) and this module's hook appends:

=================== ======= ==========================================================
name                shape   meaning
=================== ======= ==========================================================
neighbour_positions (K, 2)  ``alpha_j - alpha_i`` of the ``K`` nearest others [m]
neighbour_desired   (K, 2)  ``c_ij`` where ``j`` is a graph neighbour of ``i``, else 0 [m]
neighbour_is_graph  (K,)    1 where ``j`` is a graph neighbour of ``i``, else 0
neighbour_headings  (K, 2)  ``[cos, sin]`` of ``theta_j - theta_i``
neighbour_valid     (K,)    1 for a real robot, 0 for padding (teams with ``n - 1 < K``)
=================== ======= ==========================================================

Slots are sorted by front-point distance, nearest first; padding slots are all zero.
``heading``, ``formation_error`` (still summed over *every* graph neighbour, so the
attraction is the paper's whatever ``K``) and ``min_distance`` are kept.

:func:`from_full` computes the same observation from a full one (the analytic
controllers need the full observation; a learned controller trained on the k-nearest
one converts, so both read the same env). The env's fields are computed from the true
front points, so position and heading noise are refused with this option.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numba import njit

from formation_env.hooks import StepView, TaskHooks, register_config_hooks
from formation_env.observation import ObsLayout

__all__ = [
    "DEFAULT_K",
    "NEIGHBOUR_FIELDS",
    "NeighbourHooks",
    "knn_fields",
    "knn_layout",
    "nearest",
    "from_full",
    "knn_observation",
    "obstacle_fields",
]

DEFAULT_K = 6
"""Neighbour slots when ``observation="k_nearest"`` is given without ``k_neighbours``."""

NEIGHBOUR_FIELDS = (
    "neighbour_positions",
    "neighbour_desired",
    "neighbour_is_graph",
    "neighbour_headings",
    "neighbour_valid",
)


def knn_fields(k: int) -> dict[str, tuple[int, ...]]:
    """The hook's fields ``name -> shape`` for ``k`` slots."""
    return {
        "neighbour_positions": (k, 2),
        "neighbour_desired": (k, 2),
        "neighbour_is_graph": (k,),
        "neighbour_headings": (k, 2),
        "neighbour_valid": (k,),
    }


def obstacle_fields(count: int) -> dict[str, tuple[int, ...]]:
    """The obstacle fields ``name -> shape`` of ``count`` slots (``formation_env.obstacles``)."""
    return {"obstacles": (count, 3), "obstacle_mask": (count,)}


def knn_layout(k: int, n_agents: int = 2, obstacles: int = 0) -> ObsLayout:
    """The k-nearest layout (its slices do not depend on ``n_agents``).

    Args:
        k: neighbour slots.
        n_agents: team size (only for the layout's record).
        obstacles: obstacle slots after the neighbour slots (0: none), as an env with
            obstacles and ``observation="k_nearest"`` lays them out.
    """
    if isinstance(obstacles, bool) or not isinstance(obstacles, (int, np.integer)):
        raise ValueError(f"obstacles must be an integer >= 0, got {obstacles!r}")
    if obstacles < 0:
        raise ValueError(
            f"obstacles must be >= 0 (0: no obstacle slots), got {obstacles!r}"
        )
    fields = knn_fields(k) | (obstacle_fields(obstacles) if obstacles else {})
    return ObsLayout(n_agents, tuple(fields.items()), with_others=False)


def nearest(
    rel: np.ndarray,
    desired: np.ndarray,
    is_graph: np.ndarray,
    headings: np.ndarray,
    k: int,
) -> dict[str, np.ndarray]:
    """Pick the ``k`` nearest of ``m`` other robots, nearest first, padded to ``k``.

    Args:
        rel: ``(..., m, 2)`` ``alpha_j - alpha_i`` [m].
        desired: ``(..., m, 2)`` ``c_ij`` [m] (broadcast against ``rel``).
        is_graph: ``(..., m)`` 1 for graph neighbours (broadcast against ``rel``).
        headings: ``(..., m, 2)`` ``[cos, sin]`` of ``theta_j - theta_i``.
        k: slots.

    Returns:
        The five :data:`NEIGHBOUR_FIELDS` as float64 arrays ``(..., k, ...)``;
        ``neighbour_desired`` is zero where ``j`` is no graph neighbour.
    """
    rel = np.asarray(rel, np.float64)
    lead, m = rel.shape[:-2], rel.shape[-2]
    desired = np.broadcast_to(desired, rel.shape)
    is_graph = np.broadcast_to(is_graph, rel.shape[:-1])
    headings = np.broadcast_to(headings, rel.shape)
    dist = np.einsum("...k,...k->...", rel, rel)
    if m > k:
        # argpartition is O(m) per robot; only the k picked are sorted.
        part = np.argpartition(dist, k - 1, axis=-1)[..., :k]
        order = np.take_along_axis(
            part, np.argsort(np.take_along_axis(dist, part, -1), axis=-1), -1
        )
    else:
        order = np.argsort(dist, axis=-1, kind="stable")
    take = min(k, m)
    graph = np.take_along_axis(is_graph, order, -1).astype(np.float64)
    out = {
        "neighbour_positions": np.take_along_axis(rel, order[..., None], -2),
        "neighbour_desired": np.take_along_axis(desired, order[..., None], -2)
        * graph[..., None],
        "neighbour_is_graph": graph,
        "neighbour_headings": np.take_along_axis(headings, order[..., None], -2),
        "neighbour_valid": np.ones(lead + (take,)),
    }
    if take < k:
        for name, value in out.items():
            pad = [(0, 0)] * value.ndim
            pad[len(lead)] = (0, k - take)
            out[name] = np.pad(value, pad)
    return out


def from_full(
    layout: ObsLayout, observations: np.ndarray, k: int, obstacles: int = 0
) -> np.ndarray:
    """The k-nearest observation computed from full observations.

    Compiled (one pass per robot, :func:`_nearest_rows`); rows where two of the
    ``k + 1`` nearest are equally far (or a distance is NaN) are redone by
    :func:`nearest`, so the result is :func:`nearest`'s to the bit, ties included.

    Args:
        layout: the full layout of the observations (``with_others=True``).
        observations: ``(..., obs_dim)`` full observations.
        k: neighbour slots.
        obstacles: obstacle slots of the result (0: none); copied from the
            observations' own obstacle fields, zero (padding) where the task has none.

    Returns:
        ``(..., knn_layout(k, obstacles=obstacles).size)`` float32 observations.

    Raises:
        ValueError: the layout has no per-other-robot fields, or other obstacle slots.
    """
    if not layout.with_others:
        raise ValueError(
            "from_full needs full observations (observation='full'); these are "
            "k-nearest already"
        )
    obs = np.asarray(observations)
    target, src, dst = _columns(layout, int(k), int(obstacles))
    out = np.empty(obs.shape[:-1] + (target.size,), np.float32)
    if obs.dtype in (np.float32, np.float64) and obs.size:
        flat = np.ascontiguousarray(obs.reshape(-1, obs.shape[-1]))
        rows = out.reshape(len(flat), target.size)
        ties = _nearest_rows(flat, src, layout.n_agents - 1, int(k), dst, rows)
        if ties.any():
            redo = np.flatnonzero(ties)
            rows[redo] = _by_nearest(layout, flat[redo], k, target)
    else:
        out[...] = _by_nearest(layout, obs, k, target)
    _copy_obstacles(layout, obs, target, out, obstacles)
    return out


_FULL_FIELDS = (
    "heading",
    "formation_error",
    "min_distance",
    "relative_positions",
    "desired_relative_positions",
    "neighbour_mask",
    "relative_headings",
)
"""The full layout's fields :func:`_nearest_rows` reads, in its order."""

_KNN_FIELDS = ("heading", "formation_error", "min_distance", *NEIGHBOUR_FIELDS)
"""The k-nearest layout's fields :func:`_nearest_rows` writes, in its order."""


@functools.lru_cache(maxsize=64)
def _columns(
    layout: ObsLayout, k: int, obstacles: int
) -> tuple[ObsLayout, np.ndarray, np.ndarray]:
    """The k-nearest layout and :func:`_nearest_rows`'s column starts, cached.

    Built once per layout: rebuilding them each step cost as much as the kernel.
    """
    target = knn_layout(k, layout.n_agents, obstacles)
    src = np.array([layout.slices[f].start for f in _FULL_FIELDS], np.int64)
    dst = np.array([target.slices[f].start for f in _KNN_FIELDS], np.int64)
    src.flags.writeable = dst.flags.writeable = False
    return target, src, dst


def _by_nearest(
    layout: ObsLayout, obs: np.ndarray, k: int, target: ObsLayout
) -> np.ndarray:
    """:func:`from_full`'s fields by :func:`nearest` (no obstacle slots written)."""
    picked = nearest(
        layout.get(obs, "relative_positions"),
        layout.get(obs, "desired_relative_positions"),
        layout.get(obs, "neighbour_mask"),
        layout.get(obs, "relative_headings"),
        k,
    )
    out = np.zeros(obs.shape[:-1] + (target.size,), np.float32)
    for name in ("heading", "formation_error", "min_distance"):
        out[..., target.slices[name]] = layout.get(obs, name)
    for name, value in picked.items():
        out[..., target.slices[name]] = value.reshape(obs.shape[:-1] + (-1,))
    return out


@njit(cache=True, error_model="numpy")
def _nearest_rows(obs, src, m, k, dst, out):  # pragma: no cover - compiled
    """:func:`nearest` on full observation rows, written into k-nearest rows.

    Args:
        obs: ``(rows, obs_dim)`` full observations (float32 or float64).
        src: first column of each of :data:`_FULL_FIELDS` in ``obs``.
        m: other robots per row (``n - 1``).
        k: neighbour slots.
        dst: first column of each of :data:`_KNN_FIELDS` in ``out``.
        out: ``(rows, size)`` float32 rows; those fields are written.

    Returns:
        ``(rows,)`` bool: rows whose order :func:`nearest` must settle (two of the
        ``k + 1`` nearest equally far, or a NaN distance), where numpy's selection
        and this insertion may order ties differently.
    """
    rows = obs.shape[0]
    ties = np.zeros(rows, np.bool_)
    keep = min(k + 1, m)  # one more than k shows a tie at the k-th slot
    take = min(k, m)
    order = np.empty(max(keep, 1), np.int64)
    best = np.empty(max(keep, 1), np.float64)
    for r in range(rows):
        for c in range(2):
            out[r, dst[0] + c] = obs[r, src[0] + c]
            out[r, dst[1] + c] = obs[r, src[1] + c]
        out[r, dst[2]] = obs[r, src[2]]
        count = 0
        for j in range(m):
            x = np.float64(obs[r, src[3] + 2 * j])
            y = np.float64(obs[r, src[3] + 2 * j + 1])
            dist = x * x + y * y
            if dist != dist:
                ties[r] = True
            if count < keep:
                pos = count
                count += 1
            elif dist < best[keep - 1]:
                pos = keep - 1
            else:
                continue
            while pos > 0 and best[pos - 1] > dist:  # after equals: stable
                best[pos] = best[pos - 1]
                order[pos] = order[pos - 1]
                pos -= 1
            best[pos] = dist
            order[pos] = j
        if m > k:  # numpy's argpartition orders ties its own way
            for s in range(1, keep):
                if best[s] == best[s - 1]:
                    ties[r] = True
        for s in range(take):
            j = order[s]
            graph = np.float64(obs[r, src[5] + j])
            for c in range(2):
                out[r, dst[3] + 2 * s + c] = obs[r, src[3] + 2 * j + c]
                out[r, dst[4] + 2 * s + c] = (
                    np.float64(obs[r, src[4] + 2 * j + c]) * graph
                )
                out[r, dst[6] + 2 * s + c] = obs[r, src[6] + 2 * j + c]
            out[r, dst[5] + s] = graph
            out[r, dst[7] + s] = 1.0
        for s in range(take, k):  # padding slots are all zero
            for c in range(2):
                out[r, dst[3] + 2 * s + c] = 0.0
                out[r, dst[4] + 2 * s + c] = 0.0
                out[r, dst[6] + 2 * s + c] = 0.0
            out[r, dst[5] + s] = 0.0
            out[r, dst[7] + s] = 0.0
    return ties


def _copy_obstacles(
    layout: ObsLayout, obs: np.ndarray, target: ObsLayout, out: np.ndarray, count: int
) -> None:
    """Write ``target``'s obstacle slots: the task's own, or padding (zeros)."""
    if not count:
        return
    have = layout.fields.get("obstacle_mask")
    if have is None:
        for name in obstacle_fields(count):
            out[..., target.slices[name]] = 0.0
        return
    if have != (count,):
        raise ValueError(
            f"the observations hold {have[0]} obstacle slots, the policy reads "
            f"{count}; use a model made for {have[0]} obstacle slots"
        )
    for name in obstacle_fields(count):
        out[..., target.slices[name]] = layout.get(obs, name).reshape(
            obs.shape[:-1] + (-1,)
        )


def knn_observation(
    layout: ObsLayout, observations: np.ndarray, k: int, obstacles: int = 0
) -> np.ndarray:
    """A k-nearest policy's input from an env's observations, full or k-nearest.

    Full observations go through :func:`from_full`; k-nearest ones (an env built with
    ``observation="k_nearest", k_neighbours=k``) are rearranged into
    :func:`knn_layout` with ``obstacles`` slots (copied, or zero padding for a task
    without obstacles; a task's obstacles are dropped when ``obstacles`` is 0).

    Args:
        layout: the observations' layout (the env's ``task.layout``).
        observations: ``(..., obs_dim)``.
        k: neighbour slots the policy reads.
        obstacles: obstacle slots the policy reads (0: none).

    Returns:
        ``(..., knn_layout(k, obstacles=obstacles).size)`` float32.

    Raises:
        ValueError: the observations hold another number of neighbour or obstacle
            slots.
    """
    if layout.with_others:
        return from_full(layout, observations, k, obstacles)
    if layout.fields.get("neighbour_valid") != (k,):
        raise ValueError(
            f"the observations hold {layout.fields.get('neighbour_valid')} neighbour "
            f"slots, the policy reads {k}; build the env with k_neighbours={k}"
        )
    obs = np.asarray(observations)
    target = knn_layout(k, layout.n_agents, obstacles)
    out = np.empty(obs.shape[:-1] + (target.size,), np.float32)
    for name in ("heading", "formation_error", "min_distance", *NEIGHBOUR_FIELDS):
        out[..., target.slices[name]] = layout.get(obs, name).reshape(
            obs.shape[:-1] + (-1,)
        )
    _copy_obstacles(layout, obs, target, out, obstacles)
    return out


class NeighbourHooks(TaskHooks):
    """Fills the k-nearest fields from the true front points and headings.

    Args:
        k: neighbour slots.
    """

    def __init__(self, k: int) -> None:
        self.k = int(k)
        self._constants: tuple | None = None

    def observation_fields(self, task: Any) -> dict[str, tuple[int, ...]]:  # noqa: D102
        return knn_fields(self.k)

    def _formation(self, task: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._constants is None:
            n = task.n_agents
            others = ObsLayout(n).others()
            rows = np.arange(n)[:, None]
            desired = task.formation.desired_relative()[rows, others]
            graph = task.formation.adjacency[rows, others].astype(np.float64)
            self._constants = (others, desired, graph)
        return self._constants

    def observe(self, view: StepView, fields: dict[str, np.ndarray]) -> None:
        """Write the five fields of the environments ``view.active``."""
        others, desired, graph = self._formation(view.task)
        active = np.flatnonzero(view.active)
        front = view.front_points[active]
        rel = front[:, others] - front[:, :, None]
        if view.task.point:
            headings = np.zeros(rel.shape)
            headings[..., 0] = 1.0
        else:
            theta = view.poses[active, :, 2]
            delta = theta[:, others] - theta[:, :, None]
            headings = np.stack((np.cos(delta), np.sin(delta)), -1)
        picked = nearest(rel, desired, graph, headings, self.k)
        for name, value in picked.items():
            fields[name][active] = value


@register_config_hooks
def _config_hooks(config: Any, task: Any) -> TaskHooks | None:
    """The hook of ``observation="k_nearest"`` (``None`` for the full observation)."""
    if getattr(config, "observation", "full") != "k_nearest":
        return None
    k = getattr(config, "k_neighbours", None)
    return NeighbourHooks(DEFAULT_K if k is None else k)

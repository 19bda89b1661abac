"""Running chunks of episodes: the unit of work every backend executes.

A :class:`Chunk` is ``count`` consecutive episodes of one controller on one scenario;
episode ``e`` starts from seed ``seed + e``. :func:`run_chunk` builds the controller
and runs the chunk's episodes on ``vector_env(batch, autoreset=False)``: when an
episode ends, its environment starts the chunk's next pending episode
(:func:`formation_env.rollout.rollout_seeds`), so no environment steps a finished
episode and a record does not depend on the batch size. A controller that does not
declare that its actions for one environment depend on that environment alone
(:func:`formation_env.rollout.refills`; a learned one's round with the batch) runs as
before: consecutive groups of ``batch`` episodes, each on one
``vector_env`` reset with seed ``seed + first of the group``.

It reports through a callback, in this order: one ``("episode", record)`` message per
finished episode (as it finishes), one ``("trace", (row, episode, arrays))`` per
traced episode, and finally ``("done", chunk_id)`` or ``("error", (chunk_id,
message))``. A controller that raises (``SystemExit`` included) ends its chunk with
an error message; it never raises out of :func:`run_chunk`.

The metrics in a record are the env's own (``infos["formation_episode"]``,
docs/environment.md, "Metrics"), copied, never recomputed: one field per metric of
the registry (:func:`formation_env.metrics.episode_metrics`).
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_env._files import json_safe
from formation_env.metrics import episode_metrics

__all__ = [
    "Chunk",
    "run_chunk",
    "Message",
    "TRACE_SAMPLES",
    "episode_record",
    "default_batch_size",
    "FIXED_BATCH_SIZE",
    "ROBOTS_PER_STEP",
    "MAX_DEFAULT_BATCH",
]

Message = tuple[str, Any]
"""A ``(kind, payload)`` pair sent from a chunk to the run's writer."""

TRACE_SAMPLES = 400
"""Samples kept per traced episode (every ``ceil(max_cycles / 400)``-th step)."""


@dataclass(frozen=True)
class Chunk:
    """Consecutive episodes of one controller on one scenario.

    Attributes:
        chunk_id: index of the chunk in the run's plan.
        label: controller label (row name).
        target: installed controller name or ``"module:attr"``.
        params: parameter overrides for the controller factory.
        scenario: scenario name.
        env: extra env keyword arguments.
        seed: base seed of the run.
        first: index of the chunk's first episode.
        count: episodes in the chunk.
        record: episode indices to report (the others were recorded by an earlier,
            interrupted run: a refilled chunk skips them; a fixed-batch one
            simulates its groups whole, so that each batch stays the same, and
            reports only these).
        trace: episode indices whose trajectories to report.
        config_id: the row's settings fingerprint
            (:meth:`~formation_env.bench.config.BenchConfig.row_id`), stored in each
            record.
        batch: environments stepped together (at most the episodes to run);
            ``None`` for ``count``.
    """

    chunk_id: int
    label: str
    target: str
    params: dict
    scenario: str
    env: dict
    seed: int
    first: int
    count: int
    record: frozenset[int] = field(default_factory=frozenset)
    trace: frozenset[int] = field(default_factory=frozenset)
    config_id: str | None = None
    batch: int | None = None

    def __post_init__(self) -> None:
        batch = self.batch
        if batch is not None and (
            isinstance(batch, bool) or not isinstance(batch, int) or batch < 1
        ):
            raise ValueError(
                f"a chunk's batch must be an integer >= 1 (environments stepped "
                f"together) or None (all its episodes at once), got {batch!r}"
            )

    @property
    def row(self) -> tuple[str, str]:
        """``(controller label, scenario)``: the summary row this chunk feeds."""
        return (self.label, self.scenario)


def episode_record(
    chunk: Chunk, b: int, metrics: dict[str, Any], n_agents: int, wall_s: float
) -> dict[str, Any]:
    """One ``episodes.jsonl`` line for episode ``chunk.first + b`` of a chunk.

    Args:
        chunk: the chunk.
        b: the episode's place in the chunk (episode ``chunk.first + b``).
        metrics: the episode's metrics (``formation_env.rollout.Episode.metrics``).
        n_agents: team size.
        wall_s: this episode's share of the chunk's stepping time [s] (timing only).

    Returns:
        ``controller``, ``scenario``, ``episode``, ``seed``, ``n_agents``,
        ``config_id``, one field per registered metric (the env's value; NaN, or a
        metric this env does not compute, as ``None``) and ``wall_s``.
    """
    b = int(b)
    episode = chunk.first + b
    record: dict[str, Any] = {
        "controller": chunk.label,
        "scenario": chunk.scenario,
        "episode": episode,
        "seed": chunk.seed + episode,
        "n_agents": n_agents,
        "config_id": chunk.config_id,
    }
    for metric in episode_metrics():
        value = metrics.get(metric.name)
        record[metric.name] = json_safe(value)
    record["wall_s"] = wall_s
    return record


def _trace_arrays(trajectory: dict[str, np.ndarray], task: Any) -> dict[str, Any]:
    """A rollout's trajectory as a trace file's arrays (float32 states, the goal)."""
    return {
        "time_s": trajectory["time_s"].astype(np.float64),
        "poses": trajectory["poses"].astype(np.float32),
        "front_points": trajectory["front_points"].astype(np.float32),
        "min_distance": trajectory["min_distance"].astype(np.float64),
        "formation_error": trajectory["formation_error"].astype(np.float64),
        "offsets": np.asarray(task.formation.offsets, dtype=np.float64),
        "d": np.float64(task.d),
    }


FIXED_BATCH_SIZE = 16
"""Batch of a controller that :func:`~formation_env.rollout.refills` refuses: the
benchmark's batch before refilling, so that its episodes keep their groups."""

ROBOTS_PER_STEP = 512
"""Robots per batch step that a refilled row aims at: about where the core's
throughput per robot levels off on one thread (measured at N = 3, 10 and 30)."""

MAX_DEFAULT_BATCH = 256
"""Most environments of a batch picked by :func:`default_batch_size`."""


def default_batch_size(n_agents: int, controller: Any) -> int:
    """Environments stepped together for a row, when the user sets no batch size.

    A refilled row's records do not depend on its batch size (each episode depends
    on its seed alone), so the size is chosen for speed: about
    :data:`ROBOTS_PER_STEP` robots per step, at most :data:`MAX_DEFAULT_BATCH`
    environments. A controller that :func:`~formation_env.rollout.refills` refuses
    (a learned one: its actions round with the batch) keeps
    :data:`FIXED_BATCH_SIZE`, the groups its records were made with.

    Args:
        n_agents: the scenario's team size ``N``.
        controller: the row's controller, built (its :func:`refills` answer counts).

    Returns:
        The batch size ``B >= 1`` (the chunk takes at most its episode count).

    Raises:
        ValueError: ``n_agents`` is not an integer >= 1.
    """
    from formation_env.rollout import refills

    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)):
        raise ValueError(f"n_agents must be an integer >= 1, got {n_agents!r}")
    if n_agents < 1:
        raise ValueError(f"n_agents must be an integer >= 1, got {n_agents!r}")
    if not refills(controller):
        return FIXED_BATCH_SIZE
    return max(1, min(MAX_DEFAULT_BATCH, ROBOTS_PER_STEP // int(n_agents)))


_WARMED: set[str] = set()
"""The ``(controller, params, scenario, env)`` keys this process has warmed."""


def _warm_up(chunk: Chunk, env: Any, controller: Any) -> None:
    """A two-step untimed episode of a compiled controller, once a process and row kind.

    The first call of the fused loop (:mod:`formation_env.fused`) and of the
    episode-end kernels loads their machine code from numba's cache: 30-50 ms per
    process, measured on ``triangle``, against about 40 ms for all 64 000 steps of a
    32-episode row. Counted in the first chunk's stepping time, that load would halve
    the row's ``steps_per_s``. The episode runs on a one-environment copy with its
    own controller and ``max_cycles=2``, so the chunk's episodes and records are
    untouched.
    """
    import formation_env
    from formation_env.policy import load_controller
    from formation_env.rollout import _compiled, rollout

    if _compiled(controller, env) is None:
        return  # Python steps: nothing is loaded on first use that a step would not
    key = repr((chunk.target, sorted(chunk.params.items()), chunk.scenario,
                sorted(chunk.env.items())))  # fmt: skip
    if key in _WARMED:
        return
    # Two steps are enough: the truncated episode's end loads the episode kernels.
    short = {**chunk.env, "max_cycles": 2}
    one = formation_env.vector_env(1, autoreset=False, scenario=chunk.scenario, **short)
    rollout(load_controller(chunk.target, one, **chunk.params), one, chunk.seed)
    _WARMED.add(key)


class _EmitFailed(Exception):
    """The receiver of the messages failed: its error, not the controller's."""


def _wanted(chunk: Chunk) -> list[int]:
    """The chunk's episodes that must run: to report, or to trace."""
    span = range(chunk.first, chunk.first + chunk.count)
    return [e for e in span if e in chunk.record or e in chunk.trace]


def _stride(env: Any) -> int:
    return max(1, math.ceil(env.task.max_cycles / TRACE_SAMPLES))


def _reporter(chunk: Chunk, n: int, send: Callable[[Message], None]) -> Callable:
    """``on_episode`` of the rollouts: one record per reported episode."""

    def finished(episode: Any) -> None:
        e = episode.seed - chunk.seed
        if e in chunk.record:
            record = episode_record(
                chunk, e - chunk.first, episode.metrics, n, episode.wall_s
            )
            send(("episode", record))

    return finished


def _run_refilled(
    chunk: Chunk, env: Any, controller: Any, wanted: list[int], send: Callable
) -> None:
    """Every wanted episode on ``env``'s environments, refilled as they end."""
    from formation_env.rollout import rollout_seeds

    traced = [k for k, e in enumerate(wanted) if e in chunk.trace]
    episodes = rollout_seeds(
        controller,
        env,
        [chunk.seed + e for e in wanted],
        trace=traced,
        stride=_stride(env),
        on_episode=_reporter(chunk, env.n_agents, send),
    )
    for k in traced:
        arrays = _trace_arrays(episodes[k].trajectory, env.task)
        send(("trace", (chunk.row, wanted[k], arrays)))


def _run_fixed(
    chunk: Chunk,
    env: Any,
    controller: Any,
    batch: int,
    wanted: list[int],
    send: Callable,
) -> None:
    """Groups of ``batch`` consecutive episodes, each one batch run to its end.

    The old way, for a controller that may keep state across episodes: every
    episode of a group that holds a wanted one runs, so that its batch is the same.
    """
    import formation_env
    from formation_env.policy import load_controller
    from formation_env.rollout import rollout

    end = chunk.first + chunk.count
    for first in range(chunk.first, end, batch):
        group = range(first, min(first + batch, end))
        if not any(e in group for e in wanted):
            continue
        if env is None or env.num_envs != len(group):
            env = formation_env.vector_env(
                len(group), autoreset=False, scenario=chunk.scenario, **chunk.env
            )
            controller = load_controller(chunk.target, env, **chunk.params)
        traced = [e - first for e in group if e in chunk.trace]
        episodes = rollout(
            controller,
            env,
            chunk.seed + first,
            trace=traced,
            stride=_stride(env),
            on_episode=_reporter(chunk, env.n_agents, send),
        )
        for b in traced:
            arrays = _trace_arrays(episodes[b].trajectory, env.task)
            send(("trace", (chunk.row, first + b, arrays)))
        env = controller = None  # a fresh batch and controller per group


def run_chunk(chunk: Chunk, emit: Callable[[Message], None]) -> None:
    """Run one chunk to the end and report through ``emit``.

    Errors of the env or the controller end the chunk with an ``"error"`` message;
    errors of ``emit`` itself (the writer: a full disk, say) propagate.

    Args:
        chunk: the episodes to run.
        emit: receives the messages described in the module docstring.
    """

    def send(message: Message) -> None:
        try:
            emit(message)
        except Exception as error:
            raise _EmitFailed() from error

    # Imported here so that worker processes pay for it once, not the CLI at import.
    import formation_env
    from formation_env.policy import load_controller
    from formation_env.rollout import refills

    try:
        wanted = _wanted(chunk)
        batch = chunk.count if chunk.batch is None else chunk.batch
        env = formation_env.vector_env(
            max(1, min(batch, len(wanted))),  # a chunk with nothing left builds one
            autoreset=False,
            scenario=chunk.scenario,
            **chunk.env,
        )
        controller = load_controller(chunk.target, env, **chunk.params)
        if wanted:
            _warm_up(chunk, env, controller)
        if wanted and refills(controller):
            _run_refilled(chunk, env, controller, wanted, send)
        elif wanted:
            _run_fixed(chunk, env, controller, batch, wanted, send)
    except _EmitFailed as failed:
        raise failed.__cause__ from None
    # SystemExit too: a controller calling sys.exit() fails its chunk, not the worker.
    except (Exception, SystemExit) as error:  # noqa: BLE001 - a failing controller must not sink the run
        frames = traceback.extract_tb(error.__traceback__)
        where = (
            f" (at {frames[-1].filename.rsplit('/', 1)[-1]}:{frames[-1].lineno})"
            if frames
            else ""
        )
        emit(("error", (chunk.chunk_id, f"{type(error).__name__}: {error}{where}")))
        return
    emit(("done", chunk.chunk_id))

"""Running chunks of episodes: the unit of work every backend executes.

A :class:`Chunk` is ``count`` consecutive episodes of one controller on one scenario,
stepped together on one ``vector_env(count, autoreset=False)`` reset with seed
``seed + first``, so episode ``e`` starts from seed ``seed + e``. :func:`run_chunk`
builds the controller, runs the batch to the end and reports through a callback, in
this order: one ``("episode", record)`` message per finished episode (as it
finishes), one ``("trace", (row, episode, arrays))`` per traced episode, and finally
``("done", chunk_id)`` or ``("error", (chunk_id, message))``. A controller that raises
(``SystemExit`` included) ends its chunk with an error message; it never raises out of
:func:`run_chunk`.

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

__all__ = ["Chunk", "run_chunk", "Message", "TRACE_SAMPLES", "episode_record"]

Message = tuple[str, Any]
"""A ``(kind, payload)`` pair sent from a chunk to the run's writer."""

TRACE_SAMPLES = 400
"""Samples kept per traced episode (every ``ceil(max_cycles / 400)``-th step)."""


@dataclass(frozen=True)
class Chunk:
    """Consecutive episodes of one controller on one scenario, run as one batch.

    Attributes:
        chunk_id: index of the chunk in the run's plan.
        label: controller label (row name).
        target: installed controller name or ``"module:attr"``.
        params: parameter overrides for the controller factory.
        scenario: scenario name.
        env: extra env keyword arguments.
        seed: base seed of the run.
        first: index of the chunk's first episode.
        count: episodes in the chunk (the batch size ``B``).
        record: episode indices to report (the others were recorded by an earlier,
            interrupted run: they are re-simulated, so that the batch stays the same,
            but not reported again).
        trace: episode indices whose trajectories to report.
        config_id: the row's settings fingerprint
            (:meth:`~formation_env.bench.config.BenchConfig.row_id`), stored in each
            record.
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

    @property
    def row(self) -> tuple[str, str]:
        """``(controller label, scenario)``: the summary row this chunk feeds."""
        return (self.label, self.scenario)


def episode_record(
    chunk: Chunk, b: int, metrics: dict[str, Any], n_agents: int, wall_s: float
) -> dict[str, Any]:
    """One ``episodes.jsonl`` line for environment ``b`` of a chunk.

    Args:
        chunk: the chunk.
        b: index of the environment in the batch.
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


class _EmitFailed(Exception):
    """The receiver of the messages failed: its error, not the controller's."""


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
    from formation_env.rollout import Episode, rollout

    try:
        env = formation_env.vector_env(
            chunk.count, autoreset=False, scenario=chunk.scenario, **chunk.env
        )
        controller = load_controller(chunk.target, env, **chunk.params)
        trace_envs = sorted(e - chunk.first for e in chunk.trace)
        n = env.n_agents

        def finished(episode: Episode) -> None:
            if chunk.first + episode.env in chunk.record:
                record = episode_record(
                    chunk, episode.env, episode.metrics, n, episode.wall_s
                )
                send(("episode", record))

        episodes = rollout(
            controller,
            env,
            chunk.seed + chunk.first,
            trace=trace_envs,
            stride=max(1, math.ceil(env.task.max_cycles / TRACE_SAMPLES)),
            on_episode=finished,
        )
        for b in trace_envs:
            arrays = _trace_arrays(episodes[b].trajectory, env.task)
            send(("trace", (chunk.row, chunk.first + b, arrays)))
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

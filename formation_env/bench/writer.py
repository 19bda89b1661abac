"""Writing a run as it goes: the chunks' messages to files, progress to stderr.

Every message of every chunk (:data:`formation_env.bench.runner.Message`) reaches
:class:`EpisodeWriter` in the main process, whatever the backend: it appends each
episode to ``episodes.jsonl`` as one synced line, writes each trace whole, logs chunk
errors to ``errors.jsonl`` and moves the progress display on.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from formation_env.bench.layout import ResultsLayout
from formation_env.bench.runner import Chunk, Message
from formation_env.bench.storage import atomic_writer

__all__ = ["EpisodeWriter", "ProgressLines", "progress_bar"]


class EpisodeWriter:
    """Receives every chunk message in the main process and writes the files.

    Args:
        layout: the results folder.
        done: ``(label, scenario, episode)`` already recorded; grows as episodes are
            written (a repeated episode is written once).
        chunks: the run's chunks by ``chunk_id``.
        rows: the rows by ``(label, scenario)`` (:class:`formation_env.bench.plan.Row`):
            a chunk error marks its row failed.
        progress: the progress display (:func:`progress_bar`), or ``None``.
        on_episode: called with each record once it is written.
    """

    def __init__(
        self,
        layout: ResultsLayout,
        done: set,
        chunks: Mapping[int, Chunk],
        rows: Mapping[tuple[str, str], Any],
        progress: Any,
        on_episode: Callable[[dict], None] | None,
    ) -> None:
        self.layout = layout
        self.done = done
        self.chunks = chunks
        self.rows = rows
        self.progress = progress
        self.on_episode = on_episode
        self.recorded = 0
        self.file = open(layout.episodes, "a", encoding="utf-8")  # noqa: SIM115

    def __call__(self, message: Message) -> None:
        """Write one message: an episode, a trace or a chunk's error."""
        kind, payload = message
        if kind == "episode":
            self._episode(payload)
        elif kind == "trace":
            (label, scenario), episode, arrays = payload
            path = self.layout.trace(label, scenario, episode)
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_writer(path, "wb") as handle:
                np.savez(handle, **arrays)
        elif kind == "error":
            self._error(*payload)

    def _episode(self, record: dict[str, Any]) -> None:
        key = (record["controller"], record["scenario"], record["episode"])
        if key in self.done:
            return
        # One write of one whole line: a kill tears at most this last line.
        self.file.write(json.dumps(record, allow_nan=False) + "\n")
        self.file.flush()
        # Synced line by line: a crash or a power cut loses no finished episode.
        os.fsync(self.file.fileno())
        self.done.add(key)
        self.recorded += 1
        if self.progress is not None:
            # Work, not episodes: a crowd30 episode is 200 triangle episodes' robot-steps.
            self.progress.update(self.rows[key[:2]].episode_work)
        if self.on_episode is not None:
            self.on_episode(record)

    def _error(self, chunk_id: int, text: str) -> None:
        chunk = self.chunks[chunk_id]
        row = self.rows[chunk.row]
        row.status, row.error = "failed", row.error or text
        line = {
            "controller": chunk.label,
            "scenario": chunk.scenario,
            "first_episode": chunk.first,
            "episodes": chunk.count,
            "error": text,
        }
        with open(self.layout.errors, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(line) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        if self.progress is not None:
            self.progress.write(f"{chunk.label} on {chunk.scenario} failed: {text}")

    def close(self) -> None:
        """Close ``episodes.jsonl`` (every line is synced already)."""
        self.file.close()


def progress_bar(enabled: bool, total: int) -> Any:
    """A bar over ``total`` robot-steps on a terminal, else a line every few seconds.

    Args:
        enabled: show progress at all.
        total: robot-steps of the episodes still to run.

    Returns:
        A tqdm bar (on a terminal, with tqdm installed), a :class:`ProgressLines`,
        or ``None`` when disabled or there is nothing to run.
    """
    if not (enabled and total):
        return None
    if not sys.stderr.isatty():
        return ProgressLines(total)
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return ProgressLines(total)
    return tqdm(
        total=total, unit="robot-step", unit_scale=True, desc="formation-bench",
        smoothing=0.05,
    )  # fmt: skip


class ProgressLines:
    """Progress as a line on stderr every ``interval`` seconds (logs, CI, pipes).

    Args:
        total: robot-steps of the whole run.
    """

    interval = 10.0
    """Seconds between two lines [s]."""

    def __init__(self, total: int) -> None:
        self.total, self.done = total, 0
        self.started = self.last = time.monotonic()

    def update(self, work: int) -> None:
        """Count ``work`` more robot-steps done; print a line if one is due."""
        self.done += work
        now = time.monotonic()
        if now - self.last >= self.interval or self.done >= self.total:
            self.last = now
            self.write(self._line(now - self.started))

    def _line(self, elapsed: float) -> str:
        share = self.done / self.total
        left = elapsed * (1.0 - share) / share if share > 0 else float("nan")
        return (
            f"formation-bench: {share:6.1%} of {self.total / 1e6:.1f} M robot-steps, "
            f"{_clock(elapsed)} elapsed, about {_clock(left)} left"
        )

    def write(self, text: str) -> None:
        """Print a line on stderr at once."""
        print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Nothing to release (the last line was written at 100 %)."""


def _clock(seconds: float) -> str:
    if seconds != seconds:  # NaN: no rate yet
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"

"""The benchmark run: probe the rows, plan the chunks, run them, write the outputs.

The files of the output folder are listed in :mod:`formation_env.bench.layout`. One
run holds the folder's lock from start to end; ``episodes.jsonl`` grows line by line
(flushed and synced, :mod:`formation_env.bench.writer`), every other file is replaced
whole (temporary file and ``os.replace``), so a run killed at any instant leaves a
folder that ``--resume`` (:mod:`formation_env.bench.resume`) completes to exactly the
result of an uninterrupted run. The rows and chunks are planned by
:mod:`formation_env.bench.plan`.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.bench.aggregate import markdown_table, summary_row
from formation_env.bench.config import BenchConfig
from formation_env.bench.finish import write_outputs
from formation_env.bench.layout import ResultsLayout
from formation_env.bench.plan import Row, plan, probe
from formation_env.bench.resume import judge, open_folder, os_error, prepare
from formation_env.bench.runner import Chunk
from formation_env.bench.storage import (
    atomic_write_json,
    atomic_write_text,
    hold_folder,
    read_episodes,
)
from formation_env.bench.writer import EpisodeWriter, progress_bar

__all__ = ["run_benchmark", "BenchResult"]


@dataclass
class BenchResult:
    """What :func:`run_benchmark` returns.

    Attributes:
        summary: the content of ``summary.json``.
        out: the output folder.
        wall_s: wall time of the run [s].
        episodes_run: episodes recorded by this run (a resumed run skips the rest).
        plots: the figures written.
        records: every episode record of the folder's rows (this run's and a
            resumed run's earlier ones).
    """

    summary: dict[str, Any]
    out: Path
    wall_s: float
    episodes_run: int
    plots: list[Path] = field(default_factory=list)
    records: list[dict] = field(default_factory=list)

    @property
    def all_failed(self) -> bool:
        """Whether no row ran: every one failed or was unavailable."""
        return not any(row["status"] == "ok" for row in self.summary["rows"])


def _execute(
    settings: Mapping[str, Any], chunks: list[Chunk], writer: EpisodeWriter
) -> None:
    """Run the chunks on the chosen backend.

    Locally, chunks always run in worker processes, even with one worker: a
    controller that crashes its process (a segfault, ``os._exit``) costs its row
    only, never the run.
    """
    from formation_env.bench import backends

    workers = settings["workers"]
    if settings["backend"] == "ray":
        backends.run_ray(chunks, writer, settings["address"], workers)
    else:
        backends.run_processes(chunks, writer, workers)


def _run_info(
    settings: Mapping[str, Any], rows: Mapping[tuple[str, str], Row]
) -> dict[str, Any]:
    from formation_env.bench.provenance import machine, provenance

    models = [
        {"controller": label, "scenario": scenario, **model}
        for (label, scenario), row in rows.items()
        for model in row.models
    ]
    return {
        **settings,
        "status": "running",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "finished": None,
        "machine": {**machine(), "numpy": np.__version__},
        "provenance": provenance(models),
    }


def _check_arguments(backend: str, workers: Any, resume: bool, overwrite: bool) -> None:
    from formation_env.bench import backends

    if backend not in backends.BACKENDS:
        raise ValueError(
            f"backend must be one of {list(backends.BACKENDS)}, got {backend!r}"
        )
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if resume and overwrite:
        raise ValueError("pass --resume or --overwrite, not both")


def _warn(text: str) -> None:
    import warnings

    warnings.warn(text, stacklevel=4)


def run_benchmark(
    config: BenchConfig,
    out: str | os.PathLike = "bench-results",
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    plots: bool = True,
    progress: bool = True,
    on_episode: Callable[[dict], None] | None = None,
    command: str | None = None,
    overwrite: bool = False,
    warn: Callable[[str], None] | None = None,
) -> BenchResult:
    """Run a benchmark and write its outputs (see :mod:`formation_env.bench.layout`).

    Args:
        config: what to run.
        out: output folder, created and marked as a results folder (a
            ``.formation-bench`` file) if missing or empty. A non-empty one must
            carry the marker and needs ``resume`` or ``overwrite``; anything else
            is refused before anything in it changes.
        workers: local worker processes; even ``1`` runs the controllers in a
            worker process, so that a crash costs its row only (a calling script
            needs the ``if __name__ == "__main__":`` guard). With Ray, the CPUs of
            a local Ray instance started for the run.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``).
        resume: keep the episodes already in ``out/episodes.jsonl`` and run only the
            missing ones. Every kept record is checked against the recorded
            settings (``config.json``, and each record's seed and ``config_id``,
            which includes the SHA-256 of each model file). A results folder of a
            formation-bench from before folders were marked (``run.json`` and
            ``episodes.jsonl``, no marker) is adopted: checked, then marked.
        plots: write the figures (needs matplotlib).
        progress: show a progress bar (needs tqdm; hidden when stderr is no terminal).
        on_episode: called with each record once it is written.
        command: the command line, logged in ``run.json``.
        overwrite: replace the results of an earlier run in a marked ``out`` (or
            an adopted older one, as for ``resume``): the files of
            :mod:`~formation_env.bench.layout` are removed, nothing else.
        warn: called with a message when ``resume`` repairs ``episodes.jsonl``
            (default: :func:`warnings.warn`).

    Returns:
        The summary and facts about the run.

    Raises:
        ValueError: a bad configuration, an unusable ``out``, a non-empty one
            without the marker (or without ``resume``/``overwrite``), or ``resume``
            into a folder with other settings or model files; the folder is
            unchanged.
        FolderLocked: another run is writing ``out``.
        KeyboardInterrupt: after the episodes finished so far are written.
    """
    _check_arguments(backend, workers, resume, overwrite)
    options = _Options(
        settings={
            "command": command,
            "backend": backend,
            "address": address,
            "workers": workers,
            "resumed": resume,
        },
        resume=resume,
        overwrite=overwrite,
        warn=warn or _warn,
        plots=plots,
        progress=progress,
        on_episode=on_episode,
        started=time.perf_counter(),
    )
    return _run_in_folder(config, ResultsLayout(Path(out)), options)


def _run_in_folder(
    config: BenchConfig, layout: ResultsLayout, options: _Options
) -> BenchResult:
    """Judge, create and lock the folder, then run.

    The folder is judged before anything in it is created, locked or deleted; the
    controllers are probed before the folder is created.
    """
    judge(layout, options.resume, options.overwrite)
    rows = probe(config)
    open_folder(layout, options.resume, options.overwrite)
    try:
        lock = hold_folder(layout)
        lock.__enter__()
    except OSError as error:
        raise os_error(layout.root, error) from error
    try:
        kind = judge(layout, options.resume, options.overwrite)  # under the lock
        return _run_locked(config, layout, options, rows, kind)
    finally:
        lock.__exit__(None, None, None)


@dataclass
class _Options:
    """How :func:`run_benchmark` was asked to run (everything but the config)."""

    settings: dict[str, Any]
    resume: bool
    overwrite: bool
    warn: Callable[[str], None]
    plots: bool
    progress: bool
    on_episode: Callable[[dict], None] | None
    started: float


def _run_locked(
    config: BenchConfig,
    layout: ResultsLayout,
    options: _Options,
    rows: dict[tuple[str, str], Row],
    kind: str,
) -> BenchResult:
    run_info = _run_info(options.settings, rows)
    try:
        records = prepare(
            layout, config, kind, options.resume, options.overwrite, options.warn, rows
        )
        atomic_write_json(layout.run, run_info)
    except OSError as error:
        # Before any episode ran: the folder is not usable (read-only, say).
        raise os_error(layout.root, error) from error
    done = {(r["controller"], r["scenario"], r["episode"]) for r in records}
    chunks = plan(config, rows, done, layout)
    bar = progress_bar(
        options.progress, sum(len(c.record) * rows[c.row].episode_work for c in chunks)
    )
    by_id = {c.chunk_id: c for c in chunks}
    writer = EpisodeWriter(layout, done, by_id, rows, bar, options.on_episode)
    try:
        _execute(options.settings, chunks, writer)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    records = read_episodes(layout.episodes)
    summary = _summarise(config, rows, records)
    atomic_write_json(layout.summary_json, summary)
    atomic_write_text(layout.summary_md, markdown_table(summary["rows"]))
    if options.progress:
        what = "the report and figures" if options.plots else "the report"
        print(f"formation-bench: writing {what}", file=sys.stderr)
    workers = min(options.settings["workers"], os.cpu_count() or 1)
    figures = write_outputs(
        summary, records, layout.root, options.plots, options.warn, workers
    )
    wall = time.perf_counter() - options.started
    run_info.update(
        status="finished",
        episodes_recorded=writer.recorded,
        wall_s=wall,
        cpu_s=_cpu_seconds(),
        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    atomic_write_json(layout.run, run_info)
    kept = [r for r in records if (r["controller"], r["scenario"]) in rows]
    return BenchResult(summary, layout.root, wall, writer.recorded, figures, kept)


def _summarise(config: BenchConfig, rows: dict, records: list[dict]) -> dict[str, Any]:
    by_row: dict[tuple[str, str], list[dict]] = {}
    for record in records:
        key = (record["controller"], record["scenario"])
        if key in rows and record["episode"] < rows[key].episodes:
            by_row.setdefault(key, []).append(record)
    out_rows = []
    for scenario in config.scenarios:
        for spec in config.controllers:
            row = rows[(spec.label, scenario)]
            out_rows.append(
                summary_row(
                    spec.label,
                    scenario,
                    row.n_agents,
                    by_row.get((spec.label, scenario), []),
                    row.status,
                    row.error,
                    row.privileged,
                    row.params,
                )
            )
    return {"rows": out_rows}


def _cpu_seconds() -> float | None:
    """CPU time of this process and its finished workers [s] (user + system).

    Next to the wall time it tells how long the run takes on an idle machine with
    these cores, whatever else was running.
    """
    try:
        import resource
    except ImportError:  # not on Windows
        return None
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total

"""A run's report and figures, written after its episodes on its worker processes.

After the last episode a standard-suite run still has about a minute of work on one
core: the rliable aggregate (``aggregate.json``, its bootstrap intervals and the
performance profile, about 23 s) and 24 figures (about 1 s each to lay out and
render). None of it depends on another part, so with ``workers > 1`` the report and
each figure are tasks of a pool of that many spawned processes (the benchmark's own
workers are done by then): on 2 cores the tail takes about as long as the report
alone. The files are the same bytes as one process writes (each figure is drawn from
the same records and traces; the bootstrap is seeded).

A spawned process starts with the shipped metric and scenario registries: the
parent's own registrations are sent along, as for the episode workers
(:mod:`formation_env.bench.backends`), so a user's metric still gets its panel.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["write_outputs"]

_STATE: dict[str, Any] = {}
"""A pool process's inputs (:func:`_start`) and its figure context, built once."""


def write_outputs(
    summary: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    root: Path,
    plots: bool,
    warn: Callable[[str], None],
    workers: int = 1,
) -> list[Path]:
    """Write the report and, with ``plots``, the figures of a finished run.

    Args:
        summary: the content of ``summary.json``.
        records: the episode records (``episodes.jsonl``).
        root: the results folder.
        plots: write the figures (needs matplotlib; without it ``warn`` says so and
            the report is still written).
        warn: called with a message when figures or the aggregate are skipped.
        workers: processes to write them on (1: this process only).

    Returns:
        The figures written.

    Raises:
        ValueError: ``workers`` is not an integer >= 1.
    """
    from formation_env.bench.report import write_report

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if plots and workers > 1:
        from formation_env.bench.backends import user_registrations

        try:
            from formation_env.bench.plots import prepare_plots

            prepare_plots(root)
            registrations = user_registrations()
        except ImportError as error:
            warn(f"no plots: {type(error).__name__}: {error}")
            plots = False
        except ValueError:  # a registration that cannot be pickled: one process
            pass
        else:
            return _in_pool(summary, records, root, warn, workers, registrations)
    figures: list[Path] = []
    if plots:
        from formation_env.bench.plots import write_plots

        try:
            figures = write_plots(summary, records, root)
        except Exception as error:  # noqa: BLE001 - the results are written already
            warn(f"no plots: {type(error).__name__}: {error}")
    return figures + write_report(summary, records, root, plots, warn)


def _in_pool(
    summary: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    root: Path,
    warn: Callable[[str], None],
    workers: int,
    registrations: tuple[bytes | None, bytes | None],
) -> list[Path]:
    """:func:`write_outputs` with the report and each figure a task of a pool."""
    from concurrent.futures import ProcessPoolExecutor

    from formation_env.bench.backends import single_threaded_children
    from formation_env.bench.plots import figure_specs, remove_stale_pages

    specs = figure_specs(summary, root)
    pool = ProcessPoolExecutor(
        max_workers=min(workers, 1 + len(specs)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start,
        initargs=(dict(summary), list(records), Path(root), *registrations),
    )
    try:
        # The processes start on these submits: one BLAS thread each, as the
        # episode workers (a pool of one process per core would oversubscribe).
        with single_threaded_children():
            report = pool.submit(_report)  # the longest task first
            futures = [pool.submit(_figure, i) for i in range(len(specs))]
        written, failure = [], None
        for (path, _, _), future in zip(specs, futures, strict=True):
            try:
                if future.result():
                    written.append(path)
            except Exception as error:  # noqa: BLE001 - reported as write_plots' is
                failure = failure or error
        profile, messages = report.result()
    except BaseException:
        # Ctrl-C or a broken pool: stop at once, without waiting for queued tasks.
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    if failure is not None:
        warn(f"no plots: {type(failure).__name__}: {failure}")
    else:
        remove_stale_pages(root, written)
    for message in messages:
        warn(message)
    return written + profile


def _start(
    summary: dict[str, Any],
    records: list[dict],
    root: Path,
    metrics: bytes | None,
    scenarios: bytes | None,
) -> None:
    """A pool process's start: the parent's registrations, then the inputs."""
    from formation_env.bench.backends import register_user

    register_user(metrics, scenarios)
    _STATE.clear()
    _STATE.update(summary=summary, records=records, root=root)


def _report() -> tuple[list[Path], list[str]]:
    """Write the report; return its figures and the warnings it gave."""
    from formation_env.bench.report import write_report

    messages: list[str] = []
    state = _STATE
    figures = write_report(
        state["summary"], state["records"], state["root"], True, messages.append
    )
    return figures, messages


def _figure(index: int) -> bool:
    """Draw and write figure ``index`` of ``figure_specs``; False: nothing to draw."""
    from formation_env.bench import plots

    state = _STATE
    if "context" not in state:  # traces are read once per process
        state["context"] = plots.figure_context(
            state["summary"], state["records"], state["root"]
        )
    path, kind, what = plots.figure_specs(state["summary"], state["root"])[index]
    fig = plots.draw_figure(state["context"], kind, what)
    if fig is None:
        return False
    plots.save_figure(fig, path)
    return True

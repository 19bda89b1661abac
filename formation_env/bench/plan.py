"""Planning a benchmark run: which rows run, and the chunks of episodes to run.

A row is one controller on one scenario. :func:`probe` builds each controller once per
scenario in the main process, so that an unavailable or broken controller is settled
(and a learned controller's model files hashed) before any work is planned;
:func:`plan` cuts every runnable row into chunks of ``batch_size`` consecutive
episodes, leaving out the episodes and traces a resumed folder already holds.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation_env._files import json_safe, sha256_file
from formation_env.bench.config import PREFERRED_ORDER, BenchConfig, ControllerSpec
from formation_env.bench.layout import ResultsLayout
from formation_env.bench.runner import Chunk, default_batch_size
from formation_env.policy import (
    EntryPointError,
    available_controllers,
    load_controller,
    resolve,
)
from formation_env.rollout import refills

__all__ = ["Row", "default_controllers", "probe", "plan", "interleave"]

RowKey = tuple[str, str]
"""``(controller label, scenario)``: one row of the summary."""


def default_controllers() -> list[str]:
    """Every installed controller of the standard suite, in table order.

    A factory with ``standard_suite = False`` (navground's behaviours: their cost per
    robot-step would multiply the suite's time) runs only when named.
    """
    names = [
        name
        for name, entry in available_controllers().items()
        if _in_standard_suite(entry)
    ]
    known = [name for name in PREFERRED_ORDER if name in names]
    return known + sorted(set(names) - set(known))


def _in_standard_suite(entry: Any) -> bool:
    try:
        return bool(getattr(entry.load(), "standard_suite", True))
    except Exception:  # noqa: BLE001 - the run reports it as unavailable
        return True


@dataclass
class Row:
    """One controller on one scenario, as probed before the run.

    Attributes:
        spec: the controller.
        scenario: the scenario's name.
        n_agents: team size.
        episodes: episodes of the row.
        status: ``"ok"``, ``"unavailable"`` or ``"failed"``.
        error: why the row does not run (or the first chunk error).
        privileged: whether the controller reads privileged state.
        params: the controller's parameters as JSON values.
        models: the model files it loaded, ``[{"path", "sha256"}]``.
        max_cycles: steps of a full episode.
        batch: environments stepped together for a controller that refills a
            finished slot with the row's next episode; None for fixed groups.
    """

    spec: ControllerSpec
    scenario: str
    n_agents: int
    episodes: int
    status: str = "ok"
    error: str | None = None
    privileged: bool | None = None
    params: dict | None = None
    models: list[dict[str, str]] = field(default_factory=list)
    max_cycles: int = 1
    batch: int | None = None

    @property
    def episode_work(self) -> int:
        """Robot-steps of one full episode: the progress bar's unit of work."""
        return self.n_agents * self.max_cycles


def _env_tasks(config: BenchConfig) -> dict[str, Any]:
    import formation_env
    from formation_env.config import make_config

    tasks = {}
    for scenario in config.scenarios:
        try:
            # The env's own check of its keywords: a TypeError there names an
            # unknown --env key (a TypeError anywhere else is a bug and propagates).
            make_config(scenario=scenario, **config.env)
        except TypeError as error:
            raise ValueError(f"--env on {scenario}: {error}") from None
        try:
            tasks[scenario] = formation_env.vector_env(
                1, scenario=scenario, **config.env
            ).task
        except ValueError as error:
            raise ValueError(f"--env {config.env} on {scenario}: {error}") from None
    return tasks


def _model_files(controller: Any, params: Mapping[str, Any] | None) -> list[Path]:
    """Every model file a learned controller loaded, if it says so.

    A controller names them in ``model_files``; else its model is ``model_path`` or
    ``params["model"]``, and the metadata beside it (``model.json`` for
    ``model.zip``, which a learned controller reads too) counts when it exists.
    """
    declared = getattr(controller, "model_files", None)
    if isinstance(declared, (list, tuple)):
        return [Path(p) for p in declared if Path(p).is_file()]
    for candidate in (
        getattr(controller, "model_path", None),
        (params or {}).get("model"),
    ):
        if isinstance(candidate, (str, os.PathLike)) and Path(candidate).is_file():
            model = Path(candidate)
            metadata = model.with_suffix(".json")
            return [model] + ([metadata] if metadata.is_file() else [])
    return []


def _means_unavailable(error: Exception) -> bool:
    """Whether a factory said "I have nothing for this task" rather than failed.

    A factory signals it with a ``LookupError`` (other than ``KeyError`` and
    ``IndexError``, which are usually bugs) or an exception whose ``unavailable``
    attribute is true: a learned controller with no pretrained model for a scenario.
    """
    if getattr(error, "unavailable", False):
        return True
    return isinstance(error, LookupError) and not isinstance(
        error, (KeyError, IndexError)
    )


def _unavailable(target: str) -> str | None:
    """Why an installed controller cannot be loaded at all, else ``None``.

    Raises:
        ValueError: an unknown name, or a ``module:attr`` that cannot be imported.
    """
    try:
        # Among this module's view of the installed controllers (as the listing).
        resolve(target, load=False, controllers=available_controllers())
    except EntryPointError as error:
        return str(error)
    return None


def _build(
    row: Row, task: Any, hashes: dict[Path, str], refill_batch: int | None
) -> None:
    """Build the row's controller once: status, parameters, model hashes, batch.

    The batch (environments stepped together) is set only for a controller that
    refills (:func:`formation_env.rollout.refills`); the others run fixed groups.
    """
    spec = row.spec
    try:
        controller = load_controller(spec.target, task, **spec.params)
        row.privileged = bool(getattr(controller, "privileged", False))
        row.params = json_safe(getattr(controller, "params", spec.params))
        if refills(controller):
            row.batch = refill_batch or default_batch_size(row.n_agents, controller)
    except Exception as error:  # noqa: BLE001 - recorded in the row
        status = "unavailable" if _means_unavailable(error) else "failed"
        row.status, row.error = status, f"{type(error).__name__}: {error}"
        return
    for path in _model_files(controller, row.params):
        key = path.resolve()
        hashes.setdefault(key, sha256_file(key))
        row.models.append({"path": str(path), "sha256": hashes[key]})


def probe(config: BenchConfig) -> dict[RowKey, Row]:
    """Load every controller once per scenario in this process.

    Unavailable controllers and ones whose construction fails are settled here,
    before any work is planned. A learned controller's model file is hashed here.

    Args:
        config: what to run.

    Returns:
        Every row of the run by ``(label, scenario)``, controllers first.

    Raises:
        ValueError: an unknown controller name or a bad ``--env``.
    """
    rows: dict[RowKey, Row] = {}
    tasks = _env_tasks(config)
    hashes: dict[Path, str] = {}
    for spec in config.controllers:
        unavailable = _unavailable(spec.target)
        for scenario in config.scenarios:
            task = tasks[scenario]
            row = Row(
                spec, scenario, task.n_agents, config.episodes_for(scenario),
                max_cycles=task.max_cycles,
            )  # fmt: skip
            rows[(spec.label, scenario)] = row
            if unavailable:
                row.status, row.error = "unavailable", unavailable
                continue
            _build(row, task, hashes, config.refill_batch_size)
    return rows


def _chunk(
    config: BenchConfig,
    row: Row,
    first: int,
    done: set,
    layout: ResultsLayout,
    chunk_id: int,
) -> Chunk | None:
    """The chunk of ``row`` from episode ``first``, or ``None`` if nothing is left."""
    spec, scenario = row.spec, row.scenario
    count = min(_span(config, row), row.episodes - first)
    episodes = range(first, first + count)
    missing = frozenset(e for e in episodes if (spec.label, scenario, e) not in done)
    traced = frozenset(
        e
        for e in episodes
        if e < config.trace_episodes
        and not layout.trace_complete(layout.trace(spec.label, scenario, e))
    )
    if not missing and not traced:
        return None
    return Chunk(
        chunk_id,
        spec.label,
        spec.target,
        dict(spec.params),
        scenario,
        dict(config.env),
        config.seed,
        first,
        count,
        missing,
        traced,
        config.row_id(spec.label, scenario, [m["sha256"] for m in row.models]),
        row.batch,
    )


def _span(config: BenchConfig, row: Row) -> int:
    """Episodes per chunk: a fixed group, or for a refilled row at least one batch.

    A refilled row's slots start the chunk's next episodes as they finish.
    """
    if row.batch is None:
        return config.batch_size
    return max(config.batch_size, row.batch)


def plan(
    config: BenchConfig, rows: Mapping[RowKey, Row], done: set, layout: ResultsLayout
) -> list[Chunk]:
    """The chunks still to run, heavy and light interleaved.

    Args:
        config: what to run.
        rows: the probed rows (:func:`probe`); only ``"ok"`` ones are planned.
        done: ``(label, scenario, episode)`` of the episodes already recorded.
        layout: the results folder (its complete traces are not traced again).

    Returns:
        The chunks, numbered ``0, 1, ...`` in the order they were cut, then ordered
        by :func:`interleave` on their robot-steps.
    """
    chunks: list[Chunk] = []
    for scenario in config.scenarios:
        for spec in config.controllers:
            row = rows[(spec.label, scenario)]
            if row.status != "ok":
                continue
            for first in range(0, row.episodes, _span(config, row)):
                chunk = _chunk(config, row, first, done, layout, len(chunks))
                if chunk is not None:
                    chunks.append(chunk)
    return interleave(chunks, lambda c: c.count * rows[c.row].n_agents ** 1.5)


def interleave(items: list, weight: Callable[[Any], float]) -> list:
    """Heaviest, lightest, next heaviest, next lightest, ...

    The heavy chunks still start early (no long chunk is left alone at the end), and
    the rate the progress bar sees early is the run's mix, not the heaviest rows'.
    """
    ranked = sorted(items, key=lambda c: -weight(c))
    order = []
    while ranked:
        order.append(ranked.pop(0))
        if ranked:
            order.append(ranked.pop())
    return order

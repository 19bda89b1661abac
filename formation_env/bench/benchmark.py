"""The benchmark run: plan the chunks, run them on a backend, write the outputs.

The files of the output folder are listed in :mod:`formation_env.bench.layout`. One
run holds the folder's lock from start to end; ``episodes.jsonl`` grows line by line
(flushed and synced), every other file is replaced whole (temporary file and
``os.replace``), so a run killed at any instant leaves a folder that ``--resume``
completes to exactly the result of an uninterrupted run.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.bench.aggregate import markdown_table, summary_row
from formation_env.bench.config import (
    PREFERRED_ORDER,
    BenchConfig,
    ControllerSpec,
    settings_id,
)
from formation_env.bench.layout import CONFIG, Layout
from formation_env.bench.report import write_report
from formation_env.bench.runner import Chunk, Message
from formation_env.bench.storage import (
    EpisodeLog,
    FolderLocked,
    atomic_write_json,
    atomic_write_text,
    atomic_writer,
    hold_folder,
    load_episode_log,
    mark_folder,
    read_episodes,
)
from formation_env.policy import available_controllers, load_controller

__all__ = [
    "run_benchmark",
    "default_controllers",
    "read_episodes",
    "trace_path",
    "ControllerUnavailable",
    "FolderLocked",
    "BenchResult",
]


class ControllerUnavailable(Exception):
    """An installed controller cannot be loaded (its package is missing)."""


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


def check_target(target: str) -> None:
    """Check that a controller can be found, without building it.

    The lookup is :func:`formation_env.policy.resolve`, the one the runner builds with.

    Raises:
        ControllerUnavailable: an installed name whose entry point fails to load
            (for example ``ppo`` without the ``agents`` package).
        ValueError: an unknown name, or a ``module:attr`` that cannot be imported.
    """
    from formation_env.policy import EntryPointError, resolve

    try:
        resolve(target, load=False, controllers=available_controllers())
    except EntryPointError as error:
        raise ControllerUnavailable(str(error)) from error


def _json_safe(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if value is None or isinstance(value, (int, str)):
        return value
    return repr(value)


def trace_path(out: Path | str, label: str, scenario: str, episode: int) -> Path:
    """Where the trajectory of one traced episode is stored (see ``Layout.trace``)."""
    return Layout(Path(out)).trace(label, scenario, episode)


@dataclass
class _Row:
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

    @property
    def episode_work(self) -> int:
        """Robot-steps of one full episode: the progress bar's unit of work."""
        return self.n_agents * self.max_cycles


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


class _Writer:
    """Receives every chunk message in the main process and writes the files."""

    def __init__(
        self,
        layout: Layout,
        done: set,
        chunks: dict[int, Chunk],
        rows: dict[tuple[str, str], _Row],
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
        self.file.close()


# ------------------------------------------------------------------ resume checks
def _config_problem(recorded: Any) -> str | None:
    """Why a parsed ``config.json`` is not one the benchmark wrote, or ``None``."""
    if not isinstance(recorded, dict):
        return "not a configuration object"
    controllers = recorded.get("controllers", [])
    if not isinstance(controllers, list):
        return "its controllers are not a list"
    for entry in controllers:
        if not (
            isinstance(entry, dict)
            and isinstance(entry.get("label"), str)
            and isinstance(entry.get("target"), str)
            and isinstance(entry.get("params"), dict)
        ):
            return f"controller entry {str(entry)[:80]} lacks a label, target or params"
    models = recorded.get("models", {})
    if not isinstance(models, dict) or not all(
        isinstance(row, dict) and all(isinstance(v, list) for v in row.values())
        for row in models.values()
    ):
        return "its models are not {label: {scenario: [files]}}"
    return None


def _read_config(layout: Layout) -> dict[str, Any] | None:
    if not layout.config.exists():
        return None
    try:
        recorded = json.loads(layout.config.read_bytes())
        problem = _config_problem(recorded)
    except (OSError, ValueError, RecursionError) as error:
        problem = f"{type(error).__name__}: {error}"
    if problem is not None:
        raise ValueError(
            f"--resume: {layout.config} is unreadable ({problem}); restore it, or "
            f"delete it to have each record checked by its own seed and config_id"
        )
    return recorded


def _check_settings(recorded: dict[str, Any], config: BenchConfig, out: Path) -> None:
    """The recorded run must have the same resume key and controller settings."""
    old_key = {key: recorded.get(key) for key in config.resume_key()}
    if old_key != json.loads(json.dumps(config.resume_key())):
        raise ValueError(
            f"--resume: {out} holds a run with other settings {old_key}, not "
            f"{config.resume_key()}; resume with the same --seed/--env/--batch-size or "
            f"pick another --out"
        )
    old_controllers = {c["label"]: c for c in recorded.get("controllers", [])}
    for spec in config.controllers:
        before = old_controllers.get(spec.label)
        if before is not None and (before["target"], before["params"]) != (
            spec.target,
            json.loads(json.dumps(spec.params)),
        ):
            raise ValueError(
                f"--resume: controller {spec.label!r} was run as {before['target']} "
                f"with {before['params']}, now {spec.target} with {spec.params}; "
                f"give it another label (LABEL=TARGET) or pick another --out"
            )


def _check_models(
    recorded: dict[str, Any] | None, rows: Mapping[tuple[str, str], _Row], out: Path
) -> None:
    """Every model file must be the one the recorded run loaded (same SHA-256).

    Raises:
        ValueError: naming the first file whose hash changed, and the fix.
    """
    models = (recorded or {}).get("models", {})
    for (label, scenario), row in rows.items():
        before = models.get(label, {}).get(scenario)
        if before is None or row.status != "ok" or before == row.models:
            continue
        old = {m.get("path"): m.get("sha256") for m in before if isinstance(m, dict)}
        new = {m["path"]: m["sha256"] for m in row.models}
        changed = [p for p in sorted(set(old) | set(new)) if old.get(p) != new.get(p)]
        path = changed[0] if changed else "?"
        raise ValueError(
            f"--resume: the model file {path} of controller {label!r} on {scenario} "
            f"is not the one its episodes in {out} were run with (sha256 "
            f"{old.get(path)} then, {new.get(path)} now); pass --overwrite to start "
            f"over, give the new model another label (LABEL=TARGET), or pick another "
            f"--out"
        )


def _record_problem(
    record: Mapping[str, Any],
    config: BenchConfig,
    specs: Mapping[str, Mapping[str, Any]],
    has_config: bool,
    models: Mapping[tuple[str, str], list[str]],
) -> str | None:
    """Why a record does not belong to these settings, or ``None`` if it does.

    ``models`` holds the SHA-256 of each model file per ``(label, scenario)``: part of
    the ``config_id``, so a record made with another model file never passes.
    """
    episode, label = record["episode"], record["controller"]
    if record.get("seed") != config.seed + episode:
        return (
            f"has seed {record.get('seed')!r}, but episode {episode} of --seed "
            f"{config.seed} starts from seed {config.seed + episode}"
        )
    spec = specs.get(label)
    if spec is None:
        where = CONFIG if has_config else f"this run ({CONFIG} is missing)"
        return f"belongs to controller {label!r}, which {where} does not list"
    found = record.get("config_id")
    if found is None:
        if has_config:
            return None  # written before records carried their settings
        return "carries no config_id, and config.json is missing to vouch for it"
    row_models = models.get((label, record["scenario"]), [])
    expected = settings_id(config.resume_key(), spec, record["scenario"], row_models)
    if found != expected:
        return (
            f"was made with other settings (config_id {found}, these settings give "
            f"{expected}: another --env, --param, --batch-size or model file)"
        )
    return None


def _model_hashes(
    recorded: dict | None, rows: Mapping[tuple[str, str], _Row]
) -> dict[tuple[str, str], list[str]]:
    """SHA-256 of the model files of each row: this run's, else the recorded run's."""
    hashes: dict[tuple[str, str], list[str]] = {}
    for label, by_scenario in (recorded or {}).get("models", {}).items():
        for scenario, files in by_scenario.items():
            hashes[(label, scenario)] = [
                f["sha256"]
                for f in files
                if isinstance(f, dict) and isinstance(f.get("sha256"), str)
            ]
    for key, row in rows.items():
        if row.status == "ok":
            hashes[key] = [m["sha256"] for m in row.models]
    return hashes


def _check_records(
    log: EpisodeLog,
    config: BenchConfig,
    recorded: dict | None,
    layout: Layout,
    rows: Mapping[tuple[str, str], _Row],
) -> None:
    """Every record must come from these settings, seeds and model files included.

    Raises:
        ValueError: the first record that does not, naming its line; the folder is
            left unchanged.
    """
    specs: dict[str, Mapping[str, Any]] = {}
    for entry in (recorded or {}).get("controllers", []):
        specs[entry["label"]] = entry
    specs.update({spec.label: asdict(spec) for spec in config.controllers})
    models = _model_hashes(recorded, rows)
    for record, line in zip(log.records, log.lines, strict=True):
        problem = _record_problem(record, config, specs, recorded is not None, models)
        if problem is not None:
            raise ValueError(
                f"--resume: {layout.episodes} line {line} ({record['controller']} on "
                f"{record['scenario']}, episode {record['episode']}) {problem}; "
                f"resume with the settings of that run, pass --overwrite to start "
                f"over, or pick another --out"
            )


def _merged_config(
    config: BenchConfig, recorded: dict | None, rows: Mapping[tuple[str, str], _Row]
) -> dict[str, Any]:
    """What ``config.json`` says after this run: every controller with episodes.

    Controllers and scenarios of earlier runs into the folder stay listed, so a
    later ``--resume`` still checks their records; so do the model files of every
    row (``models``: label, scenario, then ``[{"path", "sha256"}]``).
    """
    merged = config.to_json()
    models = {
        label: dict(by_scenario)
        for label, by_scenario in (recorded or {}).get("models", {}).items()
    }
    for (label, scenario), row in rows.items():
        if row.status == "ok" and row.models:
            models.setdefault(label, {})[scenario] = row.models
    merged["models"] = models
    if not recorded:
        return merged
    labels = {spec.label for spec in config.controllers}
    merged["controllers"] += [
        c
        for c in recorded.get("controllers", [])
        if isinstance(c, dict) and c.get("label") not in labels
    ]
    merged["scenarios"] += [
        s for s in recorded.get("scenarios", []) if s not in merged["scenarios"]
    ]
    old = recorded.get("episodes")
    if isinstance(old, int) and not isinstance(old, bool):
        merged["episodes"] = max(merged["episodes"], old)
    return merged


# ------------------------------------------------------------------ planning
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


def _probe(config: BenchConfig) -> dict[tuple[str, str], _Row]:
    """Load every controller once per scenario in this process.

    Unavailable controllers and ones whose construction fails are settled here,
    before any work is planned. A learned controller's model file is hashed here.
    """
    rows: dict[tuple[str, str], _Row] = {}
    tasks = _env_tasks(config)
    hashes: dict[Path, str] = {}
    for spec in config.controllers:
        unavailable = None
        try:
            check_target(spec.target)
        except ControllerUnavailable as error:
            unavailable = str(error)
        for scenario in config.scenarios:
            task = tasks[scenario]
            row = _Row(
                spec, scenario, task.n_agents, config.episodes_for(scenario),
                max_cycles=task.max_cycles,
            )  # fmt: skip
            rows[(spec.label, scenario)] = row
            if unavailable:
                row.status, row.error = "unavailable", unavailable
                continue
            try:
                controller = load_controller(spec.target, task, **spec.params)
                row.privileged = bool(getattr(controller, "privileged", False))
                row.params = _json_safe(getattr(controller, "params", spec.params))
            except Exception as error:  # noqa: BLE001 - recorded in the row
                status = "unavailable" if _means_unavailable(error) else "failed"
                row.status, row.error = status, f"{type(error).__name__}: {error}"
                continue
            for path in _model_files(controller, row.params):
                from formation_env.bench.provenance import sha256_file

                key = path.resolve()
                hashes.setdefault(key, sha256_file(key))
                row.models.append({"path": str(path), "sha256": hashes[key]})
    return rows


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


def _plan(config: BenchConfig, rows: dict, done: set, layout: Layout) -> list[Chunk]:
    chunks: list[Chunk] = []
    for scenario in config.scenarios:
        for spec in config.controllers:
            row = rows[(spec.label, scenario)]
            if row.status != "ok":
                continue
            for first in range(0, row.episodes, config.batch_size):
                count = min(config.batch_size, row.episodes - first)
                episodes = range(first, first + count)
                missing = frozenset(
                    e for e in episodes if (spec.label, scenario, e) not in done
                )
                traced = frozenset(
                    e
                    for e in episodes
                    if e < config.trace_episodes
                    and not layout.trace_complete(layout.trace(spec.label, scenario, e))
                )
                if not missing and not traced:
                    continue
                chunks.append(
                    Chunk(
                        len(chunks),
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
                        config.row_id(
                            spec.label, scenario, [m["sha256"] for m in row.models]
                        ),
                    )
                )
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


# ------------------------------------------------------------------ the run
def _os_error(root: Path, error: OSError) -> ValueError:
    where = error.filename or root
    return ValueError(
        f"cannot write the results to {root}: {error.strerror or error} ({where}); "
        f"pick a writable folder with --out"
    )


def _listing(layout: Layout) -> str:
    entries = layout.foreign_entries()
    names = ", ".join(p.name for p in entries[:3])
    return names + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")


def _judge(layout: Layout, resume: bool, overwrite: bool) -> str:
    """Decide whether this run may use the folder, changing nothing in it.

    Returns:
        :meth:`Layout.kind`: ``"missing"``, ``"empty"``, ``"marked"`` or (with
        ``resume`` or ``overwrite``) ``"legacy"``, a results folder of a
        formation-bench from before folders were marked, which this run adopts.

    Raises:
        ValueError: any other folder, naming it and the fix.
    """
    root, kind = layout.root, layout.kind()
    if kind == "file":
        raise ValueError(
            f"--out {root} is a file, not a folder; pick a folder (it is created "
            f"if missing)"
        )
    if kind == "bad_marker":
        raise ValueError(
            f"--out {root}: its marker {layout.marker} {layout.marker_problem()}; "
            f"nothing in the folder was changed; choose an empty or new --out"
        )
    if kind in ("missing", "empty"):
        return kind
    if kind in ("marked", "legacy") and (resume or overwrite):
        return kind
    if kind in ("marked", "legacy"):
        older = " by an older formation-bench, unmarked" if kind == "legacy" else ""
        raise ValueError(
            f"--out {root} is not empty ({_listing(layout)}): it holds a "
            f"formation-bench run{older}; pass --resume to continue it, --overwrite "
            f"to replace its results (only the benchmark's own files; yours stay), "
            f"or pick another --out"
        )
    flag = "--resume continues" if resume else "--overwrite replaces"
    flag = flag if (resume or overwrite) else "--resume and --overwrite act on"
    raise ValueError(
        f"--out {root} is not empty ({_listing(layout)}) and is not a formation-bench "
        f"results folder (it has no {layout.marker.name} marker); {flag} only a "
        f"folder that formation-bench created, and nothing in this one was changed; "
        f"choose an empty or new --out"
    )


def _open_folder(layout: Layout, resume: bool, overwrite: bool) -> None:
    """Create ``--out`` if missing and mark it (or a folder found empty) as ours."""
    root = layout.root
    try:
        root.mkdir(parents=True, exist_ok=True)
        # Judged again: another run may have filled the folder since the first look.
        if _judge(layout, resume, overwrite) == "empty":
            mark_folder(layout)
    except OSError as error:
        raise _os_error(root, error) from None


def _clear(paths: list[Path]) -> None:
    for path in paths:
        path.unlink(missing_ok=True)


def _prepare(
    layout: Layout,
    config: BenchConfig,
    kind: str,
    options: _Options,
    rows: Mapping[tuple[str, str], _Row],
) -> list[dict[str, Any]]:
    """Check the folder against this run, write ``config.json``; the kept records.

    ``kind`` is the folder's verdict (:func:`_judge`, taken under the lock). Nothing
    in the folder changes unless every check passed; then only files of the layout
    do.
    """
    recorded = None
    records: list[dict[str, Any]] = []
    if options.resume and kind in ("marked", "legacy"):
        recorded = _read_config(layout)
        if recorded is not None:
            _check_settings(recorded, config, layout.root)
            _check_models(recorded, rows, layout.root)
        log = load_episode_log(layout.episodes)
        _check_records(log, config, recorded, layout, rows)
        # Every check passed: from here on the folder is this run's. Temporaries
        # are left by a run killed while it wrote; this run holds the lock.
        _clear(layout.temporaries())
        records = read_episodes(layout.episodes, repair=True, warn=options.warn)
        if kind == "legacy":
            atomic_write_text(layout.marker, layout.marker_text())
    elif options.overwrite and kind in ("marked", "legacy"):
        # Replaces the files of an earlier run (only those), so that no figure or
        # trace of a controller or scenario left out this time survives.
        _clear(layout.temporaries() + layout.result_files())
        if kind == "legacy":
            atomic_write_text(layout.marker, layout.marker_text())
    atomic_write_json(layout.config, _merged_config(config, recorded, rows))
    return records


def _execute(settings: Mapping[str, Any], chunks: list[Chunk], writer: _Writer) -> None:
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


def _progress_bar(enabled: bool, total: int) -> Any:
    """A bar over ``total`` robot-steps on a terminal, else a line every few seconds."""
    if not (enabled and total):
        return None
    import sys

    if not sys.stderr.isatty():
        return _ProgressLines(total)
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return _ProgressLines(total)
    return tqdm(
        total=total, unit="robot-step", unit_scale=True, desc="formation-bench",
        smoothing=0.05,
    )  # fmt: skip


class _ProgressLines:
    """Progress as a line on stderr every ``interval`` seconds (logs, CI, pipes)."""

    interval = 10.0

    def __init__(self, total: int) -> None:
        self.total, self.done = total, 0
        self.started = self.last = time.monotonic()

    def update(self, work: int) -> None:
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
        import sys

        print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Nothing to release (the last line was written at 100 %)."""


def _clock(seconds: float) -> str:
    if seconds != seconds:  # NaN: no rate yet
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def _run_info(
    settings: Mapping[str, Any], rows: Mapping[tuple[str, str], _Row]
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
    return _run_in_folder(config, Layout(Path(out)), options)


def _run_in_folder(
    config: BenchConfig, layout: Layout, options: _Options
) -> BenchResult:
    """Judge, create and lock the folder, then run.

    The folder is judged before anything in it is created, locked or deleted; the
    controllers are probed before the folder is created.
    """
    _judge(layout, options.resume, options.overwrite)
    rows = _probe(config)
    _open_folder(layout, options.resume, options.overwrite)
    try:
        lock = hold_folder(layout)
        lock.__enter__()
    except OSError as error:
        raise _os_error(layout.root, error) from error
    try:
        kind = _judge(layout, options.resume, options.overwrite)  # under the lock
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
    layout: Layout,
    options: _Options,
    rows: dict[tuple[str, str], _Row],
    kind: str,
) -> BenchResult:
    run_info = _run_info(options.settings, rows)
    try:
        records = _prepare(layout, config, kind, options, rows)
        atomic_write_json(layout.run, run_info)
    except OSError as error:
        # Before any episode ran: the folder is not usable (read-only, say).
        raise _os_error(layout.root, error) from error
    done = {(r["controller"], r["scenario"], r["episode"]) for r in records}
    chunks = _plan(config, rows, done, layout)
    bar = _progress_bar(
        options.progress, sum(len(c.record) * rows[c.row].episode_work for c in chunks)
    )
    by_id = {c.chunk_id: c for c in chunks}
    writer = _Writer(layout, done, by_id, rows, bar, options.on_episode)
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
    figures: list[Path] = []
    if options.plots:
        from formation_env.bench.plots import write_plots

        try:
            figures = write_plots(summary, records, layout.root)
        except Exception as error:  # noqa: BLE001 - the results are written already
            options.warn(f"no plots: {type(error).__name__}: {error}")
    figures += write_report(summary, records, layout.root, options.plots, options.warn)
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

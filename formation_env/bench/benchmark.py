"""The benchmark run: plan the chunks, run them on a backend, write the outputs.

Files in the output folder:

=================== ==========================================================
``episodes.jsonl``  one line per finished episode, appended (flushed and synced)
                    the moment it finishes: ``controller``, ``scenario``,
                    ``episode``, ``seed``, ``n_agents``, the env's episode metrics,
                    ``wall_s`` (timing)
``summary.json``    ``{"rows": [...]}``, one row per controller and scenario
``summary.md``      the table, units in the headers
``config.json``     the configuration (``--resume`` checks it)
``run.json``        how this run went: command, machine, backend, wall time
``errors.jsonl``    chunks whose controller raised (the run goes on)
``traces/``         trajectories of the first episodes of each row (for plots)
``plots/``          the figures (see :mod:`formation_env.bench.plots`)
=================== ==========================================================
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.bench.aggregate import markdown_table, summary_row
from formation_env.bench.config import PREFERRED_ORDER, BenchConfig, ControllerSpec
from formation_env.bench.runner import Chunk, Message
from formation_env.policy import available_controllers, load_controller

__all__ = [
    "run_benchmark",
    "default_controllers",
    "read_episodes",
    "ControllerUnavailable",
    "BenchResult",
]

EPISODES_FILE = "episodes.jsonl"


class ControllerUnavailable(Exception):
    """An installed controller cannot be loaded (its package is missing)."""


def default_controllers() -> list[str]:
    """Every installed controller name, in table order."""
    names = list(available_controllers())
    known = [name for name in PREFERRED_ORDER if name in names]
    return known + sorted(set(names) - set(known))


def check_target(target: str) -> None:
    """Check that a controller can be found, without building it.

    Raises:
        ControllerUnavailable: an installed name whose entry point fails to load
            (for example ``ppo`` without the ``agents`` package).
        ValueError: an unknown name, or a ``module:attr`` that cannot be imported.
    """
    installed = available_controllers()
    if target in installed:
        try:
            installed[target].load()
        except Exception as error:  # noqa: BLE001 - any load failure means "not available"
            raise ControllerUnavailable(
                f"entry point {installed[target].value!r} failed to load "
                f"({type(error).__name__}: {error})"
            ) from error
        return
    module_name, colon, attr = target.partition(":")
    if not colon:
        import difflib

        close = difflib.get_close_matches(target, installed, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"unknown controller {target!r}.{hint} Installed: {sorted(installed)}; "
            f"or give 'module:Class' for your own"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(
            f"cannot import {module_name!r} for controller {target!r}: {error}"
        ) from error
    if not hasattr(module, attr):
        raise ValueError(
            f"module {module_name!r} has no attribute {attr!r} (controller {target!r})"
        )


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


def _safe_name(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)


def trace_path(out: Path, label: str, scenario: str, episode: int) -> Path:
    """Where the trajectory of one traced episode is stored."""
    return out / "traces" / f"{_safe_name(label)}__{scenario}__{episode:04d}.npz"


def read_episodes(path: Path | str, repair: bool = False) -> list[dict[str, Any]]:
    """Read ``episodes.jsonl``; a torn last line (an interrupted write) is dropped.

    Args:
        path: the file.
        repair: also cut the torn line off the file, so appends stay line-aligned.

    Returns:
        The records, first occurrence of each ``(controller, scenario, episode)``.
    """
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    records, seen, good_end, offset = [], set(), 0, 0
    for line in data.splitlines(keepends=True):
        offset += len(line)
        if not line.endswith(b"\n"):
            break
        try:
            record = json.loads(line)
            key = (record["controller"], record["scenario"], record["episode"])
        except (ValueError, KeyError, TypeError):
            break
        good_end = offset
        if key not in seen:
            seen.add(key)
            records.append(record)
    if repair and good_end < len(data):
        with open(path, "r+b") as handle:
            handle.truncate(good_end)
    return records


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


@dataclass
class BenchResult:
    """What :func:`run_benchmark` returns.

    Attributes:
        summary: the content of ``summary.json``.
        out: the output folder.
        wall_s: wall time of the run [s].
        episodes_run: episodes recorded by this run (a resumed run skips the rest).
        plots: the figures written.
    """

    summary: dict[str, Any]
    out: Path
    wall_s: float
    episodes_run: int
    plots: list[Path] = field(default_factory=list)


class _Writer:
    """Receives every chunk message in the main process and writes the files."""

    def __init__(
        self,
        out: Path,
        done: set,
        chunks: dict[int, Chunk],
        rows: dict[tuple[str, str], _Row],
        progress: Any,
        on_episode: Callable[[dict], None] | None,
    ) -> None:
        self.out = out
        self.done = done
        self.chunks = chunks
        self.rows = rows
        self.progress = progress
        self.on_episode = on_episode
        self.recorded = 0
        self.file = open(out / EPISODES_FILE, "a", encoding="utf-8")  # noqa: SIM115

    def __call__(self, message: Message) -> None:
        kind, payload = message
        if kind == "episode":
            key = (payload["controller"], payload["scenario"], payload["episode"])
            if key in self.done:
                return
            self.file.write(json.dumps(payload) + "\n")
            self.file.flush()
            # Synced line by line: a crash or a power cut loses no finished episode.
            os.fsync(self.file.fileno())
            self.done.add(key)
            self.recorded += 1
            if self.progress is not None:
                self.progress.update(1)
            if self.on_episode is not None:
                self.on_episode(payload)
        elif kind == "trace":
            (label, scenario), episode, arrays = payload
            path = trace_path(self.out, label, scenario, episode)
            path.parent.mkdir(parents=True, exist_ok=True)
            partial = path.with_name(path.name + ".part")
            with open(partial, "wb") as handle:
                np.savez(handle, **arrays)
            os.replace(partial, path)
        elif kind == "error":
            chunk_id, text = payload
            chunk = self.chunks[chunk_id]
            row = self.rows[chunk.row]
            row.status, row.error = "failed", row.error or text
            with open(self.out / "errors.jsonl", "a", encoding="utf-8") as handle:
                line = {
                    "controller": chunk.label,
                    "scenario": chunk.scenario,
                    "first_episode": chunk.first,
                    "episodes": chunk.count,
                    "error": text,
                }
                handle.write(json.dumps(line) + "\n")
            if self.progress is not None:
                self.progress.write(f"{chunk.label} on {chunk.scenario} failed: {text}")

    def close(self) -> None:
        self.file.close()


def _check_resume(out: Path, config: BenchConfig) -> None:
    path = out / "config.json"
    if not path.exists():
        return
    old = json.loads(path.read_text(encoding="utf-8"))
    old_key = {key: old.get(key) for key in config.resume_key()}
    if old_key != json.loads(json.dumps(config.resume_key())):
        raise ValueError(
            f"--resume: {out} holds a run with other settings {old_key}, not "
            f"{config.resume_key()}; resume with the same --seed/--env/--batch-size or "
            f"pick another --out"
        )
    old_controllers = {c["label"]: c for c in old.get("controllers", [])}
    for spec in config.controllers:
        before = old_controllers.get(spec.label)
        if before is not None and (before["target"], before["params"]) != (
            spec.target,
            json.loads(json.dumps(spec.params)),
        ):
            raise ValueError(
                f"--resume: controller {spec.label!r} was run as {before['target']} "
                f"with {before['params']}, now {spec.target} with {spec.params}; give "
                f"it another label (LABEL=TARGET) or pick another --out"
            )


def _probe(config: BenchConfig) -> dict[tuple[str, str], _Row]:
    """Load every controller once per scenario in this process.

    Unavailable controllers and ones whose construction fails are settled here,
    before any work is planned.
    """
    import formation_env

    rows: dict[tuple[str, str], _Row] = {}
    tasks = {
        s: formation_env.vector_env(1, scenario=s, **config.env).task
        for s in config.scenarios
    }
    for spec in config.controllers:
        unavailable = None
        try:
            check_target(spec.target)
        except ControllerUnavailable as error:
            unavailable = str(error)
        for scenario in config.scenarios:
            task = tasks[scenario]
            row = _Row(spec, scenario, task.n_agents, config.episodes_for(scenario))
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


def _plan(config: BenchConfig, rows: dict, done: set, out: Path) -> list[Chunk]:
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
                    and not trace_path(out, spec.label, scenario, e).exists()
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
                    )
                )
    # Longest work first keeps the workers busy until the end.
    order = sorted(chunks, key=lambda c: -c.count * rows[c.row].n_agents ** 1.5)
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


def _machine() -> dict[str, Any]:
    from formation_env.bench.config import default_workers

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": default_workers(),
        "system": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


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
) -> BenchResult:
    """Run a benchmark and write its outputs (see the module docstring).

    Args:
        config: what to run.
        out: output folder (created).
        workers: local worker processes (``1`` runs in this process); with Ray, the
            CPUs of a local Ray instance started for the run.
        backend: ``"local"`` or ``"ray"``.
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``).
        resume: keep the episodes already in ``out/episodes.jsonl`` and run only the
            missing ones; without it an existing file is replaced.
        plots: write the figures (needs matplotlib).
        progress: show a progress bar (needs tqdm; hidden when stderr is no terminal).
        on_episode: called with each record once it is written.
        command: the command line, logged in ``run.json``.

    Returns:
        The summary and facts about the run.

    Raises:
        ValueError: a bad configuration, or ``resume`` into an incompatible folder.
        KeyboardInterrupt: after the episodes finished so far are written.
    """
    from formation_env.bench import backends

    if backend not in backends.BACKENDS:
        raise ValueError(
            f"backend must be one of {list(backends.BACKENDS)}, got {backend!r}"
        )
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    started = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    episodes_path = out / EPISODES_FILE
    if resume:
        _check_resume(out, config)
        records = read_episodes(episodes_path, repair=True)
    else:
        records = []
        for stale in (episodes_path, out / "errors.jsonl"):
            stale.unlink(missing_ok=True)
        # A fresh run replaces the files of an earlier one, so that no figure or
        # trace of a controller or scenario left out this time survives.
        stale_files = [
            *(out / "traces").glob("*.npz"),
            *(out / "plots").glob("*.png"),
            *(out / "plots" / "trajectories").glob("*.png"),
        ]
        for stale in stale_files:
            stale.unlink()
    (out / "config.json").write_text(
        json.dumps(config.to_json(), indent=2) + "\n", encoding="utf-8"
    )
    done = {(r["controller"], r["scenario"], r["episode"]) for r in records}

    rows = _probe(config)
    chunks = _plan(config, rows, done, out)
    todo = sum(len(c.record) for c in chunks)
    bar = None
    if progress and todo:
        try:
            from tqdm.auto import tqdm

            bar = tqdm(total=todo, unit="episode", desc="formation-bench", disable=None)
        except ImportError:
            bar = None
    writer = _Writer(out, done, {c.chunk_id: c for c in chunks}, rows, bar, on_episode)
    try:
        if backend == "ray":
            backends.run_ray(chunks, writer, address, workers)
        elif workers == 1:
            backends.run_serial(chunks, writer)
        else:
            backends.run_processes(chunks, writer, workers)
    finally:
        writer.close()
        if bar is not None:
            bar.close()

    summary = _summarise(config, rows, read_episodes(episodes_path))
    (out / "summary.json").write_text(
        json.dumps(summary, indent=2) + "\n", encoding="utf-8"
    )
    (out / "summary.md").write_text(markdown_table(summary["rows"]), encoding="utf-8")
    figures: list[Path] = []
    if plots:
        from formation_env.bench.plots import write_plots

        figures = write_plots(summary, read_episodes(episodes_path), out)
    wall = time.perf_counter() - started
    run_info = {
        "command": command,
        "backend": backend,
        "workers": workers,
        "resumed": resume,
        "episodes_recorded": writer.recorded,
        "wall_s": wall,
        "cpu_s": _cpu_seconds(),
        "machine": _machine(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    (out / "run.json").write_text(
        json.dumps(run_info, indent=2) + "\n", encoding="utf-8"
    )
    return BenchResult(summary, out, wall, writer.recorded, figures)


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

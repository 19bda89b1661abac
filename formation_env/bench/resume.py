"""Resuming or replacing an earlier run: the folder's verdict and every check.

A results folder is judged before anything in it is created, locked or deleted
(:func:`judge`); ``--resume`` keeps an earlier run's episodes only when its
``config.json`` (:func:`read_config`), its model files (:func:`check_models`) and
every record (:func:`check_records`: seed and ``config_id``) match this run, and
``--overwrite`` removes only the files of the layout. :func:`prepare` does both,
changing nothing unless every check passed.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from formation_env.bench.config import BenchConfig, settings_id
from formation_env.bench.layout import CONFIG, ResultsLayout
from formation_env.bench.plan import Row
from formation_env.bench.storage import (
    EpisodeLog,
    atomic_write_json,
    atomic_write_text,
    load_episode_log,
    mark_folder,
    read_episodes,
)

__all__ = [
    "judge",
    "open_folder",
    "prepare",
    "read_config",
    "check_settings",
    "check_models",
    "check_records",
    "merged_config",
    "os_error",
]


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


def read_config(layout: ResultsLayout) -> dict[str, Any] | None:
    """The folder's ``config.json``, or ``None`` when it has none.

    Raises:
        ValueError: it is unreadable or not one the benchmark wrote, naming the fix.
    """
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


def check_settings(recorded: dict[str, Any], config: BenchConfig, out: Path) -> None:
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


def check_models(
    recorded: dict[str, Any] | None, rows: Mapping[tuple[str, str], Row], out: Path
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
    recorded: dict | None, rows: Mapping[tuple[str, str], Row]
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


def check_records(
    log: EpisodeLog,
    config: BenchConfig,
    recorded: dict | None,
    layout: ResultsLayout,
    rows: Mapping[tuple[str, str], Row],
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


def merged_config(
    config: BenchConfig, recorded: dict | None, rows: Mapping[tuple[str, str], Row]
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


def os_error(root: Path, error: OSError) -> ValueError:
    """An ``OSError`` on the results folder as the error that names the fix."""
    where = error.filename or root
    return ValueError(
        f"cannot write the results to {root}: {error.strerror or error} ({where}); "
        f"pick a writable folder with --out"
    )


def _listing(layout: ResultsLayout) -> str:
    entries = layout.foreign_entries()
    names = ", ".join(p.name for p in entries[:3])
    return names + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")


def judge(layout: ResultsLayout, resume: bool, overwrite: bool) -> str:
    """Decide whether this run may use the folder, changing nothing in it.

    Returns:
        :meth:`ResultsLayout.kind`: ``"missing"``, ``"empty"``, ``"marked"`` or (with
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


def open_folder(layout: ResultsLayout, resume: bool, overwrite: bool) -> None:
    """Create ``--out`` if missing and mark it (or a folder found empty) as ours."""
    root = layout.root
    try:
        root.mkdir(parents=True, exist_ok=True)
        # Judged again: another run may have filled the folder since the first look.
        if judge(layout, resume, overwrite) == "empty":
            mark_folder(layout)
    except OSError as error:
        raise os_error(root, error) from None


def _clear(paths: list[Path]) -> None:
    for path in paths:
        path.unlink(missing_ok=True)


def prepare(
    layout: ResultsLayout,
    config: BenchConfig,
    kind: str,
    resume: bool,
    overwrite: bool,
    warn: Callable[[str], None],
    rows: Mapping[tuple[str, str], Row],
) -> list[dict[str, Any]]:
    """Check the folder against this run, write ``config.json``; the kept records.

    ``kind`` is the folder's verdict (:func:`judge`, taken under the lock). Nothing
    in the folder changes unless every check passed; then only files of the layout
    do.
    """
    recorded = None
    records: list[dict[str, Any]] = []
    if resume and kind in ("marked", "legacy"):
        recorded = read_config(layout)
        if recorded is not None:
            check_settings(recorded, config, layout.root)
            check_models(recorded, rows, layout.root)
        log = load_episode_log(layout.episodes)
        check_records(log, config, recorded, layout, rows)
        # Every check passed: from here on the folder is this run's. Temporaries
        # are left by a run killed while it wrote; this run holds the lock.
        _clear(layout.temporaries())
        records = read_episodes(layout.episodes, repair=True, warn=warn)
        if kind == "legacy":
            atomic_write_text(layout.marker, layout.marker_text())
    elif overwrite and kind in ("marked", "legacy"):
        # Replaces the files of an earlier run (only those), so that no figure or
        # trace of a controller or scenario left out this time survives.
        _clear(layout.temporaries() + layout.result_files())
        if kind == "legacy":
            atomic_write_text(layout.marker, layout.marker_text())
    atomic_write_json(layout.config, merged_config(config, recorded, rows))
    return records



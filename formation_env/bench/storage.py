"""Safe writes of run state: atomic files, the episode log, the folder lock.

* :func:`atomic_write_text`: a whole file written to a temporary file beside it, synced
  and moved into place with ``os.replace``; a kill leaves the old file or the new one,
  never half of one.
* :func:`read_episodes`: ``episodes.jsonl`` read line by line; an unreadable line costs
  only itself, never the records after it.
* :func:`hold_folder`: an exclusive lock on the results folder (``filelock``) for the
  whole of a run, so two runs never write one folder.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation_env.bench.layout import ResultsLayout

__all__ = [
    "FolderLocked",
    "EpisodeLog",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_writer",
    "read_episodes",
    "load_episode_log",
    "hold_folder",
    "mark_folder",
]


class FolderLocked(RuntimeError):
    """Another run holds the results folder."""


@contextlib.contextmanager
def atomic_writer(path: Path | str, mode: str = "w") -> Iterator[Any]:
    """Open a temporary file beside ``path``; on success it replaces ``path``.

    Args:
        path: the file to (re)write.
        mode: ``"w"`` (text, UTF-8) or ``"wb"``.

    Yields:
        The open temporary file. If the block raises, ``path`` is left as it was.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # os.open with 0o666 leaves the permissions to the umask, as for any new file.
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        encoding = None if "b" in mode else "utf-8"
        with os.fdopen(fd, mode, encoding=encoding) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (temporary file + ``os.replace``)."""
    with atomic_writer(path) as handle:
        handle.write(text)


def atomic_write_json(path: Path | str, value: Any) -> None:
    """Write ``value`` as indented JSON to ``path`` atomically.

    Raises:
        ValueError: ``value`` holds NaN or infinity, which JSON cannot hold.
    """
    atomic_write_text(path, json.dumps(value, indent=2, allow_nan=False) + "\n")


@dataclass
class EpisodeLog:
    """What :func:`load_episode_log` found in ``episodes.jsonl``.

    Attributes:
        records: the valid records in file order, first occurrence of each
            ``(controller, scenario, episode)``.
        lines: 1-based line number of each record.
        bad: ``(line number, raw bytes)`` of the unreadable complete lines.
        duplicates: ``(line number, raw bytes)`` of repeated episodes.
        torn: a last line without its newline (an interrupted write), or ``b""``.
    """

    records: list[dict[str, Any]] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)
    bad: list[tuple[int, bytes]] = field(default_factory=list)
    duplicates: list[tuple[int, bytes]] = field(default_factory=list)
    torn: bytes = b""

    @property
    def clean(self) -> bool:
        """Whether the file holds exactly the records, one per line."""
        return not (self.bad or self.duplicates or self.torn)


_LARGEST_INT = 2**63 - 1
"""Largest integer a record field may hold (a signed 64-bit integer)."""
_TEXT_KEYS = ("controller", "scenario", "config_id")
"""The only fields of a record that hold text."""


def _scalar_problem(key: str, value: Any) -> bool:
    """Whether one field of a record holds what no writer of records writes."""
    if value is None or isinstance(value, bool):
        return False
    if isinstance(value, str):
        return key not in _TEXT_KEYS
    if isinstance(value, int):
        return abs(value) > _LARGEST_INT
    if isinstance(value, float):
        return not math.isfinite(value)
    return True  # a list or an object: records are flat


def _metrics_problem(record: dict[str, Any]) -> bool:
    """Whether a registered metric's value has the wrong type (a flag as a number)."""
    from formation_env.metrics import episode_metrics

    for metric in episode_metrics():
        value = record.get(metric.name)
        if value is None:
            continue
        if (metric.kind == "bool") != isinstance(value, bool):
            return True
        if metric.kind != "bool" and isinstance(value, str):
            return True
    return False


def _parse(line: bytes) -> dict[str, Any] | None:
    """The record on one line, or ``None`` when the line is no valid record.

    Any line at all gives one of the two, never an exception: bad bytes, deep nesting
    (``RecursionError``), huge numbers, text where a number belongs.
    """
    try:
        record = json.loads(line)
    except (ValueError, RecursionError):
        return None
    if not isinstance(record, dict):
        return None
    controller, scenario = record.get("controller"), record.get("scenario")
    episode = record.get("episode")
    if not (isinstance(controller, str) and isinstance(scenario, str)):
        return None
    if isinstance(episode, bool) or not isinstance(episode, int) or episode < 0:
        return None
    if any(_scalar_problem(key, value) for key, value in record.items()):
        return None
    if _metrics_problem(record):
        return None
    return record


def load_episode_log(path: Path | str) -> EpisodeLog:
    """Read ``episodes.jsonl`` without changing it.

    Every complete line is judged on its own: an unreadable line in the middle (a
    disk error, a hand edit) is reported and skipped, and the records after it are
    kept. Only the last line may lack its newline (a write cut short).
    """
    log = EpisodeLog()
    path = Path(path)
    if not path.exists():
        return log
    seen: set[tuple[str, str, int]] = set()
    for number, line in enumerate(path.read_bytes().splitlines(keepends=True), 1):
        if not line.endswith(b"\n"):
            log.torn = line
            break
        if not line.strip():
            continue
        record = _parse(line)
        if record is None:
            log.bad.append((number, line))
            continue
        key = (record["controller"], record["scenario"], record["episode"])
        if key in seen:
            log.duplicates.append((number, line))
            continue
        seen.add(key)
        log.records.append(record)
        log.lines.append(number)
    return log


def _repair(path: Path, log: EpisodeLog, warn: Callable[[str], None] | None) -> None:
    """Rewrite ``episodes.jsonl`` with only its valid records, atomically.

    The lines cut out are appended verbatim to ``episodes.rejected.jsonl`` first, so
    that nothing read from the disk is lost.
    """
    layout = ResultsLayout(path.parent)
    cut = [line for _, line in log.bad + log.duplicates]
    if cut:
        with open(layout.rejected, "ab") as handle:
            handle.writelines(cut)
            handle.flush()
            os.fsync(handle.fileno())
    with atomic_writer(path, "wb") as handle:
        for record in log.records:
            handle.write((json.dumps(record) + "\n").encode("utf-8"))
    if warn is not None and cut:
        numbers = sorted(n for n, _ in log.bad + log.duplicates)
        shown = ", ".join(map(str, numbers[:10])) + (
            " ..." if len(numbers) > 10 else ""
        )
        warn(
            f"{path}: kept {len(log.records)} valid records; cut {len(log.bad)} "
            f"unreadable and {len(log.duplicates)} repeated lines (line {shown}), "
            f"saved verbatim in {layout.rejected}; their episodes run again"
        )


def read_episodes(
    path: Path | str,
    repair: bool = False,
    warn: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Read the records of ``episodes.jsonl`` (see :func:`load_episode_log`).

    Args:
        path: the file.
        repair: when the file holds anything but its records (an unreadable line,
            a repeated episode, a torn last line), rewrite it atomically with the
            records only, so that appends stay line-aligned.
        warn: called with a message when a repair cut complete lines.

    Returns:
        The records, first occurrence of each ``(controller, scenario, episode)``.
    """
    path = Path(path)
    log = load_episode_log(path)
    if repair and not log.clean:
        _repair(path, log, warn)
    return log.records


def mark_folder(layout: ResultsLayout) -> None:
    """Create the results folder if missing and write its marker if absent.

    Call it only on a folder judged missing or empty (:meth:`ResultsLayout.kind`).
    """
    layout.root.mkdir(parents=True, exist_ok=True)
    if not layout.marker.exists():
        atomic_write_text(layout.marker, layout.marker_text())


@contextlib.contextmanager
def hold_folder(layout: ResultsLayout) -> Iterator[None]:
    """Hold the results folder's lock for the block (the folder must exist).

    The lock is an OS file lock (``filelock``): it is released when the block ends
    and also when the process dies, so a killed run never leaves the folder locked.

    Raises:
        FolderLocked: another run holds it.
    """
    try:
        import filelock
    except ImportError as error:
        raise ImportError(
            "the results-folder lock needs filelock: pip install 'formation-env[bench]'"
        ) from error

    # The lock file stays: deleting it on release would let two runs lock two
    # different files of the same name.
    try:
        lock = filelock.FileLock(layout.lock, timeout=0, preserve_lock_file=True)
    except TypeError:  # filelock 3: a Unix lock file stays anyway
        lock = filelock.FileLock(layout.lock, timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise FolderLocked(
            f"another formation-bench run is writing {layout.root} (it holds "
            f"{layout.lock}); wait for it to finish, or pick another --out"
        ) from None
    try:
        yield
    finally:
        lock.release()

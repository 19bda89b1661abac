"""Run state on disk that survives a kill -9: atomic files, torn logs, checkpoints.

Every file of a training run is written whole or not at all: the bytes go to a
temporary file in the same folder, which is flushed to disk and then renamed over the
target (``os.replace`` is atomic on POSIX and Windows). A reader therefore sees either
the old or the new file, never a half-written one.

A checkpoint ``ckpt_<T>`` is three files written in this order:

1. ``ckpt_<T>.zip``: the SB3 model (weights, optimiser, counters, last observation);
2. ``ckpt_<T>.state``: the training env (every team's poses, episode accumulators and
   generators) and the global random states of Python, NumPy and torch;
3. ``ckpt_<T>.json``: the trainer's bookkeeping and the SHA-256 of both files above.

The json is written last and names the other two by hash, so a checkpoint is complete
exactly when its json parses and both hashes match; :func:`find_checkpoints` lists the
complete ones, newest first, and says why it skipped the others. All three are taken
at a rollout boundary (before the rollout is collected), so continuing from one
repeats the uninterrupted run step for step.

The ``.state`` file is a pickle: it is read only from the run's own folder, to continue
a run this machine wrote (and only after its hash matched). Never resume from a run
folder of unknown origin.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import random
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from formation_env._files import sha256_file
from formation_env.bench.storage import atomic_writer

__all__ = [
    "atomic_write",
    "read_jsonl",
    "sha256_bytes",
    "sha256_file",
    "Checkpoint",
    "pickle_state",
    "write_checkpoint",
    "find_checkpoints",
    "capture_random_state",
    "restore_random_state",
]

STATE_FORMAT = 2
"""Checkpoint format; 1 had no ``.state`` file (a resume then restarted the envs)."""


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def atomic_write(path: str | os.PathLike, data: bytes | str) -> Path:
    """Write a file whole or not at all (temporary file, fsync, ``os.replace``).

    Args:
        path: the target; its folder must exist.
        data: bytes, or text (written as UTF-8).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    payload = data.encode() if isinstance(data, str) else data
    # The benchmark's writer: temporary file, fsync, os.replace (one implementation).
    with atomic_writer(path, "wb") as fh:
        fh.write(payload)
    _fsync_folder(path.parent)
    return path


def _fsync_folder(folder: Path) -> None:
    # Makes the rename itself durable; not possible on every OS (Windows), harmless.
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_jsonl(path: str | os.PathLike, what: str = "record") -> list[dict[str, Any]]:
    """The valid JSON-object lines of a file; bad lines are skipped with a warning.

    A run killed while appending leaves a partial last line; a disk error can corrupt
    one in the middle. Either way the other records are kept (a bad middle line no
    longer hides the valid ones after it).

    Args:
        path: the ``.jsonl`` file (missing: no records).
        what: name of a record for the warning.

    Returns:
        The parsed records, in file order.
    """
    path = Path(path)
    if not path.exists():
        return []
    rows, bad = [], []
    text = path.read_bytes().decode("utf-8", errors="replace")
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if isinstance(row, dict):
            rows.append(row)
        else:
            bad.append(number)
    if bad:
        warnings.warn(
            f"{path}: skipped {len(bad)} unreadable {what} line(s) {bad[:10]} (torn "
            f"or corrupt, e.g. by a crash while writing); kept {len(rows)} valid ones",
            RuntimeWarning,
            stacklevel=2,
        )
    return rows


def capture_random_state() -> dict[str, Any]:
    """The global generators of Python, NumPy and torch (SB3 draws from all three)."""
    import torch

    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }


def restore_random_state(state: dict[str, Any]) -> None:
    """Undo :func:`capture_random_state`."""
    import torch

    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


class Checkpoint:
    """A complete checkpoint found on disk.

    Attributes:
        timesteps: robot-steps at the checkpoint.
        zip_path: the SB3 model.
        state_path: the pickled env and random state (``None`` in format 1).
        info: the json bookkeeping.
    """

    def __init__(self, json_path: Path, info: dict[str, Any]) -> None:
        self.json_path = json_path
        self.zip_path = json_path.with_suffix(".zip")
        state = json_path.with_suffix(".state")
        self.state_path = state if "state_sha256" in info else None
        self.info = info
        self.timesteps = int(info["timesteps"])

    def load_state(self) -> dict[str, Any] | None:
        """The pickled ``{"env": ..., "random": ...}`` (hash checked before)."""
        if self.state_path is None:
            return None
        return pickle.loads(self.state_path.read_bytes())

    def __repr__(self) -> str:
        return f"Checkpoint({self.zip_path})"


def pickle_state(env: Any) -> bytes:
    """``{"env": env, "random": capture_random_state()}`` pickled (a snapshot now)."""
    state = {"env": env, "random": capture_random_state()}
    return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)


def write_checkpoint(
    folder: Path,
    timesteps: int,
    model_zip: bytes,
    blob: bytes,
    info: dict[str, Any],
) -> Path:
    """Write ``ckpt_<timesteps>.{zip,state,json}`` (json last: the commit marker).

    Args:
        folder: the checkpoint folder (created).
        timesteps: robot-steps so far.
        model_zip: the SB3 model as saved to a buffer.
        blob: :func:`pickle_state` of the training env at the same instant.
        info: trainer bookkeeping (JSON).

    Returns:
        The path of the ``.zip``.
    """
    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / f"ckpt_{int(timesteps)}"
    atomic_write(stem.with_suffix(".zip"), model_zip)
    atomic_write(stem.with_suffix(".state"), blob)
    record = dict(
        info,
        timesteps=int(timesteps),
        format=STATE_FORMAT,
        zip_sha256=sha256_bytes(model_zip),
        state_sha256=sha256_bytes(blob),
    )
    atomic_write(stem.with_suffix(".json"), json.dumps(record, indent=2) + "\n")
    return stem.with_suffix(".zip")


def _complete(json_path: Path) -> tuple[dict[str, Any] | None, str]:
    """The checkpoint's info if it is complete, else ``(None, why not)``."""
    try:
        info = json.loads(json_path.read_text())
        int(info["timesteps"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        return None, f"unreadable {json_path.name} ({type(error).__name__})"
    files = [(".zip", info.get("zip_sha256"))]
    if "state_sha256" in info:
        files.append((".state", info["state_sha256"]))
    for suffix, expected in files:
        path = json_path.with_suffix(suffix)
        if not path.is_file():
            return None, f"{path.name} is missing"
        if expected is not None and sha256_file(path) != expected:
            return None, f"{path.name} does not match its hash (torn or replaced)"
    return info, ""


def find_checkpoints(run_dir: Path) -> tuple[list[Checkpoint], list[str]]:
    """Complete checkpoints of a run, newest first, and why others were skipped.

    Args:
        run_dir: the run folder (its ``checkpoints/`` is searched).

    Returns:
        ``(checkpoints, skipped)``: the complete ones and one line per incomplete one.
    """
    folder = run_dir / "checkpoints"
    stems = {}
    for path in folder.glob("ckpt_*.*"):
        number = path.stem.split("_", 1)[1]
        if number.isdigit() and path.suffix in (".zip", ".json", ".state"):
            stems[int(number)] = path.with_suffix(".json")
    found, skipped = [], []
    for timesteps in sorted(stems, reverse=True):
        info, why = _complete(stems[timesteps])
        if info is None:
            skipped.append(f"ckpt_{timesteps}: {why}")
        else:
            found.append(Checkpoint(stems[timesteps], info))
    return found, skipped

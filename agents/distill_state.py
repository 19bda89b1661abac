"""A DAgger fit that survives an interruption: its rounds, kept in the run folder.

After each round :func:`save_round` writes, each file atomically
(:func:`agents.runstate.atomic_write`), into ``<run>/dagger/``:

1. ``round_<k>.npz``: that round's new samples (policy inputs and targets, float32);
2. ``policy_<k>.pt``: the policy's weights after the round's fit (a plain
   ``state_dict``, read back with ``torch.load(weights_only=True)``: nothing is
   unpickled);
3. ``progress.json``: the last complete round, the record so far, the fit's time so
   far and the run's settings. It is written last, so it names only rounds whose
   files are whole.

``formation-train --resume`` of a run stopped during its fit (no PPO checkpoint yet)
then continues after the last complete round (:func:`resume_fit`), with the same
result as a run never stopped: each round's rollouts have their own seeds, and each
fit its own optimiser and seeded generator. The folder holds every sample of the fit
(about 120 MB a round on the whole suite) and is removed when the run ends.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from agents.runstate import atomic_write
from agents.train_config import refuse_changed_settings

__all__ = ["FOLDER", "FitState", "discard", "resume_fit", "save_round"]

FOLDER = "dagger"
"""The fit's folder inside the run folder."""


class FitState:
    """A fit resumed after round ``round`` (the samples of rounds 0 to ``round``)."""

    def __init__(
        self, round_: int, inputs: np.ndarray, targets: np.ndarray, record: dict
    ) -> None:
        self.round = round_
        self.inputs = inputs
        self.targets = targets
        self.record = record
        self.elapsed_s = float(record.get("wall_time_s", 0.0))


def save_round(
    cfg: Any,
    policy: Any,
    round_: int,
    new: tuple[np.ndarray, np.ndarray],
    record: dict[str, Any],
) -> None:
    """Keep round ``round_``: its new samples, the fitted weights, then the progress.

    Args:
        cfg: the run's :class:`agents.train_config.TrainConfig`.
        policy: the SB3 policy just fitted.
        round_: the round that ended (0: the teacher's).
        new: that round's ``(inputs, targets)``.
        record: the fit's record so far (``wall_time_s``: its time so far [s]).
    """
    import torch

    folder = cfg.run_dir / FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    samples = io.BytesIO()
    np.savez(samples, inputs=new[0], targets=new[1])
    atomic_write(folder / f"round_{round_}.npz", samples.getvalue())
    weights = io.BytesIO()
    torch.save(policy.state_dict(), weights)
    atomic_write(folder / f"policy_{round_}.pt", weights.getvalue())
    progress = {"round": round_, "record": record, "config": asdict(cfg)}
    atomic_write(folder / "progress.json", json.dumps(progress) + "\n")
    # The progress now names this round: the previous weights are no longer needed.
    (folder / f"policy_{round_ - 1}.pt").unlink(missing_ok=True)


def resume_fit(cfg: Any, policy: Any) -> FitState | None:
    """The kept rounds of this run's fit, loaded into ``policy`` (``None``: none kept).

    Only with ``cfg.resume``; a fit started with other settings is refused.

    Raises:
        ValueError: the fit was started with a setting outside
            :data:`agents.resume.RESUMABLE` changed.
    """
    import torch

    folder = cfg.run_dir / FOLDER
    if not (cfg.resume and (folder / "progress.json").is_file()):
        return None
    try:
        progress = json.loads((folder / "progress.json").read_text())
        config, last = progress["config"], int(progress["round"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise _torn(folder, error) from None
    refuse_changed_settings(config, cfg, f"{folder / 'progress.json'}")
    try:
        state = torch.load(folder / f"policy_{last}.pt", weights_only=True)
        policy.load_state_dict(state)
        inputs, targets = [], []
        for round_ in range(last + 1):
            with np.load(folder / f"round_{round_}.npz") as kept:
                inputs.append(kept["inputs"])
                targets.append(kept["targets"])
    except (OSError, ValueError, KeyError, RuntimeError, zipfile.BadZipFile) as error:
        raise _torn(folder, error) from None
    return FitState(
        last, np.concatenate(inputs), np.concatenate(targets), progress["record"]
    )


def _torn(folder: Path, error: BaseException) -> ValueError:
    return ValueError(
        f"--resume: the DAgger rounds kept in {folder} cannot be read "
        f"({type(error).__name__}: {error}); remove that folder to start the fit over"
    )


_OWN = re.compile(r"round_\d+\.npz|policy_\d+\.pt|progress\.json")
"""The names :func:`save_round` writes: the only files :func:`discard` removes."""


def discard(run_dir: Path) -> None:
    """Remove the fit's files once the run has ended (its samples are large).

    Only the files :func:`save_round` writes; the folder goes too if nothing else
    is left in it.
    """
    folder = Path(run_dir) / FOLDER
    if not folder.is_dir():
        return
    for path in folder.iterdir():
        if _OWN.fullmatch(path.name):
            path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # not empty: a file that is not ours stays
        folder.rmdir()

"""What a ``formation-train`` run writes into its model file, and the zip it saves.

:func:`model_metadata` is the metadata of a model trained with a
:class:`agents.train_config.TrainConfig` (the task it is checked against on loading,
the base controller of a residual policy, the settings and the command that
reproduce it, the library versions); :mod:`agents.model_file` writes and reads it.
:func:`save_model` writes a model's zip and metadata atomically, and
:func:`export_model` copies a zip for shipping without the run's local paths.
"""

from __future__ import annotations

import dataclasses
import io
import json
import sys
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from agents.runstate import atomic_write, sha256_bytes, sha256_file
from agents.train_config import TrainConfig, make_train_config

__all__ = [
    "command_line",
    "export_model",
    "model_bytes",
    "model_metadata",
    "save_model",
    "task_fields",
]


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import formation_env

    return {
        "formation_env": formation_env.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
    }


def command_line(cfg: TrainConfig) -> str:
    """The ``formation-train`` command line that reproduces ``cfg`` from its preset."""
    preset = make_train_config(cfg.scenario, cfg.algo)
    parts = ["formation-train", f"--scenario {cfg.scenario}", f"--algo {cfg.algo}"]
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("scenario", "algo", "resume", "progress_bar", "verbose", "out"):
            continue
        value = getattr(cfg, f.name)
        if value == getattr(preset, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + f.name.replace("_", "-"))
        elif isinstance(value, dict):
            parts.append(f"{flag} '{json.dumps(value)}'")
        elif isinstance(value, list):
            parts.append(flag + " " + " ".join(map(str, value)))
        else:
            parts.append(f"{flag} {value}")
    return " ".join(parts)


def model_metadata(
    cfg: TrainConfig, task: Any, extra: dict[str, Any], base: Any = None
) -> dict[str, Any]:
    """The metadata of a model trained with ``cfg`` on ``task``, plus ``extra``.

    Args:
        cfg: the run's configuration.
        task: the ``TaskInfo`` of its (first) scenario at the scenario's defaults.
        extra: entries that win (``timesteps``, ``validation``, ...).
        base: the residual policy's base controller (``None`` for a plain policy).
    """
    from agents.model_file import FORMAT

    residual = cfg.residual
    return {
        "format": FORMAT,
        "algo": cfg.algo,
        "scenario": cfg.scenario,
        **task_fields(cfg, task),
        "residual_scale": cfg.residual_scale if residual else None,
        "base": cfg.base if residual else None,
        "base_params": _base_params(base) if residual else None,
        "train_config": asdict(cfg),
        "command": command_line(cfg),
        "init_from_sha256": sha256_file(cfg.init_from) if cfg.init_from else None,
        "versions": _versions(),
    } | extra


def task_fields(cfg: TrainConfig, task: Any) -> dict[str, Any]:
    """What a model is checked against on loading (the task, or a k-nearest family)."""
    from agents.model_file import FAMILY_KEYS, task_record
    from formation_env.neighbours import knn_layout

    if cfg.k_neighbours is None:
        # The scenario's defaults, on which it is validated (the training env may use
        # a coarser dt, see TRAIN_PRESETS; that is in train_config.env_kwargs).
        return {
            "n_agents": task.n_agents,
            "obs_dim": task.obs_dim,
            "task": task_record(task),
        }
    from agents.suite import scenario_task

    families = {
        name: {key: task_record(scenario_task(name))[key] for key in FAMILY_KEYS}
        for name in cfg.scenario_names
    }
    first = next(iter(families.values()))
    return {
        "n_agents": None,
        "obs_dim": knn_layout(cfg.k_neighbours, obstacles=cfg.obstacle_slots).size,
        "observation": {"kind": "k_nearest", "k": cfg.k_neighbours}
        | ({"obstacles": cfg.obstacle_slots} if cfg.obstacle_slots else {}),
        "scenarios": cfg.scenario_names,
        # What every covered scenario shares, and each one's own family (the paper's
        # experiments have another d than the rest of the suite).
        "task": {
            key: value
            for key, value in first.items()
            if all(f[key] == value for f in families.values())
        },
        "tasks": families,
    }


def _base_params(base: Any) -> dict[str, Any]:
    """Every parameter of the residual's base controller, as it can be rebuilt."""
    if base is None:
        return {}
    law = getattr(base, "law_params", None)
    if law is not None and dataclasses.is_dataclass(law):
        return asdict(law)
    return {k: v for k, v in getattr(base, "params", {}).items() if k != "d_used"}


def model_bytes(model: Any) -> bytes:
    """The SB3 zip of ``model``, in memory."""
    buffer = io.BytesIO()
    model.save(buffer)
    return buffer.getvalue()


def save_model(model: Any, path: Path, metadata: dict[str, Any]) -> None:
    """Write ``<path>.zip`` and its ``.json`` atomically, the json naming the zip's hash.

    The json goes first: after a crash between the two, the old zip no longer matches
    the new json's hash, which loading reports (and a resumed run rewrites both).
    """
    from agents.model_file import write_metadata

    payload = model_bytes(model)
    write_metadata(path, dict(metadata, sha256=sha256_bytes(payload)))
    atomic_write(path, payload)


_ROLLOUT_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs")


def export_model(source: Path, target: Path) -> Path:
    """Copy a saved SB3 model for shipping, without the run's local paths.

    SB3 stores the TensorBoard folder of the run (an absolute local path) and the
    last rollout's observations in the model's ``data`` entry; a shipped model
    should not carry them, and loading never needs them.

    Args:
        source: the run's ``model.zip``.
        target: where to write the copy.

    Returns:
        ``target``.
    """
    buffer = io.BytesIO()
    with (
        zipfile.ZipFile(source) as zin,
        zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zout,
    ):
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(payload)
                data["tensorboard_log"] = None
                # The last rollout's observations (pickled, 170 kB for the mix) are
                # training state, not model: SB3 resets the env when they are None.
                for key in _ROLLOUT_STATE:
                    if key in data:
                        data[key] = None
                payload = json.dumps(data, indent=4).encode()
            zout.writestr(item, payload)
    atomic_write(target, buffer.getvalue())
    return target

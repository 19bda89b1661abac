"""A saved PPO model acting through the controller protocol of ``formation_env``.

:class:`LearnedController` is a :class:`formation_env.policy.BatchController`: it maps
observations ``(num_envs, n, obs_dim)`` to actions ``(num_envs, n, 2)`` with one
batched forward pass of the shared policy (parameter sharing: every robot of every env
is one row), deterministically (the mean action, clipped to ``[-1, 1]``). The dict form
(``act``) and the SB3-style ``predict`` on the centralised gym env come from the base
class.

A model is a pair of files written by ``formation-train``: ``<name>.zip`` (the SB3
model) and ``<name>.json`` beside it (algorithm, scenario, team size, residual bound,
training config and evaluation).

.. warning::
   Loading a model ``.zip`` unpickles Python objects (SB3 stores parts of the model with
   cloudpickle), which can execute arbitrary code. Load only model files you trust:
   the ones shipped in ``agents/pretrained/`` or ones you trained yourself.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from agents.residual import BASE_DIM, augment, compose, make_base
from formation_env.policy import BatchController

__all__ = [
    "LearnedController",
    "ModelLoadError",
    "NoPretrainedModel",
    "load_model",
    "metadata_path",
    "FORMAT",
]

FORMAT = 1
"""Version of the ``.json`` metadata written beside each model."""

_FIX = (
    "train one with `formation-train --scenario <name> --algo <ppo|residual_ppo>` (it "
    "writes model.zip and model.json into the run folder) or pass "
    "model=<path to such a .zip>"
)


class ModelLoadError(ValueError):
    """A model file is missing, corrupt, or does not fit the task."""


class NoPretrainedModel(ModelLoadError, LookupError):
    """No model ships for this scenario.

    A ``LookupError`` too, so the benchmark lists the controller as not available for
    the scenario instead of failed.
    """


def metadata_path(model_path: str | os.PathLike) -> Path:
    """The ``.json`` metadata file that belongs to a model ``.zip``."""
    return Path(model_path).with_suffix(".json")


def load_model(
    path: str | os.PathLike, device: str = "cpu"
) -> tuple[Any, dict[str, Any]]:
    """Load an SB3 PPO model and its metadata.

    Unpickles code: load only files you trust (see the module docstring).

    Args:
        path: the model ``.zip`` (its ``.json`` must lie beside it).
        device: torch device for the policy.

    Returns:
        ``(model, metadata)``.

    Raises:
        ModelLoadError: missing or unreadable file, naming the path and the fix.
    """
    from stable_baselines3 import PPO

    path = Path(path)
    if path.suffix != ".zip" and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise ModelLoadError(f"no model file at {path}; {_FIX}")
    meta_file = metadata_path(path)
    if not meta_file.is_file():
        raise ModelLoadError(
            f"model {path} has no metadata file {meta_file} beside it (formation-train "
            f"writes both); copy the .json that came with the model, or {_FIX}"
        )
    try:
        metadata = json.loads(meta_file.read_text())
        if not isinstance(metadata, dict) or "algo" not in metadata:
            raise ValueError("not a formation-train metadata object (no 'algo' key)")
    except (ValueError, OSError) as error:
        raise ModelLoadError(
            f"cannot read model metadata {meta_file}: {error}; the file is corrupt or "
            f"not written by formation-train; restore it or {_FIX}"
        ) from error
    try:
        model = PPO.load(path, device=device, print_system_info=False)
    except Exception as error:  # SB3 raises anything from zipfile, pickle or torch
        raise ModelLoadError(
            f"cannot load model {path} ({type(error).__name__}: {error}); the file is "
            f"corrupt, truncated or not an SB3 PPO model; download or copy it again, "
            f"or {_FIX}"
        ) from error
    return model, metadata


class LearnedController(BatchController):
    """A trained (residual) PPO policy as a deterministic batch controller.

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        model: path to a model ``.zip`` saved by ``formation-train``, or an SB3
            ``PPO`` object (then ``metadata`` is required).
        metadata: the model's metadata (read from the ``.json`` when ``model`` is a
            path).
        name: label for tables (default: the algorithm, ``"ppo"`` or
            ``"residual_ppo"``).
        device: torch device.

    Raises:
        ModelLoadError: the file cannot be loaded, or the model was trained for another
            team size.
    """

    def __init__(
        self,
        env_or_task: Any,
        model: Any,
        metadata: dict[str, Any] | None = None,
        name: str | None = None,
        device: str = "cpu",
    ) -> None:
        super().__init__(env_or_task)
        if isinstance(model, (str, os.PathLike)):
            path = str(model)
            model, metadata = load_model(model, device=device)
        else:
            path = None
            if metadata is None:
                raise ValueError("pass metadata=... with an in-memory model")
        self.model, self.metadata = model, metadata
        self.algo = metadata["algo"]
        n, obs_dim = self.task.n_agents, self.task.obs_dim
        if metadata.get("n_agents") != n or metadata.get("obs_dim") != obs_dim:
            raise ModelLoadError(
                f"model {path or '(in memory)'} was trained for "
                f"{metadata.get('n_agents')} robots (scenario "
                f"{metadata.get('scenario')!r}), this env has {n}; use a model trained "
                f"for this scenario"
            )
        self.residual = self.algo == "residual_ppo"
        self.residual_scale = float(metadata.get("residual_scale") or 0.0)
        self.base = (
            make_base(
                self.task,
                metadata.get("base", "vector_field"),
                **metadata.get("base_params", {}),
            )
            if self.residual
            else None
        )
        expected = (obs_dim + (BASE_DIM if self.residual else 0),)
        if tuple(model.observation_space.shape) != expected:
            raise ModelLoadError(
                f"model {path or '(in memory)'} takes observations of shape "
                f"{model.observation_space.shape}, expected {expected} for {self.algo}"
            )
        self.name = name or self.algo
        self.params = {
            "model": path,
            "algo": self.algo,
            "trained_scenario": metadata.get("scenario"),
            "residual_scale": self.residual_scale if self.residual else None,
            "base": metadata.get("base") if self.residual else None,
            "timesteps": metadata.get("timesteps"),
        }

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions ``(num_envs, n, 2)`` float32 in ``[-1, 1]``.

        Args:
            observations: ``(num_envs, n, obs_dim)`` as the env returns them.
        """
        import torch

        obs = np.asarray(observations, dtype=np.float32)
        n, dim = self.task.n_agents, self.task.obs_dim
        if obs.ndim != 3 or obs.shape[1:] != (n, dim):
            raise ValueError(
                f"observations must have shape (num_envs, {n}, {dim}), got {obs.shape}"
            )
        base = None
        if self.residual:
            base = np.asarray(self.base.act_batch(obs), np.float64)
            obs = augment(obs, base)
        flat = obs.reshape(-1, obs.shape[-1])
        policy = self.model.policy
        with torch.no_grad():
            tensor = torch.as_tensor(flat, device=policy.device)
            out = policy._predict(tensor, deterministic=True).cpu().numpy()
        out = np.clip(out, -1.0, 1.0).reshape(obs.shape[0], n, 2)
        if self.residual:
            return compose(base, out, self.residual_scale)
        return out.astype(np.float32)

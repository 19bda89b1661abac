"""A saved PPO model acting through the controller protocol of ``formation_env``.

:class:`LearnedController` is a :class:`formation_env.policy.BatchController`: it maps
observations ``(num_envs, n, obs_dim)`` to actions ``(num_envs, n, 2)`` with one
batched forward pass of the shared policy (parameter sharing: every robot of every env
is one row), deterministically (the mean action, clipped to ``[-1, 1]``). The dict form
(``act``) and the SB3-style ``predict`` on the centralised gym env come from the base
class.

A model is a pair of files written by ``formation-train``: ``<name>.zip`` (the SB3
model) and ``<name>.json`` beside it (algorithm, the task it was made for, residual
base and bound, the SHA-256 of the zip, training config and evaluation).

Models on the k-nearest observation (metadata ``observation: {"kind": "k_nearest",
"k": K}``, format 3) are not tied to a team size: one model lists the ``scenarios`` it
covers, its ``task`` record holds what it depends on besides the scenario (dynamics,
action type, ``dt``, ``u_max``, ``d``, ``ell``), and it acts on an env with the full
observation (it computes its k-nearest input from it, and a residual model's base
reads the full one) or, plain models only, on an env built with
``observation="k_nearest"`` and the same ``k_neighbours``.

What loading checks, each failure a :class:`ModelLoadError` naming the file and fix:

- the metadata: a known ``algo`` and the fields it needs (a residual model names its
  base controller and every base parameter);
- the zip's SHA-256 against the metadata's ``sha256`` (a torn, truncated or swapped
  file);
- the task: the metadata's ``task`` record (scenario, team size, observation layout,
  dynamics, action type, ``dt``, ``u_max``, ``d``, front-point offset) against the env
  being controlled; ``check_task=False`` overrides it, with a warning;
- the weights: they must fit the network the metadata describes, and be finite.

Safe loading. An SB3 zip stores parts of the model with cloudpickle, and unpickling
can execute arbitrary code. By default (``safe=True``) nothing is unpickled: the policy
network is rebuilt from the metadata and the readable parts of the zip, and only its
tensors are read (``policy.pth``, with ``torch.load(weights_only=True)``, which accepts
tensors and plain containers only). ``safe=False`` uses SB3's ``PPO.load`` (the full
training object, e.g. to fine-tune) and must be kept for files you trust: the ones
shipped in ``agents/pretrained/`` (their hashes are in their metadata) or your own. For
a file from elsewhere: load it with ``safe=True`` (the default), check its ``sha256``
against one published by its author, and never resume training from a foreign run
folder (checkpoints hold pickles, see :mod:`agents.runstate`).
"""

from __future__ import annotations

import ast
import io
import json
import math
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from agents.residual import BASE_DIM, augment, compose, make_base
from agents.runstate import sha256_file
from formation_env.neighbours import knn_layout, knn_observation
from formation_env.policy import BatchController

__all__ = [
    "LearnedController",
    "ModelLoadError",
    "NoPretrainedModel",
    "SafePolicyModel",
    "load_model",
    "metadata_path",
    "task_record",
    "FORMAT",
]

FORMAT = 3
"""Version of the ``.json`` metadata written beside each model (3 adds k-nearest
models: ``observation``, ``scenarios``; 2 adds ``task`` and ``sha256``; 1 and 2 are
still read)."""

FAMILY_KEYS = ("dynamics", "action_type", "dt", "u_max", "d", "ell")
"""What a k-nearest model's ``task`` record holds (it is not tied to a scenario)."""

ALGOS = ("ppo", "residual_ppo")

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


def task_record(task: Any) -> dict[str, Any]:
    """What a model depends on in a task (JSON), compared on loading.

    Args:
        task: a ``TaskInfo``.

    Returns:
        scenario, team size, observation size and layout (``name: [start, stop]``),
        dynamics, action type, ``dt`` [s], ``u_max`` [m/s], ``d`` [m], ``ell`` [m].
    """
    layout = getattr(task, "layout", None)
    slices = getattr(layout, "slices", {}) or {}
    return {
        "scenario": task.scenario,
        "n_agents": int(task.n_agents),
        "obs_dim": int(task.obs_dim),
        "obs_layout": {name: [s.start, s.stop] for name, s in slices.items()},
        "dynamics": task.dynamics,
        "action_type": task.action_type,
        "dt": float(task.dt),
        "u_max": float(task.u_max),
        "d": float(task.d),
        "ell": float(task.ell),
    }


_UNITS = {"dt": " s", "u_max": " m/s", "d": " m", "ell": " m"}


def knn_slots(metadata: dict[str, Any]) -> int | None:
    """The neighbour slots ``K`` of a k-nearest model, ``None`` for a full-layout one."""
    obs = metadata.get("observation")
    if isinstance(obs, dict) and obs.get("kind") == "k_nearest":
        return obs.get("k")
    return None


def knn_obstacle_slots(metadata: dict[str, Any]) -> int:
    """The obstacle slots a k-nearest model reads (0: none, or a full-layout model)."""
    obs = metadata.get("observation")
    if isinstance(obs, dict) and obs.get("kind") == "k_nearest":
        return int(obs.get("obstacles") or 0)
    return 0


def _task_differences(saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
    out = []
    for key, mine in current.items():
        if key not in saved:
            continue
        theirs = saved[key]
        if isinstance(mine, float) and isinstance(theirs, (int, float)):
            same = math.isclose(mine, float(theirs), rel_tol=1e-9, abs_tol=1e-12)
        else:
            same = theirs == mine
        if not same:
            unit = _UNITS.get(key, "")
            if key == "obs_layout":
                out.append("observation layout differs")
            else:
                out.append(f"{key} {theirs!r}{unit} (model) vs {mine!r}{unit} (env)")
    return out


def _check_metadata(metadata: Any, source: str) -> dict[str, Any]:
    """Refuse metadata that cannot describe a formation-train model."""

    def bad(why: str) -> ModelLoadError:
        return ModelLoadError(
            f"model metadata {source} {why}; the file is corrupt or not written by "
            f"formation-train; restore it or {_FIX}"
        )

    if not isinstance(metadata, dict) or "algo" not in metadata:
        raise bad("is not a formation-train metadata object (no 'algo' key)")
    if metadata["algo"] not in ALGOS:
        raise bad(f"names algo {metadata['algo']!r}, not one of {list(ALGOS)}")
    knn = metadata.get("observation")
    if knn is not None:
        k = knn.get("k") if isinstance(knn, dict) else None
        if not isinstance(knn, dict) or knn.get("kind") != "k_nearest":
            raise bad(
                f"has observation = {knn!r}; need {{'kind': 'k_nearest', 'k': K}}"
            )
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise bad(f"has observation.k = {k!r}, not a positive integer")
        if not isinstance(metadata.get("scenarios"), list):
            raise bad("has no list of the scenarios it covers ('scenarios')")
    for key in ("obs_dim",) if knn is not None else ("n_agents", "obs_dim"):
        value = metadata.get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise bad(f"has {key} = {value!r}, not a positive integer")
    if metadata["algo"] == "residual_ppo":
        scale = metadata.get("residual_scale")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)):
            raise bad(f"has residual_scale = {scale!r}; a residual model needs a bound")
        if not (math.isfinite(scale) and scale > 0):
            raise bad(f"has residual_scale = {scale!r}; it must be finite and > 0")
        if not isinstance(metadata.get("base"), str):
            raise bad(f"has base = {metadata.get('base')!r}; name a controller")
        if not isinstance(metadata.get("base_params"), dict):
            raise bad(f"has base_params = {metadata.get('base_params')!r}; need a dict")
    task = metadata.get("task")
    if task is not None and not isinstance(task, dict):
        raise bad(f"has task = {task!r}; need a dict")
    return metadata


class SafePolicyModel:
    """The policy of an SB3 PPO zip, rebuilt without unpickling anything.

    Has what acting needs: ``policy`` (an SB3 ``ActorCriticPolicy`` in eval mode),
    ``observation_space``, ``action_space``, ``num_timesteps`` and ``predict``.
    """

    def __init__(self, policy: Any, num_timesteps: int | None) -> None:
        self.policy = policy
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space
        self.num_timesteps = num_timesteps

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` of the policy."""
        return self.policy.predict(observation, state, episode_start, deterministic)


def _readable(data: dict[str, Any], key: str, field: str) -> str:
    """A readable attribute SB3 writes next to a pickled entry (never unpickled)."""
    entry = data.get(key)
    if not isinstance(entry, dict) or field not in entry:
        raise ValueError(f"the zip's data has no readable {key}.{field}")
    return str(entry[field])


def _safe_policy(path: Path, metadata: dict[str, Any], device: str) -> SafePolicyModel:
    """Rebuild the policy from readable fields and load its tensors only."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy
    from torch import nn

    from agents.features import FormationFeatures, NeighbourSetFeatures

    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
        weights = archive.read("policy.pth")
    kwargs = ast.literal_eval(
        _readable(data, "policy_kwargs", "features_extractor_kwargs")
    )
    net_arch = ast.literal_eval(_readable(data, "policy_kwargs", "net_arch"))
    extractor = _readable(data, "policy_kwargs", "features_extractor_class")
    activation = _readable(data, "policy_kwargs", "activation_fn")
    k = knn_slots(metadata)
    cls = FormationFeatures if k is None else NeighbourSetFeatures
    if cls.__name__ not in extractor or "Tanh" not in activation:
        raise ValueError(
            f"network ({extractor}, {activation}) is not formation-train's; load it "
            f"with safe=False only if you trust the file"
        )
    residual = metadata["algo"] == "residual_ppo"
    extra = BASE_DIM if residual else 0
    if k is not None:
        expected = {"k": k, "extra": extra, "width": kwargs.get("width")}
        if knn_obstacle_slots(metadata):
            expected["obstacles"] = knn_obstacle_slots(metadata)
    else:
        expected = {"n_agents": metadata["n_agents"], "extra": extra}
    if kwargs != expected:
        raise ValueError(
            f"its network takes {kwargs}, but the metadata says a {metadata['algo']} "
            f"model for {metadata.get('n_agents')} robots (extra inputs {extra}); the "
            f"metadata does not belong to this model"
        )
    dim = metadata["obs_dim"] + extra
    policy = ActorCriticPolicy(
        spaces.Box(-np.inf, np.inf, (dim,), np.float32),
        spaces.Box(-1.0, 1.0, (2,), np.float32),
        lambda _: 0.0,
        net_arch=net_arch,
        activation_fn=nn.Tanh,
        features_extractor_class=cls,
        features_extractor_kwargs=kwargs,
    )
    state = torch.load(io.BytesIO(weights), map_location=device, weights_only=True)
    policy.load_state_dict(state, strict=True)
    policy.to(device)
    policy.set_training_mode(False)
    return SafePolicyModel(policy, data.get("num_timesteps"))


def _check_finite(model: Any, path: Path) -> None:
    for name, tensor in model.policy.state_dict().items():
        if tensor.is_floating_point() and not bool(tensor.isfinite().all()):
            raise ModelLoadError(
                f"model {path} holds NaN or inf weights ({name}); the training "
                f"diverged or the file is corrupt; use another checkpoint or {_FIX}"
            )


def load_model(
    path: str | os.PathLike, device: str = "cpu", safe: bool = True
) -> tuple[Any, dict[str, Any]]:
    """Load a model and its metadata, checking both (see the module docstring).

    Args:
        path: the model ``.zip`` (its ``.json`` must lie beside it).
        device: torch device for the policy.
        safe: rebuild the policy and read tensors only (no unpickling); ``False``
            loads SB3's full ``PPO`` object, which unpickles code: trusted files only.

    Returns:
        ``(model, metadata)``: a :class:`SafePolicyModel` (or SB3 ``PPO``) and the
        metadata.

    Raises:
        ModelLoadError: missing, unreadable, tampered or non-finite, naming the path
            and the fix.
    """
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
    except (ValueError, OSError) as error:
        raise ModelLoadError(
            f"cannot read model metadata {meta_file}: {error}; the file is corrupt or "
            f"not written by formation-train; restore it or {_FIX}"
        ) from error
    _check_metadata(metadata, str(meta_file))
    expected = metadata.get("sha256")
    if expected is not None and sha256_file(path) != expected:
        raise ModelLoadError(
            f"model {path} does not match the SHA-256 in {meta_file.name} (torn, "
            f"truncated or replaced after the metadata was written); download or copy "
            f"the pair again, or {_FIX}"
        )
    try:
        if safe:
            model = _safe_policy(path, metadata, device)
        else:
            from stable_baselines3 import PPO

            model = PPO.load(path, device=device, print_system_info=False)
    except Exception as error:  # zipfile, json, torch: anything means unusable
        raise ModelLoadError(
            f"cannot load model {path} ({type(error).__name__}: {error}); the file is "
            f"corrupt, truncated or not an SB3 PPO model of formation-train; download "
            f"or copy it again, or {_FIX}"
        ) from error
    _check_finite(model, path)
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
        check_task: refuse a model made for another task (scenario, ``dt``,
            ``u_max``, ...); ``False`` only warns.
        safe: load without unpickling (see :func:`load_model`).

    Raises:
        ModelLoadError: the file cannot be loaded, or the model was trained for another
            task.
    """

    def __init__(
        self,
        env_or_task: Any,
        model: Any,
        metadata: dict[str, Any] | None = None,
        name: str | None = None,
        device: str = "cpu",
        check_task: bool = True,
        safe: bool = True,
    ) -> None:
        super().__init__(env_or_task)
        if isinstance(model, (str, os.PathLike)):
            path = str(model)
            model, metadata = load_model(model, device=device, safe=safe)
        else:
            path = None
            if metadata is None:
                raise ValueError("pass metadata=... with an in-memory model")
            _check_metadata(metadata, "(in memory)")
        self.model, self.metadata = model, metadata
        self.algo = metadata["algo"]
        self.residual = self.algo == "residual_ppo"
        self.k_neighbours = knn_slots(metadata)
        if self.k_neighbours is None:
            self._check_task(path or "(in memory)", check_task)
        else:
            self._check_family(path or "(in memory)", check_task)
        self.residual_scale = float(metadata.get("residual_scale") or 0.0)
        self.base = (
            make_base(self.task, metadata["base"], **metadata["base_params"])
            if self.residual
            else None
        )
        self.obstacle_slots = knn_obstacle_slots(metadata)
        obs_dim = self.task.obs_dim
        if self.k_neighbours is not None:
            obs_dim = knn_layout(self.k_neighbours, obstacles=self.obstacle_slots).size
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
            "k_neighbours": self.k_neighbours,
            "obstacle_slots": self.obstacle_slots,
            "residual_scale": self.residual_scale if self.residual else None,
            "base": metadata.get("base") if self.residual else None,
            "timesteps": metadata.get("timesteps"),
        }

    def _check_task(self, source: str, strict: bool) -> None:
        """Compare the model's task with the env's (legacy metadata: size, scenario)."""
        metadata, n = self.metadata, self.task.n_agents
        if (
            metadata.get("n_agents") != n
            or metadata.get("obs_dim") != self.task.obs_dim
        ):
            raise ModelLoadError(
                f"model {source} was trained for {metadata.get('n_agents')} robots "
                f"(scenario {metadata.get('scenario')!r}), this env has {n}; use a "
                f"model trained for this scenario"
            )
        saved = metadata.get("task") or {"scenario": metadata.get("scenario")}
        differences = _task_differences(saved, task_record(self.task))
        if not differences:
            return
        message = (
            f"model {source} was made for another task: {'; '.join(differences)}; "
            f"use a model trained for this task (formation-train --scenario ...), or "
            f"pass check_task=False to run it anyway"
        )
        if strict:
            raise ModelLoadError(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)

    def _check_family(self, source: str, strict: bool) -> None:
        """A k-nearest model: a covered scenario, the same family, a usable layout."""
        task, k = self.task, self.k_neighbours
        if not task.observe_others:
            fields = dict(task.layout.fields)
            if fields.get("neighbour_valid") != (k,):
                raise ModelLoadError(
                    f"model {source} reads {k} neighbour slots; build the env with "
                    f"observation='k_nearest', k_neighbours={k} (or the full "
                    f"observation)"
                )
            if self.residual:
                raise ModelLoadError(
                    f"model {source} is residual over {self.metadata.get('base')!r}, "
                    f"which needs the full observation; drop observation='k_nearest'"
                )
        problems = []
        covered = self.metadata.get("scenarios") or []
        if task.scenario not in covered:
            problems.append(
                f"scenario {task.scenario!r} is not one it covers {covered}"
            )
        saved = (self.metadata.get("tasks") or {}).get(task.scenario) or (
            self.metadata.get("task") or {}
        )
        record = {key: task_record(task)[key] for key in FAMILY_KEYS}
        problems += _task_differences(saved, record)
        if not problems:
            return
        message = (
            f"model {source} was made for other tasks: {'; '.join(problems)}; use a "
            f"model trained for this task, or pass check_task=False to run it anyway"
        )
        if strict:
            raise ModelLoadError(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)

    def policy_input(self, observations: np.ndarray) -> tuple[np.ndarray, Any]:
        """The policy's input ``(num_envs, n, dim)`` and the base action (or ``None``).

        Args:
            observations: ``(num_envs, n, obs_dim)`` as the env returns them.
        """
        obs = np.asarray(observations, dtype=np.float32)
        n, dim = self.task.n_agents, self.task.obs_dim
        if obs.ndim != 3 or obs.shape[1:] != (n, dim):
            raise ValueError(
                f"observations must have shape (num_envs, {n}, {dim}), got {obs.shape}"
            )
        base = None
        if self.residual:
            base = np.asarray(self.base.act_batch(obs), np.float64)
        if self.k_neighbours is not None:
            obs = knn_observation(
                self.layout, obs, self.k_neighbours, self.obstacle_slots
            )
        if self.residual:
            obs = augment(obs, base)
        return obs, base

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions ``(num_envs, n, 2)`` float32 in ``[-1, 1]``.

        Args:
            observations: ``(num_envs, n, obs_dim)`` as the env returns them.
        """
        return self.act_input(*self.policy_input(observations))

    def act_input(self, obs: np.ndarray, base: np.ndarray | None) -> np.ndarray:
        """Deterministic actions from :meth:`policy_input`'s output.

        Args:
            obs: ``(num_envs, n, dim)`` policy input.
            base: ``(num_envs, n, 2)`` base actions (residual models), else ``None``.
        """
        import torch

        n = self.task.n_agents
        flat = obs.reshape(-1, obs.shape[-1])
        policy = self.model.policy
        with torch.no_grad():
            tensor = torch.as_tensor(flat, device=policy.device)
            out = policy._predict(tensor, deterministic=True).cpu().numpy()
        out = np.clip(out, -1.0, 1.0).reshape(obs.shape[0], n, 2)
        if self.residual:
            return compose(base, out, self.residual_scale)
        return out.astype(np.float32)

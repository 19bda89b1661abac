"""A saved PPO model acting through the controller protocol of ``formation_env``.

:class:`LearnedController` is a :class:`formation_env.policy.BatchController`: it maps
observations ``(num_envs, n, obs_dim)`` to actions ``(num_envs, n, 2)`` with one
batched forward pass of the shared policy (parameter sharing: every robot of every env
is one row), deterministically (the mean action, clipped to ``[-1, 1]``). The dict form
(``act``) and the SB3-style ``predict`` on the centralised gym env come from the base
class.

A model is a pair of files written by ``formation-train``: ``<name>.zip`` (the SB3
model) and ``<name>.json`` beside it, its metadata (algorithm, the task it was made
for, residual base and bound, the SHA-256 of the zip, training config and evaluation).
The metadata's schema, and its reading and writing, are :mod:`agents.model_file`.

What loading checks, each failure a :class:`ModelLoadError` naming the file and fix:

- the metadata: the schema of :mod:`agents.model_file` (only its fields, each of its
  type and bounds); a residual model's base controller is an installed name (never
  ``module:attr``) given only the parameters it declares;
- the zip's SHA-256 against the metadata's ``sha256`` (a torn, truncated or swapped
  file);
- the task: the metadata's ``task`` record (scenario, team size, observation layout,
  dynamics, action type, ``dt``, ``u_max``, ``d``, front-point offset) against the env
  being controlled; a k-nearest (general) model instead covers any task of its family,
  whatever its scenario and team size (:func:`family_problems`: the same dynamics,
  action type, ``u_max`` and ``ell``, continuous actions, ``d`` within its tasks'
  range, ``dt`` up to the coarsest it was trained at, an obstacle observation it
  reads); ``check_task=False`` overrides either check, with a warning;
- the weights: they must fit the network the metadata describes (every tensor's shape
  is compared before the network is built, and widths are bounded), and be finite.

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

import io
import json
import math
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from agents.model_file import (
    FAMILY_KEYS,
    FIX,
    FORMAT,
    ModelLoadError,
    NoPretrainedModel,
    check_metadata,
    knn_obstacle_slots,
    knn_slots,
    metadata_path,
    read_metadata,
    task_record,
)
from agents.policy_input import PolicyInput
from agents.policy_spec import MAX_LAYERS, MAX_WIDTH, SafePolicyModel, zip_spec
from agents.residual import RESIDUAL_FADE, check_fade, compose, fade_weight, make_base
from agents.runstate import sha256_file
from formation_env.policy import BatchController

__all__ = [
    "LearnedController",
    "ModelLoadError",
    "NoPretrainedModel",
    "SafePolicyModel",
    "family_problems",
    "load_model",
    "max_dt",
    "metadata_path",
    "task_record",
    "FAMILY_KEYS",
    "FORMAT",
    "knn_slots",
    "knn_obstacle_slots",
    "MAX_LAYERS",
    "MAX_WIDTH",
]
"""The metadata's names are defined in :mod:`agents.model_file`, the network's bounds
in :mod:`agents.policy_spec`; all are importable from here as before."""


MAX_MEMBER_BYTES = {"data": 4 * 2**20, "policy.pth": 256 * 2**20}
"""Largest uncompressed zip members read [bytes] (a zip bomb stops here)."""

_UNITS = {"dt": " s", "u_max": " m/s", "d": " m", "ell": " m"}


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


_EXACT_KEYS = ("dynamics", "action_type", "u_max", "ell")
"""Family keys a k-nearest model's task must match exactly (``d`` is a range and
``dt`` a bound, see :func:`family_problems`)."""


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _families(metadata: dict[str, Any]) -> list[dict[str, Any]]:
    """The task families a k-nearest model was made for (one per covered scenario)."""
    tasks = metadata.get("tasks") or {}
    return list(tasks.values()) or [metadata.get("task") or {}]


def training_dt(metadata: dict[str, Any]) -> float | None:
    """The sample period [s] a model was trained at (its ``train_config``), if recorded.

    Only a finite positive number counts; anything else is ``None`` (the record is
    for people, so a bad value never widens what the model accepts).
    """
    config = metadata.get("train_config")
    kwargs = config.get("env_kwargs") if isinstance(config, dict) else None
    dt = kwargs.get("dt") if isinstance(kwargs, dict) else None
    if type(dt) in (int, float) and math.isfinite(dt) and dt > 0:
        return float(dt)
    return None


def max_dt(metadata: dict[str, Any]) -> float | None:
    """The coarsest sample period [s] a k-nearest model accepts (``None``: any).

    The largest ``dt`` it was trained or validated at: its families' ``dt`` (the
    scenarios' 0.01 s it is evaluated at) and the training env's (0.05 s for the
    shipped models). A finer ``dt`` only samples the same feedback law more often
    (closer to the continuous-time closed loop the policy approximates); a coarser
    one moves every robot further per step than the policy ever saw, up to
    ``u_max * dt`` blind to the others.
    """
    known = [float(f["dt"]) for f in _families(metadata) if "dt" in f]
    trained = training_dt(metadata)
    known += [trained] if trained is not None else []
    return max(known) if known else None


def _obstacle_problem(metadata: dict[str, Any], task: Any) -> str | None:
    """Why a task's obstacle observation does not fit the model (``None``: it fits)."""
    if not task.obstacles:
        return None  # the model's obstacle slots are padded (no disc)
    slots = knn_obstacle_slots(metadata)
    have = dict(task.layout.fields).get("obstacle_mask", (0,))[0]
    if slots == 0:
        return (
            f"the env has {len(task.obstacles)} obstacles, which the model does not "
            f"observe (it has no obstacle slots); use a model trained with "
            f"--obstacle-slots"
        )
    if have != slots:
        return f"the env observes {have} obstacle slots, the model reads {slots}"
    return None


def _action_problem(task: Any) -> str | None:
    """Why a policy of continuous actions cannot drive a task (``None``: it can)."""
    if task.continuous_actions:
        return None
    return (
        "the env's actions are discrete (continuous_actions=False) and the policy's "
        "are continuous front-point velocities; build the env with "
        "continuous_actions=True"
    )


def family_problems(metadata: dict[str, Any], task: Any) -> list[str]:
    """Why a k-nearest model cannot act on a task; empty when its family covers it.

    A k-nearest policy reads the nearest robots and obstacles, so neither the
    scenario nor the team size matters. It covers a task with continuous actions and
    the ``dynamics``, ``action_type``, ``u_max`` and ``ell`` of its families, a ``d``
    within the range of its families' ``d`` (its metres are the policy's), ``dt`` up
    to :func:`max_dt`, and an obstacle observation it reads.

    Args:
        metadata: the model's metadata (``observation`` of kind ``k_nearest``).
        task: the env's ``TaskInfo``.

    Returns:
        One reason per mismatch, each naming the env's and the model's values.
    """
    families = _families(metadata)
    record = task_record(task)
    problems = []
    problems += [p for p in [_action_problem(task)] if p]
    for key in _EXACT_KEYS:
        values = [f[key] for f in families if key in f]
        if values and not any(_same(record[key], v) for v in values):
            unit = _UNITS.get(key, "")
            problems.append(
                f"{key} {values[0]!r}{unit} (model) vs {record[key]!r}{unit} (env)"
            )
    d = [float(f["d"]) for f in families if "d" in f]
    low, high = (min(d), max(d)) if d else (None, None)
    if d and not low * (1 - 1e-9) <= task.d <= high * (1 + 1e-9):
        span = f"{low:g} m" if _same(low, high) else f"{low:g} to {high:g} m"
        problems.append(f"d {span} (model) vs {task.d:g} m (env)")
    limit = max_dt(metadata)
    if limit is not None and task.dt > limit * (1 + 1e-9):
        problems.append(
            f"dt {task.dt:g} s (env) is coarser than the {limit:g} s the model was "
            f"trained at; build the env with dt <= {limit:g}"
        )
    problems += [p for p in [_obstacle_problem(metadata, task)] if p]
    return problems


def _member(archive: zipfile.ZipFile, name: str) -> bytes:
    """A zip member, refused before reading if it unpacks larger than its bound."""
    size = archive.getinfo(name).file_size
    if size > MAX_MEMBER_BYTES[name]:
        raise ValueError(
            f"its {name} unpacks to {size} bytes, more than the {MAX_MEMBER_BYTES[name]} "
            f"a formation-train model holds"
        )
    return archive.read(name)


def _compare_shapes(state: Any, expected: dict[str, tuple[int, ...]]) -> None:
    if not isinstance(state, dict):
        raise ValueError("its policy.pth is not a dict of tensors")
    for name in sorted(set(state) | set(expected)):
        have = getattr(state.get(name), "shape", None)
        have = None if have is None else tuple(have)
        if have != expected.get(name):
            raise ValueError(
                f"its tensor {name} has shape {have}, but the network its data and "
                f"metadata describe needs {expected.get(name)}; the metadata does not "
                f"belong to this model"
            )


def _safe_policy(path: Path, metadata: dict[str, Any], device: str) -> SafePolicyModel:
    """Rebuild the policy from readable fields and load its tensors only.

    Sizes are checked before anything is built: the zip's members against their
    bounds, the network's widths against :data:`MAX_WIDTH`, and every tensor's shape
    against the network the metadata and the zip's data describe
    (:func:`agents.policy_spec.policy_spec`, the one training builds).
    """
    import torch

    with zipfile.ZipFile(path) as archive:
        data = json.loads(_member(archive, "data"))
        weights = _member(archive, "policy.pth")
    spec = zip_spec(data, metadata)
    state = torch.load(io.BytesIO(weights), map_location=device, weights_only=True)
    # The extractor alone is small (its widths are bounded); the MLP is not built
    # until every tensor's shape fits.
    _compare_shapes(state, spec.shapes())
    policy = spec.build(device)
    policy.load_state_dict(state, strict=True)
    return SafePolicyModel(policy, data.get("num_timesteps"))


def _check_finite(model: Any, path: Path) -> None:
    for name, tensor in model.policy.state_dict().items():
        if tensor.is_floating_point() and not bool(tensor.isfinite().all()):
            raise ModelLoadError(
                f"model {path} holds NaN or inf weights ({name}); the training "
                f"diverged or the file is corrupt; use another checkpoint or {FIX}"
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
        raise ModelLoadError(f"no model file at {path}; {FIX}")
    meta_file = metadata_path(path)
    metadata = read_metadata(path)
    expected = metadata.get("sha256")
    if expected is not None and sha256_file(path) != expected:
        raise ModelLoadError(
            f"model {path} does not match the SHA-256 in {meta_file.name} (torn, "
            f"truncated or replaced after the metadata was written); download or copy "
            f"the pair again, or {FIX}"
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
            f"or copy it again, or {FIX}"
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
        residual_fade: [m] residual models only: within this distance of its slot,
            with no observed robot closer than ``1.25 d`` or in a formed team, a
            robot's residual fades linearly to zero, so the base settles it without
            the learned part's bias (:func:`agents.residual.fade_weight`; 0: the full
            residual everywhere, as in training).

    Raises:
        ModelLoadError: the file cannot be loaded, or the model was trained for another
            task.
        ValueError: a negative or non-finite ``residual_fade``.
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
        residual_fade: float = RESIDUAL_FADE,
    ) -> None:
        super().__init__(env_or_task)
        fade = check_fade(residual_fade)
        if isinstance(model, (str, os.PathLike)):
            path = str(model)
            model, metadata = load_model(model, device=device, safe=safe)
        else:
            path = None
            if metadata is None:
                raise ValueError("pass metadata=... with an in-memory model")
            check_metadata(metadata, "(in memory)")
        self.model, self.metadata = model, metadata
        self.algo = metadata["algo"]
        self.residual = self.algo == "residual_ppo"
        self.k_neighbours = knn_slots(metadata)
        if self.k_neighbours is None:
            self._check_task(path or "(in memory)", check_task)
        else:
            self._check_family(path or "(in memory)", check_task)
        self.residual_scale = float(metadata.get("residual_scale") or 0.0)
        self.residual_fade = fade if self.residual else 0.0
        self.base = self._make_base(path or "(in memory)") if self.residual else None
        self.obstacle_slots = knn_obstacle_slots(metadata)
        self.inputs = PolicyInput(
            self.layout, self.k_neighbours, self.obstacle_slots, self.residual
        )
        expected = (self.inputs.dim,)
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
            "residual_fade": self.residual_fade if self.residual else None,
            "base": metadata.get("base") if self.residual else None,
            "timesteps": metadata.get("timesteps"),
        }

    def _make_base(self, source: str) -> BatchController:
        """The residual's base controller, by the name in the metadata (data only)."""
        from formation_env.policy import EntryPointError

        metadata = self.metadata
        try:
            return make_base(self.task, metadata["base"], **metadata["base_params"])
        except (ValueError, TypeError, EntryPointError) as error:
            raise ModelLoadError(
                f"model {source}: its base controller {metadata['base']!r} cannot be "
                f"built ({type(error).__name__}: {error}); restore the metadata or "
                f"{FIX}"
            ) from error

    def _check_task(self, source: str, strict: bool) -> None:
        """Compare the model's task with the env's (legacy metadata: size, scenario)."""
        metadata, n = self.metadata, self.task.n_agents
        if metadata.get("n_agents") != n:
            raise ModelLoadError(
                f"model {source} was trained for {metadata.get('n_agents')} robots "
                f"(scenario {metadata.get('scenario')!r}), this env has {n}; use a "
                f"model trained for this scenario"
            )
        if metadata.get("obs_dim") != self.task.obs_dim:
            raise ModelLoadError(self._layout_mismatch(source))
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

    def _layout_mismatch(self, source: str) -> str:
        """Why a full-observation model cannot read this env's observation."""
        task, theirs = self.task, self.metadata.get("obs_dim")
        kind = "full" if task.observe_others else "k_nearest"
        fields = ", ".join(dict(task.layout.fields))
        fix = (
            "build the env with the full observation (drop observation='k_nearest')"
            if kind == "k_nearest"
            else "use a model trained for this env's observation (formation-train "
            "--scenario ...)"
        )
        return (
            f"model {source} reads the full observation of {theirs} entries per robot "
            f"(scenario {self.metadata.get('scenario')!r}), but this env's "
            f"observation is {kind} with {task.obs_dim} entries ({fields}); {fix}"
        )

    def _check_family(self, source: str, strict: bool) -> None:
        """A k-nearest model: a usable layout and a task its family covers."""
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
        discrete = _action_problem(task)
        if discrete:  # not even check_task=False can make it act
            raise ModelLoadError(f"model {source} cannot act on this env: {discrete}")
        problems = family_problems(self.metadata, task)
        if not problems:
            return
        message = (
            f"model {source} does not cover this task: {'; '.join(problems)}; use a "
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
        return self.inputs(obs, base), base

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions ``(num_envs, n, 2)`` float32 in ``[-1, 1]``.

        Args:
            observations: ``(num_envs, n, obs_dim)`` as the env returns them.
        """
        inputs, base = self.policy_input(observations)
        return self.act_input(inputs, base, self.fade(observations))

    def fade(self, observations: np.ndarray) -> np.ndarray | None:
        """The settle's residual weights ``(num_envs, n, 1)``, or ``None`` (none).

        Args:
            observations: ``(num_envs, n, obs_dim)`` as the env returns them.
        """
        return fade_weight(
            self.layout, np.asarray(observations), self.residual_fade, self.task.d
        )

    def act_input(
        self, obs: np.ndarray, base: np.ndarray | None, weight: np.ndarray | None = None
    ) -> np.ndarray:
        """Deterministic actions from :meth:`policy_input`'s output.

        Args:
            obs: ``(num_envs, n, dim)`` policy input.
            base: ``(num_envs, n, 2)`` base actions (residual models), else ``None``.
            weight: ``(num_envs, n, 1)`` the residual's weights (:meth:`fade`), or
                ``None`` for full weight.
        """
        from agents.inference import compiled

        n = self.task.n_agents
        flat = obs.reshape(-1, obs.shape[-1])
        policy = self.model.policy
        fast = compiled(policy)  # no torch op at act time (agents.inference)
        if fast is not None:
            out = fast(flat)
        else:
            import torch

            with torch.no_grad():
                tensor = torch.as_tensor(flat, device=policy.device)
                out = policy._predict(tensor, deterministic=True).cpu().numpy()
        out = np.clip(out, -1.0, 1.0).reshape(obs.shape[0], n, 2)
        if self.residual:
            return compose(base, out, self.residual_scale, weight)
        return out.astype(np.float32)

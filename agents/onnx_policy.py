"""A policy exported to ONNX, acting without torch or stable-baselines3.

``formation-export MODEL.zip`` (:mod:`agents.export`) writes the policy network of a
``formation-train`` model as one ``.onnx`` file: the graph maps the policy input
``(batch, input_dim)`` float32 to the deterministic mean action ``(batch, 2)`` before
clipping, and the file's ``metadata_props`` hold everything acting needs (one JSON value
per key, :data:`METADATA_KEYS`): the algorithm, the neighbour and obstacle slots of a
k-nearest model, the residual bound, the residual base's controller name and
parameters, the task records the model was made for, the input layout (field name to
``[start, stop]``) and the SHA-256 of the source ``.zip``.

:class:`OnnxController` runs such a file through onnxruntime and numpy. It computes the
same policy input as :class:`agents.controller.LearnedController` (it is one: the
k-nearest conversion, the residual base and its composition, the task checks are
inherited; only the forward pass differs), so the two act alike to float32 rounding.
Importing this module imports neither torch nor stable-baselines3.

The file is data: the base controller it names is resolved only among the installed
``formation_env.controllers`` entry points, never as ``"module:attr"`` (nothing named
in a file is imported). The benchmark reaches it as ``onnx:<path>`` through the
``onnx`` combinator (:func:`onnx_combinator`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from agents.controller import LearnedController, ModelLoadError
from agents.residual import BASE_DIM, RESIDUAL_FADE, compose
from formation_env.neighbours import knn_layout

__all__ = [
    "INPUT_NAME",
    "METADATA_KEYS",
    "MODEL_KEYS",
    "ONNX_FORMAT",
    "OUTPUT_NAME",
    "OnnxController",
    "OnnxLoadError",
    "input_layout",
    "onnx_combinator",
    "read_onnx",
]

ONNX_FORMAT = 1
"""Version of the metadata that :mod:`agents.export` writes into an ``.onnx`` file."""

INPUT_NAME = "obs"
"""The graph's input: the policy input ``(batch, input_dim)`` float32."""

OUTPUT_NAME = "action_mean"
"""The graph's output: the mean action ``(batch, 2)``, before clipping to ``[-1, 1]``."""

MODEL_KEYS = (
    "algo",
    "scenario",
    "n_agents",
    "obs_dim",
    "observation",
    "scenarios",
    "task",
    "tasks",
    "residual_scale",
    "base",
    "base_params",
    "timesteps",
)
"""The source model's metadata fields an exported file keeps (``formation-train``'s
``.json``, same names and meaning: :mod:`agents.model_file`)."""

METADATA_KEYS = (
    "onnx_format",
    *MODEL_KEYS,
    "source_sha256",
    "input_dim",
    "input_layout",
)
"""The ``metadata_props`` keys of an exported policy, each holding a JSON value:
:data:`ONNX_FORMAT`, the :data:`MODEL_KEYS`, the SHA-256 of the source ``.zip``, and
the graph's input size and layout (``name: [start, stop]``; ``base_action``, last, is
the base controller's normalised action for a residual model)."""

_FIX = (
    "export one with `formation-export MODEL.zip --out FILE.onnx` from a model that "
    "formation-train wrote"
)


class OnnxLoadError(ModelLoadError):
    """An ``.onnx`` policy file is missing, not ONNX, or its metadata is unusable."""


def input_layout(
    k: int | None,
    obstacles: int,
    residual: bool,
    env_layout: dict[str, Any] | None = None,
) -> dict[str, list[int]]:
    """The policy input's named slices, as the export writes and the controller checks.

    Args:
        k: neighbour slots of a k-nearest model, ``None`` for a full-layout one.
        obstacles: obstacle slots of a k-nearest model (0: none).
        residual: a residual model (its input ends with the base action).
        env_layout: a full-layout model's observation layout (``name: [start, stop]``,
            the task record's ``obs_layout``); unused for k-nearest models.

    Returns:
        ``name: [start, stop]`` in input order.
    """
    if k is not None:
        slices = knn_layout(int(k), obstacles=int(obstacles)).slices
        out = {name: [s.start, s.stop] for name, s in slices.items()}
    else:
        out = {name: [int(a), int(b)] for name, (a, b) in (env_layout or {}).items()}
    if residual:
        end = max((stop for _, stop in out.values()), default=0)
        out["base_action"] = [end, end + BASE_DIM]
    return out


def _session(path: Path, threads: int) -> Any:
    """An onnxruntime session on the CPU with ``threads`` intra-op threads."""
    try:
        import onnxruntime as ort
    except ImportError as error:
        raise OnnxLoadError(
            f"running {path} needs onnxruntime; pip install 'formation-env[onnx]'"
        ) from error
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.log_severity_level = 3  # errors only; the exception carries the reason
    try:
        return ort.InferenceSession(
            str(path), options, providers=["CPUExecutionProvider"]
        )
    except Exception as error:  # onnxruntime raises its own, unrelated classes
        raise OnnxLoadError(
            f"cannot load {path} as an ONNX model ({type(error).__name__}: "
            f"{str(error).strip()[:300]}); the file is not ONNX or is corrupt; {_FIX}"
        ) from error


def _metadata(path: Path, session: Any) -> dict[str, Any]:
    """The file's metadata, each value parsed as JSON and checked for presence."""
    props = session.get_modelmeta().custom_metadata_map
    missing = [key for key in METADATA_KEYS if key not in props]
    if missing:
        raise OnnxLoadError(
            f"{path} is ONNX but not a formation-export policy: its metadata lacks "
            f"{missing}; {_FIX}"
        )
    try:
        metadata = {key: json.loads(props[key]) for key in METADATA_KEYS}
    except ValueError as error:
        raise OnnxLoadError(
            f"{path} holds metadata that is not JSON ({error}); {_FIX}"
        ) from error
    if metadata["onnx_format"] != ONNX_FORMAT:
        raise OnnxLoadError(
            f"{path} has onnx_format {metadata['onnx_format']!r}, this version reads "
            f"{ONNX_FORMAT}; {_FIX} with this version"
        )
    return metadata


def _check_graph(path: Path, session: Any, metadata: dict[str, Any]) -> int:
    """The graph's input and output against the metadata; returns ``input_dim``."""
    inputs, outputs = session.get_inputs(), session.get_outputs()
    dim = metadata["input_dim"]
    shape_in = list(inputs[0].shape) if len(inputs) == 1 else None
    shape_out = list(outputs[0].shape) if len(outputs) == 1 else None
    if (
        shape_in is None
        or shape_out is None
        or inputs[0].name != INPUT_NAME
        or len(shape_in) != 2
        or shape_in[1] != dim
        or len(shape_out) != 2
        or shape_out[1] != 2
    ):
        raise OnnxLoadError(
            f"{path}'s graph maps {[(i.name, i.shape) for i in inputs]} to "
            f"{[(o.name, o.shape) for o in outputs]}, but its metadata says "
            f"{INPUT_NAME!r} (batch, {dim}) -> (batch, 2); {_FIX}"
        )
    return int(dim)


def read_onnx(path: str | os.PathLike, threads: int = 1) -> tuple[Any, dict[str, Any]]:
    """Open an exported policy and check its metadata (no torch, nothing imported).

    Args:
        path: the ``.onnx`` file written by ``formation-export``.
        threads: onnxruntime intra-op threads.

    Returns:
        ``(session, metadata)``: the onnxruntime ``InferenceSession`` and the parsed
        :data:`METADATA_KEYS`.

    Raises:
        OnnxLoadError: missing file, not ONNX, or not a formation-export policy.
    """
    path = Path(path)
    if not path.is_file():
        raise OnnxLoadError(f"no ONNX policy file at {path}; {_FIX}")
    session = _session(path, threads)
    metadata = _metadata(path, session)
    _check_graph(path, session, metadata)
    return session, metadata


class OnnxController(LearnedController):
    """An exported policy run by onnxruntime, as a deterministic batch controller.

    The policy input, the residual base (built by name among the installed
    controllers) and the composition are :class:`~agents.controller.LearnedController`'s;
    the network runs in onnxruntime.

    Args:
        env_or_task: an env of ``formation_env`` (any shell) or its ``TaskInfo``.
        path: the ``.onnx`` file written by ``formation-export``.
        name: label for tables (default ``onnx:<file name>``).
        check_task: refuse a policy made for another task; ``False`` only warns.
        threads: onnxruntime intra-op threads (1: the benchmark parallelises over
            worker processes).
        residual_fade: [m] the settle of residual models, as
            :class:`~agents.controller.LearnedController`'s.

    Raises:
        OnnxLoadError: the file cannot be used, or was made for another task.
        ValueError: a negative or non-finite ``residual_fade``.
    """

    def __init__(
        self,
        env_or_task: Any,
        path: str | os.PathLike,
        name: str | None = None,
        check_task: bool = True,
        threads: int = 1,
        residual_fade: float = RESIDUAL_FADE,
    ) -> None:
        path = Path(path)
        session, metadata = read_onnx(path, threads=threads)
        model = SimpleNamespace(
            session=session,
            observation_space=SimpleNamespace(shape=(metadata["input_dim"],)),
        )
        try:
            # The model fields go through the model file's schema there: a residual
            # base resolves among installed names only, nothing is imported by name.
            super().__init__(
                env_or_task,
                model,
                metadata={key: metadata[key] for key in MODEL_KEYS},
                check_task=check_task,
                residual_fade=residual_fade,
            )
        except (ModelLoadError, ValueError) as error:
            message = str(error).replace("(in memory)", str(path))
            raise OnnxLoadError(f"ONNX policy {path}: {message}") from None
        self.metadata = metadata
        self._check_layout(path)
        self.session = session
        self.name = name or f"onnx:{path.name}"
        self.params.update(
            model=str(path),
            runtime="onnxruntime",
            source_sha256=metadata["source_sha256"],
        )

    def _check_layout(self, path: Path) -> None:
        """The file's input layout against the one this version computes."""
        expected = input_layout(
            self.k_neighbours,
            self.obstacle_slots,
            self.residual,
            {name: [s.start, s.stop] for name, s in self.layout.slices.items()},
        )
        if self.metadata["input_layout"] != expected:
            raise OnnxLoadError(
                f"ONNX policy {path} reads the input layout "
                f"{self.metadata['input_layout']}, but this version computes "
                f"{expected}; re-export the model with this version's formation-export"
            )

    def act_input(
        self, obs: np.ndarray, base: np.ndarray | None, weight: np.ndarray | None = None
    ) -> np.ndarray:
        """Deterministic actions from :meth:`policy_input`'s output (onnxruntime).

        Args:
            obs: ``(num_envs, n, input_dim)`` policy input.
            base: ``(num_envs, n, 2)`` base actions (residual models), else ``None``.
            weight: ``(num_envs, n, 1)`` the residual's weights (:meth:`fade`), or
                ``None`` for full weight.

        Returns:
            ``(num_envs, n, 2)`` float32 actions in ``[-1, 1]``.
        """
        flat = np.ascontiguousarray(obs.reshape(-1, obs.shape[-1]), np.float32)
        (mean,) = self.session.run([OUTPUT_NAME], {INPUT_NAME: flat})
        out = np.clip(mean, -1.0, 1.0).reshape(obs.shape[0], self.task.n_agents, 2)
        if self.residual:
            return compose(base, out, self.residual_scale, weight)
        return out.astype(np.float32)


def onnx_combinator(env_or_task: Any, inner: str = "", **params: Any) -> OnnxController:
    """The ``onnx`` combinator: ``load_controller("onnx:<path>", env)`` builds this.

    Args:
        env_or_task: an env of ``formation_env`` or its ``TaskInfo``.
        inner: the path of the ``.onnx`` file (what follows ``onnx:``).
        **params: ``name``, ``check_task``, ``threads`` of :class:`OnnxController`.

    Raises:
        OnnxLoadError: no path, or the file cannot be used for this task.
    """
    if not inner:
        raise OnnxLoadError(
            f"controller 'onnx:' names no file; give onnx:<path to .onnx>; {_FIX}"
        )
    return OnnxController(env_or_task, inner, **params)

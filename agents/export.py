"""``formation-export``: a trained policy as one ONNX file, to act without torch.

    formation-export runs/triangle__ppo__0/model.zip --out triangle.onnx
    formation-export mix_residual_ppo                # a shipped model, by name
    python -m agents.export MODEL.zip --out FILE.onnx

The model is loaded safely (:func:`agents.controller.load_model` with ``safe=True``:
nothing is unpickled, its SHA-256 is checked). The graph is the policy network from the
policy input to the deterministic mean action before clipping; a residual model's base
controller is not in it (it is analytic: :class:`agents.onnx_policy.OnnxController`
builds it by name, and the file records its name and parameters). The file's
``metadata_props`` are described in :data:`agents.onnx_policy.METADATA_KEYS`.

The export uses torch's dynamo exporter (``torch.onnx.export(..., dynamo=True)``, which
needs ``onnxscript``; the extra ``onnx`` brings it): the TorchScript one records the
DeepSets reshape with the example's batch size. Before the file is written, onnxruntime
runs it on a sample and its actions must agree with torch's (:data:`TOLERANCE`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from agents.onnx_policy import (
    INPUT_NAME,
    METADATA_KEYS,
    ONNX_FORMAT,
    OUTPUT_NAME,
    OnnxLoadError,
    input_layout,
    read_onnx,
)

__all__ = ["TOLERANCE", "export_onnx", "main"]

TOLERANCE = 1e-4
"""Largest difference of a mean action allowed between onnxruntime and torch.

Both compute in float32 and sum in different orders: they agree to about ``1e-7`` on
most inputs, and to a few ``1e-5`` where the network is ill-conditioned (torch in
float32 is that far from the same network in float64 there too)."""

_SAMPLE_ROWS = 256


def _mean_action_module(policy: Any) -> Any:
    """The SB3 policy's deterministic path as a module: input -> mean action."""
    from torch import nn

    class MeanAction(nn.Module):
        def __init__(self, policy: Any) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, obs: Any) -> Any:
            features = self.policy.extract_features(
                obs, self.policy.pi_features_extractor
            )
            latent = self.policy.mlp_extractor.forward_actor(features)
            return self.policy.action_net(latent)

    return MeanAction(policy).eval()


def _k_nearest(metadata: dict[str, Any]) -> tuple[int | None, int]:
    """Neighbour and obstacle slots from the metadata's ``observation`` record."""
    obs = metadata.get("observation")
    if isinstance(obs, dict) and obs.get("kind") == "k_nearest":
        return int(obs["k"]), int(obs.get("obstacles") or 0)
    return None, 0


def _props(
    metadata: dict[str, Any], input_dim: int, source_sha256: str
) -> dict[str, str]:
    """The file's ``metadata_props``: one JSON value per key of ``METADATA_KEYS``."""
    k, obstacles = _k_nearest(metadata)
    task = metadata.get("task") or {}
    env_layout = task.get("obs_layout")
    if k is None and not env_layout:
        raise OnnxLoadError(
            "the model's metadata records no observation layout (task.obs_layout); "
            "retrain it with this version's formation-train to export it"
        )
    residual = metadata["algo"] == "residual_ppo"
    values = {key: metadata.get(key) for key in METADATA_KEYS}
    values.update(
        onnx_format=ONNX_FORMAT,
        source_sha256=source_sha256,
        input_dim=int(input_dim),
        input_layout=input_layout(k, obstacles, residual, env_layout),
    )
    return {key: json.dumps(values[key]) for key in METADATA_KEYS}


def _sample(input_dim: int, seed: int = 0) -> np.ndarray:
    """Inputs for the agreement check: standard normal in every entry.

    The check compares two runtimes on one graph, not plausible states.
    """
    rng = np.random.default_rng(seed)
    return rng.standard_normal((_SAMPLE_ROWS, input_dim)).astype(np.float32)


def _onnx_model(module: Any, input_dim: int) -> Any:
    """The ``onnx.ModelProto`` of the module, with a dynamic batch axis."""
    import torch

    example = torch.zeros((4, input_dim), dtype=torch.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's notes on its own internals
        program = torch.onnx.export(
            module,
            (example,),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamo=True,
            dynamic_shapes=({0: torch.export.Dim.DYNAMIC},),
            external_data=False,
            verbose=False,
        )
    return program.model_proto


def _verify(module: Any, path: Path) -> float:
    """Largest difference of onnxruntime's mean actions from torch's on a sample."""
    import torch

    session, metadata = read_onnx(path)
    x = _sample(metadata["input_dim"])
    with torch.no_grad():
        expected = module(torch.as_tensor(x)).numpy()
    (got,) = session.run([OUTPUT_NAME], {INPUT_NAME: x})
    return float(np.max(np.abs(got - expected)))


def export_onnx(
    model_path: str | os.PathLike,
    out: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a model's policy as an ONNX file with its metadata.

    Args:
        model_path: a model ``.zip`` written by ``formation-train`` (its ``.json``
            beside it).
        out: the ``.onnx`` file to write (default: ``<model stem>.onnx`` in the
            current folder).
        overwrite: replace an existing ``out``.

    Returns:
        The path written.

    Raises:
        ModelLoadError: the model cannot be loaded (missing, tampered, not
            formation-train's).
        FileExistsError: ``out`` exists and ``overwrite`` is false.
        OnnxLoadError: the exported graph disagrees with torch beyond
            :data:`TOLERANCE` (nothing is written).
    """
    import onnx
    import torch

    from agents.controller import load_model
    from agents.runstate import sha256_file

    target = Path(out) if out is not None else Path(Path(model_path).stem + ".onnx")
    if target.suffix != ".onnx":
        raise ValueError(f"--out {target} must end in .onnx, e.g. {target}.onnx")
    if target.exists() and not overwrite:
        raise FileExistsError(
            f"{target} exists; pass --overwrite (overwrite=True) to replace it"
        )
    model, metadata = load_model(model_path, safe=True)
    source = Path(model_path)
    if not source.is_file():  # load_model accepted the path without its .zip
        source = source.with_suffix(".zip")
    torch.set_num_threads(1)
    module = _mean_action_module(model.policy)
    input_dim = int(model.observation_space.shape[0])
    proto = _onnx_model(module, input_dim)
    proto.producer_name = "formation-export"
    props = _props(metadata, input_dim, sha256_file(source))
    for key, value in props.items():
        proto.metadata_props.add(key=key, value=value)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f".{target.name}.partial")
    try:
        onnx.save_model(proto, str(partial))
        gap = _verify(module, partial)
        if not gap <= TOLERANCE:
            raise OnnxLoadError(
                f"the exported graph of {model_path} disagrees with torch by {gap:.3g} "
                f"(> {TOLERANCE}); nothing written; report it with the versions of "
                f"torch, onnx and onnxruntime"
            )
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)
    return target


def _model_argument(text: str) -> Path:
    """A model path, or the name of a shipped model (``mix_residual_ppo``)."""
    path = Path(text)
    if path.exists() or path.with_suffix(".zip").exists():
        return path if path.suffix == ".zip" else path.with_suffix(".zip")
    from agents.presets import PRETRAINED_DIR

    shipped = PRETRAINED_DIR / f"{text}.zip"
    if shipped.is_file():
        return shipped
    names = sorted(p.stem for p in PRETRAINED_DIR.glob("*.zip"))
    raise SystemExit(
        f"formation-export: no model file {text!r} and no shipped model of that name; "
        f"give the .zip that formation-train wrote, or one of {names}"
    )


def main(argv: list[str] | None = None) -> int:
    """Command line: ``formation-export MODEL [--out FILE.onnx] [--overwrite]``.

    Args:
        argv: arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit status (0 on success).
    """
    parser = argparse.ArgumentParser(
        prog="formation-export",
        description="Write a formation-train model's policy (residual base excluded) "
        "as one ONNX file with its observation layout and task in the metadata, to "
        "run with onnxruntime and numpy (agents.onnx_policy.OnnxController, or "
        "formation-bench --controllers onnx:FILE.onnx).",
    )
    parser.add_argument(
        "model", help="model .zip written by formation-train, or a shipped model name"
    )
    parser.add_argument(
        "--out", help="the .onnx file to write (default: MODEL's stem + .onnx here)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing --out"
    )
    args = parser.parse_args(argv)
    model = _model_argument(args.model)
    try:
        path = export_onnx(model, args.out, overwrite=args.overwrite)
    except (ValueError, FileExistsError) as error:
        print(f"formation-export: {error}", file=sys.stderr)
        return 2
    _, metadata = read_onnx(path)
    print(
        f"wrote {path} ({metadata['algo']}, input {metadata['input_dim']} -> mean "
        f"action 2; source sha256 {metadata['source_sha256'][:12]}...)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

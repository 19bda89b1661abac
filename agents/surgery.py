"""Weight surgery: a saved policy's weights laid into a fresh ``formation-train`` model.

``--init-from`` starts a run from a model file's weights (:func:`load_init_weights`),
through the safe loader. Two changes of the network keep the old behaviour:
more policy inputs (``--obstacle-slots``, :func:`widen_state_dict`) and another bound
of a residual policy (``--residual-scale``, :func:`rescale_residual_head`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_init_weights", "rescale_residual_head", "widen_state_dict"]


def load_init_weights(model: Any, path: str | Path, cfg: Any) -> None:
    """Copy the policy weights of the model file ``path`` into ``model``.

    The file goes through the safe model loader (:func:`agents.controller.load_model`):
    its metadata must fit the schema and its zip the metadata's hash, its weights must
    be finite, and nothing is unpickled.

    Args:
        model: the fresh SB3 model of ``cfg``.
        path: the model file (``.zip``).
        cfg: the run's :class:`agents.train_config.TrainConfig`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file fails the loader's checks
            (:class:`agents.model_file.ModelLoadError`), or is not a model of
            ``cfg``'s scenario and algo (another observation layout or network).
    """
    from agents.controller import load_model
    from agents.model_file import ModelLoadError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--init-from: no model file {path}")
    try:
        saved, meta = load_model(path)
    except ModelLoadError as error:
        raise ModelLoadError(f"--init-from: {error}") from None
    try:
        if meta["algo"] != cfg.algo:
            raise TypeError(f"it is a {meta['algo']} model")
        fresh = model.policy.state_dict()
        model.policy.load_state_dict(widen_state_dict(saved.policy.state_dict(), fresh))
    except (KeyError, RuntimeError, TypeError) as error:
        raise ValueError(
            f"--init-from: {path} is not a {cfg.scenario} {cfg.algo} model with "
            f"net_arch {cfg.net_arch}: {error}"
        ) from None
    if cfg.residual:
        rescale_residual_head(model, meta["residual_scale"], cfg.residual_scale)


def widen_state_dict(saved: dict[str, Any], fresh: dict[str, Any]) -> dict[str, Any]:
    """``saved`` weights laid into a network with more inputs (``--obstacle-slots``).

    A k-nearest network with obstacle slots appends its obstacle features after the
    features of the same network without them, so an old model's first policy and
    value layers become the left columns of the new ones and the new columns start
    at zero: the widened policy acts exactly as the old one until training moves
    them. The obstacle branch keeps its fresh initialisation. Any other mismatch is
    left to ``load_state_dict`` to report.

    Args:
        saved: the old policy's ``state_dict``.
        fresh: the new policy's ``state_dict`` (its shapes are the target).
    """
    widened = any(".phi_obstacles." in name for name in fresh) and not any(
        ".phi_obstacles." in name for name in saved
    )
    if not widened:
        return saved
    out = dict(saved)
    for name, tensor in fresh.items():
        old = saved.get(name)
        if old is None and ".phi_obstacles." in name:
            out[name] = tensor
        elif (
            old is not None
            and old.ndim == 2
            and tensor.ndim == 2
            and old.shape[0] == tensor.shape[0]
            and old.shape[1] < tensor.shape[1]
        ):
            wide = tensor.new_zeros(tensor.shape)
            wide[:, : old.shape[1]] = old
            out[name] = wide
    return out


def rescale_residual_head(model: Any, saved: float | None, scale: float) -> None:
    """Keep a loaded residual policy's behaviour under a new ``--residual-scale``.

    The applied residual is ``scale * clip(a, -1, 1)`` with ``a`` the Gaussian action.
    Multiplying the action head (mean weights and bias) by ``saved / scale`` and
    shifting its log-std by ``log(saved / scale)`` gives the same distribution of
    applied residuals wherever the old mean and noise stayed inside the clip; with a
    larger scale the policy can then learn to use the new authority.

    Args:
        model: the SB3 model whose policy is changed in place.
        saved: the residual bound the weights were trained with [u_max].
        scale: the run's bound [u_max].
    """
    import torch

    if saved is None or saved == scale:
        return
    factor = saved / scale
    policy = model.policy
    with torch.no_grad():
        policy.action_net.weight.mul_(factor)
        policy.action_net.bias.mul_(factor)
        policy.log_std.add_(float(np.log(factor)))

"""Learned controllers: PPO with parameter sharing over robots, and residual PPO.

* :class:`agents.vec_env.FormationVecEnv` - a native stable-baselines3 ``VecEnv`` over
  ``formation_env.vector_env``, one slot per robot (one shared policy);
* :mod:`agents.train` - ``formation-train``: presets per scenario, TensorBoard, periodic
  evaluation next to the ``vector_field`` baseline, checkpoints, ``--resume``;
* :class:`agents.controller.LearnedController` - a saved model acting through the
  controller protocol of ``formation_env.policy`` (dict, batched, ``predict``);
* :mod:`agents.presets` - the ``ppo`` and ``residual_ppo`` controllers (shipped
  pretrained models in ``agents/pretrained``).

Needs the ``rl`` extra (torch, stable-baselines3). Not the TF-Agents ``agents``
package of PyPI. Loading a model file unpickles code: load only files you trust.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "FormationVecEnv",
    "LearnedController",
    "ModelLoadError",
    "TrainConfig",
    "train",
]

_LAZY = {
    "FormationVecEnv": "agents.vec_env",
    "LearnedController": "agents.controller",
    "ModelLoadError": "agents.controller",
    "TrainConfig": "agents.train_config",
    "train": "agents.trainer",
}


def __getattr__(name: str) -> Any:
    # Lazy, so `import agents` does not pull in torch until something is used.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")

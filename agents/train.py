"""``formation-train``: PPO and residual PPO with parameter sharing over robots.

CleanRL-clear, SB3 underneath. One :class:`TrainConfig` holds every setting (each field
documented, with units); :func:`train` runs it and is what the tests call; :func:`main`
is the command line (``formation-train --help``), built from the same dataclass.

This module is the trainer's front door; its parts live along their seams:

* :mod:`agents.train_config` - :class:`TrainConfig`, :data:`TRAIN_PRESETS` and
  :func:`make_train_config`;
* :mod:`agents.algorithms` - the algorithm registry and :func:`build_model`
  (``residual_`` + an algorithm's name is the residual option);
* :mod:`agents.trainer` - :func:`train`, one run end to end;
* :mod:`agents.callbacks` - evaluation, selection and checkpoints (SB3 callbacks);
* :mod:`agents.resume` - the run folder, ``--resume`` and the newest checkpoint;
* :mod:`agents.surgery` - ``--init-from``'s weights into a changed network;
* :mod:`agents.train_meta` - the model file's metadata of a run, saving, export;
* :mod:`agents.train_cli` - the command line and the generated docs tables.

What a run does, top to bottom:

1. build the training env: :class:`agents.vec_env.FormationVecEnv` over
   ``formation_env.vector_env`` (one slot per robot, shared policy), with the
   preset's training kwargs (a coarser ``dt``, shaped rewards; see
   :data:`TRAIN_PRESETS`); residual PPO adds the ``vector_field`` base controller;
2. build PPO with :class:`agents.features.FormationFeatures` (fixed normalisation by
   ``d`` inside the policy) and a small tanh MLP;
3. learn, with a progress bar, TensorBoard logs (``<run>/tb``), periodic evaluation on
   fixed validation seeds logged next to the ``vector_field`` baseline on the same
   seeds (``<run>/evaluations.jsonl``), the best model by validation score saved as
   ``<run>/model.zip``, and checkpoints every ``checkpoint_every`` steps
   (``<run>/checkpoints/``), also written on Ctrl-C and when the run stops on an exception;
4. evaluate the saved model on the final seeds with the scenario's *default* env
   kwargs (as the benchmark does) and write ``model.json`` beside ``model.zip``.

Seeds. Evaluation episodes use seeds below :data:`TRAIN_SEED_BASE`; training teams are
seeded from ``TRAIN_SEED_BASE + 10_000 * seed`` upwards, so no training start is an
evaluation start.

Faults. Every file of a run is written atomically (:mod:`agents.runstate`), so a kill
-9 at any instant leaves each file whole, old or new. Evaluations and checkpoints
happen at rollout boundaries; a checkpoint holds the weights, the optimiser, the
training env (every team mid-episode) and the random streams of Python, NumPy and
torch, so ``--resume`` continues the newest complete checkpoint (skipping torn ones,
with a warning) exactly where it was taken: the resumed run's ``evaluations.jsonl``
equals an uninterrupted run's (timings aside). Ctrl-C writes the latest boundary as a
checkpoint; a torn or corrupt line of ``evaluations.jsonl`` is skipped with a warning.
``--resume`` refuses settings that would change the trajectory (anything but the
budget, the final evaluation and the output options).

Torch runs on one thread by default: with two cores and a small MLP it is fastest.
"""

from __future__ import annotations

from agents.algorithms import ALGORITHMS, build_model
from agents.runstate import sha256_file
from agents.surgery import load_init_weights
from agents.train_cli import main, options_markdown, presets_markdown
from agents.train_config import (
    TRAIN_PRESETS,
    TRAIN_SEED_BASE,
    TrainConfig,
    make_train_config,
)
from agents.train_meta import export_model, model_metadata, task_fields
from agents.trainer import RunResult, train

__all__ = [
    "ALGORITHMS",
    "TrainConfig",
    "TRAIN_PRESETS",
    "TRAIN_SEED_BASE",
    "make_train_config",
    "build_model",
    "export_model",
    "train",
    "main",
    "options_markdown",
    "presets_markdown",
    "RunResult",
]

# The names of before the split, kept for scripts and saved notebooks that use them.
PRESETS = TRAIN_PRESETS
make_config = make_train_config
_metadata = model_metadata
_task_fields = task_fields
_load_init_weights = load_init_weights
_sha256 = sha256_file

if __name__ == "__main__":
    raise SystemExit(main())

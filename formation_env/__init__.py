"""formation-env: multi-robot formation control with collision avoidance.

Unicycle robots controlled through their front points (Hernandez-Martinez and
Aranda-Bricaire, "Collision Avoidance in Formation Control using Discontinuous Vector
Fields"), over one compiled (numba) core batched over many environments, with thin
shells:

* :func:`parallel_env` - PettingZoo ``ParallelEnv`` (agents ``robot_0 ... robot_{n-1}``);
* :func:`env` - the PettingZoo AEC version;
* :func:`vector_env` - ``num_envs`` teams stepped together with arrays;
* ``gym.make("formation_env/Formation-v0", scenario=...)`` - a centralised
  ``gym.Env`` (one id per canonical scenario too), registered on import;
  ``gym.make_vec(id, num_envs=B, vectorization_mode="vector_entry_point")`` - the same
  team as a ``gymnasium.vector.VectorEnv`` over the batched core;
* :func:`torchrl_env` - a TorchRL ``EnvBase`` over the batched core (extra ``torchrl``).

Importing this package loads numpy, gymnasium and pettingzoo only.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

import formation_env._threads  # noqa: F401  (numba's threading layer, first)
from formation_env.config import EnvConfig, make_config
from formation_env.core import NonFiniteStateError
from formation_env.dynamics import Dynamics, dynamics_models, register_dynamics
from formation_env.envs.infos import episode_from_info, episode_metrics
from formation_env.envs.parallel import FormationParallelEnv, env, parallel_env, raw_env
from formation_env.envs.torchrl_env import torchrl_env
from formation_env.envs.vector import FormationVectorEnv, vector_env
from formation_env.formation import FormationSpec
from formation_env.hooks import StepView, TaskHooks
from formation_env.metrics import Metric, register_metric, unregister_metric
from formation_env.observation import ObsLayout
from formation_env.policy import BatchController, available_controllers, load_controller
from formation_env.scenarios import CANONICAL, SCENARIOS, Scenario, register_scenario
from formation_env.task import TaskInfo

__version__ = "0.1.0"

__all__ = [
    "NonFiniteStateError",
    "parallel_env",
    "env",
    "raw_env",
    "vector_env",
    "dynamics_models",
    "register_dynamics",
    "Dynamics",
    "Metric",
    "register_metric",
    "unregister_metric",
    "TaskHooks",
    "StepView",
    "torchrl_env",
    "episode_from_info",
    "episode_metrics",
    "FormationParallelEnv",
    "FormationVectorEnv",
    "FormationSpec",
    "EnvConfig",
    "make_config",
    "ObsLayout",
    "TaskInfo",
    "Scenario",
    "SCENARIOS",
    "register_scenario",
    "BatchController",
    "load_controller",
    "available_controllers",
    "gym_id",
    "GYM_IDS",
    "COARSE_IDS",
]


def gym_id(scenario: str) -> str:
    """The registered gym id of a scenario: ``"triangle_loose"`` -> ``"formation_env/TriangleLoose-v0"``."""
    camel = "".join(part[:1].upper() + part[1:] for part in scenario.split("_"))
    return f"formation_env/{camel}-v0"


_ENTRY_POINT = "formation_env.envs.single:FormationEnv"
_VECTOR_ENTRY_POINT = "formation_env.envs.gym_vector:make_vector"
COARSE_DT = 0.05
"""[s] The sample period of the ``-Coarse`` ids: the shipped models' training ``dt``
(episodes of the same duration in five times fewer steps)."""
_DEFAULT_DT = EnvConfig().dt


def _coarse_kwargs(name: str) -> dict:
    steps = SCENARIOS[name].max_cycles * _DEFAULT_DT / COARSE_DT
    return {"scenario": name, "dt": COARSE_DT, "max_cycles": max(1, round(steps))}


GYM_IDS = {"formation_env/Formation-v0": None} | {
    gym_id(name): name for name in CANONICAL
}
"""Registered gym id -> scenario (``None`` for the generic id that takes ``scenario=``)."""
COARSE_IDS = {gym_id(name).replace("-v0", "-Coarse-v0"): name for name in CANONICAL}
"""The learning settings' ids: each scenario at ``dt = COARSE_DT`` with the same
episode duration (``formation_env/Triangle-Coarse-v0``: 400 steps of 0.05 s)."""

for _id, _scenario in GYM_IDS.items():
    if _id not in registry:
        # The env truncates itself at max_cycles; registering the same horizon as
        # max_episode_steps shows it in the spec (SB3's make_vec_env, TimeLimit).
        steps = None if _scenario is None else SCENARIOS[_scenario].max_cycles
        register(
            id=_id,
            entry_point=_ENTRY_POINT,
            vector_entry_point=_VECTOR_ENTRY_POINT,
            kwargs={} if _scenario is None else {"scenario": _scenario},
            max_episode_steps=steps,
        )
for _id, _scenario in COARSE_IDS.items():
    if _id not in registry:
        _kwargs = _coarse_kwargs(_scenario)
        register(
            id=_id,
            entry_point=_ENTRY_POINT,
            vector_entry_point=_VECTOR_ENTRY_POINT,
            kwargs=_kwargs,
            max_episode_steps=_kwargs["max_cycles"],
        )

"""Gymnasium shell: a centralised single-agent view of the team, for ``gym.make``.

``gym.make`` must return a ``gym.Env``, so a registered id is the whole team as one
agent: the joint observation (every robot's observation, concatenated) and the joint
action (every robot's action, concatenated). Rewards are the team mean.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from formation_env.actions import action_shape, joint_action_space
from formation_env.config import real_array, validate_seed
from formation_env.envs._shell import SingleTeamShell
from formation_env.envs.parallel import _ENV_DOC

__all__ = ["FormationEnv"]


class FormationEnv(SingleTeamShell, gym.Env[np.ndarray, np.ndarray]):  # noqa: D101 (docstring set below)
    __doc__ = (
        "Formation control of unicycle robots, centralised Gymnasium API.\n\n"
        "Observation ``Box((n * obs_dim,), float32)``: the robots' observations "
        "concatenated (robot 0 first). Action ``Box(-1, 1, (2 n,), float32)``: the "
        "robots' actions concatenated. Reward: mean of the robots' rewards. The time "
        "limit is the env's own ``max_cycles`` (reported as ``truncated``), so it "
        "follows the scenario; ids are registered without ``max_episode_steps``. The info "
        "is the team's: the instant's metrics and the flat ``formation_episode_*`` "
        "entries (see :mod:`formation_env.envs.infos`).\n" + _ENV_DOC
    )

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(self, **kwargs: Any) -> None:
        self._init_shell(**kwargs)
        n, obs_dim = self.task.n_agents, self.task.obs_dim
        self.observation_space = spaces.Box(-np.inf, np.inf, (n * obs_dim,), np.float32)
        self.action_space = joint_action_space(self.task)
        self._per_robot = action_shape(self.task)

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start an episode; ``options`` as in ``parallel_env().reset``."""
        # Seeds as every shell takes them (np.int64 yes, True no), checked before
        # anything changes; a refused reset leaves the generator as it was.
        seeds = validate_seed(seed)
        kept = (self._np_random, self._np_random_seed)
        super().reset(seed=None if seeds is None else seeds[0])
        # The core draws from this env's np_random, so gym.make(...).reset(seed=s) and
        # parallel_env().reset(seed=s) start from the same state.
        try:
            obs, _ = self._core.reset(options=options, rngs=[self.np_random])
        except BaseException:
            self._np_random, self._np_random_seed = kept
            raise
        self._started()
        return obs[0].ravel(), self._team_info(self._core.current_result())

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Advance the team by ``dt`` with the joint action ``(2 n,)``."""
        if self._ended:
            raise RuntimeError("the episode has ended; call reset() before step()")
        n = self.task.n_agents
        arr = real_array(action, "action")
        width = 2 if self._per_robot else 1  # [ax, ay], or one discrete index
        if arr.shape != (width * n,):
            what = "[ax, ay]" if self._per_robot else "the action index (0..8)"
            raise ValueError(
                f"action must have shape ({width * n},): {what} of each of the {n} "
                f"robots, got {arr.shape}"
            )
        result = self._core.step_result(arr.reshape(1, n, *self._per_robot))
        obs, rewards = result.obs, result.rewards
        terminated, truncated = bool(result.terminated[0]), bool(result.truncated[0])
        self._ended = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return (
            obs[0].ravel(),
            float(rewards[0].mean()),
            terminated,
            truncated,
            self._team_info(result),
        )

"""A native stable-baselines3 ``VecEnv`` over the batched core, one slot per robot.

Parameter sharing without SuperSuit: ``FormationVecEnv(num_teams, **env_kwargs)`` runs
``formation_env.vector_env(num_teams, **env_kwargs)`` and shows SB3 ``num_teams * n``
independent-looking environments, slot ``b * n + i`` being robot ``i`` of team ``b``.
One shared policy acts for every robot from that robot's own observation (the paper's
law is decentralised too). Each slot gets its robot's own reward; terminations and
truncations are the team's, so all ``n`` slots of a team finish together, and the
core's same-step autoreset (``AutoresetMode.SAME_STEP`` of
:class:`formation_env.autoreset.Autoreset`) maps directly onto SB3's convention
(``infos[k]["terminal_observation"]``, ``infos[k]["TimeLimit.truncated"]``).

Seeding: ``seed(s)`` followed by ``reset()`` seeds team ``b`` with ``s + b``, exactly as
``vector_env(...).reset(seed=s)``, so a slot steps the same trajectory as the core
under the same actions. ``get_attr`` / ``set_attr`` / ``env_method`` act on the one core
shared by all slots.

With ``base`` (residual PPO) the policy's action is a bounded residual added to the
base controller's action and each observation carries the base action
(:mod:`agents.residual`).

With ``k_neighbours=K`` the core still produces the full observation (the base
controller reads it), and the policy gets the k-nearest observation computed from it
(:class:`agents.policy_input.PolicyInput`, the pipeline the learned controller
acts through): its size does not depend on the team
size, so :class:`MixedFormationVecEnv` can put cores of different ``n`` and scenarios
side by side under one policy.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvStepReturn,
)

import formation_env
from agents.policy_input import PolicyInput
from agents.residual import BASE_DIM, compose
from formation_env.autoreset import AutoresetMode
from formation_env.obstacles import OBSERVED_OBSTACLES
from formation_env.policy import BatchController

__all__ = ["FormationVecEnv", "MixedFormationVecEnv", "TEAM_METRICS"]

TEAM_METRICS = ("success", "collision", "violation", "trapped", "final_error_m")
"""Episode metrics in ``infos[k]["formation_episode"]`` of each team's robot 0."""


class FormationVecEnv(VecEnv):
    """SB3 ``VecEnv`` with one slot per robot over ``formation_env.vector_env``.

    Args:
        num_teams: number of environments (teams) ``B`` in the core.
        base: a base controller for residual control, or ``None`` (plain PPO).
        residual_scale: bound of the residual per action component [u_max]
            (only with ``base``).
        k_neighbours: give the policy the k-nearest observation with this many
            slots (``None``: the full observation).
        obstacle_slots: with ``k_neighbours``, also this many obstacle slots (the
            task's nearest discs, zero padding for a task without obstacles; 0: none).
        **env_kwargs: keyword arguments of ``formation_env.vector_env``.

    Attributes:
        core: the batched core (``formation_env.FormationVectorEnv``).
        env_time_s: wall time spent inside the core's ``step``/``reset`` [s].
        base_time_s: wall time spent in the base controller [s].
    """

    def __init__(
        self,
        num_teams: int,
        base: BatchController | None = None,
        residual_scale: float = 0.5,
        k_neighbours: int | None = None,
        obstacle_slots: int = 0,
        **env_kwargs: Any,
    ) -> None:
        # SB3's VecEnv convention is Gymnasium's same-step autoreset: the core's
        # policy object (formation_env.autoreset) resets a finished team inside the
        # ending step and keeps its last observation under ``final_obs``.
        self.core = formation_env.vector_env(
            num_teams, autoreset=AutoresetMode.SAME_STEP, **env_kwargs
        )
        self.task = self.core.task
        self.num_teams = int(num_teams)
        self.n_agents = self.core.n_agents
        self.base = base
        if base is not None and not residual_scale > 0:
            raise ValueError(
                f"residual_scale must be > 0 (in u_max), got {residual_scale!r}"
            )
        self.residual_scale = float(residual_scale)
        self.extra = BASE_DIM if base is not None else 0
        self.k_neighbours = None if k_neighbours is None else int(k_neighbours)
        self.scenario = env_kwargs.get("scenario")
        if obstacle_slots not in (0, OBSERVED_OBSTACLES) or isinstance(
            obstacle_slots, bool
        ):
            raise ValueError(
                f"obstacle_slots must be 0 or {OBSERVED_OBSTACLES} (the obstacles "
                f"every env observes), got {obstacle_slots!r}"
            )
        self.obstacle_slots = int(obstacle_slots)
        if self.obstacle_slots and self.k_neighbours is None:
            raise ValueError(
                f"obstacle_slots={obstacle_slots} needs k_neighbours (the full "
                f"observation holds the task's obstacles already)"
            )
        self.inputs = PolicyInput(
            self.task.layout, self.k_neighbours, self.obstacle_slots, base is not None
        )
        obs_space = spaces.Box(-np.inf, np.inf, (self.inputs.dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.env_time_s = 0.0
        self.base_time_s = 0.0
        self._actions: np.ndarray | None = None
        self._base_actions: np.ndarray | None = None
        self._team_seed: int | None = None
        self._returns = np.zeros((self.num_teams, self.n_agents))
        self._started = time.perf_counter()
        super().__init__(self.num_teams * self.n_agents, obs_space, act_space)

    # ---------------------------------------------------------------- helpers
    def _base_act(self, obs: np.ndarray) -> np.ndarray:
        start = time.perf_counter()
        out = self.base.act_batch(obs)
        self.base_time_s += time.perf_counter() - start
        return np.asarray(out, np.float64)

    def _policy_obs(
        self, obs: np.ndarray, base_actions: np.ndarray | None
    ) -> np.ndarray:
        """What the policy reads ``(..., n, dim)`` from the core's observations."""
        return self.inputs(obs, base_actions)

    def _agent_obs(
        self, obs: np.ndarray, base_actions: np.ndarray | None
    ) -> np.ndarray:
        return self._policy_obs(obs, base_actions).reshape(self.num_envs, -1)

    # ------------------------------------------------------------------- API
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next :meth:`reset`: team ``b`` gets ``seed + b``.

        Returns:
            The seed of every slot (robots of a team share their team's).
        """
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._team_seed = int(seed)
        return [
            self._team_seed + b
            for b in range(self.num_teams)
            for _ in range(self.n_agents)
        ]

    def reset(self) -> np.ndarray:
        """Reset every team; returns ``(num_teams * n, obs_dim [+ 2])`` float32."""
        options = self._options[0] or None
        start = time.perf_counter()
        obs, _ = self.core.reset(seed=self._team_seed, options=options)
        self.env_time_s += time.perf_counter() - start
        self._team_seed = None
        self._reset_seeds()
        self._reset_options()
        self._returns[:] = 0.0
        self._started = time.perf_counter()
        self._base_actions = self._base_act(obs) if self.base is not None else None
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._agent_obs(obs, self._base_actions)

    def step_async(self, actions: np.ndarray) -> None:
        """Store the slots' actions ``(num_teams * n, 2)`` for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every team once; see the module docstring for the slot convention."""
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        B, n = self.num_teams, self.n_agents
        actions = np.asarray(self._actions, np.float64)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2) (one row per robot "
                f"slot), "
                f"got {actions.shape}"
            )
        actions = actions.reshape(B, n, 2)
        if self.base is not None:
            actions = compose(self._base_actions, actions, self.residual_scale)
        self._actions = None
        start = time.perf_counter()
        obs, rewards, term, trunc, infos = self.core.step(actions)
        self.env_time_s += time.perf_counter() - start
        self._returns += rewards
        finished = term[:, 0] | trunc[:, 0]
        if self.base is not None:
            self._base_actions = self._base_act(obs)
        agent_obs = self._agent_obs(obs, self._base_actions)
        slot_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if finished.any():
            final = infos["final_obs"]
            envs = np.flatnonzero(finished)
            final_base = self._base_act(final[envs]) if self.base is not None else None
            final_obs = self._policy_obs(final[envs], final_base)
            episode = infos["formation_episode"]
            elapsed = round(time.perf_counter() - self._started, 6)
            for row, b in enumerate(envs):
                length = int(episode["length"][b])
                truncated = bool(trunc[b, 0] and not term[b, 0])
                team = {key: episode[key][b].item() for key in TEAM_METRICS}
                for i in range(n):
                    info: dict[str, Any] = {
                        "terminal_observation": final_obs[row, i],
                        "TimeLimit.truncated": truncated,
                        "episode": {
                            "r": float(self._returns[b, i]),
                            "l": length,
                            "t": elapsed,
                        },
                    }
                    if i == 0:
                        info["formation_episode"] = team
                        info["scenario"] = self.scenario
                    slot_infos[b * n + i] = info
            self._returns[envs] = 0.0
        dones = np.repeat(finished, n)
        return agent_obs, rewards.reshape(-1).astype(np.float32), dones, slot_infos

    def close(self) -> None:
        """Release the core."""
        self.core.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """An attribute of the shared core, once per requested slot."""
        if attr_name == "render_mode":
            value = None
        else:
            value = getattr(self.core, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(
        self, attr_name: str, value: Any, indices: VecEnvIndices = None
    ) -> None:
        """Set an attribute of the shared core (all slots share it)."""
        setattr(self.core, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the shared core once; its result is repeated per slot."""
        result = getattr(self.core, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No slot is a wrapped ``gym.Env`` (the core is not a ``gym.Env``)."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Rendering is not supported on the training adapter."""
        return [None for _ in range(self.num_envs)]


class MixedFormationVecEnv(VecEnv):
    """Several :class:`FormationVecEnv` (any scenarios and team sizes) as one VecEnv.

    The parts' slots are concatenated in order; all parts must show the policy the
    same observation space (the k-nearest observation makes it independent of ``n``).
    ``seed(s)`` seeds part ``p``'s team ``b`` with ``s + offset_p + b``, the offsets
    being the teams of the parts before it, so no two teams share a seed.

    Args:
        parts: the per-scenario VecEnvs.

    Attributes:
        parts: the parts.
        env_time_s: wall time inside the cores' ``step``/``reset`` [s] (sum of parts).
        base_time_s: wall time in the base controllers [s] (sum of parts).
    """

    def __init__(self, parts: Sequence[FormationVecEnv]) -> None:
        if not parts:
            raise ValueError("MixedFormationVecEnv needs at least one part")
        spaces_ = {p.observation_space.shape for p in parts}
        if len(spaces_) != 1:
            raise ValueError(
                f"parts show different observation shapes {sorted(spaces_)}; give "
                f"every part the same k_neighbours and obstacle_slots (and the same "
                f"base or none)"
            )
        self.parts = list(parts)
        self.extra = parts[0].extra
        self.k_neighbours = parts[0].k_neighbours
        self.obstacle_slots = parts[0].obstacle_slots
        self._bounds = np.cumsum([0] + [p.num_envs for p in parts])
        self._team_offsets = np.cumsum([0] + [p.num_teams for p in parts])
        super().__init__(
            int(self._bounds[-1]), parts[0].observation_space, parts[0].action_space
        )

    @property
    def env_time_s(self) -> float:  # noqa: D102
        return sum(p.env_time_s for p in self.parts)

    @property
    def base_time_s(self) -> float:  # noqa: D102
        return sum(p.base_time_s for p in self.parts)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next :meth:`reset` of every part (see the class docstring)."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        out: list[int | None] = []
        for part, offset in zip(self.parts, self._team_offsets, strict=False):
            out += list(part.seed(int(seed) + int(offset)))
        return out

    def reset(self) -> np.ndarray:
        """Reset every part; ``(num_envs, dim)`` float32."""
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return np.concatenate([p.reset() for p in self.parts])

    def step_async(self, actions: np.ndarray) -> None:
        """Hand each part its slice of the actions ``(num_envs, 2)``."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2), got {actions.shape}"
            )
        for p, part in enumerate(self.parts):
            part.step_async(actions[self._bounds[p] : self._bounds[p + 1]])

    def step_wait(self) -> VecEnvStepReturn:
        """Step every part once; concatenated observations, rewards, dones, infos."""
        results = [part.step_wait() for part in self.parts]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Release every core."""
        for part in self.parts:
            part.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """An attribute of the part that holds each requested slot."""
        return [
            self._owner(i)[0].get_attr(attr_name, [0])[0]
            for i in self._get_indices(indices)
        ]

    def set_attr(
        self, attr_name: str, value: Any, indices: VecEnvIndices = None
    ) -> None:
        """Set an attribute on every part."""
        for part in self.parts:
            part.set_attr(attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of each part's core once; results repeated per slot."""
        results = [
            part.env_method(method_name, *method_args, indices=[0], **method_kwargs)[0]
            for part in self.parts
        ]
        return [results[self._owner(i)[1]] for i in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """No slot is a wrapped ``gym.Env``."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Rendering is not supported on the training adapter."""
        return [None for _ in range(self.num_envs)]

    def _owner(self, slot: int) -> tuple[FormationVecEnv, int]:
        p = int(np.searchsorted(self._bounds, slot, side="right") - 1)
        return self.parts[p], p

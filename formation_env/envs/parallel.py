"""PettingZoo shells: :class:`FormationParallelEnv` and the AEC :func:`env`.

| Import             | ``formation_env.parallel_env(scenario="triangle")``          |
|--------------------|--------------------------------------------------------------|
| Actions            | Continuous                                                   |
| Parallel API       | Yes (native); AEC through ``formation_env.env()``            |
| Agents             | ``robot_0 ... robot_{n-1}``                                  |
| Agent count        | ``n`` (2 to any; 30 in ``crowd30``)                          |
| Action shape       | ``(2,)``                                                     |
| Action values      | ``Box(-1, 1, (2,), float32)``                                |
| Observation shape  | ``(obs_dim,)``: ``7 n - 2`` without obstacles (ObsLayout)    |
| State shape        | ``(3 n,)`` poses (``(2 n,)`` for point robots)               |
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import conversions, wrappers

from formation_env.actions import action_shape, robot_action_space, to_continuous
from formation_env.config import real_array
from formation_env.envs._shell import SingleTeamShell
from formation_env.schema import robot_infos

__all__ = ["FormationParallelEnv", "FormationAECEnv", "parallel_env", "env", "raw_env"]

_ENV_DOC = """
## Description

``n`` unicycle robots (eq. 19 of Hernandez-Martinez & Aranda-Bricaire, "Collision
Avoidance in Formation Control using Discontinuous Vector Fields") must reach a
formation, given as desired relative positions ``c_ij`` of their front points
``alpha_i = (x_i + ell cos th_i, y_i + ell sin th_i)``, without two front points coming
closer than the minimum allowed distance ``d`` and without their bodies colliding.
The formation is free in position and fixed in orientation, as in the paper.

## Action Space

``Box(-1, 1, (2,), float32)`` per robot. With ``action_type="front_point"`` (default)
the action times ``u_max`` (0.1 m/s) is the desired world-frame velocity of the front
point; the env applies ``[v, omega] = A^-1(theta) u`` (eq. 22) and the wheel-speed
limit (curvature kept). With ``action_type="unicycle"`` the action is
``[v / v_max, omega / omega_max]``. Out-of-range actions are clipped to ``[-1, 1]``;
NaN or inf raise ``ValueError`` naming the robot, and the step changes nothing.

## Observation Space

A float32 vector per robot, world frame, laid out by
:class:`formation_env.observation.ObsLayout` (decode by name: ``env.task.layout``):
heading ``[cos, sin]`` (2), formation error ``phi_i`` (2, m), relative front-point
positions of the others (2(n-1), m), their desired relative positions ``c_ij``
(2(n-1), m), neighbour mask (n-1), relative headings ``[cos, sin]`` (2(n-1)),
``d`` (1, m). Others are ordered ``(i+1) % n, (i+2) % n, ...``.

## Rewards

Per robot ``i``, per step: ``reward_progress * (e_i(t-1) - e_i(t)) / d`` (``e_i`` the
largest error of ``i``'s graph edges, m) ``- reward_distance * sum_j max(0, 1 - r_ij / d)``
``- reward_collision * [i's body overlaps another]`` ``- reward_control * ||a_i||^2``
``+ reward_formation * [formation error <= 0.05 d]``. Defaults 5, 1, 50, 0.001, 0.1.

## Starting State

The scenario's distribution (front points uniform in a disc, ``1.1 d`` apart, headings
uniform, unless the scenario says otherwise), or exact poses through
``reset(options={"initial_state": poses})``.

## Episode End

Termination (whole team) on a body collision when ``terminate_on_collision`` (default),
and on reaching the formation when ``terminate_on_success``; truncation after
``max_cycles`` steps. ``infos[agent]`` carries the metrics of the instant
(``formation_error``, ``min_distance``, ``min_distance_ratio``, ``collision``,
``violation``, ...), the robot's own (``agent_error``, ``agent_min_distance``,
``agent_collision``) and the episode's: ``formation_episode_done`` (true on the last
step) and ``formation_episode_<metric>`` (``formation_episode_success``, ...), zero until
the last step. Every value is a number and the keys are the same from ``reset`` on
(TorchRL builds its specs from the first infos); a time that does not exist is ``inf``
(see :mod:`formation_env.envs.infos`). ``info["episode"]`` is left to the wrappers.

## Arguments

See :class:`formation_env.config.EnvConfig` (all JSON values, all with units).

## Version History

* v0: initial release.
"""


class FormationParallelEnv(SingleTeamShell, ParallelEnv):  # noqa: D101 (docstring set below)
    __doc__ = (
        "Formation control of unicycle robots, PettingZoo parallel API.\n" + _ENV_DOC
    )

    metadata = {
        "name": "formation_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 100,
    }

    def __init__(self, **kwargs: Any) -> None:
        self._init_shell(**kwargs)
        self.possible_agents = self.task.agents
        self.agents: list[str] = []
        n, obs_dim = self.task.n_agents, self.task.obs_dim
        self._observation_spaces = {
            a: spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
            for a in self.possible_agents
        }
        self._action_spaces = {
            a: robot_action_space(self.task) for a in self.possible_agents
        }
        self._action_shape = action_shape(self.task)
        self._continuous = self.task.continuous_actions
        self._prechecked = False  # FormationAECEnv's step: the actions are checked
        self._agent_set = frozenset(self.possible_agents)
        width = 2 if self.task.dynamics == "point" else 3
        self.state_space = spaces.Box(-np.inf, np.inf, (n * width,), np.float32)

    # PettingZoo asks for the same space object on every call.
    def observation_space(self, agent: str) -> spaces.Box:
        """Observation space of one robot."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """Action space of one robot: ``Box(-1, 1, (2,), float32)``.

        ``Discrete(9)`` with ``continuous_actions=False``.
        """
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode.

        Args:
            seed: seeds the env's generator; ``None`` continues it.
            options: ``{"initial_state": poses}`` with poses ``(n, 3)`` [m, m, rad]
                (``(n, 2)`` for point robots) places robots exactly;
                ``{"spawn_radius": r}`` [m] widens or narrows the start disc.

        Returns:
            observations and infos, keyed by agent.
        """
        obs, _ = self._core.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        self._started()
        return self._split(obs[0]), self._agent_infos(self._core.current_result())

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance all robots by ``dt``.

        Args:
            actions: one action per live agent, ``{"robot_0": array([ax, ay]), ...}``.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)``, dicts keyed
            by agent. When the episode ends, ``agents`` becomes empty.

        Raises:
            RuntimeError: stepping before ``reset()`` or after the episode ended.
            TypeError, KeyError, ValueError: malformed actions (nothing changes).
        """
        if self._ended:
            raise RuntimeError(
                "the episode has ended (or reset() was never called); call reset() before "
                "step()"
            )
        if not isinstance(actions, dict):
            raise TypeError(
                f"actions must be a dict keyed by {self.agents}, got {type(actions).__name__}"
            )
        agents = self.possible_agents
        # One check and one array for the usual call: every live agent's (2,) action.
        if actions.keys() != self._agent_set:  # set-like keys: one C-level compare
            missing = [a for a in self.agents if a not in actions]
            extra = [a for a in actions if a not in self._action_spaces]
            raise KeyError(
                f"actions must have exactly the keys {self.agents}; missing {missing}, "
                f"unknown {extra}"
            )
        try:
            joint = real_array([actions[a] for a in agents])
        except ValueError:
            joint = None  # ragged or not real numbers: the loop below names the robot
        if joint is None or joint.shape != (len(agents), *self._action_shape):
            for agent in agents:
                _check_agent_action(agent, actions[agent], self._action_shape)
        if self._prechecked or self._finite(joint):
            # The AEC env checked each robot's action as it arrived, or the joint
            # array is of real, finite numbers and of the right shape: no second check.
            result = self._core.step_checked(joint[None])
        else:
            result = self._core.step_result(joint[None])  # the check that names the robot
        obs_d = self._split(result.obs[0])
        rew_d = dict(zip(agents, result.rewards[0].tolist(), strict=True))
        done_term = bool(result.terminated[0])
        done_trunc = bool(result.truncated[0])
        term_d = dict.fromkeys(agents, done_term)
        trunc_d = dict.fromkeys(agents, done_trunc)
        info_d = self._agent_infos(result)
        if done_term or done_trunc:
            self.agents = []
            self._ended = True
        if self.render_mode == "human":
            self.render()
        return obs_d, rew_d, term_d, trunc_d, info_d

    def _finite(self, joint: np.ndarray) -> bool:
        """Continuous actions, all finite (a sum over Python floats: a tiny array)."""
        # An overflowing sum of finite values only sends the step to the full check.
        return self._continuous and math.isfinite(sum(joint.ravel().tolist()))

    def _split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.possible_agents, obs, strict=True))

    def _agent_infos(self, result: Any) -> dict[str, dict]:
        # Flat and numeric, the same keys from reset on (formation_env.envs.infos).
        team = self._team_info(result)
        return robot_infos(team, self.possible_agents, result.agent_out[0].tolist())


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    """Create the PettingZoo ``ParallelEnv``.

    Args:
        **kwargs: environment keyword arguments, plain JSON values (see
            :class:`formation_env.config.EnvConfig`), e.g. ``scenario="triangle"``.

    Raises:
        TypeError: an unknown keyword (the message names the closest known one).
        ValueError: a bad value (the message says the fix).
    """
    return FormationParallelEnv(**kwargs)


class FormationAECEnv(conversions.parallel_to_aec_wrapper):
    """PettingZoo's parallel-to-AEC conversion, checking each action as it arrives.

    PettingZoo's wrapper buffers the actions of robots ``0 .. n-2`` unchecked and hands
    them to the parallel ``step`` with the last robot's: a NaN of robot 0 then raised
    only at robot ``n-1``, and the buffered NaN kept every later ``step`` failing until
    ``reset()``. Here a bad action is refused at once, naming its robot, and nothing
    is buffered: the same robot may act again.
    """

    def step(self, action: Any) -> None:
        """Buffer one robot's action; step the physics after the last robot's.

        Raises:
            ValueError: the action is not two finite real numbers (nothing changes).
        """
        agent = self.agent_selection
        live = not (self.terminations[agent] or self.truncations[agent])
        if not live:
            super().step(action)
            return
        # The checked copy is buffered: a later change of the caller's array cannot
        # slip past the check (the parallel step does not check these again).
        action = _check_agent_action(agent, action, action_shape(self.env.task))
        if not self._agent_selector.is_last():
            super().step(action)
            return
        previous = self._actions.get(agent)
        self.env._prechecked = True  # every buffered action passed the check above
        try:
            super().step(action)
        except Exception:
            # The parallel step refused (and changed nothing): forget this action
            # too, so the robot can act again.
            self._actions[agent] = previous
            raise
        finally:
            self.env._prechecked = False


def _check_agent_action(agent: str, action: Any, shape: tuple = (2,)) -> np.ndarray:
    """One robot's action checked (real, its shape, finite or a valid index); a copy."""
    value = np.array(real_array(action, f"action of {agent}"))
    if value.shape != shape:
        what = "[ax, ay] in [-1, 1]" if shape else "one index 0..8"
        raise ValueError(
            f"action of {agent} must have shape {shape}, got {value.shape}; each "
            f"robot takes {what}"
        )
    if not shape:
        to_continuous(value[None], 1, 1)  # an integer in range, or a clear error
        return value
    if not np.isfinite(value).all():
        raise ValueError(
            f"action of {agent} is not finite: {value.tolist()}; actions must be "
            f"finite numbers in [-1, 1] (nothing was buffered; act again)"
        )
    return value


def raw_env(**kwargs: Any) -> FormationAECEnv:
    """The AEC version without PettingZoo's checking wrappers."""
    return FormationAECEnv(parallel_env(**kwargs))


def env(**kwargs: Any):
    """Create the PettingZoo AEC env (robots act in turn; physics steps after the last).

    Args:
        **kwargs: as :func:`parallel_env`.
    """
    # No AssertOutOfBoundsWrapper: out-of-range actions are clipped by design.
    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))

"""A ``gymnasium.vector.VectorEnv`` over the batched core, for ``gym.make_vec``.

``gym.make_vec(id, num_envs=B, vectorization_mode="vector_entry_point")`` builds
:class:`FormationGymVectorEnv` for every registered id: the same centralised team as
``gym.make(id)`` (joint observation ``(n * obs_dim,)``, joint action ``(2 n,)``, the
team's mean reward), ``B`` of them stepped by one array call instead of ``B`` Python
envs. It returns what ``vectorization_mode="sync"`` returns, to the bit, for the same
seeds and actions: the same observations, rewards, flags and infos (each key of the
single env's info as a ``(B,)`` array with its ``_key`` mask), and environment ``b`` of
a batch reset with ``seed = s`` follows ``gym.make(id).reset(seed=s + b)``.

Autoreset follows Gymnasium's modes (https://farama.org/Vector-Autoreset-Mode),
chosen with the ``autoreset_mode`` keyword (an :class:`AutoresetMode` or its value):

* ``"NextStep"`` (default, as Gymnasium's own vector envs): the step after an episode
  ended resets that environment, ignores its action and returns its first observation
  with reward 0 and both flags false. Every vector wrapper accepts this mode
  (``NormalizeObservation`` accepts no other).
* ``"SameStep"``: the ending step resets the environment at once; it returns the next
  episode's first observation and info, and the finished ones under
  ``infos["final_obs"]`` and ``infos["final_info"]`` (masked by ``_final_obs`` and
  ``_final_info``).
* ``"Disabled"``: a finished environment waits for
  ``reset(options={"reset_mask": mask})``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import logger, spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from formation_env.actions import action_shape, joint_action_space
from formation_env.autoreset import autoreset_mode as _autoreset_mode
from formation_env.autoreset import final_info, final_obs
from formation_env.config import real_array
from formation_env.envs.infos import batched_episode
from formation_env.envs.vector import FormationVectorEnv

__all__ = ["FormationGymVectorEnv", "make_vector"]


class FormationGymVectorEnv(VectorEnv):
    """``num_envs`` centralised teams as one Gymnasium ``VectorEnv``.

    Args:
        num_envs: batch size ``B``.
        autoreset_mode: ``"NextStep"`` (default), ``"SameStep"`` or ``"Disabled"``
            (see the module docstring).
        **kwargs: environment keyword arguments, as ``gym.make`` takes them (see
            :class:`formation_env.config.EnvConfig`).

    Raises:
        TypeError: an unknown keyword.
        ValueError: a bad value, or an unknown ``autoreset_mode``.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_fps": 100,
    }

    def __init__(
        self,
        num_envs: int,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        mode = _autoreset_mode(autoreset_mode)
        # The core resets finished environments at the time the mode says
        # (formation_env.autoreset); this shell reshapes and flattens.
        self.core = FormationVectorEnv(num_envs, autoreset=mode, **kwargs)
        core = self.core
        self.num_envs = core.num_envs
        self.task = core.task
        n, obs_dim = core.n_agents, core.obs_dim
        self._n = n
        self.single_observation_space = spaces.Box(
            -np.inf, np.inf, (n * obs_dim,), np.float32
        )
        self.single_action_space = joint_action_space(self.task)
        self._per_robot = action_shape(self.task)
        self.observation_space = batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = core.config.render_mode
        self.metadata = dict(
            self.metadata, autoreset_mode=mode, render_fps=round(1.0 / self.task.dt)
        )
        # Every environment has every key at every step: one shared, read-only mask.
        self._all = np.ones(self.num_envs, dtype=bool)
        self._all.flags.writeable = False

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """The autoreset mode this env was built with."""
        return self.metadata["autoreset_mode"]

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every environment, or the masked ones.

        Args:
            seed: an int ``s`` (environment ``b`` gets ``s + b``), one seed per
                environment, or ``None`` to continue each environment's generator.
            options: ``{"reset_mask": mask}`` with a ``(num_envs,)`` bool array resets
                only the masked environments; ``{"initial_state": poses}`` and
                ``{"spawn_radius": r}`` as in ``parallel_env().reset``.

        Returns:
            observations ``(num_envs, n * obs_dim)`` float32 and infos.
        """
        # The core checks seed and options before it changes anything.
        obs, infos = self.core.reset(seed=seed, options=options)
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        return self._joint(obs), self._infos(infos)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every environment by ``dt`` with joint actions ``(num_envs, 2 n)``."""
        B, n = self.num_envs, self._n
        arr = real_array(actions, "actions")
        width = 2 if self._per_robot else 1  # [ax, ay], or one discrete index
        if arr.shape != (B, width * n):
            what = "[ax, ay]" if self._per_robot else "the action index (0..8)"
            raise ValueError(
                f"actions must have shape ({B}, {width * n}): {what} of each of the "
                f"{n} robots, for each of the {B} environments; got {arr.shape}"
            )
        core = self.core
        r = core.step_result(arr.reshape(B, n, *self._per_robot))
        rewards = r.rewards.mean(axis=1)
        term, trunc = r.terminated.copy(), r.truncated.copy()
        if r.final_obs is None:
            return self._joint(r.obs), rewards, term, trunc, self._infos(core.result_infos(r))
        # SameStep: the infos are the next episode's first; the ending step's go to
        # final_obs and final_info (Gymnasium's layout).
        finished = r.finished
        out = self._infos(core.current_infos())
        out.update(
            final_obs=final_obs(self._joint(r.final_obs), finished),
            _final_obs=finished.copy(),
            final_info=final_info(self._infos(core.result_infos(r)), finished),
            _final_info=finished.copy(),
        )
        return self._joint(r.obs), rewards, term, trunc, out

    def _joint(self, obs: np.ndarray) -> np.ndarray:
        return obs.reshape(self.num_envs, -1)

    def _infos(self, infos: dict[str, Any]) -> dict[str, Any]:
        """The single env's info keys as ``(B,)`` arrays, each with its ``_key`` mask."""
        out: dict[str, Any] = {}
        for key in self.core.info_keys:  # the schema's and the user metrics'
            out[key] = infos[key]
            out["_" + key] = self._all
        for key, value in batched_episode(infos, self.num_envs).items():
            out[key] = value
            out["_" + key] = self._all
        return out

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One ``(H, W, 3)`` uint8 frame per environment (Gymnasium's vector convention).

        For one environment of a large batch, ``envs.core.render(env_index=b)``
        draws only that one.
        """
        if self.render_mode is None:
            logger.warn(
                "You are calling render without a render mode; make the env with "
                'render_mode="rgb_array", e.g. gym.make_vec(id, num_envs=4, '
                'vectorization_mode="vector_entry_point", render_mode="rgb_array")'
            )
            return None
        return tuple(self.core.render(env_index=b) for b in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Release the renderers (also of an env whose construction failed)."""
        core = getattr(self, "core", None)
        if core is not None:
            core.close()


def make_vector(
    num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any
) -> FormationGymVectorEnv:
    """The ``vector_entry_point`` of every registered id.

    Args:
        num_envs: batch size ``B``.
        max_episode_steps: what ``gym.make_vec`` passes from the id's registration
            (or the caller): the episode length when ``max_cycles`` is not given
            (the env truncates its own episodes; a vector env has no TimeLimit).
        **kwargs: ``autoreset_mode`` and environment keyword arguments (as
            ``gym.make`` takes them).
    """
    if max_episode_steps is not None and kwargs.get("max_cycles") is None:
        kwargs["max_cycles"] = max_episode_steps
    return FormationGymVectorEnv(num_envs, **kwargs)

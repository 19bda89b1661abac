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
from formation_env.config import real_array
from formation_env.schema import STEP_INFO_KEYS
from formation_env.envs.infos import batched_episode
from formation_env.envs.vector import FormationVectorEnv

__all__ = ["FormationGymVectorEnv", "make_vector"]


def _mode(value: Any) -> AutoresetMode:
    if isinstance(value, AutoresetMode):
        return value
    try:
        return AutoresetMode(value)
    except ValueError:
        names = [m.value for m in AutoresetMode]
        raise ValueError(
            f"autoreset_mode must be one of {names} (or a gymnasium.vector.AutoresetMode), "
            f"got {value!r}"
        ) from None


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
        mode = _mode(autoreset_mode)
        # The core never resets by itself: this shell resets finished environments
        # through the reset mask, at the time the chosen mode says.
        self.core = FormationVectorEnv(num_envs, autoreset=False, **kwargs)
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
        self._autoreset_envs = np.zeros(self.num_envs, dtype=bool)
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
        mask = None if options is None else options.get("reset_mask")
        if mask is None:
            self._autoreset_envs[:] = False
        else:
            self._autoreset_envs[np.asarray(mask)] = False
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
        mode = self.autoreset_mode
        pending = (
            self._autoreset_envs.copy() if mode is AutoresetMode.NEXT_STEP else None
        )
        if pending is not None and pending.all():
            # Every environment starts over: no physics this step.
            obs, infos = self.core.reset()
            rewards = np.zeros(B)
            term = np.zeros(B, dtype=bool)
            trunc = np.zeros(B, dtype=bool)
            out = self._infos(infos)
            self._autoreset_envs = np.zeros(B, dtype=bool)
        else:
            obs, rew_n, term_n, trunc_n, infos = self.core.step(arr.reshape(B, n, *self._per_robot))
            rewards = rew_n.mean(axis=1)
            term, trunc = term_n[:, 0].copy(), trunc_n[:, 0].copy()
            out = self._infos(infos)
            finished = term | trunc
            if mode is AutoresetMode.SAME_STEP and finished.any():
                obs, out = self._same_step_reset(obs, out, finished)
            elif pending is not None and pending.any():
                episode = {k: v for k, v in out.items() if "formation_episode" in k}
                obs, fresh = self.core.reset(options={"reset_mask": pending})
                out = self._infos(fresh) | episode
            self._autoreset_envs = finished
        if pending is not None and pending.any():
            rewards[pending] = 0.0
        return self._joint(obs), rewards, term, trunc, out

    def _same_step_reset(
        self, obs: np.ndarray, out: dict[str, Any], finished: np.ndarray
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the finished environments now; their last step goes to ``final_*``."""
        final_obs = np.full(self.num_envs, None, dtype=object)
        for b in np.flatnonzero(finished):
            final_obs[b] = obs[b].reshape(-1).copy()
        final_info: dict[str, Any] = {}
        for key, value in out.items():
            if not key.startswith("_"):
                final_info[key] = np.where(finished, value, np.zeros_like(value))
                final_info["_" + key] = finished.copy()
        obs, fresh = self.core.reset(options={"reset_mask": finished})
        infos = self._infos(fresh)
        infos.update(
            final_obs=final_obs,
            _final_obs=finished.copy(),
            final_info=final_info,
            _final_info=finished.copy(),
        )
        return obs, infos

    def _joint(self, obs: np.ndarray) -> np.ndarray:
        return obs.reshape(self.num_envs, -1)

    def _infos(self, infos: dict[str, Any]) -> dict[str, Any]:
        """The single env's info keys as ``(B,)`` arrays, each with its ``_key`` mask."""
        out: dict[str, Any] = {}
        for key in STEP_INFO_KEYS:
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

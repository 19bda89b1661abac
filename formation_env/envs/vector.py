"""The batched environment returned by :func:`formation_env.vector_env`."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from formation_env.autoreset import AutoresetMode
from formation_env.core import FormationCore

__all__ = ["FormationVectorEnv", "vector_env"]


class FormationVectorEnv(FormationCore):
    """``num_envs`` teams stepped together with arrays (the core plus spaces).

    ``reset(seed=s)`` seeds environment ``b`` with ``s + b``: it then follows exactly
    the trajectory of ``parallel_env(...).reset(seed=s + b)`` under the same actions.
    ``step(actions)`` takes ``(num_envs, n, 2)`` and returns observations
    ``(num_envs, n, obs_dim)``, rewards, terminations and truncations ``(num_envs, n)``
    and infos of arrays; finished environments reset themselves in the same call
    (``autoreset=True``, Gymnasium's same-step mode): see :meth:`FormationCore.step`.
    ``reset(options={"reset_mask": mask})`` resets only the masked environments.
    :meth:`render` draws one chosen environment of the batch.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": "SameStep"}

    def __init__(
        self, num_envs: int, autoreset: bool | str | AutoresetMode = True, **kwargs: Any
    ) -> None:
        super().__init__(num_envs, autoreset=autoreset, **kwargs)
        if self.config.render_mode == "human":
            raise ValueError(
                "vector_env draws rgb_array frames only (render(env_index=b)); pass "
                "render_mode='rgb_array' or leave it out"
            )
        self.render_mode = "rgb_array"
        self.metadata = dict(
            self.metadata,
            render_fps=round(1.0 / self.task.dt),
            autoreset_mode=self._autoreset.mode.value,
        )
        self._renderers: dict[int, Any] = {}
        self.single_observation_space = spaces.Box(
            -np.inf, np.inf, (self.obs_dim,), np.float32
        )
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, (self.num_envs, self.n_agents, self.obs_dim), np.float32
        )
        self.action_space = spaces.Box(
            -1.0, 1.0, (self.num_envs, self.n_agents, 2), np.float32
        )
        self.agents = self.task.agents

    def render(self, env_index: int = 0) -> np.ndarray:
        """Draw environment ``env_index`` of the batch as it is now.

        Each environment drawn keeps its own renderer, so trails never mix.

        Args:
            env_index: which environment, ``0 <= env_index < num_envs``.

        Returns:
            an ``(H, W, 3)`` uint8 RGB frame.

        Raises:
            IndexError: ``env_index`` outside the batch.
            gymnasium.error.DependencyNotInstalled: pygame is missing
                (``pip install "formation-env[render]"``).
        """
        if isinstance(env_index, bool) or not isinstance(env_index, (int, np.integer)):
            raise TypeError(f"env_index must be an integer, got {env_index!r}")
        if not 0 <= env_index < self.num_envs:
            raise IndexError(
                f"env_index must be in [0, {self.num_envs - 1}] (num_envs = "
                f"{self.num_envs}), got {env_index}"
            )
        b = int(env_index)
        renderer = self._renderers.get(b)
        if renderer is None:
            from formation_env.rendering import Renderer

            renderer = self._renderers[b] = Renderer(self.task, "rgb_array")
        return renderer.draw(self.poses[b], float(self.t[b] * self.task.dt))

    def close(self) -> None:
        """Release the renderers (safe to call twice)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def vector_env(
    num_envs: int, autoreset: bool | str | AutoresetMode = True, **kwargs: Any
) -> FormationVectorEnv:
    """Create ``num_envs`` environments stepped together (the fast path).

    Args:
        num_envs: batch size ``B``.
        autoreset: reset finished environments inside ``step`` (same-step autoreset:
            ``infos["final_obs"]``, ``infos["_final"]``, ``infos["formation_episode"]``);
            ``"NextStep"`` resets it on the step after (Gymnasium's default mode);
            false (``"Disabled"``) freezes it until ``reset()``
            (:mod:`formation_env.autoreset`).
        **kwargs: the same keyword arguments as :func:`formation_env.parallel_env`.
    """
    return FormationVectorEnv(num_envs, autoreset=autoreset, **kwargs)

"""Network input: the env's observation, normalised inside the policy.

The env hands analytic and learned controllers the same observation (metres, world
frame; see :mod:`formation_env.observation`). For the network it is rescaled here, in
the policy, so the saved model carries its own preprocessing and nothing outside the
model has to be kept in sync (no ``VecNormalize`` statistics to ship):

* lengths are divided by the task's ``d``, read from the observation's own
  ``min_distance`` field, so the same weights serve any ``d``;
* a *fine* copy of the formation error, ``clip(e / (0.1 d), -1, 1)``, gives the
  network resolution at the success tolerance ``0.05 d`` (a tanh MLP fed errors of a
  few ``d`` is otherwise nearly blind at a centimetre);
* the distance to every other robot, in ``d``, and the per-edge errors
  ``(alpha_j - alpha_i - c_ij) / d`` are added because collision avoidance and the
  formation depend on them directly;
* anything after the env's ``obs_dim`` entries (the base action of residual PPO) is
  passed through unchanged.

The transform has no trainable parameters and no state.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from formation_env.observation import ObsLayout

__all__ = ["FormationFeatures", "FINE_SCALE"]

FINE_SCALE = 0.1
"""[d] the fine error channel saturates here (twice the success tolerance)."""


class FormationFeatures(BaseFeaturesExtractor):
    """Fixed (parameter-free) normalisation of per-robot observations.

    Args:
        observation_space: the per-slot ``Box((obs_dim + extra,))``.
        n_agents: team size ``n`` (fixes the observation layout).
        extra: trailing entries after the env's observation, passed through
            (2 for residual PPO: the base controller's action).
    """

    def __init__(
        self, observation_space: gym.spaces.Box, n_agents: int, extra: int = 0
    ):
        layout = ObsLayout(int(n_agents))
        m = layout.n_agents - 1
        features_dim = 6 + 8 * m + int(extra)
        super().__init__(observation_space, features_dim)
        expected = layout.size + int(extra)
        if observation_space.shape != (expected,):
            raise ValueError(
                f"FormationFeatures for n_agents = {n_agents}, extra = {extra} expects "
                f"observations of shape ({expected},), got {observation_space.shape}"
            )
        self.n_agents, self.extra, self.obs_size = (
            layout.n_agents,
            int(extra),
            layout.size,
        )
        self._m = m
        self._sl = {name: (s.start, s.stop) for name, s in layout.slices.items()}

    def _field(self, obs: torch.Tensor, name: str) -> torch.Tensor:
        start, stop = self._sl[name]
        return obs[:, start:stop]

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(batch, obs_dim + extra)`` observations -> ``(batch, features_dim)``."""
        obs = observations
        d = self._field(obs, "min_distance").clamp_min(1e-6)
        error = self._field(obs, "formation_error") / d
        fine = torch.clamp(error / FINE_SCALE, -1.0, 1.0)
        rel = self._field(obs, "relative_positions") / d
        desired = self._field(obs, "desired_relative_positions") / d
        m = self._m
        rel_pairs = rel.reshape(-1, m, 2)
        dist = torch.linalg.vector_norm(rel_pairs, dim=-1)
        edge_error = (rel - desired) * self._field(
            obs, "neighbour_mask"
        ).repeat_interleave(2, 1)
        parts = [
            self._field(obs, "heading"),
            error,
            fine,
            rel,
            dist,
            edge_error,
            self._field(obs, "neighbour_mask"),
            self._field(obs, "relative_headings"),
        ]
        if self.extra:
            parts.append(obs[:, self.obs_size :])
        return torch.cat(parts, dim=1)

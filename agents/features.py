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

__all__ = ["FormationFeatures", "NeighbourSetFeatures", "FINE_SCALE"]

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


class NeighbourSetFeatures(BaseFeaturesExtractor):
    """DeepSets over the k-nearest neighbour slots: one network for any team size.

    Input: the k-nearest observation (:func:`formation_env.neighbours.knn_layout`)
    plus ``extra`` trailing entries (the base action of residual PPO). Each valid slot
    ``j`` becomes a per-neighbour vector (lengths over ``d``): ``alpha_j - alpha_i``,
    its distance, a proximity ``max(0, 1.5 - dist)``, ``c_ij``, the graph flag, the
    edge error ``(alpha_j - alpha_i - c_ij)`` on graph edges and the relative heading;
    a shared MLP ``phi`` maps it to ``width`` features, pooled over the valid slots by
    masked mean and masked max. Both poolings ignore the slots' order, so permuting
    the neighbour slots leaves the output unchanged (and so the policy's action).
    The robot's own part (heading, error over ``d``, the fine error channel and the
    extra entries) is concatenated with the pooled features.

    With ``obstacles > 0`` the input also holds that many obstacle slots
    (``formation_env.obstacles``: disc centre relative to the front point, radius,
    mask); a second set network ``phi_obstacles`` (``obstacle_width`` features per
    disc: centre over ``d``, radius, edge distance and proximity over ``d``, mask),
    pooled the same way, appends its features *after* the extra entries, so the
    features of a model without obstacle slots are a prefix of these (see
    ``agents.train``'s ``--init-from``). A task without obstacles has only padding
    slots, whose pooled features are zero.

    Args:
        observation_space: per-slot ``Box((knn_layout(k, obstacles=...).size + extra,))``.
        k: neighbour slots.
        extra: trailing entries passed through (2 for residual PPO).
        width: features per neighbour (output of ``phi``).
        obstacles: obstacle slots (0: none).
        obstacle_width: features per obstacle (output of ``phi_obstacles``).
    """

    SLOT_FEATURES = 12
    OBSTACLE_FEATURES = 6

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        k: int,
        extra: int = 0,
        width: int = 64,
        obstacles: int = 0,
        obstacle_width: int = 32,
    ):

        from formation_env.neighbours import knn_layout

        layout = knn_layout(int(k), obstacles=int(obstacles))
        pooled_obstacles = 2 * int(obstacle_width) if obstacles else 0
        super().__init__(
            observation_space, 6 + int(extra) + 2 * int(width) + pooled_obstacles
        )
        expected = layout.size + int(extra)
        if observation_space.shape != (expected,):
            raise ValueError(
                f"NeighbourSetFeatures for k = {k}, obstacles = {obstacles}, extra = "
                f"{extra} expects observations of shape ({expected},), got "
                f"{observation_space.shape}"
            )
        self.k, self.extra, self.obs_size = int(k), int(extra), layout.size
        self.obstacles = int(obstacles)
        self._sl = {name: (s.start, s.stop) for name, s in layout.slices.items()}
        self.phi = _set_mlp(self.SLOT_FEATURES, width)
        if self.obstacles:
            self.phi_obstacles = _set_mlp(self.OBSTACLE_FEATURES, obstacle_width)

    def _field(
        self, obs: torch.Tensor, name: str, width: int = 0, slots: int = 0
    ) -> torch.Tensor:
        start, stop = self._sl[name]
        out = obs[:, start:stop]
        return out.reshape(len(obs), slots or self.k, width) if width else out

    def _neighbour_slots(self, obs: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        rel = self._field(obs, "neighbour_positions", 2) / d[:, :, None]
        desired = self._field(obs, "neighbour_desired", 2) / d[:, :, None]
        graph = self._field(obs, "neighbour_is_graph", 1)
        dist = torch.linalg.vector_norm(rel, dim=-1, keepdim=True)
        return torch.cat(
            [
                rel,
                dist,
                torch.relu(1.5 - dist),
                desired,
                graph,
                (rel - desired) * graph,
                self._field(obs, "neighbour_headings", 2),
                self._field(obs, "neighbour_valid", 1),
            ],
            dim=-1,
        )

    def _obstacle_slots(self, obs: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        discs = self._field(obs, "obstacles", 3, self.obstacles) / d[:, :, None]
        centre, radius = discs[..., :2], discs[..., 2:3]
        edge = torch.linalg.vector_norm(centre, dim=-1, keepdim=True) - radius
        mask = self._field(obs, "obstacle_mask", 1, self.obstacles)
        return torch.cat([centre, radius, edge, torch.relu(1.5 - edge), mask], dim=-1)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``(batch, obs_dim + extra)`` -> ``(batch, features_dim)``."""
        obs = observations
        d = self._field(obs, "min_distance").clamp_min(1e-6)
        error = self._field(obs, "formation_error") / d
        fine = torch.clamp(error / FINE_SCALE, -1.0, 1.0)
        slots = self._neighbour_slots(obs, d)
        mean, peak = _pool(self.phi(slots), slots[..., -1:])
        parts = [self._field(obs, "heading"), error, fine, mean, peak]
        if self.extra:
            parts.append(obs[:, self.obs_size :])
        if self.obstacles:
            discs = self._obstacle_slots(obs, d)
            parts.extend(_pool(self.phi_obstacles(discs), discs[..., -1:]))
        return torch.cat(parts, dim=1)


def _set_mlp(inputs: int, width: int) -> torch.nn.Module:
    """The per-slot network of a DeepSets branch: two tanh layers of ``width``."""
    from torch import nn

    return nn.Sequential(
        nn.Linear(inputs, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh()
    )


def _pool(h: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Masked mean and masked max of per-slot features ``(batch, slots, width)``.

    Both are zero when no slot is valid; padding slots never count.
    """
    h = h * valid
    count = valid.sum(dim=1).clamp_min(1.0)
    mean = h.sum(dim=1) / count
    # Padding slots must never win the max: push them far below any tanh output.
    peak = (h - 4.0 * (1.0 - valid)).amax(dim=1) * (valid.amax(dim=1) > 0)
    return mean, peak

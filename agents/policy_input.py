"""What a learned policy reads: one pipeline from the env's observation to its input.

``observation -> (k-nearest slots) -> (+ base action) -> network input``, shared by
training (:class:`agents.vec_env.FormationVecEnv`) and acting
(:class:`agents.controller.LearnedController`), so the two cannot drift apart:

1. a k-nearest policy (``k_neighbours=K``) reads the ``K`` nearest robots and
   ``obstacle_slots`` discs (:func:`formation_env.neighbours.knn_observation`, from a
   full or a k-nearest observation); a full-observation policy reads the observation
   as it is;
2. a residual policy also reads its base controller's action, appended to each
   robot's row (:func:`agents.residual.augment`).

The network's own, parameter-free normalisation follows inside the policy
(:mod:`agents.features`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.residual import BASE_DIM, augment
from formation_env.neighbours import knn_layout, knn_observation
from formation_env.observation import ObsLayout

__all__ = ["PolicyInput"]


class PolicyInput:
    """The policy input of an env's observations.

    Args:
        layout: the observations' layout (the env's ``task.layout``).
        k_neighbours: neighbour slots of a k-nearest policy (``None``: the
            observation as it is).
        obstacle_slots: obstacle slots of a k-nearest policy (0: none).
        residual: the policy also reads the base action (``BASE_DIM`` entries).

    Attributes:
        obs_dim: entries per robot before the base action.
        dim: entries per robot of the policy input (the network's input size).
    """

    def __init__(
        self,
        layout: ObsLayout,
        k_neighbours: int | None = None,
        obstacle_slots: int = 0,
        residual: bool = False,
    ) -> None:
        self.layout = layout
        self.k_neighbours = None if k_neighbours is None else int(k_neighbours)
        self.obstacle_slots = int(obstacle_slots)
        self.extra = BASE_DIM if residual else 0
        if self.k_neighbours is None:
            self.obs_dim = layout.size
        else:
            self.obs_dim = knn_layout(self.k_neighbours, obstacles=obstacle_slots).size
        self.dim = self.obs_dim + self.extra

    def __call__(
        self, observations: np.ndarray, base_actions: Any = None
    ) -> np.ndarray:
        """The policy input ``(..., n, dim)``.

        Args:
            observations: ``(..., n, layout.size)`` as the env returns them.
            base_actions: ``(..., n, 2)`` base actions of a residual policy, else
                ``None``.

        Returns:
            float32 (a full-observation, non-residual input is passed as it is).

        Raises:
            ValueError: a residual policy without base actions, or base actions for
                one that reads none.
        """
        if (base_actions is None) != (self.extra == 0):
            need = "needs" if self.extra else "reads no"
            raise ValueError(
                f"this policy {need} base actions (residual = {bool(self.extra)}); "
                f"got base_actions={'None' if base_actions is None else 'an array'}"
            )
        obs = observations
        if self.k_neighbours is not None:
            obs = knn_observation(
                self.layout, obs, self.k_neighbours, self.obstacle_slots
            )
        if base_actions is not None:
            obs = augment(obs, base_actions)
        return obs

"""The observation layout: named slices of each robot's observation vector.

Every robot observes, in the world frame, its heading, its formation error and the
other robots relative to itself. The other robots come in the order
``j = (i + 1) % n, (i + 2) % n, ...``, so the same slot means "the next robot around the
team" for every robot: with a shared policy, robot ``i`` and robot ``k`` read their
worlds the same way.

Analytic controllers and learned policies read the same vector, so they compete on
equal information; decode it only through :class:`ObsLayout`, never by indices.

========================== ============ =====================================================
name                       shape        meaning
========================== ============ =====================================================
heading                    (2,)         ``[cos theta_i, sin theta_i]`` (``[1, 0]`` for point robots)
formation_error            (2,)         ``sum_j ((alpha_j - alpha_i) - c_ij)`` over graph neighbours [m]:
                                        the attractive direction ``phi_i`` of eq. (9)
relative_positions         (n-1, 2)     ``alpha_j - alpha_i`` [m]
desired_relative_positions (n-1, 2)     ``c_ij``, desired ``alpha_j - alpha_i`` [m]
neighbour_mask             (n-1,)       1 where ``j`` is a graph neighbour of ``i``, else 0
relative_headings          (n-1, 2)     ``[cos, sin]`` of ``theta_j - theta_i``
min_distance               (1,)         the task's minimum allowed distance ``d`` [m]
========================== ============ =====================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["ObsLayout"]

_OTHERS = (
    "relative_positions",
    "desired_relative_positions",
    "neighbour_mask",
    "relative_headings",
)


@dataclass(frozen=True)
class ObsLayout:
    """Named slices of the per-robot observation vector for a team of ``n_agents``.

    Args:
        n_agents: team size ``n``.
        extra: fields a task's hooks append, as ``((name, shape), ...)``
            (``formation_env.hooks.TaskHooks.observation_fields``).
        with_others: include the four per-other-robot fields (``relative_positions``,
            ``desired_relative_positions``, ``neighbour_mask``,
            ``relative_headings``); false for observations whose size must not
            depend on the team size (a hook then adds, e.g., the k nearest robots).
    """

    n_agents: int
    extra: tuple[tuple[str, tuple[int, ...]], ...] = ()
    with_others: bool = True

    @cached_property
    def fields(self) -> dict[str, tuple[int, ...]]:
        """Field name to its shape (without batch axes), in vector order."""
        m = self.n_agents - 1
        base = {
            "heading": (2,),
            "formation_error": (2,),
            "relative_positions": (m, 2),
            "desired_relative_positions": (m, 2),
            "neighbour_mask": (m,),
            "relative_headings": (m, 2),
            "min_distance": (1,),
        }
        if not self.with_others:
            for name in _OTHERS:
                del base[name]
        for name, shape in self.extra:
            if name in base:
                raise ValueError(f"observation field {name!r} exists already")
            base[name] = tuple(shape)
        return base

    @cached_property
    def slices(self) -> dict[str, slice]:
        """Field name to its slice of the flat vector."""
        out, start = {}, 0
        for name, shape in self.fields.items():
            size = int(np.prod(shape))
            out[name] = slice(start, start + size)
            start += size
        return out

    @cached_property
    def size(self) -> int:
        """Length ``obs_dim`` of the flat observation vector."""
        return sum(int(np.prod(s)) for s in self.fields.values())

    def get(self, observation: np.ndarray, name: str) -> np.ndarray:
        """Read one field from observations with any leading batch axes.

        Args:
            observation: ``(..., obs_dim)`` observations.
            name: a field name (see :attr:`fields`).

        Returns:
            A view of shape ``(...,) + fields[name]``.
        """
        try:
            shape = self.fields[name]
            index = self.slices[name]
        except KeyError:
            raise KeyError(
                f"unknown observation field {name!r}; fields are {list(self.fields)}"
            ) from None
        observation = np.asarray(observation)
        if observation.shape[-1] != self.size:
            raise ValueError(
                f"observation has last axis {observation.shape[-1]}, expected obs_dim = "
                f"{self.size} for n_agents = {self.n_agents}"
            )
        return observation[..., index].reshape(observation.shape[:-1] + shape)

    def describe(self) -> list[tuple[str, int, int, tuple[int, ...]]]:
        """Rows ``(name, start, stop, shape)`` for documentation tables."""
        return [
            (name, s.start, s.stop, self.fields[name])
            for name, s in self.slices.items()
        ]

    def others(self) -> np.ndarray:
        """``(n, n-1)`` index of the robot in each slot: ``others()[i, k] = (i+k+1) % n``."""
        n = self.n_agents
        return (np.arange(n)[:, None] + np.arange(1, n)[None, :]) % n

"""Formation specifications: desired offsets, the neighbour graph and the distance ``d``.

The paper's desired relative positions ``c_ij`` (eq. 2) follow from one offset per
robot: ``c_ij = offsets[j] - offsets[i]`` is the desired position of robot ``j``
relative to robot ``i`` (the paper's ``c_21 = z_1* - z_2`` is ``offsets[0] - offsets[1]``
in zero-based indices). Offsets live in the world frame, as in the paper, where the
formation has a fixed orientation and only its position is free.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FormationSpec", "SHAPES", "GRAPHS"]

SHAPES = ("polygon", "line", "wedge", "grid")
GRAPHS = ("complete", "ring", "path", "nearest")


def _regular_polygon(n: int, side: float) -> np.ndarray:
    radius = side / (2.0 * np.sin(np.pi / n))
    # Start at the top and go counter-clockwise, so the triangle points up.
    angles = np.pi / 2 + 2.0 * np.pi * np.arange(n) / n
    return radius * np.stack((np.cos(angles), np.sin(angles)), axis=-1)


def _line(n: int, spacing: float) -> np.ndarray:
    x = spacing * (np.arange(n) - 0.5 * (n - 1))
    return np.stack((x, np.zeros(n)), axis=-1)


def _wedge(n: int, spacing: float) -> np.ndarray:
    # A leader in front and the others alternating left and right behind it, each
    # ``spacing`` from its predecessor on its side (a V of 45 degree arms).
    out = np.zeros((n, 2))
    step = spacing / np.sqrt(2.0)
    for i in range(1, n):
        rank = (i + 1) // 2
        side = 1.0 if i % 2 else -1.0
        out[i] = (-rank * step, side * rank * step)
    return out - out.mean(axis=0)


def _grid(n: int, spacing: float) -> np.ndarray:
    cols = int(np.ceil(np.sqrt(n)))
    idx = np.arange(n)
    out = spacing * np.stack((idx % cols, -(idx // cols)), axis=-1).astype(float)
    return out - out.mean(axis=0)


def _graph(name: str, offsets: np.ndarray) -> np.ndarray:
    n = len(offsets)
    adjacency = np.zeros((n, n), dtype=bool)
    if name == "complete":
        adjacency[:] = True
    elif name in ("ring", "path"):
        i = np.arange(n - 1)
        adjacency[i, i + 1] = True
        if name == "ring":
            adjacency[n - 1, 0] = True
    elif name == "nearest":
        # Each robot links to the robots within 1.5 times the smallest spacing: a grid
        # gets its 4/8-neighbourhood, a polygon its ring.
        gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        adjacency = gaps <= 1.5 * gaps.min() + 1e-12
    else:
        raise ValueError(f"graph must be one of {GRAPHS}, got {name!r}")
    adjacency = adjacency | adjacency.T
    np.fill_diagonal(adjacency, False)
    return adjacency


@dataclass(frozen=True, eq=False)
class FormationSpec:
    """A desired formation: offsets, neighbour graph and minimum allowed distance.

    Attributes:
        offsets: ``(n, 2)`` desired front-point positions [m] relative to the formation
            centre, world frame.
        adjacency: ``(n, n)`` symmetric boolean neighbour graph without self loops; the
            attractive part of a controller and the formation error use its edges.
        d: minimum allowed distance [m] between front points (the paper's ``d``): the
            safety radius judged by the metrics, and the default repulsion radius.
        name: a label for tables and plots.
    """

    offsets: np.ndarray
    adjacency: np.ndarray
    d: float
    name: str = "custom"
    _edges: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        offsets = np.array(self.offsets, dtype=np.float64)
        if offsets.ndim != 2 or offsets.shape[1] != 2:
            raise ValueError(
                f"formation offsets must have shape (n, 2) in metres, got shape "
                f"{offsets.shape}; pass one [x, y] pair per robot"
            )
        n = offsets.shape[0]
        if n < 2:
            raise ValueError(f"a formation needs at least 2 robots, got n = {n}")
        if not np.all(np.isfinite(offsets)):
            raise ValueError(
                f"formation offsets must be finite, got {offsets.tolist()}"
            )
        adjacency = np.array(self.adjacency, dtype=bool)
        if adjacency.shape != (n, n):
            raise ValueError(
                f"adjacency must have shape ({n}, {n}) for {n} offsets, got "
                f"{adjacency.shape}"
            )
        if not np.array_equal(adjacency, adjacency.T) or adjacency.diagonal().any():
            raise ValueError(
                "adjacency must be symmetric with a false diagonal (an undirected "
                "graph without self loops)"
            )
        if not _connected(adjacency):
            raise ValueError(
                "the formation graph must be connected, otherwise parts of the "
                "formation drift apart; add edges or use graph='complete'"
            )
        d = float(self.d)
        if not np.isfinite(d) or d <= 0:
            raise ValueError(
                f"d must be a positive distance in metres, got d = {self.d}"
            )
        gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        if gaps.min() < d * (1.0 - 1e-9):
            raise ValueError(
                f"inconsistent formation: two slots are {gaps.min():.4g} m apart, closer "
                f"than the minimum allowed distance d = {d:.4g} m; increase the spacing "
                f"or decrease d"
            )
        offsets.setflags(write=False)
        adjacency.setflags(write=False)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "adjacency", adjacency)
        object.__setattr__(self, "d", d)
        ii, jj = np.nonzero(np.triu(adjacency))
        object.__setattr__(self, "_edges", (ii, jj))

    @property
    def n(self) -> int:
        """Number of robots."""
        return self.offsets.shape[0]

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Graph edges ``(i, j)`` with ``i < j``, as two index arrays."""
        return self._edges

    def desired_relative(self) -> np.ndarray:
        """Desired relative positions ``c[i, j] = offsets[j] - offsets[i]``, ``(n, n, 2)`` [m]."""
        return self.offsets[None, :, :] - self.offsets[:, None, :]

    @property
    def spacing(self) -> float:
        """Smallest distance between two slots [m]."""
        gaps = np.linalg.norm(self.offsets[:, None] - self.offsets[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        return float(gaps.min())

    @classmethod
    def from_offsets(
        cls, offsets: Any, d: float, graph: str = "complete", name: str = "custom"
    ) -> FormationSpec:
        """Build a formation from explicit offsets.

        Args:
            offsets: ``(n, 2)`` offsets [m], nested lists or an array.
            d: minimum allowed distance [m].
            graph: ``"complete"``, ``"ring"``, ``"path"`` or ``"nearest"``.
            name: label.
        """
        offsets = np.array(offsets, dtype=np.float64)
        if offsets.ndim != 2 or offsets.shape[-1] != 2:
            raise ValueError(
                f"formation offsets must have shape (n, 2) in metres, got shape "
                f"{offsets.shape}"
            )
        return cls(offsets, _graph(graph, offsets), d, name)

    @classmethod
    def shape(
        cls,
        shape: str,
        n: int,
        d: float,
        spacing: float | None = None,
        graph: str | None = None,
    ) -> FormationSpec:
        """Build a named formation.

        Args:
            shape: ``"polygon"`` (regular, side = spacing), ``"line"``, ``"wedge"`` or
                ``"grid"``.
            n: number of robots (at least 2).
            d: minimum allowed distance [m].
            spacing: distance between neighbouring slots [m]; defaults to ``d``, the
                paper's tightest case.
            graph: neighbour graph; defaults to ``"complete"`` up to 6 robots and to
                ``"nearest"`` above (``"path"`` for a line).
        """
        if not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {n!r}")
        spacing = d if spacing is None else float(spacing)
        if not np.isfinite(spacing) or spacing <= 0:
            raise ValueError(
                f"spacing must be a positive distance in metres, got {spacing}"
            )
        if shape == "polygon":
            offsets = _line(2, spacing) if n == 2 else _regular_polygon(n, spacing)
        elif shape == "line":
            offsets = _line(n, spacing)
        elif shape == "wedge":
            offsets = _wedge(n, spacing)
        elif shape == "grid":
            offsets = _grid(n, spacing)
        else:
            raise ValueError(
                f"formation must be one of {SHAPES} or a list of [x, y] offsets, got "
                f"{shape!r}"
            )
        if graph is None:
            graph = "path" if shape == "line" else ("complete" if n <= 6 else "nearest")
        return cls(offsets, _graph(graph, offsets), d, f"{shape}{n}")

    def to_json(self) -> dict:
        """A JSON-able description (offsets as lists)."""
        return {
            "name": self.name,
            "d": self.d,
            "offsets": self.offsets.tolist(),
            "edges": [[int(i), int(j)] for i, j in zip(*self.edges, strict=True)],
        }


def _connected(adjacency: np.ndarray) -> bool:
    n = len(adjacency)
    seen = np.zeros(n, dtype=bool)
    seen[0] = True
    frontier = seen.copy()
    while frontier.any():
        frontier = adjacency[frontier].any(axis=0) & ~seen
        seen |= frontier
    return bool(seen.all())

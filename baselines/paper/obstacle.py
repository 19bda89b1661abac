"""One point robot and one static obstacle under the vector field: equilibria and traps.

The paper analyses two robots in relative coordinates (eq. (12)). A static obstacle is
a neighbour that does not move, so for one robot ``z`` (eq. (1)), a disc of radius
``rho`` centred at the origin and the robot's goal ``g`` (a static goal, Sec. 1), the
closed loop of :func:`baselines.vector_field.composite_field` is

    ``z' = -k (z - g) + delta eta_o V R z``,  ``V = D^2 / ||z||^2 - 1 + epsilon_o``,
    ``delta = [||z|| < D]``,  ``D = rho + margin``,

which is eq. (12) with ``g`` for ``c_21``, ``D`` for ``d`` and *half* the speed (in the
pair both robots move, here only one): the same equilibria, eigenvalues halved. What
changes is that ``||g||`` need not equal ``D``: a goal beyond the obstacle has
``||g|| > D``. :class:`ObstacleSystem` has the attributes of
:class:`~baselines.paper.two_robot.PairSystem` (``d``, ``c21``, ``inside``,
``outside``), so the pair tools (equilibria, Jacobians, the Filippov solver, phase
portraits) serve it unchanged.

Findings, checked numerically by ``tests/baselines/test_paper_obstacle.py``:

- ``epsilon_o = 0``: inside the circle ``D`` an undesired equilibrium remains for every
  goal, a saddle, at ``z = k (k I - a R)^-1 g`` with ``a = eta_o V`` solving
  ``||z||^2 ((k - a)^2 + a^2) = k^2 ||g||^2`` (:func:`inside_equilibria`); for
  ``||g|| = D`` it is the paper's (14), ``[2.4, -1.2]`` for ``g = [-3, -3]``.
- ``epsilon_o`` large (6): no classical undesired equilibrium is left, but on the circle
  Filippov's sliding field keeps one pseudo-equilibrium (:func:`pseudo_equilibria`),
  where ``t . f_out = n . f_out`` (``f_out = -k (z - g)``, ``n`` the outward normal,
  ``t`` counter-clockwise): attracting across the circle, repelling along it, a
  pseudo-saddle. For ``||g|| = D`` it sits at ``J g`` (``g`` turned by +90 degrees), as
  for two robots; for a far goal it tends to ``135`` degrees from the goal direction:
  the counter-clockwise focus splits the approaches there, not head-on, so a robot
  whose straight path passes the disc's far side slides the long way round.
- Sliding needs the jump to beat the attraction where it points in, ``eta_o epsilon_o
  D >= -n . f_out`` (Prop. 2's ``epsilon > rho``): a goal far beyond a small disc
  makes trajectories cross into the circle unless ``epsilon_o`` grows with
  ``k ||z - g|| / (eta_o D)``. The env's obstacle tasks (``k = 0.2``, goals within
  2 m, ``D >= 0.16`` m) keep it with ``epsilon_o = 6``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from baselines.paper.two_robot import classify, find_equilibria, jacobian
from baselines.vector_field import FOCUS, VectorFieldParams, composite_field

__all__ = [
    "ObstacleSystem",
    "inside_equilibria",
    "pseudo_equilibria",
    "obstacle_table",
]


@dataclass(frozen=True)
class ObstacleSystem:
    """One point robot, one disc at the origin, the goal ``g`` (module docstring).

    Attributes:
        name: label.
        goal: ``(2,)`` [m] the robot's goal relative to the disc's centre.
        radius: [m] ``rho``, the disc's radius.
        margin: [m] repulsion reach beyond the edge (``D = rho + margin``).
        params: the vector field's gains (``k``, ``eta_obstacle``,
            ``epsilon_obstacle``).
    """

    name: str
    goal: NDArray[np.float64]
    radius: float
    margin: float
    params: VectorFieldParams = field(repr=False)

    @classmethod
    def make(
        cls,
        goal: ArrayLike = (-3.0, -3.0),
        k: float = 1.0,
        eta: float = 1.0,
        epsilon: float = 0.0,
        radius: float | None = None,
        margin: float = 1.0,
    ) -> ObstacleSystem:
        """A system; ``radius`` None puts the goal on the circle ``D`` (``D = ||g||``).

        Args:
            goal: [m] goal relative to the disc's centre.
            k: [1/s] attractive gain.
            eta: [1/s] the obstacle's focus gain ``eta_o``.
            epsilon: [-] ``epsilon_o``.
            radius: [m] the disc's radius.
            margin: [m] reach beyond the edge.

        Returns:
            The system.
        """
        g = np.asarray(goal, np.float64)
        if radius is None:
            radius = float(np.linalg.norm(g)) - margin
        p = VectorFieldParams(
            k=k,
            eta_obstacle=eta,
            epsilon_obstacle=epsilon,
            obstacle_margin=margin,
        )
        name = f"robot + disc, k={k:g}, eta_o={eta:g}, epsilon_o={epsilon:g}"
        return cls(name, g, float(radius), float(margin), p)

    @property
    def d(self) -> float:
        """[m] ``D = rho + margin``, the switching circle (``d`` of the pair tools)."""
        return self.radius + self.margin

    @property
    def c21(self) -> NDArray[np.float64]:
        """The goal ``g`` under the pair tools' name for the desired equilibrium."""
        return self.goal

    @property
    def epsilon(self) -> float:
        """[-] ``epsilon_o``."""
        return float(self.params.epsilon_obstacle)

    def outside(self, z: ArrayLike) -> NDArray[np.float64]:
        """``-k (z - g)`` [m/s] (``delta = 0``)."""
        return -self.params.k * (np.asarray(z, np.float64) - self.goal)

    def inside(self, z: ArrayLike) -> NDArray[np.float64]:
        """``-k (z - g) + eta_o V R z`` [m/s] (``delta = 1``)."""
        z = np.asarray(z, np.float64)
        tau = np.einsum("...k,...k->...", z, z)
        v = self.d**2 / tau - 1.0 + self.epsilon
        rep = self.params.eta_obstacle * v[..., None] * (z @ FOCUS.T)
        return self.outside(z) + rep

    def __call__(self, z: ArrayLike) -> NDArray[np.float64]:
        """The field with ``delta`` [m/s] at ``z`` [m]."""
        z = np.asarray(z, np.float64)
        tau = np.einsum("...k,...k->...", z, z)
        inside = (tau < self.d**2)[..., None]
        return np.where(inside, self.inside(z), self.outside(z))

    def law_field(self, z: ArrayLike) -> NDArray[np.float64]:
        """The same field through the implemented law (observation fields as the env's).

        ``formation_error = g - z`` (the goal slot's edge), no other robot, and the disc
        observed as ``[o - z, rho]``.
        """
        z = np.asarray(z, np.float64)
        lead = z.shape[:-1]
        obstacles = np.concatenate((-z, np.full(lead + (1,), self.radius)), -1)
        none = np.zeros(lead + (0, 2))
        return composite_field(
            self.goal - z,
            none,
            none,
            self.params,
            2.0 * self.margin,  # d / 2 is the default margin; params set it anyway
            obstacles[..., None, :],
            np.ones(lead + (1,)),
        )


def inside_equilibria(system: ObstacleSystem) -> list[NDArray[np.float64]]:
    """Closed-form undesired equilibria inside the circle ``D`` (module docstring).

    Roots in ``tau = ||z||^2 in (0, D^2)`` of ``tau ((k - a)^2 + a^2) = k^2 ||g||^2``,
    ``a = eta_o (D^2 / tau - 1 + epsilon_o)``, then ``z = k (k I - a R)^-1 g``.
    """
    k, eta, eps = system.params.k, system.params.eta_obstacle, system.epsilon
    D2, g = system.d**2, system.goal
    g2 = float(g @ g)

    def f(tau: float) -> float:
        a = eta * (D2 / tau - 1.0 + eps)
        return tau * ((k - a) ** 2 + a**2) - k * k * g2

    grid = D2 * np.linspace(1e-6, 1.0 - 1e-9, 4001)
    vals = np.array([f(t) for t in grid])
    out = []
    for i in np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]:
        tau = optimize.brentq(f, grid[i], grid[i + 1], xtol=1e-14 * D2)
        a = eta * (D2 / tau - 1.0 + eps)
        z = k * np.linalg.solve(k * np.eye(2) - a * FOCUS, g)
        out.append(z)
    return out


def pseudo_equilibria(
    system: ObstacleSystem, samples: int = 7200
) -> list[tuple[NDArray[np.float64], str]]:
    """Sliding pseudo-equilibria on the circle ``D`` (Filippov), with their kind.

    On the circle ``V = epsilon_o``; the sliding field's counter-clockwise speed is
    ``t . f_out - n . f_out`` wherever the attraction points in (``n . f_out < 0``) and
    the repulsion wins (``-n . f_out <= eta_o epsilon_o D``). Its zeros are the
    pseudo-equilibria: "pseudo-saddle" where that speed grows counter-clockwise
    (repelling along the circle), "pseudo-node" where it falls.

    Returns:
        ``[(z, kind), ...]`` [m].
    """
    D, eps, eta = system.d, system.epsilon, system.params.eta_obstacle
    if eps <= 0.0:
        return []

    def parts(theta: float) -> tuple[float, float]:
        n = np.array([math.cos(theta), math.sin(theta)])
        t = np.array([-n[1], n[0]])
        f = system.outside(D * n)
        return float(t @ f - n @ f), float(n @ f)

    th = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    speed = np.array([parts(x)[0] for x in th])
    out: list[tuple[NDArray[np.float64], str]] = []
    ends = np.append(th, 2.0 * math.pi)
    nxt = np.roll(speed, -1)
    for i in np.nonzero(np.sign(speed) != np.sign(nxt))[0]:
        root = optimize.brentq(lambda x: parts(x)[0], ends[i], ends[i + 1], xtol=1e-13)
        inward = parts(root)[1]
        z = D * np.array([math.cos(root), math.sin(root)])
        if np.linalg.norm(z - system.goal) < 1e-9 * D:
            continue  # the goal itself (on the circle when ||g|| = D)
        if not (inward < 0.0 and -inward <= eta * eps * D):
            continue  # no sliding there: the trajectories cross
        if any(np.linalg.norm(z - y) < 1e-7 * D for y, _ in out):
            continue  # a root on a sample point shows twice
        kind = "pseudo-saddle" if speed[(i + 1) % samples] > speed[i] else "pseudo-node"
        out.append((z, kind))
    return out


def obstacle_table() -> list[dict]:
    """Equilibria of the robot-disc system for goals on and beyond the circle.

    Rows for ``g = ||g|| (-1, -1) / sqrt 2`` with ``||g|| / D`` in ``{1, 2, 5}``
    (``D = 3 sqrt 2`` m as the paper's Fig. 2; ``k = eta_o = 1``) and ``epsilon_o`` in
    ``{0, 6}``: every classical equilibrium (numeric root, eigenvalues, kind) and every
    pseudo-equilibrium on the circle, with its angle from the goal direction [deg].
    """
    rows = []
    D = 3.0 * math.sqrt(2.0)
    for ratio in (1.0, 2.0, 5.0):
        goal = ratio * D * np.array([-1.0, -1.0]) / math.sqrt(2.0)
        for eps in (0.0, 6.0):
            s = ObstacleSystem.make(goal, epsilon=eps, radius=D - 1.0, margin=1.0)
            for e in find_equilibria(s):
                rows.append(_row(ratio, eps, e.z, e.kind, e.eigenvalues))
            for z, kind in pseudo_equilibria(s):
                rows.append(_row(ratio, eps, z, kind, None, goal))
    return rows


def _row(ratio, eps, z, kind, eigenvalues, goal=None) -> dict:
    row = {"goal_over_D": ratio, "epsilon_o": eps, "z": [float(v) for v in z]}
    row["kind"] = kind
    if eigenvalues is not None:
        row["eigenvalues"] = [float(np.real(v)) for v in eigenvalues]
    if goal is not None:
        cos = float(z @ goal / (np.linalg.norm(z) * np.linalg.norm(goal)))
        row["angle_from_goal_deg"] = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
    return row


def eigenvalues_at(system: ObstacleSystem, z: ArrayLike) -> NDArray[np.complex128]:
    """Eigenvalues [1/s] of the inside field's Jacobian at ``z`` and their kind."""
    return np.linalg.eigvals(jacobian(system.inside, z))


__all__ += ["eigenvalues_at", "classify"]

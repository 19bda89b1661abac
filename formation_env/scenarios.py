"""Named scenarios: a formation, a minimum allowed distance ``d`` and a start distribution.

Each scenario is reachable as ``parallel_env(scenario=name)``, ``vector_env(n, scenario=name)``
and through its gym id. Random starts are sampled from the env's seeded generator and
never place two front points closer than ``1.1 d`` (so no robot starts inside another's
safety circle, let alone overlapping it).

Scenarios are data; :func:`register_scenario` adds one (for example a trap start found
by an analysis).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation_env.formation import FormationSpec
from formation_env.sampling import sample_separated_points

__all__ = [
    "Scenario",
    "SCENARIOS",
    "register_scenario",
    "get_scenario",
    "sample_separated_points",
    "DEFAULT_D",
    "MAX_LENGTH",
    "check_start_room",
]

DEFAULT_D = 0.2
"""[m] minimum allowed distance of the generic scenarios (the paper's is 0.198 m)."""

MAX_LENGTH = 1000.0
"""[m] bound of every length of a task (``d``, spacing, offsets, start disc, robot
geometry): far beyond any robot arena, and small enough that squares and sums of
positions stay finite in float64 and float32 observations (1e300 m overflows)."""

# The paper's experiments: c21 = z1* - z2 = [-0.14, -0.14] m, so d = ||c21|| = 0.198 m.
_PAPER_C21 = np.array([-0.14, -0.14])
_PAPER_OFFSETS = [(0.5 * _PAPER_C21).tolist(), (-0.5 * _PAPER_C21).tolist()]
_PAPER_D = float(np.linalg.norm(_PAPER_C21))

# Start generator: (rng, formation, ell, spawn_radius) -> poses (n, 3) [m, m, rad].
StartFn = Callable[[np.random.Generator, FormationSpec, float, float], np.ndarray]


@dataclass(frozen=True)
class Scenario:
    """A named task.

    Attributes:
        name: the ``scenario=`` value.
        description: one line for tables and docs.
        n_agents: team size.
        shape: formation shape name (see :class:`FormationSpec.shape`) or explicit
            ``(n, 2)`` offsets [m] as nested lists.
        d: minimum allowed distance [m].
        spacing_factor: slot spacing as a multiple of ``d`` (1 is the paper's tight
            case, where the goal lies on every repulsion circle).
        graph: neighbour graph name, or ``None`` for the shape's default.
        max_cycles: default episode length [steps].
        start: ``"random"``, ``"fixed"`` or a :data:`StartFn`.
        spawn_radius: radius of the disc that random front points are drawn from [m].
        initial_state: fixed ``(n, 3)`` poses for ``start="fixed"``.
        hooks: a :class:`formation_env.hooks.TaskHooks` that changes the task's
            start, observation fields, rewards or terminations, or ``None``.
        obstacles: static discs ``((x, y, radius), ...)`` [m] (the ``obstacles``
            keyword argument replaces them).
        goal: world position ``(x, y)`` [m] of the formation centre, or ``None``
            for a formation free in position (the ``goal`` keyword argument
            replaces it).
        spawn_centre: centre ``(x, y)`` [m] of the disc random starts are drawn
            from.
    """

    name: str
    description: str
    n_agents: int
    shape: Any = "polygon"
    d: float = DEFAULT_D
    spacing_factor: float = 1.0
    graph: str | None = None
    max_cycles: int = 2000
    start: Any = "random"
    spawn_radius: float = 0.5
    initial_state: tuple | None = None
    hooks: Any = None
    obstacles: tuple = ()
    goal: tuple | None = None
    spawn_centre: tuple = (0.0, 0.0)

    def formation(self, d: float | None = None) -> FormationSpec:
        """Build the scenario's formation, optionally for another ``d`` [m]."""
        d = self.d if d is None else float(d)
        if isinstance(self.shape, str):
            spec = FormationSpec.shape(
                self.shape,
                self.n_agents,
                d,
                spacing=self.spacing_factor * d,
                graph=self.graph,
            )
        else:
            offsets = np.asarray(self.shape, dtype=float) * (d / self.d)
            spec = FormationSpec.from_offsets(
                offsets, d, graph=self.graph or "complete"
            )
        return FormationSpec(spec.offsets, spec.adjacency, spec.d, self.name)

    def sample_start(
        self,
        rng: np.random.Generator,
        formation: FormationSpec,
        ell: float,
        spawn_radius: float | None = None,
    ) -> np.ndarray:
        """Draw initial poses ``(n, 3)`` [m, m, rad] from this scenario's distribution."""
        radius = self.spawn_radius if spawn_radius is None else spawn_radius
        # Checked before any draw, so a refused start leaves the generator untouched.
        if not (isinstance(radius, (int, float, np.integer, np.floating))) or not (
            0 < radius <= MAX_LENGTH
        ):
            raise ValueError(
                f"spawn_radius must be in (0, {MAX_LENGTH:g}] m, got {radius!r}"
            )
        if self.start == "fixed":
            return np.array(self.initial_state, dtype=np.float64)
        if self.start == "random":
            check_start_room(formation.n, formation.d, radius)
            poses = random_start(rng, formation, ell, radius)
            poses[:, :2] += self.spawn_centre
            return poses
        return np.asarray(self.start(rng, formation, ell, radius), dtype=np.float64)


def check_start_room(n: int, d: float, radius: float) -> None:
    """Refuse a start disc that cannot hold ``n`` front points ``1.1 d`` apart.

    Discs of radius ``0.55 d`` around the points fit in a disc of radius
    ``radius + 0.55 d``, and no packing of equal discs is denser than
    ``pi / (2 sqrt 3) = 0.9069``, so ``n (0.55 d)^2 <= 0.9069 (radius + 0.55 d)^2`` is
    necessary (rejection sampling may still fail somewhat above it). Checked before
    any draw.

    Raises:
        ValueError: naming the smallest radius that passes.
    """
    half = 0.55 * d
    if n * half**2 > 0.9069 * (radius + half) ** 2:
        need = half * (np.sqrt(n / 0.9069) - 1.0)
        raise ValueError(
            f"cannot place {n} robots {2 * half:.3g} m apart (1.1 d) in a start disc "
            f"of radius {radius:.3g} m; pass spawn_radius of at least {need:.3g} m "
            f"(more leaves room for random starts) or a smaller d"
        )


def _poses_from_front_points(
    alpha: np.ndarray, theta: np.ndarray, ell: float
) -> np.ndarray:
    return np.column_stack(
        (alpha[:, 0] - ell * np.cos(theta), alpha[:, 1] - ell * np.sin(theta), theta)
    )


def random_start(
    rng: np.random.Generator, formation: FormationSpec, ell: float, spawn_radius: float
) -> np.ndarray:
    """Front points uniform in a disc, ``1.1 d`` apart; headings uniform."""
    alpha = sample_separated_points(rng, formation.n, spawn_radius, 1.1 * formation.d)
    theta = rng.uniform(-np.pi, np.pi, formation.n)
    return _poses_from_front_points(alpha, theta, ell)


def saddle_start(
    rng: np.random.Generator, formation: FormationSpec, ell: float, spawn_radius: float
) -> np.ndarray:
    """Two robots on the stable set of Khatib's saddle.

    With ``c21`` the desired ``alpha_1 - alpha_2`` (one-based, as the paper), Khatib's
    field on the ray ``p = alpha_1 - alpha_2 = -lambda c21``, ``lambda > 0``, is parallel
    to the ray (both the attraction to ``c21`` and the radial repulsion are), so
    relative motion starting there stays on the line through the goal and the origin
    and ends at the saddle inside the circle ``d`` (Sec. 2, Fig. 1). Headings are
    aligned with that line so that the unicycles' front points also move exactly
    along it (``omega = 0``), and the distance is drawn in ``[1.5 d, 3 d]``.
    """
    c21 = formation.offsets[0] - formation.offsets[1]
    direction = -c21 / np.linalg.norm(c21)
    gap = rng.uniform(1.5, 3.0) * formation.d
    centre = rng.uniform(-0.5, 0.5, 2) * spawn_radius
    alpha = np.stack((centre + 0.5 * gap * direction, centre - 0.5 * gap * direction))
    theta = np.full(2, np.arctan2(direction[1], direction[0]))
    return _poses_from_front_points(alpha, theta, ell)


def swap_start(
    rng: np.random.Generator, formation: FormationSpec, ell: float, spawn_radius: float
) -> np.ndarray:
    """Every robot starts in the slot of the robot opposite it, so all must pass."""
    n = formation.n
    alpha = formation.offsets[(np.arange(n) + n // 2) % n].copy()
    alpha += rng.normal(0.0, 0.05 * formation.d, alpha.shape)
    alpha += rng.uniform(-0.5, 0.5, 2) * spawn_radius
    theta = rng.uniform(-np.pi, np.pi, n)
    return _poses_from_front_points(alpha, theta, ell)


SCENARIOS: dict[str, Scenario] = {}


def register_scenario(scenario: Scenario) -> Scenario:
    """Add a scenario to :data:`SCENARIOS` (its name must be new)."""
    if scenario.name in SCENARIOS:
        raise ValueError(f"scenario {scenario.name!r} is already registered")
    SCENARIOS[scenario.name] = scenario
    return scenario


def get_scenario(name: str) -> Scenario:
    """Look up a scenario by name, with a helpful error."""
    try:
        return SCENARIOS[name]
    except (KeyError, TypeError):
        import difflib

        close = difflib.get_close_matches(str(name), SCENARIOS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(
            f"unknown scenario {name!r}.{hint} Known scenarios: {sorted(SCENARIOS)}"
        ) from None


register_scenario(
    Scenario(
        "paper_exp1",
        "Paper Exp. 1: two YSR-A robots, c21 = [-0.14, -0.14] m, the paper's start",
        2,
        shape=_PAPER_OFFSETS,
        d=_PAPER_D,
        max_cycles=2000,
        start="fixed",
        initial_state=((0.1625, 0.1252, 0.7797), (-0.1706, -0.1948, -2.4772)),
    )
)
register_scenario(
    Scenario(
        "paper_exp2",
        "Paper Exp. 2: as Exp. 1 with the paper's second start",
        2,
        shape=_PAPER_OFFSETS,
        d=_PAPER_D,
        max_cycles=2000,
        start="fixed",
        initial_state=((0.2318, 0.1359, 0.6047), (-0.2300, -0.1852, -2.4812)),
    )
)
register_scenario(
    Scenario(
        "pair",
        "Two robots side by side at spacing d, random start",
        2,
        shape="line",
        max_cycles=1500,
        spawn_radius=0.4,
    )
)
register_scenario(
    Scenario(
        "saddle_trap",
        "Two robots started on the stable set of Khatib's saddle (far side of the goal line)",
        2,
        shape="line",
        max_cycles=1500,
        start=saddle_start,
    )
)
register_scenario(
    Scenario("triangle", "Equilateral triangle, side = d (the paper's tight case)", 3)
)
register_scenario(
    Scenario(
        "triangle_loose", "Equilateral triangle, side = 1.5 d", 3, spacing_factor=1.5
    )
)
register_scenario(Scenario("square", "Square, side = d", 4))
register_scenario(
    Scenario("pentagon", "Regular pentagon, side = d", 5, spawn_radius=0.6)
)
register_scenario(Scenario("hexagon", "Regular hexagon, side = d", 6, spawn_radius=0.6))
register_scenario(
    Scenario(
        "line",
        "Four robots in a line, spacing d, path graph",
        4,
        shape="line",
        spawn_radius=0.6,
    )
)
register_scenario(
    Scenario(
        "swap",
        "Square of side 1.5 d; each robot starts in the opposite slot and must pass",
        4,
        spacing_factor=1.5,
        start=swap_start,
        spawn_radius=0.2,
    )
)
register_scenario(
    Scenario(
        "crowd10",
        "Ten robots into a grid of spacing 1.5 d, nearest-neighbour graph",
        10,
        shape="grid",
        spacing_factor=1.5,
        max_cycles=3000,
        spawn_radius=1.0,
    )
)
register_scenario(
    Scenario(
        "crowd30",
        "Thirty robots into a grid of spacing 1.5 d, nearest-neighbour graph",
        30,
        shape="grid",
        spacing_factor=1.5,
        max_cycles=4000,
        spawn_radius=1.6,
    )
)



def _crowd_spawn_radius(n: int) -> float:
    """[m] The start disc of an ``n``-robot crowd at crowd30's start density."""
    return round(1.6 * math.sqrt(n / 30.0), 3)


for _n, _cycles in ((64, 6000), (100, 7500)):
    # Scale scenarios (not in the standard suite): crowd30's grid, graph and start
    # density; the episode grows as the grid's side (sqrt n) does.
    register_scenario(
        Scenario(
            f"crowd{_n}",
            f"{_n} robots into a grid of spacing 1.5 d, nearest-neighbour graph, "
            f"crowd30's start density",
            _n,
            shape="grid",
            spacing_factor=1.5,
            max_cycles=_cycles,
            spawn_radius=_crowd_spawn_radius(_n),
        )
    )


def pseudo_saddle_start(
    rng: np.random.Generator, formation: FormationSpec, ell: float, spawn_radius: float
) -> np.ndarray:
    """Two robots on the stable set of the vector field's sliding pseudo-saddle.

    For ``epsilon > k / eta`` the discontinuous field of Prop. 2 has no classical
    undesired equilibrium, but in Filippov's sense one remains on the circle ``d``, at
    ``p = alpha_1 - alpha_2 = J c21`` (``c21`` turned 90 degrees counter-clockwise; exact
    when ``||c21|| = d``): a pseudo-saddle, attracting across the circle and repelling
    along it. Outside the circle the attraction moves ``p`` straight to ``c21``, so a
    start on the ray from ``c21`` through ``J c21`` arrives exactly there and slides
    away only as fast as sampling and numerical error push it (the baselines' paper
    analysis finds it and measures the delay). Headings point along the approach
    (``omega = 0`` at first); ``p`` lies ``0.5 d`` to ``2 d`` beyond the circle.
    """
    c21 = formation.offsets[0] - formation.offsets[1]
    target = np.array([-c21[1], c21[0]])
    outward = (target - c21) / np.linalg.norm(target - c21)
    p = target + rng.uniform(0.5, 2.0) * formation.d * outward
    centre = rng.uniform(-0.5, 0.5, 2) * spawn_radius
    alpha = np.stack((centre + 0.5 * p, centre - 0.5 * p))
    approach = c21 - p
    th0 = np.arctan2(approach[1], approach[0])
    theta = np.array([th0, th0 + np.pi])
    theta = np.arctan2(np.sin(theta), np.cos(theta))
    return _poses_from_front_points(alpha, theta, ell)


register_scenario(
    Scenario(
        "pseudo_saddle",
        "Two robots started on the stable set of the vector field's sliding pseudo-saddle",
        2,
        shape="line",
        max_cycles=2000,
        start=pseudo_saddle_start,
    )
)

# Obstacles. A formation free in position can form wherever it starts, so an obstacle
# scenario anchors it: the goal is a world position of the formation centre (the
# paper's "static goal" of a single robot, Sec. 1), the start disc lies on the other
# side of the obstacles, and every robot's goal slot is one more edge of the error.
CORRIDOR_GAP = 1.8
"""Corridor gap between the two discs' edges, in units of ``d`` (0.36 m at d = 0.2):
narrower than the formation (a line abreast 3 d = 0.6 m wide), wide enough for one
robot at a time with ``d / 2`` clearance on each side."""
_CORRIDOR_RADIUS = 0.5
_CORRIDOR_Y = 0.5 * CORRIDOR_GAP * DEFAULT_D + _CORRIDOR_RADIUS

register_scenario(
    Scenario(
        "corridor",
        "Three robots abreast (3 d wide) through a 1.8 d gap between two discs, to a goal",
        3,
        shape=[[0.0, 0.3], [0.0, 0.0], [0.0, -0.3]],
        graph="complete",
        max_cycles=4000,
        spawn_radius=0.35,
        spawn_centre=(-0.9, 0.0),
        goal=(0.9, 0.0),
        obstacles=(
            (0.0, _CORRIDOR_Y, _CORRIDOR_RADIUS),
            (0.0, -_CORRIDOR_Y, _CORRIDOR_RADIUS),
        ),
    )
)

OBSTACLE_FIELD_SEED = 20120907
"""Seed of the ``obstacle_field`` layout (fixed: every episode meets the same discs)."""


def obstacle_field_layout(
    seed: int = OBSTACLE_FIELD_SEED, count: int = 6, gap: float = 0.4
) -> tuple[tuple[float, float, float], ...]:
    """Seeded random discs between the start (left) and the goal (right).

    The first disc sits on the straight line from the start centre to the goal, so it
    lies across the team's way; the others are uniform in ``x in [-0.5, 0.5]``,
    ``y in [-0.8, 0.8]`` m. Radii are uniform in ``[0.06, 0.14]`` m and neighbouring
    edges keep ``gap`` [m] apart (room for two robots' clearance).

    Returns:
        ``count`` discs ``(x, y, radius)`` [m], rounded to the millimetre.

    Raises:
        ValueError: ``count`` discs do not fit in 20000 draws.
    """
    rng = np.random.default_rng(seed)
    discs: list[tuple[float, float, float]] = []
    for _ in range(20000):
        if len(discs) == count:
            return tuple(discs)
        first = not discs
        x = rng.uniform(-0.1, 0.1) if first else rng.uniform(-0.5, 0.5)
        y = rng.uniform(-0.05, 0.05) if first else rng.uniform(-0.8, 0.8)
        r = rng.uniform(0.06, 0.14)
        if all(np.hypot(x - a, y - b) >= r + c + gap for a, b, c in discs):
            discs.append((round(x, 3), round(y, 3), round(r, 3)))
    raise ValueError(f"{count} discs {gap} m apart do not fit; lower count or gap")


register_scenario(
    Scenario(
        "obstacle_field",
        "Triangle of side 1.5 d across six seeded random discs to a goal 2 m away",
        3,
        spacing_factor=1.5,
        max_cycles=4000,
        spawn_radius=0.3,
        spawn_centre=(-1.0, 0.0),
        goal=(1.0, 0.0),
        obstacles=obstacle_field_layout(),
    )
)

CANONICAL = tuple(SCENARIOS)
"""The scenarios shipped with the package, in documentation order (each has a gym id)."""
SCALE_SCENARIOS = ("crowd64", "crowd100")
"""Scenarios of many robots, for scale studies: shipped, but not in the standard suite."""
STANDARD_SUITE = tuple(name for name in CANONICAL if name not in SCALE_SCENARIOS)
"""The scenarios of ``formation-bench``'s standard suite."""

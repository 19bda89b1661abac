"""The safety shield: point robots never closer than d, whatever the inner controller."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from baselines.shield import ShieldController
from formation_env.policy import BatchController, load_controller
from formation_env.rollout import rollout


class _Rush(BatchController):
    """Adversarial inner controller: every robot at full speed to the team centroid."""

    name = "rush"

    def act_batch(self, observations):
        rel = self.layout.get(observations, "relative_positions")
        toward = rel.sum(axis=-2)
        norm = np.linalg.norm(toward, axis=-1, keepdims=True)
        return (toward / np.maximum(norm, 1e-12)).astype(np.float32)


class _Random(BatchController):
    """Inner controller with uniform random actions (seeded)."""

    name = "random"

    def __init__(self, env_or_task, seed=0):
        super().__init__(env_or_task)
        self.rng = np.random.default_rng(seed)

    def act_batch(self, observations):
        shape = observations.shape[:-1] + (2,)
        return self.rng.uniform(-1, 1, shape).astype(np.float32)


def _min_ratio(env, controller, steps):
    obs, infos = env.reset(seed=3)
    worst = float(np.min(infos["min_distance_ratio"]))
    assert worst >= 1.0, "the starts must keep d for the guarantee to apply"
    for _ in range(steps):
        obs, _, _, _, infos = env.step(controller.act_batch(obs))
        worst = min(worst, float(np.min(infos["min_distance_ratio"])))
    return worst


@pytest.mark.parametrize("scenario", ["crowd10", "swap", "hexagon"])
@pytest.mark.parametrize("inner", [_Rush, _Random])
def test_point_robots_never_below_d(scenario, inner):
    env = formation_env.vector_env(
        4, scenario=scenario, dynamics="point", terminate_on_collision=False
    )
    unshielded = _min_ratio(env, inner(env), 150)
    shielded = _min_ratio(env, ShieldController(env, inner(env)), 400)
    assert shielded >= 1.0 - 1e-9
    if inner is _Rush:
        assert unshielded < 0.9  # the inner controller alone does violate d


def test_k_nearest_observation_is_shielded_too():
    env = formation_env.vector_env(
        4,
        scenario="crowd10",
        dynamics="point",
        observation="k_nearest",
        k_neighbours=4,
        terminate_on_collision=False,
    )
    ratio = _min_ratio(env, ShieldController(env, _Random(env)), 300)
    assert ratio >= 1.0 - 1e-9


def test_lookup_by_name_and_box():
    env = formation_env.vector_env(2, scenario="triangle")
    controller = load_controller("shield:khatib", env)
    assert controller.name == "shield:khatib"
    assert controller.params["inner"] == "khatib"
    obs, _ = env.reset(seed=0)
    actions = controller.act_batch(obs)
    assert actions.shape == (2, 3, 2) and np.abs(actions).max() <= 1.0
    assert load_controller("shield:ppo", env).name == "shield:ppo"


def test_unicycle_actions_refused():
    env = formation_env.vector_env(1, scenario="pair", action_type="unicycle")
    with pytest.raises(ValueError, match="front-point"):
        ShieldController(env, "vector_field")


class _Kamikaze(BatchController):
    """Adversarial inner controller: every robot at full speed into its nearest disc."""

    name = "kamikaze"

    def act_batch(self, observations):
        centre = self.layout.get(observations, "obstacles")[..., 0, :2]
        norm = np.linalg.norm(centre, axis=-1, keepdims=True)
        return (centre / np.maximum(norm, 1e-12)).astype(np.float32)


class _Straight(BatchController):
    """Full speed straight at the formation slot (``phi_i``): head on in ``swap``."""

    name = "straight"

    def act_batch(self, observations):
        phi = self.layout.get(observations, "formation_error")
        norm = np.linalg.norm(phi, axis=-1, keepdims=True)
        return (phi / np.maximum(norm, 0.02)).astype(np.float32)


def _worst_clearance(env, controller, steps, seed):
    """Least obstacle clearance / d over the run, and whether any body hit a disc."""
    obs, infos = env.reset(seed=seed)
    start = float(np.min(infos["obstacle_clearance_ratio"]))
    worst, hit = start, bool(np.any(infos["obstacle_collision"]))
    for _ in range(steps):
        obs, _, _, _, infos = env.step(controller.act_batch(obs))
        worst = min(worst, float(np.min(infos["obstacle_clearance_ratio"])))
        hit = hit or bool(np.any(infos["obstacle_collision"]))
    return start, worst, hit


@pytest.mark.parametrize("scenario", ["obstacle_field", "corridor"])
@pytest.mark.parametrize("dynamics", ["point", "unicycle"])
@pytest.mark.parametrize("inner", [_Kamikaze, _Rush, _Straight])
def test_the_shield_never_touches_a_disc(scenario, dynamics, inner):
    kwargs = dict(scenario=scenario, dynamics=dynamics, terminate_on_collision=False)
    env = formation_env.vector_env(4, **kwargs)
    if inner is _Kamikaze:  # the inner controller alone does hit the discs
        assert _worst_clearance(env, inner(env), 800, seed=1)[2]
    shield = ShieldController(env, inner(env))
    assert shield.obstacle_margin == pytest.approx(0.5 * env.task.d)
    for seed in (1, 2, 3):
        start, worst, hit = _worst_clearance(env, shield, 300, seed)
        assert not hit
        if dynamics == "point":
            # The disc barrier keeps the front point d / 2 off every edge (or, from a
            # start closer than that, no closer than it started).
            assert worst >= min(start, 0.5) - 1e-9


@pytest.mark.parametrize("scenario", ["obstacle_field", "corridor"])
def test_point_robots_keep_d_among_discs(scenario):
    env = formation_env.vector_env(
        4, scenario=scenario, dynamics="point", terminate_on_collision=False
    )
    assert _min_ratio(env, ShieldController(env, _Rush(env)), 300) >= 1.0 - 1e-9


def _final_error(env, controller, steps):
    obs, _ = env.reset(seed=0)
    for _ in range(steps):
        obs, _, _, _, infos = env.step(controller.act_batch(obs))
    return float(np.max(infos["formation_error"]))


def test_the_turn_resolves_the_head_on_deadlock():
    env = formation_env.vector_env(
        2, scenario="swap", dynamics="point", terminate_on_collision=False
    )
    d = env.task.d
    stuck = ShieldController(env, _Straight(env), turn=0.0)
    assert _final_error(env, stuck, 600) > d  # the bare barrier stops them head on
    # Turned, they circle each other counter-clockwise and pass (in about 15 s).
    assert _min_ratio(env, ShieldController(env, _Straight(env)), 1800) >= 1.0 - 1e-9
    assert _final_error(env, ShieldController(env, _Straight(env)), 1800) < 0.05 * d


def test_a_settled_robot_is_not_turned_round_its_neighbour():
    # The triangle's residual model, without its own settle, pushes its settled
    # robots a little into each other's barriers; turning them made the team circle
    # (a livelock) in 41 % of the standard suite's episodes. Gated by settled, the
    # shield forms the triangle.
    pytest.importorskip("agents")
    env = formation_env.vector_env(4, scenario="triangle", autoreset=False)
    livelock = []
    for settled in (0.0, 0.02):
        controller = load_controller(
            "shield:residual_ppo", env, settled=settled, residual_fade=0.0
        )
        episodes = rollout(controller, env, seed=3)
        livelock.append([bool(e.metrics["livelock"]) for e in episodes])
        if settled:
            assert all(e.metrics["success"] for e in episodes)
    assert any(livelock[0]) and not any(livelock[1])


@pytest.mark.parametrize("name", ["shield:vector_field", "shield:khatib"])
def test_same_seed_same_actions(name):
    def actions():
        env = formation_env.vector_env(3, scenario="obstacle_field")
        controller = load_controller(name, env)
        obs, _ = env.reset(seed=7)
        controller.reset(seed=7)
        out = []
        for _ in range(60):
            act = controller.act_batch(obs)
            out.append(act)
            obs, *_ = env.step(act)
        return np.stack(out)

    np.testing.assert_array_equal(actions(), actions())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(turn=-1.0), "turn must be >= 0"),
        (dict(stall=1.5), r"stall must lie in \[0, 1\]"),
        (dict(obstacle_margin=0.0), "obstacle_margin must be > 0"),
        (dict(gamma=0.0), "gamma must be > 0"),
        (dict(settled=-0.01), "settled must be >= 0"),
    ],
)
def test_bad_gains_are_refused(kwargs, match):
    env = formation_env.vector_env(1, scenario="triangle")
    with pytest.raises(ValueError, match=match):
        ShieldController(env, "vector_field", **kwargs)

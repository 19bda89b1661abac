"""Static obstacles: contact and clearance against closed forms, the observation
field against a brute-force search, the API tests on the obstacle scenarios, and
bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import formation_env as fe
from baselines.presets import cbf, khatib, vector_field
from formation_env.obstacles import OBSERVED_OBSTACLES, nearest_obstacles

BODY = 0.0375


def _pair(obstacles, poses, **kw):
    env = fe.vector_env(1, n_agents=2, obstacles=obstacles, autoreset=False, **kw)
    env.reset(seed=0, options={"initial_state": poses})
    return env


def test_clearance_and_contact_match_closed_forms():
    # Robot 0 heading at a disc of radius 0.1, its body 0.5 mm off it, driven on.
    disc = [0.25, 0.0, 0.1]
    start = 0.25 - (0.1 + BODY + 5e-4)
    env = _pair([disc], [[start, 0.0, 0.0], [-1.0, 1.0, 0.0]])
    push = np.array([[[1.0, 0.0], [0.0, 0.0]]])
    for _ in range(3):
        _, _, term, _, info = env.step(push)
        front, centre = env.front_points[0, 0], env.state()[0, 0, :2]
        clearance = math.hypot(front[0] - 0.25, front[1]) - 0.1
        assert info["obstacle_clearance_ratio"][0] == pytest.approx(clearance / 0.2)
        touching = math.hypot(centre[0] - 0.25, centre[1]) < 0.1 + BODY
        assert info["obstacle_collision"][0] == touching == info["collision"][0]
        if touching:
            break
    assert touching and term[0, 0]
    assert info["agent_collision"][0].tolist() == [True, False]
    episode = info["formation_episode"]
    assert episode["obstacle_collision"][0] and episode["collision"][0]
    assert episode["obstacle_clearance_ratio"][0] == pytest.approx(clearance / 0.2)


def test_no_obstacles_costs_nothing_and_reports_inf():
    env = fe.vector_env(2, scenario="triangle")
    env.reset(seed=3)
    _, _, _, _, info = env.step(np.zeros((2, 3, 2)))
    assert np.all(np.isinf(info["obstacle_clearance_ratio"]))
    assert not info["obstacle_collision"].any()
    assert "obstacles" not in env.task.layout.fields


def test_observation_field_is_the_brute_force_nearest():
    rng = np.random.default_rng(1)
    discs = [[float(x), float(y), float(r)] for x, y, r in zip(
        rng.uniform(-2, 2, 9), rng.uniform(-2, 2, 9), rng.uniform(0.05, 0.2, 9),
        strict=True)]  # fmt: skip
    env = fe.vector_env(3, n_agents=4, obstacles=discs, spawn_radius=3.0)
    obs, _ = env.reset(seed=5)
    layout = env.task.layout
    for _ in range(3):
        got, mask = layout.get(obs, "obstacles"), layout.get(obs, "obstacle_mask")
        front = env.front_points
        assert mask.shape[-1] == OBSERVED_OBSTACLES and np.all(mask == 1.0)
        for b in range(3):
            for i in range(4):
                edge = [math.hypot(x - front[b, i, 0], y - front[b, i, 1]) - r
                        for x, y, r in discs]  # fmt: skip
                best = sorted(range(9), key=lambda k: (edge[k], k))[:4]
                want = [[discs[k][0] - front[b, i, 0], discs[k][1] - front[b, i, 1],
                         discs[k][2]] for k in best]  # fmt: skip
                np.testing.assert_allclose(got[b, i], want, atol=1e-6)
        obs, *_ = env.step(np.full((3, 4, 2), 0.3))


def test_padding_and_the_direct_function():
    rel, mask = nearest_obstacles(np.zeros((2, 2)), np.array([[1.0, 0.0, 0.1]]))
    assert mask.tolist() == [[1, 0, 0, 0]] * 2 and np.all(rel[:, 1:] == 0.0)
    rel, mask = nearest_obstacles(np.zeros((1, 2)), np.zeros((0, 3)))
    assert not mask.any()


@pytest.mark.parametrize("scenario", ["corridor", "obstacle_field"])
def test_parallel_api_and_gym_ids(scenario):
    parallel_api_test(fe.parallel_env(scenario=scenario, max_cycles=30), num_cycles=40)
    import gymnasium as gym

    env = gym.make(fe.gym_id(scenario))
    env.reset(seed=0)
    env.close()


@pytest.mark.parametrize("scenario", ["corridor", "obstacle_field"])
def test_random_starts_clear_the_discs(scenario):
    env = fe.vector_env(8, scenario=scenario)
    env.reset(seed=11)
    discs = np.asarray(env.task.obstacles)
    centres = env.state()[..., :2]
    gaps = np.linalg.norm(centres[:, :, None] - discs[None, None, :, :2], axis=-1)
    assert np.all(gaps >= discs[:, 2] + BODY)


def test_batched_equals_single_with_obstacles():
    batch = fe.vector_env(3, scenario="obstacle_field")
    ctl = vector_field(batch)
    obs_b, _ = batch.reset(seed=20)
    singles = [fe.vector_env(1, scenario="obstacle_field") for _ in range(3)]
    obs_s = [s.reset(seed=20 + b)[0] for b, s in enumerate(singles)]
    for _ in range(50):
        obs_b, *_ = batch.step(ctl.act_batch(obs_b))
        obs_s = [
            s.step(ctl.act_batch(o))[0] for s, o in zip(singles, obs_s, strict=True)
        ]
    np.testing.assert_array_equal(obs_b, np.concatenate(obs_s))


@pytest.mark.parametrize("make", [vector_field, khatib, cbf])
def test_controllers_keep_off_a_disc_in_their_way(make):
    # Goal straight behind a disc: each law must go around (or stop), never touch.
    env = fe.vector_env(
        1, n_agents=2, formation="line", goal=[1.2, 0.0], obstacles=[[0.5, 0.02, 0.1]],
        max_cycles=1500, autoreset=False,
    )  # fmt: skip
    ctl = make(env)
    obs, _ = env.reset(options={"initial_state": [[-0.3, -0.1, 0.0], [-0.3, 0.1, 0.0]]})
    worst = np.inf
    while not env.done.all():
        obs, _, _, _, info = env.step(ctl.act_batch(obs))
        worst = min(worst, info["obstacle_clearance_ratio"][0])
        assert not info["obstacle_collision"][0]
    # Bodies never touch; the vector field and the CBF hold their margin d / 2.
    assert worst > 0.0
    if make is not khatib:
        assert worst > 0.45


@pytest.mark.parametrize(
    "value, words",
    [
        ([[0.0, float("nan"), 0.1]], "NaN"),
        ([[0.0, 0.0, -0.1]], "radius"),
        ([[0.0, 0.0]], "three real numbers"),
        ([0.0, 0.0, 0.1], "[x, y, radius]"),
        ("[[0, 0, 1]]", "list of [x, y, radius]"),
        ([[0.0, 0.0, True]], "three real numbers"),
    ],
)
def test_bad_obstacles_are_refused(value, words):
    with pytest.raises(ValueError, match=None) as err:
        fe.parallel_env(n_agents=2, obstacles=value)
    assert words in str(err.value)


def test_obstacle_on_a_start_is_refused():
    with pytest.raises(ValueError, match="overlaps the start of robot_0"):
        fe.parallel_env(scenario="paper_exp1", obstacles=[[0.16, 0.12, 0.05]])
    env = fe.vector_env(1, n_agents=2, obstacles=[[0.0, 0.0, 0.1]], spawn_radius=2.0)
    before = env.rngs[0].bit_generator.state
    with pytest.raises(ValueError, match="overlaps the disc"):
        env.reset(options={"initial_state": [[0.05, 0.0, 0.0], [1.0, 1.0, 0.0]]})
    assert env.rngs[0].bit_generator.state == before
    with pytest.raises(ValueError, match="trial starts are clear of every disc"):
        fe.parallel_env(n_agents=2, obstacles=[[0.0, 0.0, 5.0]], spawn_radius=0.5)
    with pytest.raises(ValueError, match="goal slot"):
        fe.parallel_env(n_agents=2, goal=[3.0, 3.0], obstacles=[[3.0, 3.0, 0.3]])


def test_goal_anchors_the_formation_error():
    env = fe.vector_env(1, n_agents=2, formation="line", goal=[1.0, 0.0])
    env.reset(options={"initial_state": [[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0]]})
    _, _, _, _, info = env.step(np.zeros((1, 2, 2)))
    front = env.front_points[0]
    slots = np.asarray(env.task.goal) + env.task.formation.offsets
    want = np.linalg.norm(front - slots, axis=-1).max()
    assert info["formation_error"][0] >= want - 1e-12
    with pytest.raises(ValueError, match="goal must be"):
        fe.parallel_env(n_agents=2, goal=[1.0])

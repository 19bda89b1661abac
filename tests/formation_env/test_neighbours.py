"""The k-nearest observation against a brute-force reference, and its env option."""

from __future__ import annotations

import numpy as np
import pytest

import formation_env
from formation_env.neighbours import from_full, knn_layout


def _brute(front, theta, formation, k, point):
    """Per robot: sort every other robot by distance, take k, pad (plain loops)."""
    n = len(front)
    desired = formation.desired_relative()
    adj = formation.adjacency
    rows = []
    for i in range(n):
        others = sorted(
            (j for j in range(n) if j != i),
            key=lambda j: np.linalg.norm(front[j] - front[i]),
        )[:k]
        slots = []
        for j in others:
            g = float(adj[i, j])
            dth = 0.0 if point else theta[j] - theta[i]
            slots.append(
                (front[j] - front[i], desired[i, j] * g, g, (np.cos(dth), np.sin(dth)))
            )
        pos = np.zeros((k, 2))
        des = np.zeros((k, 2))
        graph = np.zeros(k)
        head = np.zeros((k, 2))
        valid = np.zeros(k)
        for s, (p, c, g, h) in enumerate(slots):
            pos[s], des[s], graph[s], head[s], valid[s] = p, c, g, h, 1.0
        rows.append((pos, des, graph, head, valid))
    return rows


@pytest.mark.parametrize(
    ("scenario", "k", "dynamics"),
    [("crowd10", 4, "unicycle"), ("triangle", 4, "unicycle"), ("hexagon", 3, "point")],
)
def test_k_nearest_matches_brute_force(scenario, k, dynamics):
    env = formation_env.vector_env(
        3, scenario=scenario, observation="k_nearest", k_neighbours=k, dynamics=dynamics
    )
    task = env.task
    layout = task.layout
    assert layout.size == knn_layout(k).size  # independent of n
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(0)
    for step in range(30):
        if step:
            actions = rng.uniform(-1, 1, (3, task.n_agents, 2))
            obs, *_ = env.step(actions)
        if step % 10:
            continue
        front = env.front_points
        for b in range(3):
            ref = _brute(front[b], env.poses[b, :, 2], task.formation, k, task.point)
            for i, (pos, des, graph, head, valid) in enumerate(ref):
                o = obs[b, i]
                np.testing.assert_allclose(
                    layout.get(o, "neighbour_positions"), pos, atol=1e-6
                )
                np.testing.assert_allclose(
                    layout.get(o, "neighbour_desired"), des, atol=1e-6
                )
                np.testing.assert_array_equal(
                    layout.get(o, "neighbour_is_graph"), graph
                )
                np.testing.assert_allclose(
                    layout.get(o, "neighbour_headings"), head, atol=1e-6
                )
                np.testing.assert_array_equal(layout.get(o, "neighbour_valid"), valid)


def test_from_full_equals_the_env_option():
    kwargs = {"scenario": "crowd10"}
    knn = formation_env.vector_env(2, observation="k_nearest", k_neighbours=5, **kwargs)
    full = formation_env.vector_env(2, **kwargs)
    a, _ = knn.reset(seed=5)
    b, _ = full.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(20):
        np.testing.assert_allclose(from_full(full.task.layout, b, 5), a, atol=1e-6)
        actions = rng.uniform(-1, 1, (2, 10, 2))
        a, *_ = knn.step(actions)
        b, *_ = full.step(actions)


def test_padding_for_small_teams():
    env = formation_env.parallel_env(scenario="pair", observation="k_nearest")
    obs, _ = env.reset(seed=0)
    layout = env.task.layout
    valid = layout.get(obs["robot_0"], "neighbour_valid")
    assert valid.tolist() == [1, 0, 0, 0, 0, 0]
    assert not layout.get(obs["robot_0"], "neighbour_positions")[1:].any()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k_neighbours": 3}, "k_nearest"),
        ({"observation": "nearest"}, "observation"),
        ({"observation": "k_nearest", "k_neighbours": 0}, "k_neighbours"),
        ({"observation": "k_nearest", "position_noise": 0.01}, "noise"),
    ],
)
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        formation_env.parallel_env(scenario="triangle", **kwargs)


@pytest.mark.parametrize("scenario", ["corridor", "obstacle_field"])
def test_obstacle_slots_from_full_and_from_knn_equal_the_env_option(scenario):
    from formation_env.neighbours import knn_observation

    knn = formation_env.vector_env(
        2, scenario=scenario, observation="k_nearest", k_neighbours=4
    )
    full = formation_env.vector_env(2, scenario=scenario)
    a, _ = knn.reset(seed=3)
    b, _ = full.reset(seed=3)
    assert knn_layout(4, obstacles=4).fields == knn.task.layout.fields
    rng = np.random.default_rng(2)
    for _ in range(10):
        np.testing.assert_allclose(from_full(full.task.layout, b, 4, 4), a, atol=1e-6)
        np.testing.assert_array_equal(knn_observation(knn.task.layout, a, 4, 4), a)
        np.testing.assert_allclose(
            knn_observation(full.task.layout, b, 4, 4), a, atol=1e-6
        )
        actions = rng.uniform(-1, 1, (2, 3, 2))
        a, *_ = knn.step(actions)
        b, *_ = full.step(actions)


def test_obstacle_slots_pad_tasks_without_obstacles_and_drop_on_request():
    from formation_env.neighbours import knn_observation

    full = formation_env.vector_env(2, scenario="triangle")
    obs, _ = full.reset(seed=0)
    wide = from_full(full.task.layout, obs, 3, obstacles=4)
    layout = knn_layout(3, obstacles=4)
    assert wide.shape[-1] == layout.size == knn_layout(3).size + 16
    assert not layout.get(wide, "obstacles").any()
    assert not layout.get(wide, "obstacle_mask").any()
    np.testing.assert_array_equal(
        wide[..., : knn_layout(3).size], from_full(full.task.layout, obs, 3)
    )
    # An obstacle task read by a policy without obstacle slots: the discs are dropped.
    corridor = formation_env.vector_env(1, scenario="corridor")
    o, _ = corridor.reset(seed=0)
    assert knn_observation(corridor.task.layout, o, 3).shape[-1] == knn_layout(3).size
    with pytest.raises(ValueError, match="obstacle slots"):
        from_full(corridor.task.layout, o, 3, obstacles=2)
    knn = formation_env.vector_env(1, scenario="triangle", observation="k_nearest")
    k_obs, _ = knn.reset(seed=0)
    with pytest.raises(ValueError, match="k_neighbours=3"):
        knn_observation(knn.task.layout, k_obs, 3)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "4"])
def test_obstacle_slot_counts_are_checked(bad):
    with pytest.raises(ValueError, match="obstacles must be"):
        knn_layout(3, obstacles=bad)


def _by_numpy(layout, obs, k, obstacles=0):
    """from_full's reference: every row through the numpy ``nearest``."""
    from formation_env import neighbours

    target = knn_layout(k, layout.n_agents, obstacles)
    out = neighbours._by_nearest(layout, obs, k, target)
    neighbours._copy_obstacles(layout, obs, target, out, obstacles)
    return out


@pytest.mark.parametrize(
    "scenario, k, obstacles",
    [
        ("crowd30", 6, 0),
        ("crowd10", 3, 4),
        ("triangle", 6, 0),
        ("obstacle_field", 6, 4),
    ],
)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_compiled_from_full_equals_numpy_nearest_to_the_bit(
    scenario, k, obstacles, dtype
):
    env = formation_env.vector_env(8, scenario=scenario)
    obs = env.reset(seed=4)[0].astype(dtype)
    for _ in range(3):
        got = from_full(env.task.layout, obs, k, obstacles)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(
            got, _by_numpy(env.task.layout, obs, k, obstacles)
        )
        obs = env.step(np.full((8, env.n_agents, 2), 0.3))[0].astype(dtype)


def test_ties_and_nan_distances_are_ordered_as_numpy_orders_them():
    env = formation_env.vector_env(4, scenario="crowd10")
    layout = env.task.layout
    obs = env.reset(seed=0)[0]
    rel = layout.get(obs, "relative_positions")
    rel[0] = np.round(rel[0])  # many equal distances (a grid) in team 0
    rel[1, 2, 3] = np.nan  # one NaN distance in team 1
    rel[2, :, :, 0] = 1.0  # every other robot equally far in team 2
    rel[2, :, :, 1] = 0.0
    got = from_full(layout, obs, 4)
    np.testing.assert_array_equal(got, _by_numpy(layout, obs, 4))

"""The compiled analytic laws equal their numpy reference to 1e-12."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import formation_env
from baselines.cbf import CBFParams, cbf_control
from baselines.khatib import KhatibParams, khatib_control
from baselines.vector_field import VectorFieldParams, vector_field_control
from formation_env.policy import BatchController

TOL = 1e-12
D = 0.2
VF_PARAMS = {
    "eps6": VectorFieldParams(),
    "eps0": VectorFieldParams(epsilon=0.0, epsilon_obstacle=0.0),
    "margin": VectorFieldParams(k=0.7, eta=2.5, obstacle_margin=0.05, d=0.15),
}
KHATIB_PARAMS = {
    "gradient": KhatibParams(),
    "printed": KhatibParams(variant="printed"),
    "physical": KhatibParams(eta=3e-5, scale_to_task=False, obstacle_margin=0.06),
    "overflow": KhatibParams(eta=1e200, eta_obstacle=1e200, scale_to_task=False),
}
CBF_PARAMS = {
    "default": CBFParams(),
    "margin": CBFParams(gamma=7.0, margin=0.01, obstacle_margin=0.04, k=0.5),
}
LAWS = (
    [(vector_field_control, p) for p in VF_PARAMS.values()]
    + [(khatib_control, p) for p in KHATIB_PARAMS.values()]
    + [(cbf_control, p) for p in CBF_PARAMS.values()]
)
IDS = (
    [f"vf-{k}" for k in VF_PARAMS]
    + [f"khatib-{k}" for k in KHATIB_PARAMS]
    + [f"cbf-{k}" for k in CBF_PARAMS]
)


def _random_inputs(rng, rows: int, m: int, discs: int) -> dict:
    """Observations with every edge case of the laws: coincident robots (with and
    without a desired offset), pairs on the circle ``r = d``, robots inside discs
    and on a disc's centre, padding slots."""
    rel = rng.normal(scale=1.2 * D, size=(rows, m, 2))
    desired = rng.normal(scale=D, size=(rows, m, 2))
    rel[::7, 0] = 0.0  # coincident front points
    desired[::14, 0] = 0.0  # ... also sharing a slot
    rel[3::11, -1] = (D, 0.0)  # exactly on the repulsion circle
    rel[5::13, 0] = (1e-9, -1e-9)  # closer than the coincidence floor
    fe = rng.normal(scale=D, size=(rows, 2))
    obstacles = np.zeros((rows, discs, 3))
    obstacles[..., :2] = rng.normal(scale=1.5 * D, size=(rows, discs, 2))
    obstacles[..., 2] = rng.uniform(0.02, 0.2, size=(rows, discs))
    obstacles[2::9, 0, :2] = 0.0  # a front point on a disc's centre
    obstacles[4::9, 0, :2] = 0.5 * obstacles[4::9, 0, 2:3]  # inside a disc
    mask = (rng.uniform(size=(rows, discs)) > 0.2).astype(np.float64)
    return dict(fe=fe, rel=rel, desired=desired, obstacles=obstacles, mask=mask)


def _both(law, params, inputs: dict, obstacles: bool = True):
    args = (inputs["fe"], inputs["rel"], inputs["desired"], params, D)
    world = (inputs["obstacles"], inputs["mask"]) if obstacles else ()
    fast = law(*args, *world)
    slow = law(*args, *world, reference=True)
    return fast, slow


@pytest.mark.parametrize("law, params", LAWS, ids=IDS)
@pytest.mark.parametrize("obstacles", [False, True])
def test_kernel_equals_reference_on_random_observations(law, params, obstacles):
    rng = np.random.default_rng(5)
    for m in (1, 2, 9):
        inputs = _random_inputs(rng, 300, m, 4)
        fast, slow = _both(law, params, inputs, obstacles)
        assert fast.shape == slow.shape == (300, 2)
        assert np.isfinite(fast).all()
        np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)


@pytest.mark.parametrize("law, params", LAWS, ids=IDS)
def test_kernel_keeps_the_leading_axes_and_broadcasts(law, params):
    rng = np.random.default_rng(6)
    inputs = _random_inputs(rng, 24, 3, 2)
    shaped = {k: v.reshape((4, 6) + v.shape[1:]) for k, v in inputs.items()}
    shaped["desired"] = shaped["desired"][0]  # (6, 3, 2), shared by every batch row
    fast, slow = _both(law, params, shaped)
    assert fast.shape == slow.shape == (4, 6, 2)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)


def test_no_other_robot_is_the_attractive_law_alone():
    params = VF_PARAMS["eps6"]
    fe = np.array([[0.03, -0.04]])
    none = np.zeros((1, 0, 2))
    fast = vector_field_control(fe, none, none, params, D)
    slow = vector_field_control(fe, none, none, params, D, reference=True)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)


SCENARIOS = ["triangle", "crowd10", "paper_exp2", "obstacle_field", "corridor"]


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("name", ["vector_field", "vector_field_eps0", "khatib", "cbf"])
def test_controllers_act_through_the_kernel_on_real_observations(scenario, name):
    env = formation_env.vector_env(4, scenario=scenario)
    controller = formation_env.load_controller(name, env)
    law = {"khatib": khatib_control, "cbf": cbf_control}.get(name, vector_field_control)
    variants = [controller.law_params]
    if name == "khatib":
        variants.append(dataclasses.replace(controller.law_params, variant="printed"))
    obs, _ = env.reset(seed=11)
    for _ in range(40):
        fe = controller.field(obs, "formation_error")
        rel = controller.field(obs, "relative_positions")
        des = controller.field(obs, "desired_relative_positions")
        world = {}
        if "obstacles" in controller._fields:
            world = {
                k: controller.field(obs, k) for k in ("obstacles", "obstacle_mask")
            }
        for params in variants:
            fast = law(fe, rel, des, params, controller.d, **world)
            slow = law(fe, rel, des, params, controller.d, **world, reference=True)
            np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)
        obs, *_ = env.step(controller.act_batch(obs))


class Still(BatchController):
    """A test-only inner controller that asks for no motion."""

    def act_batch(self, observations: np.ndarray) -> np.ndarray:
        return np.zeros(observations.shape[:-1] + (2,), np.float32)


@pytest.mark.parametrize("gamma", [2.0, 50.0])
def test_shield_filter_kernel_equals_reference_on_random_inputs(gamma):
    from baselines.cbf import cbf_filter

    rng = np.random.default_rng(8)
    for m in (1, 3, 9):
        inputs = _random_inputs(rng, 300, m, 1)
        u = rng.uniform(-0.2, 0.2, size=(300, 2))
        fast = cbf_filter(u, inputs["rel"], inputs["desired"], D, gamma)
        slow = cbf_filter(u, inputs["rel"], inputs["desired"], D, gamma, reference=True)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(scenario="crowd10"),
        dict(scenario="crowd10", observation="k_nearest", k_neighbours=4),
        dict(scenario="swap"),
    ],
)
def test_shield_filter_kernel_on_real_observations(kwargs):
    from baselines.cbf import cbf_filter
    from baselines.shield import ShieldController

    env = formation_env.vector_env(4, **kwargs)
    shield = ShieldController(env, Still(env))
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):
        rel, desired = shield._others(obs)
        u = rng.uniform(-1, 1, size=rel.shape[:-2] + (2,)) * env.task.u_max
        fast = cbf_filter(u, rel, desired, shield.d, shield.gamma)
        slow = cbf_filter(u, rel, desired, shield.d, shield.gamma, reference=True)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)
        obs, *_ = env.step(shield.filter(obs, u / env.task.u_max))


@pytest.mark.parametrize("turn, stall", [(1.0, 0.25), (0.5, 0.9), ("rows", 0.25)])
def test_shield_filter_with_discs_and_turn_equals_reference(turn, stall):
    from baselines.cbf import all_constraints, cbf_filter, project_qp, unstall_nominal

    rng = np.random.default_rng(9)
    # One gain per robot (the shield's settled robots get 0): half of them turned.
    per_row = turn == "rows"
    if per_row:
        turn = np.where(rng.uniform(size=300) < 0.5, 1.0, 0.0)
    stalled_rows = 0
    for m in (1, 3, 9):
        inputs = _random_inputs(rng, 300, m, 4)
        u = rng.uniform(-0.2, 0.2, size=(300, 2))
        world = (inputs["obstacles"], inputs["mask"])
        kw = dict(obstacle_margin=0.07, turn=turn, stall=stall)
        fast = cbf_filter(u, inputs["rel"], inputs["desired"], D, 2.0, *world, **kw)
        slow = cbf_filter(
            u, inputs["rel"], inputs["desired"], D, 2.0, *world, **kw, reference=True
        )
        np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)
        a, b = all_constraints(inputs["rel"], inputs["desired"], D, 2.0, *world, 0.07)
        stalled = unstall_nominal(u, project_qp(u, a, b)[0], a, b, turn, stall)[1]
        stalled_rows += int(stalled.sum())
        if per_row:
            assert not np.any(stalled & (turn == 0.0))
            unturned = cbf_filter(u, inputs["rel"], inputs["desired"], D, 2.0, *world,
                                  obstacle_margin=0.07, turn=0.0, stall=stall)  # fmt: skip
            np.testing.assert_array_equal(fast[turn == 0.0], unturned[turn == 0.0])
        # The turned rows still keep every constraint.
        slack = np.einsum("pmk,pk->pm", a, fast) - b
        feasible = np.all(b >= 0, axis=-1)
        assert np.all(slack[feasible] <= 1e-9 * (1 + np.abs(b[feasible])))
    assert stalled_rows > 20  # the deadlock resolution is exercised


def test_degree_normalised_kernel_equals_reference():
    rng = np.random.default_rng(10)
    params = VectorFieldParams(degree_normalised=True)
    for m in (1, 2, 9):
        inputs = _random_inputs(rng, 300, m, 4)
        graph = (rng.uniform(size=(300, m)) > 0.4).astype(np.float64)
        graph[::10] = 0.0  # a robot without graph neighbours
        args = (inputs["fe"], inputs["rel"], inputs["desired"], params, D)
        world = (inputs["obstacles"], inputs["mask"])
        fast = vector_field_control(*args, *world, neighbour_mask=graph)
        slow = vector_field_control(*args, *world, neighbour_mask=graph, reference=True)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=TOL)
        plain = vector_field_control(*args[:3], VectorFieldParams(), D, *world)
        # Degree 1 leaves k as it is; larger degrees change the law.
        np.testing.assert_array_equal((fast == plain).all(-1), graph.sum(-1) <= 1)
    with pytest.raises(ValueError, match="pass neighbour_mask"):
        vector_field_control(*args)


@pytest.mark.parametrize("scenario", ["crowd30", "obstacle_field", "triangle"])
def test_degree_normalised_controller_on_real_observations(scenario):
    env = formation_env.vector_env(3, scenario=scenario)
    controller = formation_env.load_controller("vector_field_normalised", env)
    assert controller.law_params.degree_normalised
    obs, _ = env.reset(seed=2)
    for _ in range(30):
        graph = controller.field(obs, "neighbour_mask")
        fe = controller.field(obs, "formation_error")
        rel = controller.field(obs, "relative_positions")
        des = controller.field(obs, "desired_relative_positions")
        world = {}
        if "obstacles" in controller._fields:
            world = {
                k: controller.field(obs, k) for k in ("obstacles", "obstacle_mask")
            }
        slow = vector_field_control(
            fe, rel, des, controller.law_params, controller.d, **world,
            neighbour_mask=graph, reference=True,
        )  # fmt: skip
        np.testing.assert_allclose(
            controller.front_point_velocity(obs), slow, rtol=0, atol=TOL
        )
        obs, *_ = env.step(controller.act_batch(obs))


def test_degree_normalised_same_seed_same_actions():
    def actions():
        env = formation_env.vector_env(2, scenario="crowd10")
        controller = formation_env.load_controller("vector_field_normalised", env)
        obs, _ = env.reset(seed=5)
        out = []
        for _ in range(40):
            out.append(controller.act_batch(obs))
            obs, *_ = env.step(out[-1])
        return np.stack(out)

    np.testing.assert_array_equal(actions(), actions())

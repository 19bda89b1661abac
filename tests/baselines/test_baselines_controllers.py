"""The analytic controllers through the shared protocol, in the environment."""

import gymnasium as gym
import numpy as np
import pytest

import formation_env
from baselines import presets
from baselines.controllers import make_params
from baselines.vector_field import VectorFieldParams
from formation_env.policy import load_controller

NAMES = ["vector_field", "vector_field_eps0", "khatib", "cbf"]


@pytest.mark.parametrize("name", NAMES)
def test_presets_are_installed_under_their_names(name):
    env = formation_env.parallel_env(scenario="pair")
    ctrl = load_controller(name, env)
    assert ctrl.name == name
    assert ctrl.privileged is False
    assert ctrl.params["d_used"] == pytest.approx(env.task.d)


def test_vector_field_presets_carry_the_papers_gains():
    env = formation_env.parallel_env(scenario="paper_exp2")
    p = presets.vector_field(env).params
    assert (p["k"], p["eta"], p["epsilon"], p["mu"], p["eps_n"]) == (
        0.2,
        1.0,
        6.0,
        0.1,
        1e-4,
    )
    assert presets.vector_field_eps0(env).params["epsilon"] == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_unknown_parameter_names_are_rejected_with_the_valid_ones(name):
    env = formation_env.parallel_env(scenario="pair")
    with pytest.raises(
        ValueError, match="unknown parameter.*'kk'.*valid names are.*'k'"
    ):
        getattr(presets, name)(env, kk=1.0)


def test_parameters_override_by_name():
    env = formation_env.parallel_env(scenario="pair")
    ctrl = presets.vector_field(env, epsilon=2.0, d=0.3)
    assert ctrl.params["epsilon"] == 2.0 and ctrl.d == 0.3
    assert make_params(VectorFieldParams, k=0.5).k == 0.5


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("action_type", ["front_point", "unicycle"])
def test_batched_dict_and_predict_forms_agree(name, action_type):
    vec = formation_env.vector_env(3, scenario="triangle", action_type=action_type)
    obs, _ = vec.reset(seed=7)
    ctrl = getattr(presets, name)(vec)
    batch = ctrl.act_batch(obs)
    assert batch.shape == (3, 3, 2) and batch.dtype == np.float32
    par = formation_env.parallel_env(scenario="triangle", action_type=action_type)
    for b in range(3):
        obs_dict, _ = par.reset(seed=7 + b)
        assert np.allclose(np.stack([obs_dict[a] for a in par.agents]), obs[b])
        acts = ctrl.act(obs_dict)
        assert np.allclose(np.stack([acts[a] for a in par.agents]), batch[b])
    joint, state = ctrl.predict(obs.reshape(3, -1))
    assert state is None and np.allclose(joint, batch.reshape(3, -1))
    single, _ = ctrl.predict(obs[0].reshape(-1))
    assert np.allclose(single, batch[0].reshape(-1))


def test_predict_works_with_the_registered_gym_env():
    env = gym.make("formation_env/Formation-v0", scenario="pair")
    ctrl = presets.vector_field(env)
    obs, _ = env.reset(seed=3)
    action, _ = ctrl.predict(obs)
    assert env.action_space.contains(action)
    env.step(action)


@pytest.mark.parametrize("name", NAMES)
def test_controllers_are_deterministic_and_finite_on_coincident_robots(name):
    vec = formation_env.vector_env(2, scenario="triangle")
    obs, _ = vec.reset(seed=1)
    layout = vec.task.layout
    crafted = obs.copy()
    # Robots 0 and 1 at the same front point; robot 2 a little off.
    rel = layout.get(crafted, "relative_positions")
    rel[0, 0, 0] = 0.0
    rel[0, 1, 1] = 0.0
    rel[1] = 0.0  # everyone on top of everyone
    crafted[..., layout.slices["relative_positions"]] = rel.reshape(2, 3, -1)
    ctrl = getattr(presets, name)(vec)
    a1 = ctrl.act_batch(crafted)
    a2 = getattr(presets, name)(vec).act_batch(crafted.copy())
    assert np.all(np.isfinite(a1))
    assert np.array_equal(a1, a2)
    assert np.all(np.abs(a1) <= 1.0 + 1e-6)


def _solve(name, scenario, seeds):
    env = formation_env.vector_env(len(seeds), scenario=scenario, autoreset=False)
    ctrl = getattr(presets, name)(env)
    obs, _ = env.reset(seed=list(seeds))
    episode = None
    for _ in range(env.max_cycles):
        obs, _, _, _, info = env.step(ctrl.act_batch(obs))
        if env.done.all():
            episode = info["formation_episode"]
            break
    return env, episode


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("scenario", ["pair", "triangle_loose"])
def test_each_controller_solves_its_easy_scenarios_in_bounded_steps(name, scenario):
    env, episode = _solve(name, scenario, range(6))
    assert episode is not None, "episodes did not end within max_cycles"
    assert episode["success"].all(), episode["final_error_m"]
    assert not episode["collision"].any()
    # Within 1500 steps (15 s) of the scenario's episode.
    assert np.nanmax(episode["time_to_formation_s"]) <= 17.0


def test_same_seed_same_trajectory_for_every_controller():
    for name in NAMES:
        runs = []
        for _ in range(2):
            env = formation_env.vector_env(
                2, scenario="triangle", autoreset=False, max_cycles=200
            )
            ctrl = getattr(presets, name)(env)
            obs, _ = env.reset(seed=11)
            ctrl.reset(seed=11)
            for _ in range(200):
                obs, *_ = env.step(ctrl.act_batch(obs))
            runs.append(env.state())
        assert np.array_equal(runs[0], runs[1]), name


def test_act_batch_rejects_wrong_shapes():
    env = formation_env.vector_env(1, scenario="pair")
    ctrl = presets.vector_field(env)
    with pytest.raises(ValueError, match="observations must have shape"):
        ctrl.act_batch(np.zeros((1, 3, env.task.obs_dim), np.float32))


def test_the_degree_normalised_preset_is_an_opt_in_row():
    from formation_env.bench.benchmark import default_controllers

    assert "vector_field_normalised" not in default_controllers()
    assert "vector_field" in default_controllers()
    env = formation_env.vector_env(1, scenario="crowd10")
    controller = formation_env.load_controller("vector_field_normalised", env)
    assert controller.params["degree_normalised"] is True
    plain = formation_env.load_controller("vector_field", env)
    assert plain.params["degree_normalised"] is False
    pair = formation_env.vector_env(1, scenario="pair")
    obs, _ = pair.reset(seed=0)
    np.testing.assert_array_equal(
        formation_env.load_controller("vector_field_normalised", pair).act_batch(obs),
        formation_env.load_controller("vector_field", pair).act_batch(obs),
    )  # degree 1: the same law

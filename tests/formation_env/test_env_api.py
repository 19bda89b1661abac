import warnings

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import formation_env
from formation_env import GYM_IDS, SCENARIOS

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*observation space.*infinity", "ignore:.*Box observation space.*"
)

CONFIGS = [
    dict(scenario="pair", max_cycles=60),
    dict(scenario="triangle", max_cycles=60),
    dict(scenario="paper_exp2", max_cycles=40),
    dict(n_agents=5, dynamics="point", max_cycles=40),
    dict(scenario="square", action_type="unicycle", max_cycles=40),
    dict(
        scenario="line",
        position_noise=0.002,
        heading_noise=0.01,
        actuation_noise=0.05,
        command_delay=3,
        max_cycles=40,
    ),
    dict(formation=[[0, 0], [0.3, 0], [0, 0.3]], d=0.2, graph="path", max_cycles=40),
    dict(scenario="crowd10", max_cycles=20, integrator="rk4"),
]


@pytest.mark.parametrize(
    "kwargs", CONFIGS, ids=lambda k: "-".join(f"{v}" for v in k.values())
)
def test_parallel_api(kwargs):
    env = formation_env.parallel_env(**kwargs)
    parallel_api_test(env, num_cycles=200)
    obs, _ = env.reset(seed=1)
    for agent in env.agents:
        assert obs[agent].shape == env.observation_space(agent).shape
        assert obs[agent].dtype == np.float32
    assert env.state().shape == env.state_space.shape


@pytest.mark.parametrize(
    "kwargs", CONFIGS[:4], ids=lambda k: "-".join(f"{v}" for v in k.values())
)
def test_parallel_seed(kwargs):
    parallel_seed_test(lambda: formation_env.parallel_env(**kwargs))


@pytest.mark.parametrize(
    "kwargs",
    CONFIGS[:3] + CONFIGS[5:6],
    ids=lambda k: "-".join(f"{v}" for v in k.values()),
)
def test_aec_api(kwargs):
    api_test(formation_env.env(**kwargs), num_cycles=60)


@pytest.mark.parametrize("env_id", sorted(GYM_IDS))
def test_gymnasium_and_sb3_checkers(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, max_cycles=50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_checker.check_env(env.unwrapped, warn=False)
    env.close()


def test_every_scenario_has_a_gym_id():
    assert set(GYM_IDS.values()) - {None} == set(SCENARIOS)
    for name in formation_env.scenarios.CANONICAL:
        assert formation_env.gym_id(name) in gym.registry


def test_gym_make_without_prior_import_in_a_fresh_interpreter():
    import subprocess
    import sys

    code = (
        "import gymnasium as gym;"
        "e = gym.make('formation_env:formation_env/Formation-v0', scenario='triangle');"
        "o, _ = e.reset(seed=0); print(o.shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    n = 3
    assert out.stdout.strip() == f"({n * formation_env.ObsLayout(n).size},)"


def test_gym_kwargs_override_and_spec_json_round_trip():
    env = gym.make("formation_env/Triangle-v0", dt=0.02, max_cycles=10)
    assert env.unwrapped.task.dt == 0.02
    spec = gym.spec("formation_env/Triangle-v0")
    again = gym.envs.registration.EnvSpec.from_json(env.spec.to_json())
    assert again.kwargs["dt"] == 0.02 and again.kwargs["scenario"] == "triangle"
    assert spec.entry_point == "formation_env.envs.single:FormationEnv"
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert truncated and not terminated
    assert info["formation_episode_done"] and info["formation_episode_length"] == 10


def test_wrong_gym_id_gets_a_helpful_error():
    with pytest.raises(gym.error.Error, match="Triangle"):
        gym.make("formation_env/Triangl-v0")


def test_gym_and_parallel_env_start_alike():
    g = gym.make("formation_env/Pair-v0")
    p = formation_env.parallel_env(scenario="pair")
    go, _ = g.reset(seed=42)
    po, _ = p.reset(seed=42)
    assert np.array_equal(go, np.concatenate([po[a] for a in p.possible_agents]))


def test_spaces_are_the_same_objects_every_call():
    env = formation_env.parallel_env(scenario="triangle")
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.action_space(agent) == gym.spaces.Box(-1, 1, (2,), np.float32)


def test_max_cycles_truncates_everyone_and_empties_agents():
    env = formation_env.parallel_env(scenario="pair", max_cycles=7)
    env.reset(seed=0)
    for _ in range(7):
        _, _, term, trunc, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert all(trunc.values()) and not any(term.values())
    assert env.agents == []
    assert infos["robot_0"]["formation_episode_length"] == 7


@pytest.mark.parametrize("n", [2, 3, 7, 30])
def test_observation_size_formula(n):
    # README and the env docstring state obs_dim = 7 n - 2.
    assert formation_env.ObsLayout(n).size == 7 * n - 2

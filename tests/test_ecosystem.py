"""The shells with the ecosystem's own clients: wrappers, SB3, TorchRL."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import formation_env

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*observation space.*infinity", "ignore:.*Box observation space.*"
)


def _is_number(value):
    return isinstance(value, (bool, int, float)) and not isinstance(value, complex)


def _assert_flat_numeric(info, keys):
    assert set(info) == keys
    for key, value in info.items():
        assert _is_number(value), (key, value)


def test_parallel_infos_are_flat_numeric_with_one_key_set_from_reset_on():
    env = formation_env.parallel_env(scenario="pair", max_cycles=6)
    _, infos = env.reset(seed=0)
    keys = set(infos["robot_0"])
    assert "episode" not in keys and "formation_episode_done" in keys
    for _ in range(2):  # two episodes, so the key set survives an episode end
        env.reset()
        while env.agents:
            *_, infos = env.step({a: [0.0, 0.0] for a in env.agents})
            for agent in env.possible_agents:
                _assert_flat_numeric(infos[agent], keys)
        assert infos["robot_0"]["formation_episode_done"] is True
        ep = formation_env.episode_from_info(infos["robot_0"])
        assert ep["length"] == 6 and ep["time_to_formation_s"] == math.inf


def test_gym_and_aec_infos_are_flat_numeric_with_one_key_set():
    env = gym.make("formation_env/Pair-v0", max_cycles=4)
    _, info = env.reset(seed=0)
    keys = set(info)
    done = False
    while not done:
        *_, term, trunc, info = env.step(env.action_space.sample())
        _assert_flat_numeric(info, keys)
        done = term or trunc
    assert info["formation_episode_done"] and info["formation_episode_length"] == 4

    aec = formation_env.env(scenario="pair", max_cycles=3)
    aec.reset(seed=0)
    for _agent in aec.agent_iter():
        *_, term, trunc, info = aec.last()
        _assert_flat_numeric(
            info, keys | {"agent_error", "agent_min_distance", "agent_collision"}
        )
        aec.step(None if term or trunc else np.zeros(2, np.float32))


def test_record_episode_statistics_leaves_the_formation_metrics():
    env = gym.wrappers.RecordEpisodeStatistics(
        gym.make("formation_env/Pair-v0", max_cycles=20)
    )
    env.reset(seed=0)
    ends = 0
    for _ in range(45):
        *_, term, trunc, info = env.step(env.action_space.sample())
        if term or trunc:
            ends += 1
            assert info["episode"]["l"] == 20
            assert info["formation_episode_length"] == 20
            env.reset()
    assert ends == 2


def test_sb3_ppo_learns_without_monitor_and_monitor_keeps_the_metrics():
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.monitor import Monitor

    env = gym.make("formation_env/Pair-v0", max_cycles=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0)
        model.learn(total_timesteps=192)  # six episode ends pass through the logger
    assert model.num_timesteps >= 192

    monitored = Monitor(
        gym.make("formation_env/Pair-v0", max_cycles=5),
        info_keywords=("formation_episode_success", "formation_episode_length"),
    )
    monitored.reset(seed=0)
    for _ in range(5):
        *_, info = monitored.step(monitored.action_space.sample())
    assert info["episode"]["l"] == 5 and info["formation_episode_length"] == 5


def test_torchrl_pettingzoo_wrapper_rolls_across_episode_ends():
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(formation_env.parallel_env(scenario="pair", max_cycles=10))
    env.rollout(30)  # the call: stops at the first episode end
    td = env.rollout(30, break_when_any_done=False)
    info = td["next", "robot", "info"]
    assert td.batch_size[0] == 30
    assert int(info["formation_episode_done"].sum()) == 3 * 2  # 3 ends, 2 robots
    lengths = info["formation_episode_length"][info["formation_episode_done"].bool()]
    assert lengths.tolist() == [10.0] * 6


def test_torchrl_gym_env_makes_a_registered_id():
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv("formation_env/Pair-v0", max_cycles=10)  # passes frameskip first
    check_env_specs(env)
    td = env.rollout(25, break_when_any_done=False)
    assert int(td["next", "done"].sum()) == 2


def test_unknown_kwarg_is_a_type_error_in_pythons_wording():
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        gym.make("formation_env/Pair-v0", frameskip=1)
    with pytest.raises(TypeError, match="did you mean 'dynamics'"):
        formation_env.parallel_env(dynamic="point")

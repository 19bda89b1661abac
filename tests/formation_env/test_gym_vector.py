"""gym.make_vec(..., vectorization_mode="vector_entry_point") and the vector wrappers."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, VectorEnv

import formation_env
from formation_env import GYM_IDS
from formation_env.envs.gym_vector import FormationGymVectorEnv

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*observation space.*infinity", "ignore:.*Box observation space.*"
)


def _make(mode="vector_entry_point", num_envs=3, **kwargs):
    kwargs.setdefault("max_cycles", 5)
    return gym.make_vec(
        "formation_env/Pair-v0",
        num_envs=num_envs,
        vectorization_mode=mode,
        **kwargs,
    )


@pytest.mark.parametrize("env_id", sorted(GYM_IDS))
def test_every_id_makes_a_vector_env_over_the_core(env_id):
    kwargs = {"scenario": "triangle"} if GYM_IDS[env_id] is None else {}
    envs = gym.make_vec(
        env_id, num_envs=2, vectorization_mode="vector_entry_point", **kwargs
    )
    single = gym.make(env_id, **kwargs)
    assert isinstance(envs, VectorEnv) and isinstance(envs, FormationGymVectorEnv)
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    obs, infos = envs.reset(seed=0)
    assert obs.shape == (2,) + single.observation_space.shape
    assert envs.observation_space.contains(obs)
    obs, rew, term, trunc, infos = envs.step(envs.action_space.sample())
    assert rew.shape == term.shape == trunc.shape == (2,)
    envs.close()


@pytest.mark.parametrize("autoreset", ["NextStep", "SameStep"])
def test_same_trajectories_and_infos_as_the_sync_vector_env(autoreset):
    mode = AutoresetMode(autoreset)
    ours = _make(autoreset_mode=mode)
    sync = _make("sync", vector_kwargs={"autoreset_mode": mode})
    assert ours.metadata["autoreset_mode"] is mode
    a_obs, a_info = ours.reset(seed=7)
    b_obs, b_info = sync.reset(seed=7)
    assert np.array_equal(a_obs, b_obs) and data_equivalence(a_info, b_info, exact=True)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(13):  # two episode ends of 5 steps, plus the steps after them
        actions = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        a, b = ours.step(actions), sync.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y) and x.dtype == y.dtype
        assert a[4].keys() == b[4].keys()
        assert data_equivalence(a[4], b[4], exact=True)
        ends += int(a[2].any() or a[3].any())
    assert ends == 2


def test_vector_wrappers_run_on_it():
    wrappers = gym.wrappers.vector
    envs = wrappers.RecordEpisodeStatistics(_make(num_envs=4))
    envs = wrappers.NormalizeObservation(envs)
    envs = wrappers.NormalizeReward(envs)
    envs = wrappers.ClipAction(envs)
    envs = wrappers.DictInfoToList(envs)
    envs.reset(seed=0)
    finished = []
    for _ in range(12):
        *_, infos = envs.step(envs.action_space.sample() * 2.0)
        finished += [info for info in infos if "episode" in info]
    assert len(finished) == 2 * 4
    assert all(info["episode"]["l"] == 5 for info in finished)
    assert all(info["formation_episode_length"] == 5 for info in finished)

    same = wrappers.RecordEpisodeStatistics(_make(autoreset_mode="SameStep"))
    same.reset(seed=0)
    for _ in range(5):
        *_, infos = same.step(same.action_space.sample())
    assert infos["_episode"].all() and (infos["episode"]["l"] == 5).all()
    assert (infos["final_info"]["formation_episode_length"] == 5).all()


def test_disabled_autoreset_waits_for_a_masked_reset():
    envs = _make(num_envs=2, autoreset_mode="Disabled")
    envs.reset(seed=3)
    for _ in range(5):
        obs, _, _, trunc, infos = envs.step(envs.action_space.sample())
    assert trunc.all() and infos["formation_episode_done"].all()
    mask = np.array([True, False])
    fresh, infos = envs.reset(options={"reset_mask": mask})
    assert envs.core.t.tolist() == [0, 5]
    assert np.array_equal(fresh[1], obs[1]) and infos["time_s"].tolist() == [0.0, 0.05]
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.array([True])})
    with pytest.raises(ValueError, match="bool array"):
        envs.reset(options={"reset_mask": np.array([1, 0])})


def test_bad_autoreset_mode_and_action_shape_are_refused():
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        _make(autoreset_mode="sometimes")
    envs = _make(num_envs=2)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        envs.step(np.zeros((2, 2, 2)))


def test_render_draws_every_environment_or_one():
    pytest.importorskip("pygame")
    envs = _make(num_envs=2, render_mode="rgb_array")
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and frames[0].dtype == np.uint8 and frames[0].ndim == 3
    assert not np.array_equal(frames[0], frames[1])  # two different starts
    assert np.array_equal(envs.core.render(env_index=1), frames[1])
    envs.close()


def test_vector_env_renders_a_chosen_environment():
    pytest.importorskip("pygame")
    venv = formation_env.vector_env(3, scenario="pair")
    assert "rgb_array" in venv.metadata["render_modes"]
    venv.reset(seed=0)
    frame = venv.render(env_index=2)
    assert frame.shape[2] == 3 and frame.dtype == np.uint8
    assert np.array_equal(venv.render(), venv.render(env_index=0))
    with pytest.raises(IndexError, match=r"env_index must be in \[0, 2\]"):
        venv.render(env_index=3)
    venv.close()
    venv.close()

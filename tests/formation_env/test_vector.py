import numpy as np
import pytest

import formation_env
from formation_env import SCENARIOS

KWARGS = [
    dict(scenario="triangle"),
    dict(scenario="pair", position_noise=0.01, actuation_noise=0.1, command_delay=2),
    dict(n_agents=5, dynamics="point"),
    dict(scenario="square", action_type="unicycle", max_cycles=100),
    dict(
        scenario="swap",
        integrator="euler",
        max_cycles=120,
        terminate_on_collision=False,
    ),
]


def _parallel_rollout(kwargs, seed, actions):
    env = formation_env.parallel_env(**kwargs)
    obs, _ = env.reset(seed=seed)
    out = []
    for a in actions:
        if not env.agents:
            obs, _ = env.reset()
        obs, rew, term, trunc, infos = env.step(
            {agent: a[i] for i, agent in enumerate(env.possible_agents)}
        )
        done = any(term.values()) or any(trunc.values())
        out.append(
            (
                np.stack(list(obs.values())),
                np.array(list(rew.values())),
                done,
                env.state(),
            )
        )
    return out


@pytest.mark.parametrize("kwargs", KWARGS, ids=lambda k: "-".join(map(str, k.values())))
def test_batch_env_b_equals_parallel_env_seeded_s_plus_b(kwargs):
    num_envs, seed, steps = 3, 11, 250
    venv = formation_env.vector_env(num_envs, **kwargs)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.3, 1.3, (steps, num_envs, venv.n_agents, 2))
    venv.reset(seed=seed)
    batch = []
    for a in actions:
        obs, rew, term, trunc, infos = venv.step(a)
        final = infos.get("final_obs", obs)
        batch.append(
            (obs.copy(), final.copy(), rew.copy(), (term | trunc)[:, 0].copy())
        )
    for b in range(num_envs):
        single = _parallel_rollout(kwargs, seed + b, actions[:, b])
        for k, (obs, rew, done, _) in enumerate(single):
            v_obs, v_final, v_rew, v_done = batch[k]
            assert done == v_done[b]
            # On a finished step the parallel env returns the last observation, which
            # the autoresetting batch keeps in final_obs.
            assert np.array_equal(obs, (v_final if done else v_obs)[b]), (b, k)
            assert np.array_equal(rew, v_rew[b]), (b, k)


def test_autoreset_starts_the_next_episode_in_the_same_step():
    venv = formation_env.vector_env(2, scenario="pair", max_cycles=5)
    obs, _ = venv.reset(seed=0)
    for _ in range(4):
        obs, *_ = venv.step(np.zeros((2, 2, 2)))
    obs, rew, term, trunc, infos = venv.step(np.zeros((2, 2, 2)))
    assert trunc.all() and infos["_final"].all() and infos["_formation_episode"].all()
    assert not np.array_equal(obs, infos["final_obs"])
    assert (venv.t == 0).all()
    assert infos["formation_episode"]["length"].tolist() == [5, 5]
    # The next episode continues each environment's own generator.
    fresh = formation_env.parallel_env(scenario="pair", max_cycles=5)
    fresh.reset(seed=1)
    for _ in range(5):
        fresh.step({a: np.zeros(2) for a in fresh.agents})
    second, _ = fresh.reset()
    assert np.array_equal(np.stack(list(second.values())), obs[1])


def test_without_autoreset_finished_envs_freeze():
    venv = formation_env.vector_env(2, autoreset=False, scenario="pair", max_cycles=3)
    venv.reset(seed=0)
    venv.max_cycles = 3
    for _ in range(3):
        venv.step(np.zeros((2, 2, 2)))
    assert venv.done.all()
    frozen = venv.state()
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 2, 2)))
    assert np.array_equal(frozen, venv.state())


def test_mixed_finished_and_running_envs():
    venv = formation_env.vector_env(3, autoreset=False, scenario="pair", max_cycles=50)
    venv.reset(seed=0)
    venv.done[1] = True  # as if env 1 had finished early
    before = venv.state()[1]
    obs, rew, *_ = venv.step(np.ones((3, 2, 2)))
    assert np.array_equal(venv.state()[1], before)
    assert (rew[1] == 0).all() and (venv.t == [1, 0, 1]).all()


def test_shapes_and_info_arrays():
    venv = formation_env.vector_env(4, scenario="hexagon")
    obs, infos = venv.reset(seed=3)
    assert obs.shape == (4, 6, venv.obs_dim) and obs.dtype == np.float32
    assert venv.single_observation_space.shape == (venv.obs_dim,)
    obs, rew, term, trunc, infos = venv.step(venv.action_space.sample())
    assert rew.shape == term.shape == trunc.shape == (4, 6)
    for key in (
        "formation_error",
        "min_distance",
        "min_distance_ratio",
        "collision",
        "violation",
    ):
        assert infos[key].shape == (4,)
    assert infos["agent_error"].shape == (4, 6)


def test_per_env_seed_list():
    venv = formation_env.vector_env(2, scenario="triangle")
    a, _ = venv.reset(seed=[7, 3])
    b, _ = formation_env.vector_env(1, scenario="triangle").reset(seed=3)
    assert np.array_equal(a[1], b[0])


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_resets_and_steps_in_a_batch(name):
    venv = formation_env.vector_env(2, scenario=name)
    obs, infos = venv.reset(seed=0)
    assert np.isfinite(obs).all()
    assert not infos["collision"].any()
    venv.step(np.zeros((2, venv.n_agents, 2)))


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(scenario="crowd10"),
        dict(scenario="crowd10", position_noise=0.01, actuation_noise=0.05),
    ],
)
def test_threads_over_environments_give_the_same_bits(kwargs):
    # Several numba threads share the environments out; every environment runs the
    # same compiled code, so the result is the same to the bit as one thread.
    num_envs, steps = 40, 30
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, (steps, num_envs, 10, 2))

    def rollout(threads):
        venv = formation_env.vector_env(
            num_envs, max_cycles=12, num_threads=threads, **kwargs
        )
        out = [venv.reset(seed=5)[0].copy()]
        for a in actions:
            obs, rew, term, trunc, infos = venv.step(a)
            out += [obs.copy(), rew.copy(), infos["min_distance"].copy()]
        return out

    for a, b in zip(rollout(1), rollout(2), strict=True):
        assert np.array_equal(a, b)


def test_float32_actions_step_as_their_float64_values_and_stay_untouched():
    """float32 actions go through one reused buffer: same bits, caller's array kept."""
    envs = [formation_env.vector_env(3, n_agents=4) for _ in range(2)]
    for env in envs:
        env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(30):
        actions = rng.uniform(-1.2, 1.2, (3, 4, 2)).astype(np.float32)
        kept = actions.copy()
        a = envs[0].step(actions)
        b = envs[1].step(actions.astype(np.float64))
        assert np.array_equal(actions, kept)
        for x, y in zip(a[:4], b[:4], strict=True):
            assert np.array_equal(x, y)
    bad = np.zeros((3, 4, 2), np.float32)
    bad[2, 1, 0] = np.nan
    before = envs[0].poses.copy()
    with pytest.raises(ValueError, match="robot_1 \\(environment 2\\)"):
        envs[0].step(bad)
    assert np.array_equal(before, envs[0].poses)

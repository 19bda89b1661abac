import numpy as np
import pytest

import formation_env


def _rollout(seed, steps=300, **kwargs):
    env = formation_env.parallel_env(**kwargs)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
        actions = {a: rng.uniform(-1, 1, 2) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        trace.append(np.concatenate([env.state(), *obs.values(), list(rew.values())]))
    return np.array(trace)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(scenario="triangle"),
        dict(
            scenario="crowd10",
            position_noise=0.01,
            actuation_noise=0.05,
            command_delay=1,
        ),
    ],
)
def test_same_seed_same_multistep_trajectory(kwargs):
    a = _rollout(3, **kwargs)
    b = _rollout(3, **kwargs)
    c = _rollout(4, **kwargs)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_reset_without_seed_continues_the_generator():
    env = formation_env.parallel_env(scenario="pair")
    first, _ = env.reset(seed=0)
    second, _ = env.reset()
    again, _ = formation_env.parallel_env(scenario="pair").reset(seed=0)
    assert np.array_equal(first["robot_0"], again["robot_0"])
    assert not np.array_equal(first["robot_0"], second["robot_0"])


def test_fixed_paper_start_is_the_papers():
    env = formation_env.parallel_env(scenario="paper_exp1")
    env.reset(seed=123)
    assert np.allclose(
        env.state().reshape(2, 3),
        [[0.1625, 0.1252, 0.7797], [-0.1706, -0.1948, -2.4772]],
    )

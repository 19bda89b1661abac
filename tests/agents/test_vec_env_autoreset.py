"""The training VecEnv's autoreset is Gymnasium's same-step one, as SB3 reads it."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import formation_env  # noqa: E402
from agents.vec_env import FormationVecEnv  # noqa: E402


def test_an_ending_step_returns_the_next_episode_and_keeps_the_last_observation():
    venv = FormationVecEnv(2, scenario="triangle", max_cycles=4)
    frozen = formation_env.vector_env(
        2, autoreset="Disabled", scenario="triangle", max_cycles=4
    )
    venv.seed(3)
    obs = venv.reset()
    np.testing.assert_array_equal(obs, frozen.reset(seed=3)[0].reshape(6, -1))
    actions = np.full((6, 2), 0.2)
    for step in range(4):
        venv.step_async(actions)
        obs, _, dones, infos = venv.step_wait()
        last = frozen.step(actions.reshape(2, 3, 2))[0].reshape(6, -1)
        assert dones.all() == (step == 3) and dones.any() == (step == 3)
    for slot, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        np.testing.assert_array_equal(info["terminal_observation"], last[slot])
    # The returned observation is already the next episode's first one.
    assert not np.array_equal(obs, last)
    venv.step_async(actions)
    assert not venv.step_wait()[2].any()

"""Each shell's autoreset against Gymnasium's definition (its own vector envs as the oracle).

Gymnasium's modes (``gymnasium.vector.AutoresetMode``): with ``NextStep`` the step
after an episode ended resets that environment, ignores its action and returns the
reset observation with reward 0 and both flags false; with ``SameStep`` the ending
step returns the reset observation and info, the terminal ones under ``final_obs`` and
``final_info``; with ``Disabled`` nothing resets until ``reset(options={"reset_mask":
...})``. The environments here end at different steps (a masked reset shifts one
clock), so a finished environment and a running one meet in the same step.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import formation_env
from formation_env.autoreset import Autoreset, autoreset_mode, check_reset_mask

pytestmark = pytest.mark.filterwarnings(
    "ignore:.*observation space.*infinity", "ignore:.*Box observation space.*"
)

ID = "formation_env/Pair-v0"


def _pair(mode, kind):
    kwargs = {"max_cycles": 4}
    if kind == "sync":
        return gym.make_vec(ID, 3, vectorization_mode="sync",
                            vector_kwargs={"autoreset_mode": mode}, **kwargs)  # fmt: skip
    return gym.make_vec(ID, 3, vectorization_mode="vector_entry_point",
                        autoreset_mode=mode, **kwargs)  # fmt: skip


def _same(a, b):
    for x, y in zip(a[:4], b[:4], strict=True):
        assert np.array_equal(x, y) and x.dtype == y.dtype
    assert a[4].keys() == b[4].keys()
    assert data_equivalence(a[4], b[4], exact=True)


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_gym_vector_autoreset_is_gymnasiums_with_unequal_episode_ends(mode):
    ours, sync = _pair(mode, "ours"), _pair(mode, "sync")
    a, b = ours.reset(seed=11), sync.reset(seed=11)
    assert np.array_equal(a[0], b[0]) and data_equivalence(a[1], b[1], exact=True)
    rng = np.random.default_rng(1)
    ends = np.zeros(3, dtype=int)
    for k in range(14):
        mask = np.array([False, k == 2, False])  # environment 1 starts over early
        if mode is AutoresetMode.DISABLED:
            mask |= ours.core.done  # Disabled: the finished ones wait for this
        if mask.any():
            a = ours.reset(options={"reset_mask": mask.copy()})
            b = sync.reset(options={"reset_mask": mask.copy()})
            assert np.array_equal(a[0], b[0])
            # Gymnasium reports a masked reset's infos for the masked environments
            # only; ours has every key for every environment (the instant's values).
            for key, value in b[1].items():
                if not key.startswith("_"):
                    assert np.array_equal(a[1][key][mask], value[mask]), key
        actions = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        a, b = ours.step(actions), sync.step(actions)
        _same(a, b)
        ends += a[2] | a[3]
    assert (ends >= 2).all()


def test_next_step_resets_on_the_step_after_the_end():
    envs = _pair(AutoresetMode.NEXT_STEP, "ours")
    envs.reset(seed=0)
    for _ in range(4):
        obs, rew, term, trunc, _ = envs.step(envs.action_space.sample())
    assert trunc.all()
    obs, rew, term, trunc, infos = envs.step(envs.action_space.sample())
    assert (rew == 0.0).all() and not term.any() and not trunc.any()
    assert (infos["time_s"] == 0.0).all()


def test_same_step_final_obs_holds_the_finished_rows_and_is_never_reused_while_held():
    # Episodes of different lengths end at different steps (some collide).
    env = formation_env.vector_env(16, n_agents=3, max_cycles=7)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    kept = []
    for _ in range(40):
        obs, *_, infos = env.step(rng.uniform(-1, 1, (16, 3, 2)))
        if "final_obs" not in infos:
            continue
        final, done = infos["final_obs"], infos["_final"]
        assert final.shape == obs.shape and final is infos["final_info"]["final_obs"]
        assert (final[~done] == 0.0).all() and (final[done] != 0.0).any()
        if len(kept) < 3:  # held by the caller: a later step must not touch it
            kept.append((final, final.copy()))
        del final, infos
    assert len(kept) == 3
    for held, snapshot in kept:
        np.testing.assert_array_equal(held, snapshot)


def test_vector_env_same_step_keeps_the_terminal_observation_in_final_obs():
    env = formation_env.vector_env(3, scenario="pair", max_cycles=4)
    env.reset(seed=5)
    oracle = [formation_env.parallel_env(scenario="pair", max_cycles=4) for _ in range(3)]
    for b, single in enumerate(oracle):
        single.reset(seed=5 + b)
    env.step(np.zeros((3, 2, 2)))
    for single in oracle:
        single.step(dict.fromkeys(single.possible_agents, np.zeros(2)))
    env.reset(options={"reset_mask": np.array([False, True, False])})
    oracle[1].reset()  # the masked reset continues environment 1's generator
    rng = np.random.default_rng(2)
    for _ in range(9):
        actions = rng.uniform(-1, 1, (3, 2, 2))
        obs, rew, term, trunc, infos = env.step(actions)
        for b, single in enumerate(oracle):
            o, r, te, tr, _ = single.step(dict(zip(single.possible_agents, actions[b], strict=True)))
            last = np.stack(list(o.values()))
            done = te["robot_0"] or tr["robot_0"]
            assert done == bool(infos.get("_final", np.zeros(3, bool))[b])
            if done:
                assert np.array_equal(infos["final_obs"][b], last)
                fresh, _ = single.reset()
                assert np.array_equal(obs[b], np.stack(list(fresh.values())))
            else:
                assert np.array_equal(obs[b], last)
            assert np.array_equal(rew[b], list(r.values()))


def test_the_policy_object_and_the_one_mask_check():
    assert autoreset_mode(True) is AutoresetMode.SAME_STEP
    assert autoreset_mode(False) is AutoresetMode.DISABLED
    assert autoreset_mode("NextStep") is AutoresetMode.NEXT_STEP
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        autoreset_mode("sometimes")
    policy = Autoreset(AutoresetMode.NEXT_STEP, 3)
    assert policy.before_step() is None
    assert policy.after_step(np.array([True, False, False]), True) is None
    assert policy.before_step().tolist() == [True, False, False]
    policy.cleared(np.array([True, True, True]))
    assert policy.before_step() is None
    same = Autoreset(AutoresetMode.SAME_STEP, 3)
    assert same.after_step(np.array([False, True, False]), True).tolist() == [
        False, True, False
    ]
    assert same.after_step(np.zeros(3, bool), False) is None
    with pytest.raises(ValueError, match="bool array of shape"):
        check_reset_mask(np.array([1, 0, 0]), 3, first=False)
    with pytest.raises(ValueError, match="selects no environment"):
        check_reset_mask(np.zeros(3, bool), 3, first=False)
    with pytest.raises(RuntimeError, match="first reset"):
        check_reset_mask(np.array([True, False, False]), 3, first=True)

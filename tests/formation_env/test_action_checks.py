"""Actions are checked once on the parallel and AEC paths, and the check holds.

The AEC env checks each robot's action as it arrives and buffers the checked copy; the
parallel step then hands the joint action to the core without a second check. So what
the AEC env buffered is what the physics gets, even if the caller changes its array
later, and a bad action is refused at once, naming the robot, changing nothing.
"""

import numpy as np
import pytest

import formation_env


def _aec_run(actions, spoil=False):
    env = formation_env.env(scenario="triangle", max_cycles=4)
    env.reset(seed=3)
    for k, _agent in enumerate(env.agent_iter()):
        *_, term, trunc, _ = env.last()
        if term or trunc:
            env.step(None)
            continue
        action = actions[k % len(actions)].copy()
        env.step(action)
        if spoil:
            action[:] = np.nan  # the caller reuses its array after acting
    return env.unwrapped.core.state()


def test_the_aec_env_buffers_the_checked_copy():
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, 2) for _ in range(3)]
    assert np.array_equal(_aec_run(actions), _aec_run(actions, spoil=True))


def test_the_aec_and_parallel_paths_reach_the_same_state():
    rng = np.random.default_rng(1)
    actions = [rng.uniform(-1, 1, 2) for _ in range(3)]
    par = formation_env.parallel_env(scenario="triangle", max_cycles=4)
    par.reset(seed=3)
    while par.agents:
        par.step(dict(zip(par.agents, actions, strict=True)))
    assert np.array_equal(_aec_run(actions), par.core.state())


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), [True, 0.5], np.zeros(3)])
def test_a_bad_action_is_refused_on_each_path_and_changes_nothing(bad):
    par = formation_env.parallel_env(scenario="triangle")
    par.reset(seed=0)
    before = par.core.state()
    actions = {a: np.zeros(2) for a in par.agents}
    actions["robot_1"] = bad
    with pytest.raises(ValueError, match="robot_1"):
        par.step(actions)
    assert np.array_equal(par.core.state(), before) and par.core.t[0] == 0
    aec = formation_env.env(scenario="triangle")
    aec.reset(seed=0)
    aec.step(np.zeros(2))
    with pytest.raises(ValueError, match="robot_1"):
        aec.step(bad)
    aec.step(np.zeros(2))  # the same robot acts again
    assert aec.agent_selection == "robot_2"


@pytest.mark.parametrize(
    "bad", [[np.inf, 0.0], [0.0, -np.inf], [np.inf, -np.inf], [np.nan, np.inf]]
)
def test_the_parallel_steps_quick_check_sends_every_non_finite_action_to_the_full_one(
    bad,
):
    """The one-sum check: a non-finite sum goes to the check that names the robot."""
    par = formation_env.parallel_env(scenario="triangle")
    par.reset(seed=0)
    actions = {a: np.zeros(2) for a in par.agents}
    actions["robot_2"] = np.array(bad)
    with pytest.raises(ValueError, match="robot_2"):
        par.step(actions)
    assert par.core.t[0] == 0


def test_finite_actions_whose_sum_overflows_are_taken_as_clipped_ones():
    huge = {"robot_0": np.array([1e308, 1e308])}
    par, clipped = (formation_env.parallel_env(scenario="triangle") for _ in range(2))
    for env, first in ((par, huge["robot_0"]), (clipped, np.ones(2))):
        env.reset(seed=0)
        env.step({a: first if a == "robot_0" else np.zeros(2) for a in env.agents})
    assert np.array_equal(par.core.state(), clipped.core.state())

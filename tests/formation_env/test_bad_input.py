import copy

import numpy as np
import pytest

import formation_env


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_agents=1), r"n_agents must be an integer in \[2, 1000\]"),
        (dict(n_agents=2.5), "n_agents"),
        (dict(dt=0), "dt must be positive"),
        (dict(dt=-0.1), "dt must be positive"),
        (dict(d=0), "d must be positive"),
        (dict(d=float("nan")), "d must be positive"),
        (dict(scenario="triangel"), "Did you mean 'triangle'"),
        (dict(dynamics="bicycle"), "dynamics must be one of"),
        (dict(action_type="torque"), "action_type must be one of"),
        (dict(render_mode="window"), "render_mode must be one of"),
        (dict(max_cycles=0), "max_cycles"),
        (dict(command_delay=-1), "command_delay"),
        (dict(position_noise=-0.1), "position_noise"),
        (dict(scenario="triangle", n_agents=4), "has 3 robots"),
        (dict(scenario="triangle", formation="line"), "not both"),
        (dict(formation=[[0, 0], [0.1, 0]], d=0.2), "closer than the minimum"),
        (dict(formation="star"), "formation must be one of"),
        (dict(dynamics="point", action_type="unicycle"), "point robots"),
        (dict(body_radius=0.2), "do not fit"),
        (dict(terminate_on_collision="yes"), "true or false"),
        (dict(dt="0.01"), "dt must be a real number.*not a string"),
        (dict(dt=True), "dt must be a real number.*bool"),
        (dict(u_max="0.1"), "u_max must be a real number"),
        (dict(dt=1 + 0j), "dt must be a real number"),
        (dict(d=1e300), "d must be positive and finite, at most 1000 m"),
        (dict(spacing=1e300), "spacing must be positive"),
        (dict(formation=[[0, 0], [1e300, 0]]), "within \\+-1000 m"),
        (dict(formation=[[0, 0], ["1", 0]]), "must be a real number"),
        (dict(formation=[[0, 0], [0.3]]), "must be an \\[x, y\\] pair"),
        (dict(n_agents=10_000), r"n_agents must be an integer in \[2, 1000\]"),
        (dict(n_agents=True), "n_agents"),
        (dict(formation=[[0.3 * i, 0] for i in range(1001)]), "MAX_AGENTS"),
        (dict(max_cycles=10**12), r"max_cycles must be an integer in \[1, 1000000\]"),
        (dict(command_delay=10**9), "command_delay must be an integer in"),
        (dict(reward_collision=1e300), "reward_collision must be >= 0 and finite"),
        (dict(scenario="paper_exp1", spacing=0.3), "fixed offsets.*drop spacing"),
        (dict(scenario="paper_exp2", graph="ring"), "fixed offsets.*drop graph"),
        (dict(scenario="crowd30", spawn_radius=0.3), "cannot place 30 robots"),
        (dict(spawn_radius=float("inf")), "spawn_radius must be positive"),
        (dict(scenario=["triangle"]), "unknown scenario"),
        (dict(graph=True), "graph must be one of"),
    ],
)
def test_invalid_kwargs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        formation_env.parallel_env(**kwargs)
    with pytest.raises(ValueError, match=match):
        formation_env.vector_env(2, **kwargs)


def test_unknown_kwarg_is_a_type_error_with_a_hint():
    # TypeError is Python's convention for an unexpected keyword (TorchRL relies on it).
    for make in (
        formation_env.parallel_env,
        lambda **kw: formation_env.vector_env(2, **kw),
    ):
        with pytest.raises(TypeError, match="did you mean 'dynamics'"):
            make(dynamic="point")
    # ... and still a ValueError for callers that caught that before.
    with pytest.raises(ValueError):
        formation_env.parallel_env(dynamic="point")


def test_numbers_are_stored_as_python_numbers():
    cfg = formation_env.make_config(dt=np.float32(0.02), d=1, max_cycles=np.int64(50))
    assert type(cfg.dt) is float and type(cfg.d) is float and cfg.max_cycles == 50
    assert type(cfg.max_cycles) is int


def test_spawn_radius_kwarg_is_used():
    # Before, only the reset option changed the start disc; the kwarg was ignored.
    for base in (dict(scenario="triangle"), dict(n_agents=3)):
        wide = formation_env.parallel_env(spawn_radius=3.0, **base)
        narrow = formation_env.parallel_env(spawn_radius=0.3, **base)
        spread = []
        for env in (wide, narrow):
            env.reset(seed=1)
            spread.append(np.abs(env.state().reshape(3, 3)[:, :2]).max())
        assert spread[0] > 0.6 > spread[1]
        # The reset option still wins for one reset.
        option = formation_env.parallel_env(spawn_radius=3.0, **base)
        option.reset(seed=1, options={"spawn_radius": 0.3})
        narrow.reset(seed=1)
        assert np.array_equal(option.state(), narrow.state())


def test_spawn_radius_default_is_unchanged():
    a = formation_env.parallel_env(scenario="triangle")
    b = formation_env.parallel_env(scenario="triangle", spawn_radius=0.5)
    a.reset(seed=3)
    b.reset(seed=3)
    assert np.array_equal(a.state(), b.state())


def _snapshot(env):
    core = env.core
    return (
        core.poses.copy(),
        core.t.copy(),
        core.observations,
        copy.deepcopy(core.rngs[0].bit_generator.state),
        list(env.agents),
    )


def _same(a, b):
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(a[2], b[2]) and a[3] == b[3] and a[4] == b[4]


@pytest.mark.parametrize(
    "actions, error, match",
    [
        ([0.0, 0.0], TypeError, "must be a dict"),
        ({"robot_0": [0, 0]}, KeyError, "missing"),
        (
            {"robot_0": [0, 0], "robot_1": [0, 0], "robot_9": [0, 0]},
            KeyError,
            "unknown",
        ),
        (
            {"robot_0": [0, 0], "robot_1": [0, 0, 0]},
            ValueError,
            "robot_1 must have shape",
        ),
        ({"robot_0": [0, 0], "robot_1": [np.nan, 0]}, ValueError, "robot_1"),
        ({"robot_0": [np.inf, 0], "robot_1": [0, 0]}, ValueError, "robot_0"),
    ],
)
def test_rejected_step_changes_nothing(actions, error, match):
    env = formation_env.parallel_env(
        scenario="pair", actuation_noise=0.1, position_noise=0.01
    )
    env.reset(seed=0)
    env.step({a: np.array([0.3, -0.2]) for a in env.agents})
    before = _snapshot(env)
    with pytest.raises(error, match=match):
        env.step(actions)
    _same(before, _snapshot(env))
    # ... and the env carries on exactly as one that never saw the bad step.
    clean = formation_env.parallel_env(
        scenario="pair", actuation_noise=0.1, position_noise=0.01
    )
    clean.reset(seed=0)
    clean.step({a: np.array([0.3, -0.2]) for a in clean.agents})
    o1 = env.step({a: np.ones(2) for a in env.agents})[0]
    o2 = clean.step({a: np.ones(2) for a in clean.agents})[0]
    assert all(np.array_equal(o1[a], o2[a]) for a in o1)


def test_vector_env_rejects_bad_actions_without_change():
    venv = formation_env.vector_env(3, scenario="triangle")
    venv.reset(seed=0)
    poses = venv.state()
    with pytest.raises(ValueError, match=r"shape \(3, 3, 2\)"):
        venv.step(np.zeros((3, 2)))
    bad = np.zeros((3, 3, 2))
    bad[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match="robot_1 \\(environment 2\\)"):
        venv.step(bad)
    assert np.array_equal(poses, venv.state()) and (venv.t == 0).all()


def test_out_of_range_actions_are_clipped():
    a = formation_env.parallel_env(scenario="pair")
    b = formation_env.parallel_env(scenario="pair")
    a.reset(seed=0)
    b.reset(seed=0)
    oa = a.step({"robot_0": [5.0, -9.0], "robot_1": [0.5, 2.0]})[0]
    ob = b.step({"robot_0": [1.0, -1.0], "robot_1": [0.5, 1.0]})[0]
    assert all(np.array_equal(oa[k], ob[k]) for k in oa)


def test_step_before_reset_and_after_the_end():
    env = formation_env.parallel_env(scenario="pair", max_cycles=2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": [0, 0], "robot_1": [0, 0]})
    env.reset(seed=0)
    for _ in range(2):
        env.step({a: [0, 0] for a in env.agents})
    with pytest.raises(RuntimeError, match="ended"):
        env.step({"robot_0": [0, 0], "robot_1": [0, 0]})


@pytest.mark.parametrize(
    "state, match",
    [
        ([[0, 0, 0], [0.01, 0, 0]], "overlap"),
        ([[0, 0, 0], [np.nan, 0, 0]], "NaN"),
        ([[0, 0], [1, 0]], r"shape \(2, 3\)"),
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], r"shape \(2, 3\)"),
    ],
)
def test_bad_initial_states(state, match):
    env = formation_env.parallel_env(scenario="pair")
    env.reset(seed=0)
    before = env.state()
    with pytest.raises(ValueError, match=match):
        env.reset(options={"initial_state": state})
    assert np.array_equal(before, env.state())


def test_initial_state_places_robots_exactly():
    env = formation_env.parallel_env(scenario="pair")
    env.reset(options={"initial_state": [[0.1, 0.2, 0.3], [-0.4, 0.5, -0.6]]})
    assert np.allclose(env.state(), [0.1, 0.2, 0.3, -0.4, 0.5, -0.6])
    points = formation_env.parallel_env(scenario="pair", dynamics="point")
    obs, _ = points.reset(options={"initial_state": [[0.0, 0.0], [0.5, 0.0]]})
    layout = points.task.layout
    assert np.allclose(layout.get(obs["robot_0"], "relative_positions"), [[0.5, 0.0]])


def test_gym_env_rejects_wrong_action_shape():
    import gymnasium as gym

    env = gym.make("formation_env/Triangle-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.zeros(4))


@pytest.mark.parametrize(
    "bad", [[np.nan, 0.0], [0.0, np.inf], [1 + 2j, 0], [0.0], "ab"]
)
@pytest.mark.parametrize("who", [0, 1, 2])
def test_aec_refuses_a_bad_action_at_once_and_is_not_stuck(bad, who):
    # Before, a NaN of a non-last robot was buffered silently, raised only at the last
    # robot, and every later step failed until reset().
    env = formation_env.env(scenario="triangle")
    clean = formation_env.env(scenario="triangle")
    for e in (env, clean):
        e.reset(seed=0)
    for i in range(3):
        if i == who:
            with pytest.raises(ValueError, match=f"robot_{who}"):
                env.step(np.array(bad) if not isinstance(bad, str) else bad)
            assert env.agent_selection == f"robot_{who}"
            assert env.unwrapped.core.t[0] == 0
        action = np.array([0.3 * (i - 1), 0.2])
        env.step(action)
        clean.step(action)
    assert env.unwrapped.core.t[0] == 1
    assert np.array_equal(env.unwrapped.core.poses, clean.unwrapped.core.poses)
    for agent in env.agents:
        assert np.array_equal(env.observe(agent), clean.observe(agent))

"""Property-based adversarial pass over the public entry points.

Each entry point either works (and then gives finite numbers) or refuses with the
documented exception (``TypeError`` for an unknown keyword, ``ValueError`` for a bad
value, ``KeyError`` for missing agents), and a refused call changes nothing. Never a
raw ``MemoryError``, ``OverflowError``, ``ZeroDivisionError`` or ``AttributeError``.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import formation_env
from formation_env.config import (
    MAX_LENGTH,
    check_actions,
    check_initial_state,
    validate_seed,
)

SETTINGS = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
REFUSALS = (TypeError, ValueError, KeyError)

weird_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, 10**12, -(10**12), 0.5, 2, 1e-3]),
    st.booleans(),
    st.text(max_size=4),
    st.sampled_from(["0.01", "1", "nan", " 2 "]),
    st.complex_numbers(max_magnitude=10),
    st.none(),
    st.lists(st.floats(-1, 1), max_size=3),
)
NUMERIC = [
    "dt",
    "d",
    "spacing",
    "u_max",
    "ell",
    "wheel_radius",
    "axle_length",
    "wheel_speed_max",
    "body_radius",
    "spawn_radius",
    "position_noise",
    "heading_noise",
    "actuation_noise",
    "reward_progress",
    "reward_collision",
]
INTEGER = ["n_agents", "max_cycles", "command_delay"]
CHOICE = {
    "scenario": [None, "pair", "triangle", "paper_exp1", "square", "nope", 3],
    "formation": [None, "line", "grid", "star", [[0, 0], [0.5, 0]], [[0, 0]], 7],
    "dynamics": ["unicycle", "point", "bicycle", None],
    "action_type": ["front_point", "unicycle", "torque"],
    "integrator": ["exact", "euler", "rk4", "magic"],
    "graph": [None, "ring", "path", "nearest", "complete", "star", True],
    "terminate_on_collision": [True, False, "yes", 1],
}


@st.composite
def env_kwargs(draw):
    kwargs = {}
    for name in draw(st.lists(st.sampled_from(NUMERIC), max_size=3, unique=True)):
        kwargs[name] = draw(weird_numbers)
    for name in draw(st.lists(st.sampled_from(INTEGER), max_size=2, unique=True)):
        kwargs[name] = draw(
            st.one_of(
                st.integers(-3, 12),
                st.sampled_from([10**4, 10**7, 10**12, 2.0, True, "3", None]),
            )
        )
    for name in draw(
        st.lists(st.sampled_from(sorted(CHOICE)), max_size=3, unique=True)
    ):
        kwargs[name] = draw(st.sampled_from(CHOICE[name]))
    if draw(st.booleans()) and draw(st.booleans()):
        kwargs[draw(st.sampled_from(["dynamic", "frmation", "seed", "xyz"]))] = 1
    return kwargs


def _finite_step(env) -> None:
    obs, _ = env.reset(seed=0)
    assert all(np.isfinite(o).all() for o in obs.values())
    obs, rewards, *_ = env.step({a: np.array([0.7, -0.4]) for a in env.agents})
    assert all(np.isfinite(o).all() for o in obs.values())
    assert all(math.isfinite(r) for r in rewards.values())


@SETTINGS
@given(kwargs=env_kwargs())
def test_env_kwargs_work_or_are_refused_cleanly(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            env = formation_env.parallel_env(**kwargs)
        except REFUSALS as error:
            assert str(error), "a refusal must say why"
            return
        try:
            _finite_step(env)
        except ValueError as error:
            # A start disc too tight for rejection sampling is refused at reset.
            assert "spawn_radius" in str(error)


@SETTINGS
@given(kwargs=env_kwargs(), num_envs=st.sampled_from([1, 2, 0, -1, 2.0, True, "2"]))
def test_vector_env_kwargs_work_or_are_refused_cleanly(kwargs, num_envs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            env = formation_env.vector_env(num_envs, **kwargs)
        except REFUSALS:
            return
        try:
            obs, _ = env.reset(seed=1)
        except ValueError as error:
            assert "spawn_radius" in str(error)
            return
        actions = np.full((env.num_envs, env.n_agents, 2), 0.5)
        obs, rewards, *_ = env.step(actions)
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()


def _snapshot(env):
    core = env.core
    return (
        core.poses.copy(),
        core.t.copy(),
        np.array(core.observations, copy=True),
        copy.deepcopy([g.bit_generator.state for g in core.rngs]),
    )


def _unchanged(before, after):
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])
    assert np.array_equal(before[2], after[2]) and before[3] == after[3]


poses = st.one_of(
    st.lists(
        st.lists(st.floats(-2, 2, allow_nan=False), min_size=3, max_size=3),
        min_size=0,
        max_size=4,
    ),
    # Within the documented position bound (MAX_LENGTH); beyond it: see
    # test_huge_initial_state_is_refused.
    st.lists(
        st.lists(
            st.one_of(
                st.floats(-MAX_LENGTH, MAX_LENGTH),
                st.sampled_from([float("nan"), float("inf")]),
            ),
            min_size=3,
            max_size=3,
        ),
        min_size=3,
        max_size=3,
    ),
    st.sampled_from([None, "abc", 5, [[1, 2], [3, 4], [5, 6]]]),
)
options = st.one_of(
    st.none(),
    st.fixed_dictionaries({"initial_state": poses}),
    st.fixed_dictionaries({"spawn_radius": weird_numbers}),
    st.dictionaries(st.sampled_from(["foo", "initial_state"]), poses, max_size=2),
)


@SETTINGS
@given(opts=options)
def test_reset_options_work_or_change_nothing(opts):
    env = formation_env.parallel_env(scenario="triangle")
    env.reset(seed=0)
    env.step({a: np.array([0.2, 0.1]) for a in env.agents})
    before = _snapshot(env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            obs, _ = env.reset(options=opts)
        except REFUSALS as error:
            if "cannot place" in str(error) and "in a disc" in str(error):
                # Rejection sampling gave up after drawing: see
                # test_failed_start_sampling_leaves_the_generator_alone.
                return
            _unchanged(before, _snapshot(env))
            return
    assert all(np.isfinite(o).all() for o in obs.values())


real_actions = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=3),
    st.lists(st.floats(-1e6, 1e6), min_size=2, max_size=2),
    st.sampled_from([None, "ab", [[0.1, 0.2]], [True, False], [1, 2]]),
)


@SETTINGS
@given(actions=st.lists(real_actions, min_size=3, max_size=3))
def test_step_actions_work_or_change_nothing(actions):
    env = formation_env.parallel_env(scenario="triangle", actuation_noise=0.05)
    env.reset(seed=0)
    before = _snapshot(env)
    try:
        obs, rewards, *_ = env.step(dict(zip(env.agents, actions, strict=True)))
    except REFUSALS:
        _unchanged(before, _snapshot(env))
        return
    assert all(np.isfinite(o).all() for o in obs.values())


@SETTINGS
@given(
    shape=st.sampled_from([(2, 3, 2), (3, 2), (2, 3), (1, 3, 2), (2, 3, 2, 1), ()]),
    fill=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)),
)
def test_vector_env_actions_work_or_change_nothing(shape, fill):
    env = formation_env.vector_env(2, scenario="triangle")
    env.reset(seed=0)
    poses, t = env.state(), env.t.copy()
    try:
        obs, *_ = env.step(np.full(shape, fill))
    except REFUSALS:
        assert np.array_equal(poses, env.state()) and np.array_equal(t, env.t)
        return
    assert np.isfinite(obs).all()


# ------------------------------------------------------- checks handed to the core
# Defects found by this pass whose fix lives in the core (formation_env/core.py calls
# these checks of formation_env.config).


def test_huge_initial_state_is_refused():
    # Found: positions of 1.7e38 m gave inf observations.
    env = formation_env.parallel_env(scenario="triangle")
    with pytest.raises(ValueError, match="within"):
        env.reset(options={"initial_state": [[0, 0, 0], [0, 1, 0], [0, 1.7e38, 0]]})


@pytest.mark.parametrize("seed", [5.0, True, "5"])
def test_env_refuses_non_integer_seeds(seed):
    # Found: 5.0 and True raised "not iterable" TypeErrors and "5" was taken as 5.
    env = formation_env.parallel_env(scenario="pair")
    with pytest.raises(ValueError, match="non-negative integer"):
        env.reset(seed=seed)


def test_failed_reset_with_a_bad_seed_list_changes_nothing():
    # Found: a negative seed in a list replaced the generators before failing.
    env = formation_env.vector_env(2, scenario="pair")
    env.reset(seed=0)
    state = [g.bit_generator.state for g in env.rngs]
    with pytest.raises(ValueError):
        env.reset(seed=[3, -1])
    assert [g.bit_generator.state for g in env.rngs] == state


def test_failed_start_sampling_leaves_the_generator_alone():
    # Found: a start disc just too small for rejection sampling (3 robots in 0.125 m)
    # fails after drawing, so the refused reset still advanced the generator.
    env = formation_env.parallel_env(scenario="triangle")
    env.reset(seed=0)
    state = env.core.rngs[0].bit_generator.state
    with pytest.raises(ValueError, match="cannot place"):
        env.reset(options={"spawn_radius": 0.125})
    assert env.core.rngs[0].bit_generator.state == state


@pytest.mark.parametrize("radius", [2.2e38, 1e-3, 1e-300])
def test_start_disc_out_of_bounds_is_refused_before_any_draw(radius):
    # Found: spawn_radius=2.2e38 gave inf observations; 1e-3 drew before failing.
    env = formation_env.parallel_env(scenario="triangle")
    env.reset(seed=0)
    before = _snapshot(env)
    with pytest.raises(ValueError, match="spawn_radius"):
        env.reset(options={"spawn_radius": radius})
    _unchanged(before, _snapshot(env))


def test_complex_actions_are_refused():
    # Found: complex actions lost their imaginary part with only a ComplexWarning.
    env = formation_env.vector_env(1, scenario="pair")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="complex"):
            env.step(np.array([[[1 + 1j, 0], [0, 0]]]))


def test_check_initial_state_bounds_and_overlaps():
    good = check_initial_state([[0, 0, 0], [1, 0, 0]], 2, 2, False, 0.075)
    assert good.shape == (2, 2, 3)
    for bad, match in (
        ([[0, 0, 0], [0, 1.7e38, 0]], "within"),
        ([[0, 0, 0], [0.01, 0, 0]], "overlap"),
        ([[0, 0, 0], [np.nan, 0, 0]], "NaN"),
        ([[0, 0], [1, 0]], "shape"),
        ([[0, 0, 1j], [1, 0, 0]], "real numbers"),
    ):
        with pytest.raises(ValueError, match=match):
            check_initial_state(bad, 1, 2, False, 0.075)


@given(
    seed=st.one_of(
        st.integers(-5, 2**64),
        st.floats(),
        st.booleans(),
        st.text(max_size=3),
        st.lists(st.one_of(st.integers(-2, 9), st.floats(0, 9)), max_size=3),
        st.none(),
    )
)
@SETTINGS
def test_validate_seed_accepts_only_non_negative_integers(seed):
    try:
        seeds = validate_seed(seed, num_envs=2)
    except ValueError as error:
        assert "seed" in str(error)
        return
    if seed is None:
        assert seeds is None
        return
    assert len(seeds) == 2 and all(type(s) is int and s >= 0 for s in seeds)
    assert not isinstance(seed, (bool, float, str))


@pytest.mark.parametrize("seed", [5.0, True, "5", [1.0, 2], [-1, 0], np.float64(3)])
def test_validate_seed_refuses_non_integers_consistently(seed):
    with pytest.raises(ValueError, match="must be a non-negative integer"):
        validate_seed(seed, num_envs=2 if isinstance(seed, list) else 1)


def test_validate_seed_expands_like_the_core():
    assert validate_seed(np.int64(7), 3) == [7, 8, 9]
    assert validate_seed([4, 2], 2) == [4, 2]
    with pytest.raises(ValueError, match="hold 3 seeds"):
        validate_seed([1, 2], 3)


@pytest.mark.parametrize(
    "actions, match",
    [
        (np.array([[1 + 2j, 0], [0, 0], [0, 0]]), "complex"),
        ([[1, 2], [3], [4, 5]], "real numbers"),
        ([["a", "b"]] * 3, "real numbers"),
        (np.zeros((3, 3)), "shape"),
        ([[0, 0], [np.nan, 0], [0, 0]], "robot_1 \\(environment 0\\)"),
    ],
)
def test_check_actions_refuses_what_the_core_must(actions, match):
    with pytest.raises(ValueError, match=match):
        check_actions(actions, 1, 3)
    assert check_actions(np.zeros((3, 2), np.float32), 1, 3).dtype == np.float64


# -------------------------------------------------------------------- model files
@pytest.fixture(scope="module")
def model_copy(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    from agents.presets import pretrained

    folder = tmp_path_factory.mktemp("model")
    source = pretrained()[("pair", "ppo")]
    shutil.copy(source, folder / "m.zip")
    shutil.copy(source.with_suffix(".json"), folder / "m.json")
    return folder


@SETTINGS
@given(
    target=st.sampled_from(["zip", "json"]),
    cut=st.floats(0, 1),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=3),
)
def test_damaged_model_files_are_refused_with_model_load_error(
    model_copy, tmp_path_factory, target, cut, flips
):
    from agents.controller import LearnedController, ModelLoadError

    folder = tmp_path_factory.mktemp("damaged")
    for suffix in ("zip", "json"):
        shutil.copy(model_copy / f"m.{suffix}", folder / f"m.{suffix}")
    path = folder / f"m.{target}"
    data = bytearray(path.read_bytes())
    for where, mask in flips:
        data[int(where * (len(data) - 1))] ^= mask
    data = data[: max(1, int(cut * len(data)))] if cut < 1 else data
    path.write_bytes(bytes(data))
    task = formation_env.vector_env(1, scenario="pair").task
    try:
        LearnedController(task, folder / "m.zip")
    except ModelLoadError:
        return
    # Only an undamaged pair loads (or a json edit that kept it valid and truthful).
    if target == "zip":
        assert data == (model_copy / "m.zip").read_bytes()
    else:
        json.loads(bytes(data))

"""Gains of the analytic laws are refused unless usable; commands stay finite."""

import numpy as np
import pytest

import formation_env
from baselines import presets

NAMES = ["vector_field", "vector_field_eps0", "khatib", "cbf"]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(
    "eps_n", [0.0, -1e-4, float("nan"), float("inf"), "1e-4", True]
)
def test_eps_n_must_be_positive(name, eps_n):
    # eps_n = 0 used to pass and gave 0 / 0 = NaN commands at an exact formation.
    env = formation_env.parallel_env(scenario="pair")
    with pytest.raises(ValueError, match="eps_n must be a finite real number > 0"):
        getattr(presets, name)(env, eps_n=eps_n)


@pytest.mark.parametrize(
    "name, field, value",
    [
        ("vector_field", "k", float("inf")),
        ("vector_field", "epsilon", float("nan")),
        ("vector_field", "epsilon", -1.0),
        ("vector_field", "d", 0.0),
        ("khatib", "eta", float("inf")),
        ("khatib", "mu", "0.1"),
        ("cbf", "gamma", 0.0),
        ("cbf", "margin", float("nan")),
        ("cbf", "d", float("inf")),
    ],
)
def test_other_gains_must_be_finite_and_signed(name, field, value):
    env = formation_env.parallel_env(scenario="pair")
    with pytest.raises(ValueError, match=f"{field} must be a finite real number"):
        getattr(presets, name)(env, **{field: value})


def _at(poses, scenario="triangle"):
    env = formation_env.vector_env(1, scenario=scenario)
    obs, _ = env.reset(options={"initial_state": poses})
    return env, obs


@pytest.mark.parametrize("name", NAMES)
def test_finite_commands_at_an_exact_formation_and_for_coincident_front_points(name):
    env = formation_env.vector_env(1, scenario="triangle")
    offsets = env.task.formation.offsets
    ell = env.task.ell
    exact = np.column_stack((offsets - [ell, 0.0], np.zeros(3)))
    _, obs = _at(exact)
    ctrl = getattr(presets, name)(env, eps_n=1e-300)
    assert np.isfinite(ctrl.act_batch(obs)).all()
    # Front points of robots 0 and 1 coincide (bodies apart: opposite headings).
    p = np.array([0.0, 0.0])
    poses = np.array(
        [
            [p[0] - ell, p[1], 0.0],
            [p[0] + ell, p[1], np.pi],
            [0.5, 0.5, 0.0],
        ]
    )
    core = formation_env.vector_env(1, scenario="triangle", body_radius=0.02)
    obs, _ = core.reset(options={"initial_state": poses})
    ctrl = getattr(presets, name)(core)
    assert np.isfinite(ctrl.act_batch(obs)).all()

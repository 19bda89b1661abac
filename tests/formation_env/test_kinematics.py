import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formation_env import kinematics as kin

finite = st.floats(-3.0, 3.0, allow_nan=False)


def test_wrap_angle_range():
    angles = np.linspace(-20, 20, 1001)
    wrapped = kin.wrap_angle(angles)
    assert np.all(wrapped >= -np.pi) and np.all(wrapped < np.pi)
    assert np.allclose(np.cos(wrapped), np.cos(angles))
    assert np.allclose(np.sin(wrapped), np.sin(angles))


def test_straight_line_when_omega_is_zero():
    poses = np.array([[0.1, -0.2, 0.3]])
    out = kin.step_unicycle(poses, np.array([[0.05, 0.0]]), dt=2.0)
    expected = [0.1 + 0.1 * np.cos(0.3), -0.2 + 0.1 * np.sin(0.3), 0.3]
    assert np.allclose(out[0], expected, atol=1e-15)


def test_pure_rotation_when_v_is_zero():
    poses = np.array([[1.0, 2.0, 3.0]])
    out = kin.step_unicycle(poses, np.array([[0.0, 1.5]]), dt=1.0)
    assert np.allclose(out[0, :2], [1.0, 2.0])
    assert np.isclose(out[0, 2], kin.wrap_angle(4.5))


def test_exact_step_follows_a_circle():
    # v / omega is the radius; a quarter turn from the origin facing +x ends at (R, R).
    radius, omega = 0.3, 0.5
    out = kin.step_unicycle(
        np.zeros((1, 3)), np.array([[radius * omega, omega]]), np.pi
    )
    assert np.allclose(out[0], [radius, radius, np.pi / 2], atol=1e-12)


def test_exact_and_rk4_agree_at_small_dt():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(50, 3))
    commands = rng.normal(size=(50, 2)) * [0.2, 3.0]
    exact = kin.step_unicycle(poses, commands, 1e-3, "exact")
    rk4 = kin.step_unicycle(poses, commands, 1e-3, "rk4")
    euler = kin.step_unicycle(poses, commands, 1e-3, "euler")
    assert np.abs(exact - rk4).max() < 1e-12
    # Euler is first order: close but visibly worse than RK4.
    assert np.abs(exact - euler).max() < 1e-5
    assert np.abs(exact - euler).max() > np.abs(exact - rk4).max()


def test_exact_is_exact_for_many_small_steps():
    pose = np.array([[0.0, 0.0, 0.0]])
    command = np.array([[0.1, 0.7]])
    one = kin.step_unicycle(pose, command, 1.0)
    many = pose
    for _ in range(1000):
        many = kin.step_unicycle(many, command, 1e-3)
    assert np.allclose(one, many, atol=1e-12)


def test_unknown_integrator_is_rejected():
    with pytest.raises(ValueError, match="integrator"):
        kin.step_unicycle(np.zeros((1, 3)), np.zeros((1, 2)), 0.1, "midpoint")


@settings(max_examples=50, deadline=None)
@given(finite, finite, st.floats(-np.pi, np.pi), st.floats(0.001, 0.5))
def test_decoupling_inverse_inverts(ux, uy, theta, ell):
    u = np.array([ux, uy])
    vw = kin.front_point_velocity_to_unicycle(u, np.array(theta), ell)
    back = kin.unicycle_to_front_point_velocity(vw, np.array(theta), ell)
    assert np.allclose(back, u, atol=1e-9)
    a = kin.decoupling_matrix(theta, ell)
    assert np.allclose(a @ kin.decoupling_inverse(theta, ell), np.eye(2), atol=1e-9)
    assert np.allclose(a @ vw, u, atol=1e-9)


def test_front_point_velocity_matches_finite_difference():
    # alpha' = A(theta) [v, omega] (eq. 21), checked against the integrated front point.
    rng = np.random.default_rng(1)
    poses = rng.normal(size=(20, 3))
    commands = rng.normal(size=(20, 2)) * [0.1, 2.0]
    ell, dt = 0.028, 1e-6
    after = kin.step_unicycle(poses, commands, dt)
    numeric = (kin.front_point(after, ell) - kin.front_point(poses, ell)) / dt
    analytic = kin.unicycle_to_front_point_velocity(commands, poses[:, 2], ell)
    assert np.allclose(numeric, analytic, atol=1e-6)


def test_wheel_speeds_round_trip_and_ysr_values():
    commands = np.array([[0.1, 0.0], [0.0, 2.0], [-0.05, -1.0]])
    wheels = kin.wheel_speeds(commands, 0.022, 0.0712)
    assert np.allclose(wheels[0], [0.1 / 0.022] * 2)
    assert np.allclose(wheels[1], [2.0 * 0.0356 / 0.022, -2.0 * 0.0356 / 0.022])
    assert np.allclose(kin.wheel_speeds_to_unicycle(wheels, 0.022, 0.0712), commands)


def test_wheel_limit_keeps_curvature():
    commands = np.array([[0.3, 5.0], [0.01, 0.1]])
    limited = kin.limit_wheel_speeds(commands, 0.022, 0.0712, 10.0)
    wheels = kin.wheel_speeds(limited, 0.022, 0.0712)
    assert np.abs(wheels).max() <= 10.0 + 1e-9
    assert np.isclose(limited[0, 1] / limited[0, 0], commands[0, 1] / commands[0, 0])
    assert np.array_equal(limited[1], commands[1])


def test_default_limit_does_not_saturate_any_front_point_action():
    # The largest wheel speed for |u_x|, |u_y| <= 0.1 m/s stays below the 10.5 rad/s default.
    theta = np.linspace(-np.pi, np.pi, 721)
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * 0.1
    u = np.repeat(corners[None], len(theta), 0)
    vw = kin.front_point_velocity_to_unicycle(u, theta[:, None], 0.028)
    assert np.abs(kin.wheel_speeds(vw, 0.022, 0.0712)).max() < 10.5


def test_the_compiled_wrap_is_the_float_modulo_bit_for_bit():
    """``wrap`` skips the modulo inside ``[-pi, pi)``: the same bits as numpy's form."""
    import math

    from numba import njit

    from formation_env.dynamics._common import wrap

    @njit(cache=False)
    def wrap_all(values, out):
        for k in range(values.size):
            out[k] = wrap(values[k])

    rng = np.random.default_rng(5)
    special = [0.0, -0.0, 1e-300, -1e-300, 1e-20, -1e-20, math.pi, -math.pi,
               np.nextafter(math.pi, 0), np.nextafter(-math.pi, 0),
               np.nextafter(-math.pi, -4), 2 * math.pi, -2 * math.pi, 7.0, -7.0,
               1e300, -1e300, np.inf, -np.inf, np.nan]  # fmt: skip
    values = np.concatenate([rng.uniform(-10, 10, 20_000), special])
    out = np.empty_like(values)
    wrap_all(values, out)
    with np.errstate(invalid="ignore"):  # inf % 2 pi is NaN
        reference = (values + math.pi) % (2 * math.pi) - math.pi
    finite = np.isfinite(reference)
    assert np.array_equal(out[finite].view(np.int64), reference[finite].view(np.int64))
    assert np.isnan(out[~finite]).all() and (~finite).sum() == 3

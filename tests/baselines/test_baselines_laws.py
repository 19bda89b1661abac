"""The pure control laws of `baselines` on arrays: formulas, limits, edge cases."""

import dataclasses

import numpy as np
import pytest

from baselines.cbf import CBFParams, _daqp, cbf_constraints, cbf_control, project_qp
from baselines.geometry import COINCIDENT_FRACTION, normalise, separations
from baselines.khatib import (
    REFERENCE_D,
    KhatibParams,
    khatib_field,
    khatib_repulsion,
    physical_eta,
)
from baselines.paper.two_robot import PairSystem
from baselines.vector_field import (
    FOCUS,
    VectorFieldParams,
    attractive_field,
    composite_field,
    repulsion_scale,
    vector_field_control,
)

D = 0.198
RNG = np.random.default_rng(12345)


def test_focus_is_a_scaled_counter_clockwise_rotation():
    assert np.allclose(
        FOCUS / np.sqrt(2),
        [
            [np.cos(np.pi / 4), -np.sin(np.pi / 4)],
            [np.sin(np.pi / 4), np.cos(np.pi / 4)],
        ],
    )


def test_repulsion_scale_matches_prop2_and_vanishes_outside():
    r2 = np.array([0.25, 0.81, 1.0, 1.21]) * D * D
    v = repulsion_scale(r2, D, 6.0)
    assert np.allclose(v[:2], D * D / r2[:2] - 1 + 6.0)
    # delta of eq. (4) is 0 at r = d: the paper's convention puts the circle outside.
    assert np.all(v[2:] == 0.0)


def test_attractive_field_is_phi_of_section_3_for_two_robots():
    z1, z2 = np.array([0.3, 0.1]), np.array([-0.2, 0.05])
    c21 = np.array([-0.14, -0.14])
    phi1 = attractive_field((z2 - z1)[None], (-c21)[None], [1.0])
    assert np.allclose(phi1, -(z1 - (z2 + c21)))


@pytest.mark.parametrize("epsilon", [0.0, 6.0])
def test_law_reproduces_equation_12(epsilon):
    # u_1 - u_2 from the implemented law equals the printed relative dynamics (12).
    sys_ = PairSystem.vector_field((-3.0, -3.0), k=1.0, eta=1.0, epsilon=epsilon)
    z = RNG.normal(size=(200, 2)) * 4.0
    assert np.allclose(sys_.law_field(z), sys_(z), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("variant", ["gradient", "printed"])
def test_khatib_law_reproduces_equation_8_family(variant):
    sys_ = PairSystem.khatib((-3.0, -3.0), k=1.0, eta=1000.0, variant=variant)
    z = RNG.normal(size=(200, 2)) * 4.0
    assert np.allclose(sys_.law_field(z), sys_(z), rtol=1e-10, atol=1e-10)


def test_khatib_gradient_variant_is_the_negative_gradient_of_eq_6():
    eta, d = 2.0e-6, D

    def psi(zi, zj):
        r2 = np.sum((zi - zj) ** 2)
        return eta * (1 / r2 - 1 / d**2) ** 2 if r2 <= d * d else 0.0

    zi, zj = np.array([0.05, 0.02]), np.array([-0.06, 0.04])
    h = 1e-9
    grad = np.array(
        [(psi(zi + h * e, zj) - psi(zi - h * e, zj)) / (2 * h) for e in np.eye(2)]
    )
    rep = khatib_repulsion((zj - zi)[None], np.zeros((1, 2)), d, eta, "gradient")
    assert np.allclose(rep, -grad, rtol=1e-6)
    printed = khatib_repulsion((zj - zi)[None], np.zeros((1, 2)), d, eta, "printed")
    assert not np.allclose(printed, rep)


def test_khatib_eta_scaling_keeps_fig1_at_its_scale_and_shape_elsewhere():
    p = KhatibParams(k=1.0, eta=1000.0)
    assert physical_eta(p, REFERENCE_D) == pytest.approx(1000.0)
    # Shape invariance: the field at L z on a d = L d_ref task is L times Fig. 1's.
    L = D / REFERENCE_D
    z = RNG.normal(size=(50, 2)) * 2.0
    c = np.array([-3.0, -3.0])
    for variant in ("gradient", "printed"):
        pk = KhatibParams(k=1.0, eta=1000.0, variant=variant)
        rel, des = -z[:, None], -c[None, None].repeat(50, 0)
        phi = (rel - des)[:, 0]
        big = khatib_field(phi, rel, des, pk, REFERENCE_D)
        small = khatib_field(L * phi, L * rel, L * des, pk, REFERENCE_D * L)
        assert np.allclose(small, L * big, rtol=1e-9)


def test_normalisation_bounds_speed_and_keeps_direction():
    f = RNG.normal(size=(100, 2)) * 10.0 ** RNG.uniform(-4, 4, (100, 1))
    u = normalise(f, 0.1, 1e-4)
    speed = np.linalg.norm(u, axis=-1)
    assert np.all(speed < 0.1)
    cos = np.sum(u * f, -1) / (speed * np.linalg.norm(f, axis=-1))
    assert np.allclose(cos, 1.0)


def test_coincident_robots_get_opposite_finite_directions():
    des = np.array([[0.1, -0.2]])
    e_i, r2_i = separations(np.zeros((1, 2)), des, D)
    e_j, r2_j = separations(np.zeros((1, 2)), -des, D)
    assert np.allclose(e_i, -e_j)
    assert np.allclose(np.sqrt(r2_i), COINCIDENT_FRACTION * D)
    p = VectorFieldParams()
    for law in (vector_field_control, cbf_control):
        params = p if law is vector_field_control else CBFParams()
        u_i = law(np.zeros(2), np.zeros((1, 2)), des, params, D)
        u_j = law(np.zeros(2), np.zeros((1, 2)), -des, params, D)
        assert np.all(np.isfinite(u_i)) and np.all(np.isfinite(u_j))
        assert np.dot(u_i, u_j) < 0  # they move apart
    # Two robots sharing a slot (c_ij = 0) still get a finite command.
    u = vector_field_control(np.zeros(2), np.zeros((1, 2)), np.zeros((1, 2)), p, D)
    assert np.all(np.isfinite(u)) and np.linalg.norm(u) > 0


def test_composite_field_sums_over_close_robots_only():
    p = VectorFieldParams(k=0.2, eta=1.0, epsilon=6.0)
    rel = np.array([[0.5 * D, 0.0], [0.0, 2.0 * D]])
    des = np.zeros_like(rel)
    f = composite_field(np.zeros(2), rel, des, p, D)
    one = composite_field(np.zeros(2), rel[:1], des[:1], p, D)
    assert np.allclose(f, one)


def test_cbf_closed_form_matches_daqp_and_is_feasible():
    n, m = 4000, 6
    u = RNG.normal(size=(n, 2))
    a = RNG.normal(size=(n, m, 2))
    b = RNG.uniform(0.0, 1.0, size=(n, m))
    x, how = project_qp(u, a, b)
    assert set(np.unique(how)) <= {0, 1, 2, 3}
    assert np.mean(how == 3) < 0.01  # the solver is a rare fallback
    assert np.all(np.einsum("pmk,pk->pm", a, x) <= b + 1e-9)
    for p in RNG.choice(n, 300, replace=False):
        y, _ = _daqp(u[p], a[p], b[p])
        assert np.allclose(x[p], y, atol=1e-9)
    # Projection onto a convex set containing 0 never lengthens the input.
    assert np.all(np.linalg.norm(x, axis=-1) <= np.linalg.norm(u, axis=-1) + 1e-12)


def test_cbf_keeps_pair_barrier_and_is_idle_when_safe():
    rel = np.array([[[1.2 * D, 0.0]], [[3.0 * D, 0.0]]])  # approaching / far
    des = np.array([[[D, 0.0]], [[D, 0.0]]])
    phi = np.array([[0.5, 0.0], [0.5, 0.0]])  # nominal: straight at the other robot
    params = CBFParams()
    u = cbf_control(phi, rel, des, params, D)
    a, b = cbf_constraints(rel, des, D, params.gamma)
    assert np.all(np.einsum("pmk,pk->pm", a, u) <= b + 1e-12)
    u_far = cbf_control(phi[1:], rel[1:], des[1:], params, D)
    assert np.allclose(u_far, normalise(params.k * phi[1:], params.mu, params.eps_n))


def test_cbf_conflicting_constraints_fall_back_to_do_not_approach():
    # Inside two robots' circles from opposite sides: recovery of both is impossible.
    rel = np.array([[0.5 * D, 0.0], [-0.5 * D, 0.0]])
    a, b = cbf_constraints(rel, -rel, D, 2.0)
    x, how = project_qp(np.array([0.05, 0.0]), a, b)
    assert how == 4 and np.all(np.isfinite(x))
    assert np.all(a @ x <= np.maximum(b, 0.0) + 1e-12)


@pytest.mark.parametrize("cls", [VectorFieldParams, KhatibParams, CBFParams])
def test_every_parameter_field_documents_its_unit(cls):
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for prev, node in zip(body, body[1:], strict=False):
        if isinstance(prev, ast.AnnAssign) and isinstance(node, ast.Expr):
            docs[prev.target.id] = node.value.value
    for f in dataclasses.fields(cls):
        assert f.name in docs, f"{cls.__name__}.{f.name} has no docstring"
        assert docs[f.name].startswith("["), f"{cls.__name__}.{f.name}: unit first"


@pytest.mark.parametrize(
    ("cls", "bad"),
    [
        (VectorFieldParams, {"k": 0.0}),
        (VectorFieldParams, {"epsilon": -1.0}),
        (KhatibParams, {"variant": "other"}),
        (CBFParams, {"gamma": -1.0}),
        (CBFParams, {"d": 0.0}),
    ],
)
def test_invalid_parameters_are_rejected(cls, bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        cls(**bad)

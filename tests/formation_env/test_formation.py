import numpy as np
import pytest

from formation_env import SCENARIOS, FormationSpec
from formation_env.formation import SHAPES


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("n", [2, 3, 7])
def test_named_shapes_have_the_requested_spacing(shape, n):
    spec = FormationSpec.shape(shape, n, d=0.2, spacing=0.3)
    assert spec.n == n
    assert np.isclose(spec.spacing, 0.3)
    assert np.allclose(spec.offsets.mean(axis=0), 0.0, atol=1e-12) or shape == "wedge"


def test_desired_relative_positions_follow_the_paper_convention():
    # c21 = z1* - z2 is offsets[0] - offsets[1] (zero-based).
    spec = FormationSpec.from_offsets([[-0.07, -0.07], [0.07, 0.07]], d=0.19)
    c = spec.desired_relative()
    assert np.allclose(c[1, 0], [-0.14, -0.14])
    assert np.allclose(c[0, 1], [0.14, 0.14])


def test_triangle_is_equilateral_with_side_d():
    spec = SCENARIOS["triangle"].formation()
    gaps = np.linalg.norm(spec.offsets[:, None] - spec.offsets[None], axis=-1)
    assert np.allclose(gaps[np.triu_indices(3, 1)], spec.d)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(offsets=[[0, 0]], adjacency=[[False]], d=0.2), "at least 2"),
        (
            dict(offsets=[[0, 0], [0.1, 0]], adjacency=[[0, 1], [1, 0]], d=0.2),
            "closer than",
        ),
        (dict(offsets=[[0, 0], [1, 0]], adjacency=[[0, 1], [1, 0]], d=-1), "positive"),
        (
            dict(offsets=[[0, 0], [1, 0]], adjacency=[[0, 0], [0, 0]], d=0.2),
            "connected",
        ),
        (
            dict(offsets=[[0, 0], [1, 0]], adjacency=[[0, 1], [0, 0]], d=0.2),
            "symmetric",
        ),
        (
            dict(offsets=[[0, 0, 0], [1, 0, 0]], adjacency=[[0, 1], [1, 0]], d=0.2),
            r"\(n, 2\)",
        ),
        (
            dict(offsets=[[0, np.nan], [1, 0]], adjacency=[[0, 1], [1, 0]], d=0.2),
            "finite",
        ),
    ],
)
def test_invalid_formations_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FormationSpec(**kwargs)


def test_unknown_shape_and_graph():
    with pytest.raises(ValueError, match="formation must be one of"):
        FormationSpec.shape("star", 5, 0.2)
    with pytest.raises(ValueError, match="graph must be one of"):
        FormationSpec.from_offsets([[0, 0], [1, 0]], 0.2, graph="tree")


def test_nearest_graph_of_a_grid_is_its_lattice():
    spec = FormationSpec.shape("grid", 9, d=0.2, spacing=0.3)
    degrees = spec.adjacency.sum(axis=1)
    # 3x3 lattice with diagonals within 1.5 spacing: corners 3, edges 5, centre 8.
    assert sorted(degrees.tolist()) == [3, 3, 3, 3, 5, 5, 5, 5, 8]

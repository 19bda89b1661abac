"""The start sampler (formation_env.scenarios.sample_separated_points) against its numpy form."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.scenarios import _clear, sample_separated_points


def _numpy_form(rng, n, radius, separation, tries=2000):
    """The sampler as it was written first: the definition of its draws."""
    points = np.empty((n, 2))
    for i in range(n):
        for _ in range(tries):
            r = radius * np.sqrt(rng.random())
            phi = 2.0 * np.pi * rng.random()
            candidate = (r * np.cos(phi), r * np.sin(phi))
            if i == 0 or np.min(np.hypot(*(points[:i] - candidate).T)) >= separation:
                points[i] = candidate
                break
        else:
            raise ValueError("full")
    return points


@pytest.mark.parametrize("n, radius", [(0, 0.5), (1, 0.5), (3, 0.5), (10, 0.9), (30, 1.5)])
def test_same_points_and_generator_state_as_the_numpy_form(n: int, radius: float) -> None:
    for seed in range(40):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        np.testing.assert_array_equal(
            sample_separated_points(a, n, radius, 0.22), _numpy_form(b, n, radius, 0.22)
        )
        assert a.random() == b.random()  # the same number of draws


def test_clear_decides_as_numpy_hypot_at_the_edge() -> None:
    rng = np.random.default_rng(0)
    separation = 0.22
    # Points at the separation to within a few ulp, where rounding decides.
    angle = rng.uniform(0, 2 * np.pi, 20000)
    dist = separation * (1.0 + rng.integers(-4, 5, angle.size) * 2.0**-52)
    x, y = rng.uniform(-1, 1, 2)
    px, py = x + dist * np.cos(angle), y + dist * np.sin(angle)
    want = np.hypot(px - x, py - y) >= separation
    got = [_clear([a], [b], x, y, separation) for a, b in zip(px.tolist(), py.tolist(), strict=True)]
    assert want.any() and not want.all()  # both sides of the edge are tried
    np.testing.assert_array_equal(got, want)


def test_a_full_disc_is_refused_with_the_fix() -> None:
    with pytest.raises(ValueError, match="increase spawn_radius"):
        sample_separated_points(np.random.default_rng(0), 30, 0.2, 0.22, tries=50)

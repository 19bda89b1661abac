"""The start sampler (formation_env.sampling) against its first, one-at-a-time numpy form."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.sampling import accept
from formation_env.scenarios import sample_separated_points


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


@pytest.mark.parametrize(
    "n, radius, tries",
    [(0, 0.5, 2000), (1, 0.5, 2000), (3, 0.5, 2000), (10, 0.9, 2000), (30, 1.5, 2000),
     (30, 1.2, 2000), (8, 0.4, 30)],
)  # fmt: skip
def test_same_points_and_generator_state_as_the_numpy_form(
    n: int, radius: float, tries: int
) -> None:
    refused = 0
    for seed in range(40):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        try:
            want = _numpy_form(b, n, radius, 0.22, tries)
        except ValueError:
            with pytest.raises(ValueError, match="increase spawn_radius"):
                sample_separated_points(a, n, radius, 0.22, tries)
            refused += 1
        else:
            got = sample_separated_points(a, n, radius, 0.22, tries)
            np.testing.assert_array_equal(got, want)
        assert a.random() == b.random()  # the same number of draws, refused or not
    assert refused == 0 or tries == 30  # only the crowded case runs out of room
    if tries == 30:
        assert 0 < refused < 40  # both outcomes are compared


def test_accept_decides_as_numpy_hypot_at_the_edge() -> None:
    rng = np.random.default_rng(0)
    separation = 0.22
    # Candidates at the separation to within a few ulp, where rounding decides.
    angle = rng.uniform(0, 2 * np.pi, 20000)
    dist = separation * (1.0 + rng.integers(-4, 5, angle.size) * 2.0**-52)
    x, y = rng.uniform(-1, 1, 2)
    cx, cy = x + dist * np.cos(angle), y + dist * np.sin(angle)
    want = np.hypot(x - cx, y - cy) >= separation
    got = []
    for a, b in zip(cx, cy, strict=True):
        xs, ys = np.array([x, 0.0]), np.array([y, 0.0])
        _, placed, _ = accept(xs, ys, 1, np.array([a]), np.array([b]), separation, 5, 0)
        got.append(placed == 2)
    assert want.any() and not want.all()  # both sides of the edge are tried
    np.testing.assert_array_equal(got, want)


def test_a_full_disc_is_refused_with_the_fix() -> None:
    with pytest.raises(ValueError, match="increase spawn_radius"):
        sample_separated_points(np.random.default_rng(0), 30, 0.2, 0.22, tries=50)

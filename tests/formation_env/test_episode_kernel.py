"""The compiled episode end (formation_env.episode_kernel) against its numpy form, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from formation_env.episode_kernel import pairwise_sum, robot_rates, tail_stats


@pytest.mark.parametrize("length", [0, 1, 7, 8, 9, 127, 128, 129, 255, 256, 257, 1000, 4099])
def test_pairwise_sum_is_numpys_sum(length: int) -> None:
    rng = np.random.default_rng(length)
    # Magnitudes over six decades: any other summation order changes the last bits.
    a = rng.random(length) * 10.0 ** rng.uniform(-3, 3, length)
    assert pairwise_sum(a) == a.sum()


def _tail_numpy(ring, envs, T, fraction):
    """The numpy form the kernel replaced (formation_env/episode.py before it)."""
    ring = ring[envs]
    W = ring.shape[1]
    window = np.minimum(np.maximum(1, np.ceil(fraction * T).astype(np.int64)), W)
    lag = (T[:, None] - 1 - np.arange(W)[None, :]) % W
    recent = np.take_along_axis(ring, lag[..., None], axis=1)
    keep = np.arange(W)[None, :] < window[:, None]
    speed = (recent[..., 0] * keep).sum(axis=1) / window
    errors = np.where(keep, recent[..., 1], -np.inf)
    first = np.take_along_axis(recent[..., 1], (window - 1)[:, None], axis=1)[:, 0]
    return speed, errors.max(axis=1), first


@pytest.mark.parametrize("W", [1, 3, 100, 400])
def test_tail_stats_equals_the_numpy_form(W: int) -> None:
    rng = np.random.default_rng(W)
    ring = rng.random((32, W, 2)) * 10.0 ** rng.uniform(-3, 1, (32, W, 2))
    envs = rng.permutation(32)[:12]
    # Episodes shorter than, as long as, and many times longer than the ring.
    T = np.array([1, 2, 5, W, W + 1, 9 * W, 10 * W, 10 * W + 7, 37, 999, 4000, 3])
    for got, want in zip(tail_stats(ring, envs, T, 0.1), _tail_numpy(ring, envs, T, 0.1), strict=True):
        np.testing.assert_array_equal(got, want)


def test_tail_stats_propagates_nan_as_numpy_max() -> None:
    ring = np.zeros((2, 10, 2))
    ring[1, 9, 1] = np.nan  # the last step of a 10-step episode in env 1
    _, tail_max, _ = tail_stats(ring, np.array([0, 1]), np.array([10, 10]), 0.1)
    assert tail_max[0] == 0.0 and np.isnan(tail_max[1])


def test_robot_rates_equal_numpy_means() -> None:
    rng = np.random.default_rng(3)
    unsafe = (rng.random((9, 7)) < 0.3).astype(np.float64)
    error = rng.random((9, 7)) * 0.02
    safe, done, both = robot_rates(unsafe, error, 0.01)
    np.testing.assert_array_equal(safe, (unsafe == 0.0).mean(axis=1))
    np.testing.assert_array_equal(done, (error <= 0.01).mean(axis=1))
    np.testing.assert_array_equal(both, ((unsafe == 0.0) & (error <= 0.01)).mean(axis=1))

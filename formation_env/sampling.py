"""Random start positions: points in a disc, pairwise apart, drawn in blocks.

:func:`sample_separated_points` is sequential rejection sampling: each candidate is
``r = radius sqrt(u1)``, ``phi = 2 pi u2`` from two uniform draws of the env's
generator, kept if it lies at least ``separation`` from every point kept so far
(``hypot(dx, dy) >= separation``). Its first form drew and tested one candidate at a
time in Python; each restart of a batch of teams of ten then cost about 140 µs, the
largest serial part of a step in a large batch with an episode ending in every step.

Here the candidates come in blocks: numpy draws the uniforms and computes the roots,
``cos`` and ``sin`` of a whole block (the same functions as one at a time, so the
same bits), a compiled loop tests them in order, and the generator is then set to
where the one-at-a-time form would have left it (the state before the block, advanced
by the draws actually used). Same points, same generator state, same errors:
``tests/formation_env/test_start_sampler.py`` checks all three against the first form.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["sample_separated_points"]

_SURE = 1e-9
"""Relative margin on the squared distance beyond which no rounding changes the test."""
_FIRST_BLOCK = 16
_MAX_BLOCK = 4096


@njit(cache=True)
def accept(xs, ys, placed, cx, cy, separation, tries, tried):  # pragma: no cover - compiled
    """Test the candidates ``(cx, cy)`` in order; keep those clear of the kept points.

    The squared distance decides unless it lies within ``_SURE`` of
    ``separation**2``; there ``hypot`` (libm's, as numpy's) does, so every decision
    is that of ``hypot(dx, dy) >= separation``.

    Args:
        xs: ``(n,)`` x of the points kept so far, in ``[:placed]`` (appended to) [m].
        ys: ``(n,)`` their y [m].
        placed: points kept so far.
        cx: the block's candidates' x [m].
        cy: their y [m].
        separation: the least distance [m].
        tries: failed candidates in a row after which a point is given up.
        tried: failed candidates in a row so far.

    Returns:
        ``(used, placed, tried)``: candidates consumed, points kept, failures in a
        row (``tried == tries``: the point was given up).
    """
    n = xs.shape[0]
    s2 = separation * separation
    low, high = s2 * (1.0 - _SURE), s2 * (1.0 + _SURE)
    used = 0
    for c in range(cx.shape[0]):
        if placed == n:
            break
        used += 1
        x, y = cx[c], cy[c]
        clear = True
        for p in range(placed):
            dx, dy = xs[p] - x, ys[p] - y
            q = dx * dx + dy * dy
            if q < low or (q <= high and math.hypot(dx, dy) < separation):
                clear = False
                break
        if clear:
            xs[placed], ys[placed] = x, y
            placed += 1
            tried = 0
        else:
            tried += 1
            if tried == tries:
                break
    return used, placed, tried


def sample_separated_points(
    rng: np.random.Generator,
    n: int,
    radius: float,
    separation: float,
    tries: int = 2000,
) -> np.ndarray:
    """Draw ``n`` points uniformly in a disc, pairwise at least ``separation`` apart.

    Sequential rejection sampling; deterministic for a given generator state, which
    it leaves advanced by two draws per candidate tested.

    Args:
        rng: the env's generator.
        n: number of points.
        radius: disc radius [m].
        separation: minimum pairwise distance [m].
        tries: attempts per point before giving up.

    Returns:
        ``(n, 2)`` points [m].

    Raises:
        ValueError: a point found no room in ``tries`` attempts (the message names
            the fix).
    """
    xs, ys = np.empty(n), np.empty(n)
    placed = tried = drawn = used = 0
    start = rng.bit_generator.state if n else None
    block = _FIRST_BLOCK + 2 * n
    while placed < n and tried < tries:
        u = rng.random(2 * block)
        r = radius * np.sqrt(u[0::2])
        phi = 2.0 * np.pi * u[1::2]
        k, placed, tried = accept(
            xs, ys, placed, r * np.cos(phi), r * np.sin(phi), separation, tries, tried
        )
        drawn, used = drawn + block, used + k
        block = min(2 * block, _MAX_BLOCK)
    if drawn > used:
        # Where drawing one candidate at a time would have left the generator.
        rng.bit_generator.state = start
        rng.random(2 * used)
    if placed < n:
        raise ValueError(
            f"cannot place {n} robots {separation:.3g} m apart in a disc of radius "
            f"{radius:.3g} m; increase spawn_radius"
        )
    return np.column_stack((xs, ys))

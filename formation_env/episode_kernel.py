"""The compiled part of an episode's end: the tail of the ring buffer and the per-robot rates.

:meth:`formation_env.episode.EpisodeStats.finish` ran these as a dozen numpy calls on
the few environments that end at a step; their per-call overhead cost a batch of
8192 teams about 0.15 ms at every step that ended an episode. One loop here gives the
same bits: the tail's mean speed is summed in numpy's own order (the pairwise sum of
``np.add.reduce`` over a contiguous row, :func:`_pairwise`), which
``tests/formation_env/test_episode_kernel.py`` checks against the numpy form.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["pairwise_sum", "tail_stats", "robot_rates"]

_BLOCK = 128  # numpy's PW_BLOCKSIZE: rows up to this long are summed in one block


@njit(cache=True, inline="always")
def _block(a, lo, n):  # pragma: no cover - compiled
    """The sum of one block ``a[lo:lo + n]``, ``n <= 128``: 8 partial sums."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i, m = 8, n - n % 8
    while i < m:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _pairwise(a, lo, n):  # pragma: no cover - compiled
    """The pairwise sum of ``a[lo:lo + n]``: numpy's blocks of at most 128, halved above.

    numpy recurses (``sum(first n2) + sum(rest)``, ``n2`` half of ``n`` rounded down
    to a multiple of 8); numba cannot cache a recursive function, so the same tree
    is walked here with a stack, each node's left sum kept until its right one is in.
    """
    if n <= _BLOCK:
        return _block(a, lo, n)
    # Frames: (lo, n, stage); stage 0: not split yet, 1: left sum in `left`.
    los, ns, stage = np.empty(64, np.int64), np.empty(64, np.int64), np.empty(64, np.int64)
    left = np.empty(64)
    top, value = 0, 0.0
    los[0], ns[0], stage[0] = lo, n, 0
    while top >= 0:
        f_lo, f_n = los[top], ns[top]
        if stage[top] == 0 and f_n > _BLOCK:
            n2 = f_n // 2
            n2 -= n2 % 8
            stage[top] = 1
            top += 1
            los[top], ns[top], stage[top] = f_lo, n2, 0
            continue
        if stage[top] == 0:  # a block: its sum goes to the frame below
            value = _block(a, f_lo, f_n)
        elif stage[top] == 1:  # the left half is summed: now the right half
            left[top] = value
            n2 = f_n // 2
            n2 -= n2 % 8
            stage[top] = 2
            top += 1
            los[top], ns[top], stage[top] = f_lo + n2, f_n - n2, 0
            continue
        else:  # both halves summed
            value = left[top] + value
        top -= 1
    return value


@njit(cache=True)
def pairwise_sum(a):  # pragma: no cover - compiled
    """The sum of a 1-D float64 array in ``np.add.reduce``'s order (the same bits)."""
    return _pairwise(a, 0, a.shape[0])


@njit(cache=True)
def tail_stats(ring, envs, T, fraction):  # pragma: no cover - compiled
    """Mean speed [m/s], max and first error [m] over each episode's tail.

    Args:
        ring: ``(B, W, 2)`` the task kernel's ring of front-point speed and error.
        envs: ``(k,)`` the environments whose episode ends.
        T: ``(k,)`` their lengths [steps].
        fraction: the tail as a fraction of the episode (``ceil(fraction T)``
            steps, at least 1 and at most ``W``).

    Returns:
        ``(speed, tail_max, first)``, each ``(k,)``.
    """
    k, W = envs.shape[0], ring.shape[1]
    speed, tail_max, first = np.empty(k), np.empty(k), np.empty(k)
    row = np.empty(W)
    for q in range(k):
        b, steps = envs[q], T[q]
        window = min(max(1, int(math.ceil(fraction * steps))), W)
        top, nan = -np.inf, False
        for j in range(W):  # j steps back from the last one
            slot = (steps - 1 - j) % W
            row[j] = ring[b, slot, 0] * (1.0 if j < window else 0.0)
            if j < window:
                e = ring[b, slot, 1]
                nan = nan or e != e
                top = max(top, e)
            if j == window - 1:
                first[q] = ring[b, slot, 1]
        speed[q] = _pairwise(row, 0, W) / window
        tail_max[q] = np.nan if nan else top
    return speed, tail_max, first


@njit(cache=True)
def robot_rates(unsafe, error, tolerance):  # pragma: no cover - compiled
    """GCBF+'s per-robot rates: safe, finished and both, as fractions of the team.

    Args:
        unsafe: ``(k, n)`` 1 where the robot was ever unsafe, else 0.
        error: ``(k, n)`` each robot's own formation error at the end [m].
        tolerance: the largest error of a finished robot [m].

    Returns:
        ``(safe_rate, finish_rate, robot_success_rate)``, each ``(k,)``.
    """
    k, n = error.shape
    out = np.zeros((3, k))
    for q in range(k):
        for i in range(n):
            safe = unsafe[q, i] == 0.0
            done = error[q, i] <= tolerance
            out[0, q] += 1.0 if safe else 0.0
            out[1, q] += 1.0 if done else 0.0
            out[2, q] += 1.0 if safe and done else 0.0
    return out[0] / n, out[1] / n, out[2] / n

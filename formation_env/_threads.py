"""numba's threading layer, chosen once at ``import formation_env``.

numba picks its threading layer at the first ``prange`` launch; on Linux its default
order picks ``omp`` (GNU OpenMP). That layer shares ``libgomp`` with torch, and its
start-up calls ``omp_set_num_threads(NUMBA_NUM_THREADS)`` on the calling thread:
torch's thread count (``torch.get_num_threads()`` reads the same OpenMP setting)
silently goes back to every core, even after ``torch.set_num_threads(1)``. A tiny
policy network on two OpenMP threads beside any other busy process then spends
most of its time in OpenMP barriers: measured here 8x to 60x slower inference
(``vector_env(16, scenario="crowd30")`` with the general PPO model).

The ``workqueue`` layer has its own pthread pool that sleeps on condition variables
and never touches OpenMP, so torch keeps the thread count it was given. Its
workers do not run the caller's thread, though: each ``prange`` launch hands the
work to a worker and waits, which under load costs more than the kernel itself at
small batches. :func:`use_prange` therefore keeps one-thread cores on the serial
kernels (the same bits) until a batch is large enough to pay for the hand-off, and
the task kernel's ``prange`` entry (``formation_env.kernel.task_parallel``) runs
its serial form in the caller whenever the calling thread has one numba thread: the
serial kernels run without reference counting and are as fast as the ``prange``
body there, so the rule now matters only for a dynamics model's kernels.

A layer the user chose (``NUMBA_THREADING_LAYER``, or ``numba.config`` before the
first launch) is kept as it is.
"""

from __future__ import annotations

import os

import numba

__all__ = ["configure", "threading_layer", "use_prange", "ONE_THREAD_PRANGE_MIN"]

LAYER = "workqueue"
"""The layer chosen when the user has not chosen one."""

ONE_THREAD_PRANGE_MIN = 1024
"""Robots in a batch (``num_envs * n``) from which one thread runs the ``prange``
kernels under the ``workqueue`` layer. Below it the hand-off to a worker costs more
than numba's better code for ``prange`` loops gains. Measured on a lightly loaded
machine (serial vs ``prange`` agent-steps/s): 1.77 vs 1.11 M at 64 x 3, 2.27 vs 2.02 M
at 128 x 3, 2.84 vs 2.53 M at 64 x 10 and 2.01 vs 1.65 M at 16 x 30, but 2.91 vs
4.73 M at 512 x 3, 3.36 vs 3.72 M at 128 x 10, 3.09 vs 6.13 M at 1024 x 3 and 3.13 vs
7.84 M at 8192 x 3. Under heavy load the crossover moved up (0.1x to 0.7x at 64 to
1024 teams of 10)."""


def _launched() -> bool:
    """Whether numba has already fixed its threading layer in this process."""
    from numba.np.ufunc import parallel

    return bool(parallel._is_initialized)


def configure() -> str:
    """Choose ``workqueue`` unless the user chose a layer or one is running.

    The environment variable is set too (if absent): numba re-reads its
    configuration from the environment when it compiles, and worker processes
    (the benchmark's, the trainer's) inherit the choice.

    Returns:
        The layer numba will use (or uses), as far as it is known now.
    """
    if _launched():
        return threading_layer()
    chosen = os.environ.get("NUMBA_THREADING_LAYER")
    if chosen is None and str(numba.config.THREADING_LAYER).lower() == "default":
        os.environ["NUMBA_THREADING_LAYER"] = LAYER
        numba.config.THREADING_LAYER = LAYER
        return LAYER
    return str(chosen or numba.config.THREADING_LAYER).lower()


def threading_layer() -> str:
    """The layer numba runs (or, before its first launch, the configured one)."""
    if _launched():
        return numba.threading_layer()
    return str(numba.config.THREADING_LAYER).lower()


def use_prange(num_envs: int, n_agents: int, num_threads: int, min_envs: int) -> bool:
    """Whether a core runs the ``prange`` kernels (both kinds give the same bits).

    Args:
        num_envs: environments in the batch.
        n_agents: robots per environment.
        num_threads: numba threads the core was asked for.
        min_envs: the batch size from which the ``prange`` kernels pay on one
            OpenMP thread (which runs the work in the caller's thread).

    Returns:
        ``True`` for the ``prange`` kernels.
    """
    if num_envs <= 1:
        return False
    if num_threads > 1:
        return True
    if threading_layer() in ("omp", "tbb"):
        return num_envs >= min_envs
    return num_envs * n_agents >= ONE_THREAD_PRANGE_MIN


# Before any kernel of the package can launch: ``formation_env/__init__.py`` imports
# this module first.
configure()

"""numba's threading layer, chosen once at ``import formation_env``.

numba picks its threading layer at the first ``prange`` launch; on Linux its default
order picks ``omp`` (GNU OpenMP). That layer shares ``libgomp`` with torch, and its
start-up calls ``omp_set_num_threads(NUMBA_NUM_THREADS)`` on the calling thread:
torch's thread count (``torch.get_num_threads()`` reads the same OpenMP setting)
silently goes back to every core, even after ``torch.set_num_threads(1)``. A tiny
policy network on two OpenMP threads beside any other busy process then spends
most of its time in OpenMP barriers: measured here 8x to 60x slower inference
(``vector_env(16, scenario="crowd30")`` with the general PPO model).

The ``tbb`` layer (Intel oneTBB, the ``tbb`` wheel that the package requires on
Linux x86-64) and the ``workqueue`` layer have their own thread pools and never touch
OpenMP, so torch keeps the thread count it was given. The package prefers ``tbb``:
``workqueue``'s workers sleep on a condition variable between launches and most
launches wait about half a millisecond for the second one to wake, as long as the
task kernel itself at 8192 teams of 3, so two threads ran a step no faster than one.
TBB's workers keep looking for work for a moment after a launch and the caller runs
a share of the loop itself (``benchmarks/speed.py --sections c``, "after a gap":
0.56 ms against 1.13 ms at every gap up to 1 ms). The pip wheel puts ``libtbb.so.12``
beside the interpreter's ``lib`` folder, where the dynamic loader does not look, so
:func:`_load_tbb` loads it by its path first; where it cannot (no wheel, too old a
TBB, another platform) ``workqueue`` is taken.

Either pool hands the work of a launch to other threads, which under load costs
more than the kernel itself at small batches. :func:`use_prange` therefore keeps
one-thread cores on the serial kernels (the same bits), which run without reference
counting (``_nrt=False``) and are as fast as the ``prange`` bodies or faster at
every batch size measured, so no one-thread core (the default) ever starts a pool.

A layer the user chose (``NUMBA_THREADING_LAYER``, or ``numba.config`` before the
first launch) is kept as it is.
"""

from __future__ import annotations

import ctypes
import os
import threading
from importlib import metadata

import numba

__all__ = ["PARALLEL_LOCK", "configure", "threading_layer", "use_prange"]

LAYERS = ("tbb", "workqueue")
"""The layers chosen when the user has not chosen one, in order of preference."""
TBB_LIBRARY = "libtbb.so.12"
"""The library numba's TBB layer links against (its Linux soname)."""
PARALLEL_LOCK = threading.Lock()
"""Held while a core's ``prange`` kernel runs: another Python thread runs the serial
one (``workqueue`` must not be entered from two threads at once)."""

ONE_THREAD_SERIAL_RATES = {
    (64, 3): (3.19, 1.41),
    (128, 10): (6.05, 3.93),
    (1024, 3): (8.77, 5.63),
    (1024, 10): (7.37, 5.37),
    (8192, 3): (9.59, 8.98),
    (8192, 10): (6.98, 6.97),
}
"""Why one thread always takes the serial kernels: M agent-steps/s of
``vector_env(B, n_agents=n)`` on one thread, ``(B, n): (serial, prange)``, with the
serial kernels compiled without reference counting (best of 5, 2-core machine at
load 2.4). Before ``_nrt=False`` the serial loop was 3x slower and the ``prange``
kernels won from 1024 robots."""


def _launched() -> bool:
    """Whether numba has already fixed its threading layer in this process."""
    from numba.np.ufunc import parallel

    return bool(parallel._is_initialized)


def _load_tbb() -> bool:
    """Whether numba's TBB layer can run here, loading the ``tbb`` wheel's library.

    Loaded with ``RTLD_GLOBAL`` by its path, the library satisfies the soname that
    numba's ``tbbpool`` extension asks the loader for. Nothing is started: a pool
    starts at the first ``prange`` launch.
    """
    try:
        files = metadata.files("tbb") or []
    except metadata.PackageNotFoundError:
        files = []
    for file in files:
        if file.name == TBB_LIBRARY:
            try:
                ctypes.CDLL(str(file.locate()), mode=ctypes.RTLD_GLOBAL)
            except OSError:
                return False
            break
    try:
        from numba.np.ufunc import parallel

        parallel._check_tbb_version_compatible()  # ImportError: too old a TBB
        from numba.np.ufunc import tbbpool  # noqa: F401
    except (ImportError, OSError):
        return False
    return True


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
        layer = LAYERS[0] if _load_tbb() else LAYERS[1]
        os.environ["NUMBA_THREADING_LAYER"] = layer
        numba.config.THREADING_LAYER = layer
        return layer
    if str(chosen or numba.config.THREADING_LAYER).lower() == LAYERS[0]:
        _load_tbb()  # the user's choice: make it loadable as well
    return str(chosen or numba.config.THREADING_LAYER).lower()


def threading_layer() -> str:
    """The layer numba runs (or, before its first launch, the configured one)."""
    if _launched():
        return numba.threading_layer()
    return str(numba.config.THREADING_LAYER).lower()


def use_prange(num_envs: int, num_threads: int) -> bool:
    """Whether a core runs the ``prange`` kernels (both kinds give the same bits).

    Args:
        num_envs: environments in the batch.
        num_threads: numba threads the core was asked for.

    Returns:
        ``True`` for the ``prange`` kernels: more than one thread and more than one
        environment to spread over them (one thread always runs the serial kernels,
        :data:`ONE_THREAD_SERIAL_RATES`).
    """
    return num_envs > 1 and num_threads > 1


# Before any kernel of the package can launch: ``formation_env/__init__.py`` imports
# this module first.
configure()

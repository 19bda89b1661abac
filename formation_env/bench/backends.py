"""Where chunks run: in this process, in local worker processes, or as Ray tasks.

Every backend calls :func:`~formation_env.bench.runner.run_chunk` on the same chunks
and hands every message to the same ``handle`` callback in this process, which alone
writes the output files. Chunks are the same whatever the backend, so results are too;
only the order in which episodes arrive (and the timing fields) differ.

* ``serial``: one process; messages are handled as they happen.
* ``local`` with ``workers > 1``: a pool of spawned processes; workers stream messages
  through a queue, so each episode is written the moment it finishes.
* ``ray``: one Ray task per chunk on a running cluster (``address``) or on a local Ray
  instance; a task returns its messages when the chunk ends, so an interrupt loses at
  most the chunks in flight (they are re-run by ``--resume``).
"""

from __future__ import annotations

import contextlib
import os
import queue as queue_module
import sys
from collections.abc import Callable, Iterator, Sequence

from formation_env.bench.runner import Chunk, Message, run_chunk

__all__ = ["run_serial", "run_processes", "run_ray", "BACKENDS"]

BACKENDS = ("local", "ray")

Handler = Callable[[Message], None]

# Native thread pools (BLAS, OpenMP, torch) default to every core; with one worker per
# core they would oversubscribe the machine and slow everything down.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    saved = {key: os.environ.get(key) for key in _THREAD_VARS}
    for key in _THREAD_VARS:
        os.environ.setdefault(key, "1")
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_serial(chunks: Sequence[Chunk], handle: Handler) -> None:
    """Run the chunks one after the other in this process."""
    for chunk in chunks:
        run_chunk(chunk, handle)


_worker_queue = None


def _init_worker(message_queue) -> None:  # noqa: ANN001 - a multiprocessing queue
    global _worker_queue
    _worker_queue = message_queue


def _run_in_worker(chunk: Chunk) -> None:
    run_chunk(chunk, _worker_queue.put)


def run_processes(chunks: Sequence[Chunk], handle: Handler, workers: int) -> None:
    """Run the chunks on ``workers`` local processes (spawned, so portable and clean).

    Raises:
        KeyboardInterrupt: passed on after the pool is stopped; episodes written so far
            stay written.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if not chunks:
        return
    context = multiprocessing.get_context("spawn")
    messages = context.Queue()
    expected = {chunk.chunk_id for chunk in chunks}
    with _single_threaded_children():
        executor = ProcessPoolExecutor(
            max_workers=min(workers, len(chunks)),
            mp_context=context,
            initializer=_init_worker,
            initargs=(messages,),
        )
    try:
        futures = {executor.submit(_run_in_worker, chunk): chunk for chunk in chunks}
        while expected:
            try:
                message = messages.get(timeout=0.2)
            except queue_module.Empty:
                # A worker that died (killed, out of memory) never sends "done": report
                # its chunk as failed instead of waiting for it forever.
                for future, chunk in futures.items():
                    if (
                        chunk.chunk_id in expected
                        and future.done()
                        and future.exception()
                    ):
                        expected.discard(chunk.chunk_id)
                        handle(
                            (
                                "error",
                                (
                                    chunk.chunk_id,
                                    f"worker failed: {future.exception()!r}",
                                ),
                            )
                        )
                continue
            kind, payload = message
            if kind == "done":
                expected.discard(payload)
            elif kind == "error":
                expected.discard(payload[0])
            handle(message)
    except BaseException:
        executor.shutdown(wait=False, cancel_futures=True)
        raise
    executor.shutdown(wait=True)


def _ray_chunk(chunk: Chunk) -> list[Message]:
    out: list[Message] = []
    run_chunk(chunk, out.append)
    return out


def run_ray(
    chunks: Sequence[Chunk], handle: Handler, address: str | None, workers: int | None
) -> None:
    """Run each chunk as a Ray task.

    Uses the Ray instance this process is already connected to, else connects to
    ``address`` (``"auto"`` or ``"ray://host:10001"``), else starts a local one with
    ``workers`` CPUs whose workers see this process's ``sys.path`` (as local worker
    processes do). Every node of a cluster needs ``formation-env`` and the
    controllers' packages installed (or shipped with a Ray ``runtime_env`` given to
    your own ``ray.init`` before the run).

    Raises:
        ImportError: Ray is not installed (``pip install "formation-env[ray]"``).
    """
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            "--backend ray needs Ray: pip install 'formation-env[ray]'"
        ) from error
    if not chunks:
        return
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            # A user's own `module:Class` controller must import in the Ray workers
            # as it does here.
            path = os.pathsep.join(
                dict.fromkeys([os.getcwd(), *filter(None, sys.path)])
            )
            ray.init(
                num_cpus=workers,
                include_dashboard=False,
                runtime_env={"env_vars": {"PYTHONPATH": path}},
            )
    task = ray.remote(num_cpus=1)(_ray_chunk)
    pending = {task.remote(chunk): chunk for chunk in chunks}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                chunk = pending.pop(ref)
                try:
                    messages = ray.get(ref)
                except Exception as error:  # noqa: BLE001 - a lost task fails its chunk only
                    messages = [
                        ("error", (chunk.chunk_id, f"ray task failed: {error!r}"))
                    ]
                for message in messages:
                    handle(message)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise

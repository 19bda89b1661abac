"""Where chunks run: in this process, in local worker processes, or as Ray tasks.

Every backend calls :func:`~formation_env.bench.runner.run_chunk` on the same chunks
and hands every message to the same ``handle`` callback in this process, which alone
writes the output files. Chunks are the same whatever the backend, so results are too;
only the order in which episodes arrive (and the timing fields) differ.

* ``local``: spawned worker processes, even for one worker: a controller that kills
  its process (a segfault in native code, ``os._exit``) fails its row only. Workers
  stream messages through a queue, so each episode is written the moment it
  finishes. Metrics registered in this process
  (:func:`formation_env.metrics.register_metric`) are registered in every worker
  too, so the worker count never changes the records; so are scenarios registered in
  this process (:func:`formation_env.scenarios.register_scenario`). Workers end
  with their parent, even a parent killed with SIGKILL: on Linux the kernel sends
  them SIGKILL (``PR_SET_PDEATHSIG``); elsewhere they notice at their next message
  or within a second when idle.
* ``ray``: one Ray task per chunk on a running cluster (``address``) or on a local Ray
  instance; a task returns its messages when the chunk ends, so an interrupt loses at
  most the chunks in flight (they are re-run by ``--resume``).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import queue as queue_module
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from formation_env.bench.runner import Chunk, Message, run_chunk

__all__ = [
    "run_processes",
    "run_ray",
    "BACKENDS",
    "user_registrations",
    "register_user",
    "single_threaded_children",
]

BACKENDS = ("local", "ray")

Handler = Callable[[Message], None]

# Native thread pools (BLAS, OpenMP, torch) default to every core; with one worker per
# core they would oversubscribe the machine and slow everything down.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """Processes started in this block get one thread per native pool (unless set)."""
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


_PR_SET_PDEATHSIG = 1
"""``prctl`` option of Linux: a signal sent to this process when its parent dies."""
_ORPHAN_EXIT = 70
"""Exit status of a worker that found its parent gone."""


def _die_with_parent(parent_pid: int) -> None:
    """Make this worker process end when ``parent_pid`` (its parent) ends."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass  # no prctl: the checks of _orphaned() remain
    _exit_if_orphaned(parent_pid)  # the parent may have died before prctl


def _exit_if_orphaned(parent_pid: int) -> None:
    # A dead parent's children are adopted: their parent id changes.
    if os.getppid() != parent_pid:
        os._exit(_ORPHAN_EXIT)


def _user_metrics() -> bytes | None:
    """The metrics registered in this process, pickled for the workers (or None)."""
    from formation_env.metrics import user_metrics

    metrics = user_metrics()
    return _pickled(metrics, "metrics", [m.name for m in metrics], "step functions")


def _user_scenarios() -> bytes | None:
    """The scenarios registered in this process beyond the shipped ones, pickled."""
    from formation_env.scenarios import CANONICAL, SCENARIOS

    scenarios = [s for name, s in SCENARIOS.items() if name not in CANONICAL]
    names = [s.name for s in scenarios]
    return _pickled(scenarios, "scenarios", names, "start functions and hooks")


def _pickled(items: Any, what: str, names: list[str], code: str) -> bytes | None:
    """``items`` pickled for the worker processes, or ``None`` when there are none."""
    if not items:
        return None
    # cloudpickle (a dependency of gymnasium) also carries a lambda defined in a
    # script or a test, which the standard pickle cannot.
    import cloudpickle

    try:
        return cloudpickle.dumps(items)
    except Exception as error:  # noqa: BLE001 - any pickling failure is reported
        raise ValueError(
            f"the registered {what} {names} cannot be sent to the worker processes "
            f"({type(error).__name__}: {error}); define their {code} in an "
            f"importable module"
        ) from error


def user_registrations() -> tuple[bytes | None, bytes | None]:
    """The metrics and scenarios registered in this process, pickled for a child.

    Raises:
        ValueError: one of them cannot be pickled (the message names it and the fix).
    """
    return _user_metrics(), _user_scenarios()


def register_user(metrics: bytes | None, scenarios: bytes | None) -> None:
    """Register in a child process what :func:`user_registrations` sent."""
    _register(metrics)
    _register_scenarios(scenarios)


def _register_scenarios(scenarios: bytes | None) -> None:
    """Register in this worker the scenarios of the parent that it lacks."""
    if scenarios is None:
        return
    import pickle

    from formation_env.scenarios import SCENARIOS, register_scenario

    for scenario in pickle.loads(scenarios):
        # A script's own registration may have run again on import (spawn).
        if scenario.name not in SCENARIOS:
            register_scenario(scenario)


def _register(metrics: bytes | None) -> None:
    """Register in this worker the metrics of the parent that it lacks."""
    if metrics is None:
        return
    import pickle

    from formation_env.metrics import episode_metrics, register_metric

    known = {metric.name: metric for metric in episode_metrics()}
    for metric in pickle.loads(metrics):
        if metric.name not in known:
            register_metric(metric)
        elif known[metric.name].step is None:  # a built-in the parent replaced
            register_metric(metric, replace=True)


def _died(exitcode: int | None) -> str:
    """Why a worker process ended, in words."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "an unknown signal"
        return f"worker process died (killed by signal {-exitcode}, {name})"
    return f"worker process died (exit code {exitcode})"


def _worker_main(
    tasks: Any,
    messages: Any,
    parent_pid: int,
    metrics: bytes | None = None,
    scenarios: bytes | None = None,
) -> None:
    _die_with_parent(parent_pid)
    register_user(metrics, scenarios)
    # Ctrl-C reaches the whole process group; the parent alone decides what happens
    # (it stops the workers), so a worker never dies half-way through a message.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def send(message: Message) -> None:
        _exit_if_orphaned(parent_pid)
        messages.put(message)

    while True:
        try:
            chunk = tasks.get(timeout=1.0)
        except queue_module.Empty:
            _exit_if_orphaned(parent_pid)
            continue
        if chunk is None:
            return
        run_chunk(chunk, send)


def run_processes(chunks: Sequence[Chunk], handle: Handler, workers: int) -> None:
    """Run the chunks on ``workers`` local processes (spawned, so portable and clean).

    The parent hands each worker one chunk at a time and workers stream their
    messages back. A worker that dies (a crash in native code, out of memory,
    killed) is replaced; its chunk runs once more on a fresh worker and, if that
    dies too, is reported as failed: the other chunks go on.

    Raises:
        KeyboardInterrupt: passed on after the workers are stopped; episodes written
            so far stay written.
    """
    import multiprocessing

    if not chunks:
        return
    metrics, scenarios = user_registrations()
    context = multiprocessing.get_context("spawn")
    messages = context.Queue()
    queue = list(reversed(chunks))  # pop() takes the next one
    unfinished = {chunk.chunk_id for chunk in chunks}
    retried: set[int] = set()
    # One task queue per worker, so the parent always knows who holds which chunk.
    slots: list[dict[str, Any]] = []

    def feed(slot: dict[str, Any]) -> None:
        slot["chunk"] = queue.pop() if queue else None
        slot["tasks"].put(slot["chunk"])

    def start(slot: dict[str, Any]) -> None:
        slot["tasks"] = context.Queue()
        with single_threaded_children():
            slot["process"] = context.Process(
                target=_worker_main,
                args=(slot["tasks"], messages, os.getpid(), metrics, scenarios),
                daemon=True,
            )
            slot["process"].start()
        feed(slot)

    try:
        for _ in range(min(workers, len(chunks))):
            slots.append({})
            start(slots[-1])
        while unfinished:
            try:
                kind, payload = messages.get(timeout=0.2)
            except queue_module.Empty:
                for slot in slots:
                    process, chunk = slot["process"], slot["chunk"]
                    if process.exitcode is None or chunk is None:
                        continue
                    if chunk.chunk_id in retried:
                        unfinished.discard(chunk.chunk_id)
                        reason = _died(process.exitcode)
                        handle(("error", (chunk.chunk_id, reason)))
                    else:
                        retried.add(chunk.chunk_id)
                        queue.append(chunk)
                    start(slot)
                continue
            handle((kind, payload))
            if kind in ("done", "error"):
                chunk_id = payload if kind == "done" else payload[0]
                unfinished.discard(chunk_id)
                for slot in slots:
                    if slot["chunk"] is not None and slot["chunk"].chunk_id == chunk_id:
                        feed(slot)
        # Every worker has been sent its stop signal (feed() with no chunk left).
        for slot in slots:
            slot["process"].join(timeout=10)
    finally:
        for slot in slots:
            process = slot.get("process")
            if process is not None and process.is_alive():
                process.terminate()
                process.join()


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

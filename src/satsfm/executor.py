"""Where independent work runs: in this process one item after another (``LocalExecutor``), in processes
of this machine (``PoolExecutor``), or as Ray tasks (``satsfm.scaleout.RayExecutor``). All give the same
results; only their order of completion differs, so callers key what they keep by the item's index.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any, Protocol, TypeVar

from satsfm.errors import SatsfmError

Item = TypeVar("Item")
Result = TypeVar("Result")


class Executor(Protocol):
    name: str

    def map(self, fn: Callable[[Any, Item], Result], shared: Any,
            items: Sequence[Item]) -> Iterator[tuple[int, Result]]:  # fmt: skip
        """``fn(shared, item)`` for every item, yielded as ``(index, result)`` as each completes. ``shared``
        is sent once to where the work runs (Ray: its object store), ``fn`` is a module-level function."""
        ...


class LocalExecutor:
    """Every item in this process, in order."""

    name = "local"

    def map(self, fn: Callable[[Any, Item], Result], shared: Any,
            items: Sequence[Item]) -> Iterator[tuple[int, Result]]:  # fmt: skip
        for index, item in enumerate(items):
            yield index, fn(shared, item)


THREAD_LIMITS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""The thread pools a ``PoolExecutor`` worker holds to one thread (with OpenCV's), so that its processes
share the CPUs instead of each starting a thread per core."""

_shared_in_worker: list[Any] = []
"""In a ``PoolExecutor`` worker: the shared input of the map it serves."""


@contextmanager
def _one_thread_environment() -> Iterator[None]:
    """``THREAD_LIMITS`` at one thread in this process's environment while it lasts: the environment that
    processes started meanwhile (the fork server and the workers) begin with, before they import numpy."""
    saved = {name: os.environ.get(name) for name in THREAD_LIMITS}
    os.environ.update({name: "1" for name in THREAD_LIMITS})
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name)
            else:
                os.environ[name] = value


PARENT_CHECK_S = 1.0
"""How often a ``PoolExecutor`` worker checks that the process whose pool it serves is still there."""


def _start_worker(shared_pickled: bytes, parent_pid: int) -> None:
    """A worker's start: OpenCV held to one thread, the watch on its pool's process started, the shared
    input unpickled."""
    import cv2

    cv2.setNumThreads(1)
    threading.Thread(target=_end_with, args=(parent_pid,), name="end-with-parent", daemon=True).start()
    _shared_in_worker.append(pickle.loads(shared_pickled))


def _end_with(parent_pid: int) -> None:
    """Ends this worker once process ``parent_pid`` is gone: a pool whose process was killed has no one to
    tell its workers, which would otherwise wait for items for ever (and keep its fork server alive)."""
    while True:
        time.sleep(PARENT_CHECK_S)
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # there, though not ours to signal
            pass


def _pool_task(fn: Callable[[Any, Item], Result], item: Item) -> Result:
    return fn(_shared_in_worker[0], item)


WORKER_MEMORY_BYTES = 2**29
"""What ``worker_pool(0)`` counts for each worker, about twice the peak of a classical cross-view worker
on a 60-view campus (240 MB): it starts no more workers than the memory available holds."""


def _usable_cpus() -> int:
    """The CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _available_memory_bytes() -> int | None:
    """Linux's ``MemAvailable``; None where there is no ``/proc/meminfo``."""
    try:
        with open("/proc/meminfo") as lines:
            return next(int(line.split()[1]) * 1024 for line in lines if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError, IndexError):
        return None


def worker_pool(workers: int) -> PoolExecutor:
    """A ``PoolExecutor`` of ``workers`` processes; 0: one per CPU this process may use, no more than the
    available memory holds at ``WORKER_MEMORY_BYTES`` each."""
    if workers < 0:
        raise SatsfmError(f"workers must be 0 (one per CPU) or more, got {workers}")
    if workers == 0:
        available = _available_memory_bytes()
        workers = _usable_cpus() if available is None else max(1, min(_usable_cpus(), available // WORKER_MEMORY_BYTES))
    return PoolExecutor(workers)


class PoolExecutor:
    """Items in ``workers`` processes of this machine, started for each map (``forkserver``, or ``spawn``
    where there is none: the workers inherit no threads of this one), each sent the map's shared input
    once; one item, or one worker, runs in this process."""

    name = "pool"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise SatsfmError(f"workers must be at least 1, got {workers}")
        self.workers = workers

    def map(self, fn: Callable[[Any, Item], Result], shared: Any,
            items: Sequence[Item]) -> Iterator[tuple[int, Result]]:  # fmt: skip
        workers = min(self.workers, len(items))
        if workers <= 1:
            yield from LocalExecutor().map(fn, shared, items)
            return
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"  # Windows
        context = multiprocessing.get_context(method)
        if method == "forkserver":
            multiprocessing.set_forkserver_preload([fn.__module__])  # imported once, by the server workers fork from
        try:
            with ProcessPoolExecutor(workers, context, _start_worker, (pickle.dumps(shared), os.getpid())) as pool:
                try:
                    with _one_thread_environment():  # the workers start at their first items
                        pending = {pool.submit(_pool_task, fn, item): i for i, item in enumerate(items)}
                    while pending:
                        done, _ = wait(pending, return_when=FIRST_COMPLETED)
                        for future in done:
                            yield pending.pop(future), future.result()
                finally:  # an item failed or the caller stopped: the items not started are not run
                    pool.shutdown(cancel_futures=True)
        except (BrokenProcessPool, BrokenPipeError, EOFError):
            raise SatsfmError(
                f"a worker process of {fn.__name__} died: out of memory, or started from a script without "
                "`if __name__ == '__main__':` (Python's multiprocessing needs it); run again to resume, or with "
                "one worker") from None  # fmt: skip

"""Ray as the executor (``satsfm.executor``): independent work as Ray tasks, on a local cluster this
process starts and stops or on an existing one (``satsfm[ray]``).

A map's shared input goes once into Ray's object store (``ray.put``) and each worker reads it from there
once, for all the tasks of that map it runs;
a task whose worker dies is retried by Ray (``max_retries``). Each task asks for one CPU and its worker
keeps to it: Ray holds the OpenMP and BLAS pools to one thread, ``_task`` OpenCV's (which would
otherwise start one thread per core of the machine).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from types import TracebackType
from typing import Any, TypeVar

import cv2

from satsfm.errors import SatsfmError

log = logging.getLogger(__name__)

Item = TypeVar("Item")
Result = TypeVar("Result")

MAX_RETRIES = 3
"""How often Ray retries a task whose worker died."""

TASK_CPUS = 1
"""The CPUs each task asks for, and the threads its worker's libraries use."""

_shared_in_worker: dict[str, Any] = {}
"""In a worker process: the shared input of the map its tasks belong to, read from the object store once."""


def _task(fn: Callable[[Any, Item], Result], shared_box: list, item: Item) -> Result:
    """One item in a worker: the shared input (its reference boxed in a list, so that Ray leaves it a
    reference) read once per worker and kept for the map's other items."""
    (ref,) = shared_box
    key = ref.hex()
    if key not in _shared_in_worker:
        cv2.setNumThreads(TASK_CPUS)
        _shared_in_worker.clear()
        _shared_in_worker[key] = _ray().get(ref)
    return fn(_shared_in_worker[key], item)


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SatsfmError("the ray executor needs Ray: pip install 'satsfm[ray]'") from None
    return ray


class RayExecutor:
    """Tasks on a Ray cluster: ``address`` an existing one's, else a local cluster of ``workers`` CPUs that
    lives from ``__enter__`` to ``__exit__``. Inside a Ray task (a site's run submitting its images) it uses
    the cluster that task runs on."""

    name = "ray"

    def __init__(self, workers: int = 2, address: str | None = None) -> None:
        self.workers, self.address = workers, address
        self._started = False

    def __enter__(self) -> RayExecutor:
        ray = _ray()
        if not ray.is_initialized():
            try:
                if self.address is None:
                    ray.init(num_cpus=self.workers, include_dashboard=False, logging_level=logging.WARNING,
                             log_to_driver=False)  # fmt: skip
                else:
                    ray.init(address=self.address, logging_level=logging.WARNING, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = "a local cluster" if self.address is None else f"the cluster at {self.address}"
                raise SatsfmError(f"cannot start Ray on {where}: {exc}") from None
            self._started = True
            log.info("ray: %s, %d CPU(s)", "local cluster" if self.address is None else self.address,
                     int(ray.cluster_resources().get("CPU", 0)))  # fmt: skip
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        if self._started:
            _ray().shutdown()
            self._started = False

    def map(self, fn: Callable[[Any, Item], Result], shared: Any,
            items: Sequence[Item]) -> Iterator[tuple[int, Result]]:  # fmt: skip
        if not items:
            return
        ray = _ray()
        shared_box = [ray.put(shared)]
        task = ray.remote(num_cpus=TASK_CPUS, max_retries=MAX_RETRIES)(_task).options(name=fn.__name__)
        pending = {task.remote(fn, shared_box, item): index for index, item in enumerate(items)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)

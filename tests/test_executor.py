"""``satsfm.executor``: the same results in this process and in worker processes, and a worker's failure as
one line."""

import os

import pytest

from satsfm import executor
from satsfm.cli import main
from satsfm.errors import SatsfmError
from satsfm.executor import LocalExecutor, PoolExecutor, worker_pool


def _scaled_with_pid(factor: float, item: float) -> tuple[float, int]:
    return factor * item, os.getpid()


def _refused_or_dead(limit: float, item: float) -> float:
    if item == limit:
        raise SatsfmError(f"item {item} refused")
    if item > limit:
        os._exit(1)  # the worker dies, as the kernel's OOM killer would end it
    return item


def test_two_worker_processes_give_the_local_results_by_index():
    items = [float(i) for i in range(12)]
    local = dict(LocalExecutor().map(_scaled_with_pid, 3.0, items))
    pooled = dict(PoolExecutor(2).map(_scaled_with_pid, 3.0, items))
    assert sorted(pooled) == list(range(12))
    assert [pooled[i][0] for i in range(12)] == [local[i][0] for i in range(12)] == [3.0 * i for i in range(12)]
    pids = {pid for _, pid in pooled.values()}
    assert 1 <= len(pids) <= 2 and os.getpid() not in pids  # in the workers, none in this process
    assert {pid for _, pid in local.values()} == {os.getpid()}


def test_one_item_or_one_worker_runs_in_this_process():
    assert dict(PoolExecutor(4).map(_scaled_with_pid, 2.0, [5.0])) == {0: (10.0, os.getpid())}
    assert {pid for _, pid in dict(PoolExecutor(1).map(_scaled_with_pid, 1.0, [1.0, 2.0])).values()} == {os.getpid()}


def test_an_items_error_and_a_dead_worker_reach_the_caller_as_one_line():
    with pytest.raises(SatsfmError, match=r"^item 2.0 refused$"):
        dict(PoolExecutor(2).map(_refused_or_dead, 2.0, [0.0, 1.0, 2.0]))
    with pytest.raises(SatsfmError, match=r"^a worker process of _refused_or_dead died") as died:
        dict(PoolExecutor(2).map(_refused_or_dead, 5.0, [0.0, 1.0, 6.0, 2.0]))
    assert "\n" not in str(died.value)
    with pytest.raises(SatsfmError, match="workers must be at least 1, got 0"):
        PoolExecutor(0)


def test_workers_zero_is_one_per_cpu_the_memory_holds_and_a_negative_count_a_one_line_error(
    tmp_path, capsys, monkeypatch
):
    assert worker_pool(3).workers == 3
    monkeypatch.setattr(executor, "_usable_cpus", lambda: 16)  # a machine of 16 CPUs ...
    monkeypatch.setattr(executor, "_available_memory_bytes", lambda: 3.5 * executor.WORKER_MEMORY_BYTES)
    assert worker_pool(0).workers == 3  # ... with the memory of three workers available
    monkeypatch.setattr(executor, "_available_memory_bytes", lambda: None)
    assert worker_pool(0).workers == 16
    monkeypatch.undo()
    available = executor._available_memory_bytes()
    assert available is not None and available > 0  # this machine's /proc/meminfo read
    assert main(["crossview", str(tmp_path), "--out", str(tmp_path / "out"), "--workers", "-1"]) == 2
    assert capsys.readouterr().err.strip() == "satsfm: error: workers must be 0 (one per CPU) or more, got -1"


def test_only_a_backend_whose_images_take_seconds_gets_worker_processes_by_default():
    from satsfm.crossview.config import CrossviewConfig
    from satsfm.crossview.pipeline import default_executor

    for backend in ("classical", "classical+gps", "ensemble"):
        pool = default_executor(CrossviewConfig(backend=backend), 2)
        assert isinstance(pool, PoolExecutor) and pool.workers == 2
    for backend in ("simulated", "learned", "gps"):
        assert default_executor(CrossviewConfig(backend=backend), 2) is None
    with pytest.raises(SatsfmError, match="workers must be 0 .one per CPU. or more, got -2"):
        default_executor(CrossviewConfig(backend="simulated"), -2)

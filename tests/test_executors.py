"""Executors: the same results from serial, pool and Ray; retries; failures become data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from experiments.run.executors import Executor, ExecutorConfig, Task


def square_plus_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is bad\nsecond line")
    return x


def flaky(marker_dir: str, x: int) -> int:
    """Fails the first time it sees x (leaving a marker file), succeeds after."""
    marker = Path(marker_dir) / f"{x}.seen"
    if not marker.exists():
        marker.write_text("")
        raise RuntimeError("first attempt fails")
    return x


def die_once(marker_dir: str, x: int) -> int:
    """Kills its worker process the first time (as a segfaulting simulator would)."""
    marker = Path(marker_dir) / f"die{x}.seen"
    if x == 1 and not marker.exists():
        marker.write_text("")
        os._exit(1)
    return x


def _collect(tasks, config, ray_temp_dir=None):
    results = {}
    with Executor(config, ray_temp_dir) as ex:
        ex.run(tasks, lambda r: results.__setitem__(r.task.id, r))
    return results


def test_serial_and_pool_give_identical_values():
    tasks = [Task(f"t{i}", square_plus_pid, (i,)) for i in range(12)]
    serial = _collect(tasks, ExecutorConfig(kind="serial"))
    pool = _collect(tasks, ExecutorConfig(kind="pool", workers=2))
    assert {k: v.value[0] for k, v in serial.items()} == {k: v.value[0] for k, v in pool.items()}
    assert len({v.value[1] for v in pool.values()} - {os.getpid()}) >= 1      # really other processes


@pytest.mark.parametrize("kind", ["serial", "pool"])
def test_a_failing_task_is_retried_then_reported(kind):
    res = _collect([Task(f"t{i}", fail_on_three, (i,)) for i in range(5)], ExecutorConfig(kind=kind, workers=2,
                                                                                          retries=2))
    assert [res[f"t{i}"].ok for i in range(5)] == [True, True, True, False, True]
    bad = res["t3"]
    assert bad.error == "ValueError: three is bad" and bad.attempts == 3 and "Traceback" in bad.detail


@pytest.mark.parametrize("kind", ["serial", "pool"])
def test_transient_failures_succeed_on_retry(kind, tmp_path):
    res = _collect([Task(f"t{i}", flaky, (str(tmp_path), i)) for i in range(4)], ExecutorConfig(kind=kind, workers=2))
    assert all(r.ok and r.attempts == 2 for r in res.values())


def test_a_dying_worker_does_not_stop_the_pool(tmp_path):
    res = _collect([Task(f"t{i}", die_once, (str(tmp_path), i)) for i in range(6)],
                   ExecutorConfig(kind="pool", workers=2, retries=2))
    assert sorted(r.value for r in res.values()) == list(range(6))


def test_ray_local_cluster_matches_serial(tmp_path):
    import sys

    from ray import cloudpickle
    # Ray workers cannot import this test module by name; ship its functions by value.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    tasks = [Task(f"t{i}", fail_on_three, (i,)) for i in range(6)]
    temp = tmp_path / "ray"
    ray_res = _collect(tasks, ExecutorConfig(kind="ray", workers=2, retries=1), ray_temp_dir=temp)
    serial = _collect(tasks, ExecutorConfig(kind="serial", retries=1))
    assert {k: (v.value, v.error) for k, v in ray_res.items()} == {k: (v.value, v.error) for k, v in serial.items()}
    assert temp.exists() and any(temp.iterdir())                    # Ray kept its files in the run folder


def test_one_executor_keeps_its_workers_across_batches():
    pids = []
    with Executor(ExecutorConfig(kind="pool", workers=2)) as ex:
        for batch in range(2):
            got = {}
            ex.run([Task(f"b{batch}t{i}", square_plus_pid, (i,)) for i in range(6)],
                   lambda r: got.__setitem__(r.task.id, r.value))
            pids.append({pid for _, pid in got.values()})
    assert len(pids[0] | pids[1]) <= 2               # no new worker processes for the second batch

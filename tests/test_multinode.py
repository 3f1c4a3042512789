"""A sweep across a local Ray cluster of several nodes, one of which is killed mid-run, finishes with the
serial run's tables: the lost node's tasks are retried on the node that is left."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
import trimesh

from experiments.cli import main
from experiments.run.executors import short_ray_dir

pytestmark = pytest.mark.slow

TABLES = ("objects", "grasps", "draws", "selection", "assets", "trials", "grasp_trials", "failures")


def _config(tmp: Path) -> Path:
    meshes = tmp / "objects"
    meshes.mkdir()
    trimesh.creation.box((0.04, 0.05, 0.06)).export(meshes / "block.stl")
    trimesh.creation.capsule(height=0.04, radius=0.022).export(meshes / "capsule.obj")
    path = tmp / "sweep.toml"
    # One task of 18 trials per (object, engine): 4 simulation tasks, long enough to be caught running.
    path.write_text(f"""
[objects]
paths = ["{meshes}"]
[label]
n_draws = 6
[label.sampler]
n_grasps = 12
[label.prepare.sdf]
resolution = 32
[selection]
grasps_per_object = 3
[simulation]
draws = 6
trials_per_task = 18
cache_dir = "{tmp / 'cache'}"
[executor]
kind = "serial"
[report]
bootstrap = 20
""")
    return path


def _tables(run: Path) -> dict[str, pd.DataFrame]:
    return {name: pq.read_table(run / f"{name}.parquet").to_pandas() for name in TABLES}


def _running_a_task(node) -> bool:
    """Whether one of the node's Ray workers (the children of its raylet) is executing a task: Ray
    titles a busy worker process "ray::<function>" (here the executor's _ray_call), an idle one
    "ray::IDLE"."""
    raylet = node.all_processes["raylet"][0].process.pid
    for proc in Path("/proc").iterdir():
        try:
            ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            busy = ppid == raylet and (proc / "cmdline").read_bytes().startswith(b"ray::_ray_call")
        except (OSError, ValueError, IndexError):     # not a process, or one that has just exited
            continue
        if busy:
            return True
    return False


def _kill_when_simulating(cluster, node, run: Path, killed: list, timeout: float = 600.0) -> None:
    """Kill ``node`` (SIGKILL, not a graceful stop) once both objects' assets are written (the tasks
    that follow are the simulation's) and the node is running one of them."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(list((run / "chunks" / "assets").glob("*.parquet"))) < 2:
        time.sleep(0.05)
    while time.monotonic() < deadline and not _running_a_task(node):
        time.sleep(0.01)
    cluster.remove_node(node, allow_graceful=False)
    killed.append(time.monotonic())


def test_a_sweep_across_two_nodes_survives_losing_one(tmp_path, capsys, monkeypatch):
    from ray.cluster_utils import Cluster
    config = _config(tmp_path)
    assert main(["sweep", str(config), "--out", str(tmp_path / "serial"), "--quiet"]) == 0
    serial = _tables(tmp_path / "serial")
    capsys.readouterr()

    # A head that runs no tasks and two one-CPU worker nodes (each its own raylet and object store, as
    # on two machines); Ray's session files in the test's folder.
    temp = short_ray_dir(tmp_path / "ray")
    # The cluster also writes its address under Ray's default temp folder: keep that one here too.
    monkeypatch.setenv("RAY_TMPDIR", str(temp))
    (temp / "ray").mkdir()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "temp_dir": str(temp),
                                                             "include_dashboard": False})
    try:
        workers = [cluster.add_node(num_cpus=1, temp_dir=str(temp)) for _ in range(2)]
        cluster.wait_for_nodes()
        run = tmp_path / "ray-run"
        killed: list = []
        killer = threading.Thread(target=_kill_when_simulating,
                                  args=(cluster, workers[0], run, killed), daemon=True)
        killer.start()
        started = time.monotonic()
        code = main(["sweep", str(config), "--out", str(run), "--quiet", "-v", "--set", "executor.kind=ray",
                     "--set", f"executor.address={cluster.address}"])
        finished = time.monotonic()
        killer.join(timeout=10)
    finally:
        cluster.shutdown()
    err = capsys.readouterr().err
    assert code == 0, err
    assert killed and started < killed[0] < finished                 # the node died during the sweep
    assert "Ray worker failed" in err and "retrying" in err           # and took running tasks with it
    for name, table in _tables(run).items():
        pd.testing.assert_frame_equal(table, serial[name], obj=name)
    assert serial["failures"].empty
    print(f"ray sweep on 2 worker nodes, one killed {killed[0] - started:.1f} s in: {finished - started:.1f} s; "
          f"retried: {err.count('retrying')} task attempt(s); tables identical to the serial run's")

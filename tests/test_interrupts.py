"""Every long command interrupted and run again: label, simulate into the same folder and into a new
one, sweep, plan, converge and db build, each stopped at several points by a terminal's Ctrl-C (SIGINT
to the whole process group) and by SIGKILL, then the same command again until it finishes. An
interrupted command ends with exit code 130 and one line, no traceback and no process left behind; the
rerun resumes (it says so) and its tables equal those of a run that was never interrupted."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
import trimesh

INTERRUPTED = "dexsim: error: interrupted; run the same command again to resume"
RUN_TABLES = ("objects", "grasps", "draws", "predictions", "selection", "trials", "grasp_trials", "failures")
LABEL = ["--grasps", "10", "--draws", "30", "--quiet", "--workers", "2", "--set", "prepare.sdf.resolution=32"]
SIM = ["--draws", "3", "--quiet", "--workers", "2"]


def _dexsim(args: list, cwd: Path) -> subprocess.Popen:
    # A shell's background job ignores SIGINT and its children inherit that: a terminal's command has it.
    return subprocess.Popen([sys.executable, "-m", "experiments.cli", *map(str, args)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _gone(group: int, timeout: float = 20.0) -> bool:
    """Whether every process of the group has exited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def interrupt(args: list, cwd: Path, watch: Path, pattern: str, count: int, sig: int) -> int:
    """Start ``args``, wait until ``count`` files match ``pattern`` under ``watch``, send ``sig`` to the
    command's process group and check how it ends. Returns how many files matched when it stopped."""
    proc = _dexsim(args, cwd)
    deadline = time.monotonic() + 600
    while proc.poll() is None and len(list(watch.glob(pattern))) < count and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, f"{args[0]} finished before {count} of {pattern} ({proc.communicate()[1][-500:]})"
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=300)
    assert _gone(proc.pid), "a worker outlived the command"
    if sig == signal.SIGINT:
        lines = err.strip().splitlines()
        assert proc.returncode == 130 and lines[-1] == INTERRUPTED and "Traceback" not in err, err[-2000:]
        assert sum("interrupted" in line for line in lines) == 1, err
    else:
        assert proc.returncode == -signal.SIGKILL
    return len(list(watch.glob(pattern)))


def finish(args: list, cwd: Path, code: int = 0) -> str:
    proc = _dexsim(args, cwd)
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == code, err[-3000:]
    return err


def _tables(run: Path, names=RUN_TABLES) -> dict[str, pd.DataFrame]:
    return {n: pd.read_parquet(run / f"{n}.parquet") for n in names if (run / f"{n}.parquet").exists()}


def _same_tables(run: Path, reference: Path, names=RUN_TABLES) -> None:
    ref = _tables(reference, names)
    got = _tables(run, names)
    assert set(got) == set(ref)
    for name, table in ref.items():
        pd.testing.assert_frame_equal(got[name], table, obj=name)


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("objects")
    trimesh.creation.box((0.04, 0.05, 0.06)).export(d / "block.stl")
    trimesh.creation.capsule(height=0.04, radius=0.022).export(d / "capsule.obj")
    trimesh.creation.cylinder(radius=0.025, height=0.08, sections=24).export(d / "can.stl")
    return d


@pytest.fixture(scope="module")
def labelled(meshes, tmp_path_factory) -> Path:
    """An uninterrupted label run (in this process: the executor does not change a table): the reference,
    and the runs simulate starts from."""
    from experiments.cli import main
    run = tmp_path_factory.mktemp("labelled") / "run"
    assert main(["label", str(meshes), "--out", str(run), *LABEL[:-4], "--executor", "serial", *LABEL[-2:]]) == 0
    return run


@pytest.fixture(scope="module")
def simulated(labelled, tmp_path_factory) -> tuple[Path, Path]:
    from experiments.cli import main
    tmp = tmp_path_factory.mktemp("simulated")
    run, cache = tmp / "run", tmp / "cache"
    shutil.copytree(labelled, run)
    assert main(["simulate", str(run), *SIM[:-2], "--executor", "serial", "--cache", str(cache)]) == 0
    return run, cache


def test_label_stopped_by_ctrl_c_says_one_line_and_resumes_to_the_same_tables(meshes, labelled, tmp_path):
    run = tmp_path / "run"
    args = ["label", meshes, "--out", run, *LABEL]
    interrupt(args, tmp_path, run, "chunks/label_objects/*.parquet", 1, signal.SIGINT)
    assert "resuming label: 1 of 3 objects already done" in finish(args, tmp_path)
    _same_tables(run, labelled)


@pytest.mark.slow
def test_label_interrupted_twice_resumes_to_the_same_tables(meshes, labelled, tmp_path):
    run = tmp_path / "run"
    args = ["label", meshes, "--out", run, *LABEL]
    first = interrupt(args, tmp_path, run, "chunks/label_objects/*.parquet", 1, signal.SIGKILL)
    interrupt(args, tmp_path, run, "chunks/label_objects/*.parquet", first + 1, signal.SIGINT)
    finish(args, tmp_path)
    _same_tables(run, labelled)


@pytest.mark.slow
def test_simulate_into_a_new_folder_interrupted_resumes_and_reruns(labelled, simulated, tmp_path):
    """The command of the first bug: `simulate RUN --out NEW` after an interrupt, and once more after it
    finished."""
    reference, cache = simulated
    new = tmp_path / "new"
    args = ["simulate", labelled, "--out", new, *SIM, "--cache", cache]
    interrupt(args, tmp_path, new, "chunks/sim/*.parquet", 1, signal.SIGINT)
    assert "resuming simulate:" in finish(args, tmp_path)
    _same_tables(new, reference)
    assert "simulate: already done" in finish(args, tmp_path)
    _same_tables(new, reference)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_simulate_in_its_own_folder_interrupted_at_several_points(labelled, simulated, tmp_path, sig):
    reference, cache = simulated
    run = tmp_path / "run"
    shutil.copytree(labelled, run)
    args = ["simulate", run, *SIM, "--cache", cache]
    done = interrupt(args, tmp_path, run, "chunks/sim/*.parquet", 1, sig)
    interrupt(args, tmp_path, run, "chunks/sim/*.parquet", done + 2, sig)
    assert "resuming simulate:" in finish(args, tmp_path)
    _same_tables(run, reference)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_simulate_into_a_new_folder_interrupted_at_several_points(labelled, simulated, tmp_path, sig):
    reference, cache = simulated
    new = tmp_path / "new"
    args = ["simulate", labelled, "--out", new, *SIM, "--cache", cache]
    # Before the labels were all taken over, then between simulation chunks.
    interrupt(args, tmp_path, new, "chunks/label_*/*.parquet", 1, sig)
    done = interrupt(args, tmp_path, new, "chunks/sim/*.parquet", 1, sig)
    interrupt(args, tmp_path, new, "chunks/sim/*.parquet", done + 2, sig)
    finish(args, tmp_path)
    _same_tables(new, reference)


def _sweep_config(tmp: Path, meshes: Path, cache: Path) -> Path:
    path = tmp / "sweep.toml"
    path.write_text(f"""
[objects]
paths = ["{meshes}"]
[label]
n_draws = 20
[label.sampler]
n_grasps = 10
[label.prepare.sdf]
resolution = 32
[selection]
grasps_per_object = 4
[simulation]
draws = 3
trials_per_task = 6
cache_dir = "{cache}"
[executor]
workers = 2
[report]
bootstrap = 20
videos = 0
""")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_sweep_interrupted_in_every_stage(meshes, tmp_path, sig):
    config = _sweep_config(tmp_path, meshes, tmp_path / "cache")
    reference, run = tmp_path / "reference", tmp_path / "run"
    finish(["sweep", config, "--out", reference, "--quiet"], tmp_path)
    args = ["sweep", config, "--out", run, "--quiet"]
    interrupt(args, tmp_path, run, "chunks/label_objects/*.parquet", 1, sig)
    interrupt(args, tmp_path, run, "chunks/selection/*.parquet", 1, sig)
    done = interrupt(args, tmp_path, run, "chunks/sim/*.parquet", 1, sig)
    interrupt(args, tmp_path, run, "chunks/sim/*.parquet", done + 3, sig)
    finish(args, tmp_path)
    _same_tables(run, reference)
    assert (run / "report" / "index.html").exists()


TINY_DB = """
[database]
n_draws = 30
[database.sampler]
n_grasps = 30
[database.prepare.sdf]
resolution = 32
[database.views]
n_azimuth = 3
elevations = [0.0]
radius_factors = [1.0]
image_size = 16
[database.train]
epochs = 2
threads = 1
[database.net]
channels = [4, 8]
hidden = 16
[objects]
per_category = 3
categories = ["box", "can", "bottle"]
n_random = 0
[executor]
workers = 2
"""


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("db")
    (tmp / "db.toml").write_text(TINY_DB)
    finish(["db", "build", "--config", tmp / "db.toml", "--out", tmp / "db", "--quiet"], tmp)
    return tmp / "db.toml", tmp / "db"


def _database(folder: Path) -> dict:
    with h5py.File(folder / "database.h5") as f:
        return {name: {key: np.asarray(f["objects"][name][key]) for key in ("closure", "successes", "views")}
                for name in f["objects"]}


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_db_build_interrupted_at_several_points(tiny_db, tmp_path, sig):
    config, reference = tiny_db
    out = tmp_path / "db"
    args = ["db", "build", "--config", config, "--out", out, "--quiet"]
    done = interrupt(args, tmp_path, out, "parts/*.h5", 2, sig)
    interrupt(args, tmp_path, out, "parts/*.h5", done + 3, sig)
    finish(args, tmp_path)
    got, ref = _database(out), _database(reference)
    assert sorted(got) == sorted(ref)
    for name in ref:
        for key, value in ref[name].items():
            np.testing.assert_array_equal(got[name][key], value, err_msg=f"{name}/{key}")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_plan_interrupted_at_several_points(meshes, tiny_db, tmp_path, sig):
    _, db = tiny_db
    reference, run = tmp_path / "reference", tmp_path / "run"
    plan = ["--db", db, "--iterations", "60", "--budgets", "1", "10", "60", "--top", "3", "--neighbours", "3",
            "--quiet", "--workers", "2"]
    finish(["plan", meshes, "--out", reference, *plan], tmp_path)
    args = ["plan", meshes, "--out", run, *plan]
    interrupt(args, tmp_path, run, "chunks/label_objects/*.parquet", 1, sig)
    interrupt(args, tmp_path, run, "chunks/plan/*.parquet", 1, sig)
    finish(args, tmp_path)
    _same_tables(run, reference, RUN_TABLES + ("plan", "neighbours"))


CONVERGE = """
database = "{db}"
n_trials = 3
n_iterations = 40
truth_draws = 40
methods = ["uniform", "thompson", "dexnet_0", "dexnet_5"]
n_neighbours = 3
validation_objects = 3
search_grasps = 10
margin_from = 10
[test]
categories = ["box", "can"]
[grid]
center = [0.0, 50.0]
axis = [0.0, 4.0]
moment_arms = [0.0]
heightmaps = [0.0, 20.0]
shape = [0.0, 1.0]
[executor]
workers = 2
"""


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_converge_interrupted_at_several_points(tiny_db, tmp_path, sig):
    _, db = tiny_db
    config = tmp_path / "converge.toml"
    config.write_text(CONVERGE.format(db=db))
    reference, out = tmp_path / "reference", tmp_path / "out"
    finish(["converge", config, "--out", reference, "--quiet"], tmp_path)
    args = ["converge", config, "--out", out, "--quiet"]
    interrupt(args, tmp_path, out, "objects/*/setup.npz", 1, sig)
    done = interrupt(args, tmp_path, out, "chunks/runs/*.parquet", 1, sig)
    interrupt(args, tmp_path, out, "chunks/runs/*.parquet", done + 2, sig)
    finish(args, tmp_path)
    for name in ("curves.csv", "iterations.csv"):
        assert (out / name).read_text() == (reference / name).read_text(), name

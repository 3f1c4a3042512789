"""The grasp database: `dexsim db build` end to end, a SIGKILL in the middle, bad objects, the read API."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from experiments.cli import main
from planning.database import SCHEMA_VERSION, GraspDatabase
from planning.noise import draws_for_grasps
from planning.pf import evaluate_draws
from planning.shape.model import PSI_DIM, shape_feature

CATEGORIES = ["bottle", "can", "box", "mug", "torus"]
PER_CATEGORY = 5
N_RANDOM = 2
N_GOOD = len(CATEGORIES) * PER_CATEGORY + N_RANDOM
N_DRAWS, N_GRASPS = 20, 30


def _write_inputs(folder: Path) -> Path:
    """A small build config, with a manifest of two broken meshes."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (folder / "empty.obj").write_text("")
    (folder / "bad.toml").write_text('[[object]]\nname = "nan_mesh"\npath = "nan.obj"\ncategory = "broken"\n\n'
                                     '[[object]]\nname = "empty_mesh"\npath = "empty.obj"\n')
    config = folder / "db.toml"
    config.write_text(f"""
[database]
n_draws = {N_DRAWS}
[database.sampler]
n_grasps = {N_GRASPS}
[database.prepare.sdf]
resolution = 32
[database.train]
epochs = 20
[objects]
per_category = {PER_CATEGORY}
categories = {json.dumps(CATEGORIES)}
n_random = {N_RANDOM}
manifests = ["{folder / 'bad.toml'}"]
""")
    return config


def _dexsim(*args, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "experiments.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=600, **kwargs)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("db")
    config = _write_inputs(root / "inputs")
    result = _dexsim("db", "build", "--config", config, "--out", root / "db", "--quiet")
    # Two inputs of the manifest are broken: exit 1, each named on a line; the rest is built.
    assert result.returncode == 1, result.stderr
    assert sorted(result.stderr.strip().splitlines()) == sorted([
        f"dexsim: error: {root / 'inputs' / 'empty.obj'}: empty file",
        f"dexsim: error: {root / 'inputs' / 'nan.obj'}: 1 vertices have NaN or infinite coordinates"])
    return root, config, result.stdout


@pytest.fixture(scope="module")
def db(built):
    with GraspDatabase.open(built[0] / "db") as database:
        yield database


def test_build_stores_every_good_object_once_and_records_the_bad_ones(db, built):
    assert len(db) == N_GOOD == len(set(db.names))
    assert db.failures == {"nan_mesh": "1 vertices have NaN or infinite coordinates", "empty_mesh": "empty file"}
    assert sorted(set(db.categories)) == sorted(CATEGORIES + ["random"])
    assert "2 failed" in built[2] and f"{N_GOOD} objects" in built[2]
    assert db.attrs["schema_version"] == SCHEMA_VERSION
    assert db.shape_features.shape == (N_GOOD, PSI_DIM)
    assert db.config.n_draws == N_DRAWS and db.config.prepare.sdf.resolution == 32


def test_grasp_records_hold_counts_and_replayable_draws(db):
    name = "mug_0002"
    record = db.grasp_record(name)
    k = len(record.grasps)
    assert 0 < k <= N_GRASPS
    assert record.closure.shape == record.contact_status.shape == (k, N_DRAWS)
    np.testing.assert_array_equal(record.trials, N_DRAWS)
    np.testing.assert_array_equal(record.successes, record.closure.sum(axis=1))
    np.testing.assert_allclose(record.pf, record.successes / N_DRAWS)
    assert 0.05 < record.pf.mean() < 0.95
    assert {key: v.shape[0] for key, v in record.features.items()} == \
        {"center": k, "axis": k, "moment_arms": k, "heightmaps": k}
    # The stored closure table is exactly what the database's seed and noise give, draw by draw.
    obj = db.prepared(name)
    ids = np.arange(5)
    draws = draws_for_grasps(db.noise, db.seed, name, ids, np.arange(N_DRAWS))
    replay = evaluate_draws(obj, record.grasps.take(ids), draws, db.config.friction)
    np.testing.assert_array_equal(replay.closure, record.closure[:5])


def test_the_other_predictors_are_stored_per_draw_at_the_stated_grip(db):
    from planning.objectives import OBJECTIVES, evaluate_objective, objective
    name = "bottle_0002"
    record = db.grasp_record(name)
    stored = db.config.predictors
    assert stored.store and stored.grip.name == "1.5x" and stored.rated_force == 50.0
    # The build took the simulated lift's peak acceleration (the default protocol's).
    assert stored.predictors.lift_acceleration > 0
    n = min(stored.draws, N_DRAWS)
    assert set(record.draws) == {"closure_paper_literal", "closure_two_sided", "closure_coupled", "load_held",
                                 "pad_seated", "pads_held", "gripper_clear"}
    assert all(v.shape == (len(record.grasps), n) and v.dtype == bool for v in record.draws.values())
    obj = db.prepared(name)
    ids = np.arange(6)
    draws = draws_for_grasps(db.noise, db.seed, name, ids, np.arange(n))
    settings = stored.config_for(obj, db.config.sampler.jaws, db.noise.friction_mean)
    for goal in OBJECTIVES.values():
        replay = evaluate_objective(obj, record.grasps.take(ids), draws, goal, settings, db.config.sampler.jaws)
        np.testing.assert_array_equal(replay, record.outcomes(goal)[:6], err_msg=goal.name)
        s, trials = record.counts(goal)
        np.testing.assert_array_equal(trials, N_DRAWS if goal.name == "fc_paper" else n)
    # Force closure keeps all its draws; with the clearance it is read on the predictors' draws.
    assert record.outcomes(objective("fc_paper")).shape[1] == N_DRAWS
    assert record.outcomes(objective("fc_paper_clear")).shape[1] == n


def test_psi_of_a_stored_object_is_shape_feature_of_its_prepared_object(db):
    for name in ("bottle_0001", "random_001"):
        psi = shape_feature(db.prepared(name), db.shape_model)
        assert psi.shape == (PSI_DIM,)
        np.testing.assert_allclose(psi, db.psi(name), rtol=1e-6, atol=1e-9 * np.abs(db.shape_features).max())
        np.testing.assert_array_equal(psi, shape_feature(db.prepared(name), db.shape_model))


def test_nearest_neighbours_of_bottles_are_mostly_bottles(db):
    bottles = [n for n, c in zip(db.names, db.categories) if c == "bottle"]
    fractions = [np.mean([db.category(m) == "bottle" for m, _ in db.neighbours(b, n=3)]) for b in bottles]
    assert np.mean(fractions) >= 0.6, fractions


def test_kd_tree_neighbours_match_brute_force(db, rng):
    def same(a, b):
        assert [m for m, _ in a] == [m for m, _ in b]
        np.testing.assert_allclose([d for _, d in a], [d for _, d in b], rtol=1e-9)

    for _ in range(5):
        query = db.shape_features[rng.integers(len(db))] + rng.normal(size=PSI_DIM) * 1e-3
        same(db.nearest(query, n=10), db.nearest_reference(query, n=10))
        among = [str(m) for m in rng.choice(db.names, size=15, replace=False)]
        exclude = among[:3]
        got = db.nearest(query, n=10, exclude=exclude, among=among)
        same(got, db.nearest_reference(query, n=10, exclude=exclude, among=among))
        assert len(got) == 10 and {m for m, _ in got} <= set(among) - set(exclude)
    name = db.names[0]
    assert db.neighbours(name, n=len(db) + 5)[-1][0] != name and len(db.neighbours(name, n=len(db) + 5)) == len(db) - 1
    d = db.neighbours(name, n=3)
    assert d[0][1] == pytest.approx(float(((db.psi(name) - db.psi(d[0][0])) ** 2).sum()))
    with pytest.raises(KeyError, match="failed"):
        db.psi("nan_mesh")


# 55 s; the default run keeps its budget with the kill-9 resume of tests/test_sweep.py and test_interrupts.
@pytest.mark.slow
def test_a_build_killed_mid_way_resumes_to_the_same_database(built, db, tmp_path):
    root, config, _ = built
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "experiments.cli", "db", "build", "--config", str(config), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list((out / "parts").glob("*.h5"))) >= 8:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the build finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    parts_at_kill = len(list((out / "parts").glob("*.h5")))
    assert 8 <= parts_at_kill < N_GOOD + 2
    assert not (out / "database.h5").exists()
    # As a kill during the final assembly would leave it:
    (out / ".database.h5.999.tmp").write_bytes(b"half a file")

    result = _dexsim("db", "build", "--config", config, "--out", out, "--quiet")
    assert result.returncode == 1, result.stderr
    assert json.loads((out / "build.json").read_text())["built_now"] == N_GOOD + 2 - parts_at_kill
    assert not list((out / "parts").glob(".*.tmp")) and not list(out.glob(".*.tmp"))
    with GraspDatabase.open(out) as resumed, h5py.File(root / "db" / "database.h5") as ref, \
            h5py.File(out / "database.h5") as new:
        assert resumed.names == db.names and resumed.categories == db.categories
        assert resumed.failures == db.failures
        for name in db.names:
            a, b = ref["objects"][name], new["objects"][name]
            for key in ("closure", "successes", "views", "grasps/centers", "features/heightmaps", "prepared/sdf"):
                np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=f"{name}/{key}")
        np.testing.assert_allclose(resumed.shape_features, db.shape_features, atol=1e-9)


def test_growing_the_selection_builds_only_the_new_objects(built, db, tmp_path):
    root, config, _ = built
    out = tmp_path / "grown"
    shutil.copytree(root / "db", out)
    result = _dexsim("db", "build", "--config", config, "--out", out, "--quiet", "--set", f"objects.n_random={N_RANDOM + 1}")
    assert result.returncode == 1, result.stderr
    assert json.loads((out / "build.json").read_text())["built_now"] == 1
    with GraspDatabase.open(out) as grown:
        assert grown.names == db.names[:-N_RANDOM] + [f"random_{i:03d}" for i in range(N_RANDOM + 1)]
        np.testing.assert_array_equal(grown.grasp_record("box_0003").closure, db.grasp_record("box_0003").closure)


def test_a_rerun_with_different_labelling_settings_is_refused(built, tmp_path, capsys):
    root, config, _ = built
    out = tmp_path / "other"
    shutil.copytree(root / "db", out)
    code = main(["db", "build", "--config", str(config), "--out", str(out), "--quiet", "--set", "database.n_draws=7"])
    assert code == 2
    err = capsys.readouterr().err
    assert "different config" in err and "n_draws" in err


def test_info_and_neighbours_commands(built, capsys):
    db_dir = str(built[0] / "db")
    assert main(["db", "info", db_dir]) == 0
    out = capsys.readouterr().out
    assert "bottle" in out and "failed: nan_mesh" in out and f"{N_GOOD} objects" in out
    assert main(["db", "neighbours", db_dir, "bottle_0000", "-n", "3"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 4
    assert main(["db", "neighbours", db_dir, "teapot_0000"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "teapot_0000" in err
    assert main(["db", "info", str(built[0] / "nowhere")]) == 2
    assert "no grasp database" in capsys.readouterr().err


def test_a_file_that_is_not_a_database_is_refused(tmp_path):
    with h5py.File(tmp_path / "x.h5", "w") as f:
        f.attrs["kind"] = "something else"
    with pytest.raises(ValueError, match="not a dexsim grasp database"):
        GraspDatabase.open(tmp_path / "x.h5")

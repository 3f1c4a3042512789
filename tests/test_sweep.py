"""The main job: `dexsim sweep` end to end, identical tables on every executor, kill -9 and
resume, and a folder of broken meshes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import trimesh

from experiments.cli import main

TABLES = ("objects", "grasps", "draws", "grasp_sim")


def _config(tmp: Path, meshes: Path, cache: Path, extra: str = "") -> Path:
    text = f"""
[objects]
paths = ["{meshes}"]

[label]
n_draws = 6
[label.sampler]
n_grasps = 12
[label.prepare.sdf]
resolution = 32

[selection]
mode = "stratified"
grasps_per_object = 3

[simulation]
engines = ["pybullet", "mujoco"]
draws = 3
trials_per_task = 6
cache_dir = "{cache}"

[executor]
kind = "serial"

[report]
bootstrap = 50
{extra}
"""
    path = tmp / "sweep.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    d = tmp_path_factory.mktemp("objects")
    trimesh.creation.box((0.04, 0.05, 0.06)).export(d / "block.stl")
    trimesh.creation.capsule(height=0.04, radius=0.022).export(d / "capsule.obj")
    return d


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("coacd")


def _tables(run: Path) -> dict[str, pd.DataFrame]:
    return {name: pq.read_table(run / f"{name}.parquet").to_pandas() for name in TABLES}


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory, meshes, cache):
    tmp = tmp_path_factory.mktemp("serial")
    config = _config(tmp, meshes, cache)
    assert main(["sweep", str(config), "--out", str(tmp / "run"), "--quiet"]) == 0
    return config, tmp / "run"


def test_sweep_writes_joined_tables_and_a_report(serial_run):
    _, run = serial_run
    t = _tables(run)
    d = t["draws"]
    assert len(d) == 2 * 3 * 3 * 2                             # objects x grasps x draws x engines
    assert set(d.engine) == {"pybullet", "mujoco"}
    assert (d.held == (d.outcome == "held")).all()             # only "held" counts as success
    # each simulated draw carries the analytic label of the very same draw
    labels = pd.read_parquet(next(run.glob("chunks/label_draws/block.parquet")))
    merged = d[d.object == "block"].merge(labels, on=["object", "grasp_id", "draw"], suffixes=("", "_label"))
    assert (merged.closure == merged.closure_label).all() and len(merged) == (d.object == "block").sum()
    assert t["grasps"].selected.sum() == 6
    assert (run / "report" / "index.html").exists() and (run / "report" / "summary.csv").exists()


def test_pool_and_ray_give_identical_tables(serial_run, tmp_path):
    config, run = serial_run
    reference = _tables(run)
    for kind in ("pool", "ray"):
        out = tmp_path / kind
        assert main(["sweep", str(config), "--out", str(out), "--quiet", "--set", f"executor.kind={kind}",
                     "--set", "executor.workers=2"]) == 0
        for name, table in _tables(out).items():
            pd.testing.assert_frame_equal(table, reference[name], obj=f"{kind} {name}")
    assert any((tmp_path / "ray" / "ray").iterdir())            # Ray's temporary files stayed in the run folder


def test_changed_config_refuses_to_resume(serial_run, capsys):
    config, run = serial_run
    assert main(["sweep", str(config), "--out", str(run), "--quiet", "--set", "simulation.draws=2"]) == 2
    assert "different config" in capsys.readouterr().err


def test_kill_nine_at_random_moments_then_resume(serial_run, tmp_path):
    config, run = serial_run
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "experiments.cli", "sweep", str(config), "--out", str(out), "--quiet",
           "--set", "executor.kind=pool", "--set", "executor.workers=2"]
    rng = np.random.default_rng(3)
    for delay in rng.uniform(2.0, 9.0, 3):
        proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    reference = _tables(run)
    for name, table in _tables(out).items():
        pd.testing.assert_frame_equal(table, reference[name], obj=name)


def test_broken_meshes_are_reported_and_the_rest_labelled(tmp_path, cache, capsys):
    d = tmp_path / "objects"
    d.mkdir()
    trimesh.creation.box((0.04, 0.05, 0.06)).export(d / "good.stl")
    (d / "empty.obj").write_text("")
    (d / "words.obj").write_text("not a mesh at all\n")
    (d / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    box = trimesh.creation.box((0.04, 0.05, 0.06))
    trimesh.Trimesh(box.vertices, box.faces[:-1]).export(d / "open.stl")                 # not watertight
    trimesh.creation.icosphere(subdivisions=5, radius=0.03).export(d / "enormous.ply")    # 20,480 triangles
    trimesh.creation.box((4.0, 5.0, 6.0)).export(d / "centimetres.stl")                   # cm or inch? refused
    trimesh.creation.icosphere(radius=0.2).export(d / "huge_ball.stl")                    # wider than the gripper
    config = _config(tmp_path, d, cache, extra="[label.prepare]\nrescale = false\nmax_faces = 10000\n")
    assert main(["sweep", str(config), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    objects = pd.read_parquet(tmp_path / "run" / "objects.parquet").set_index("object")
    reasons = objects.reason.to_dict()
    assert objects.loc["good", "status"] == "ok" and objects.loc["open", "status"] == "ok"
    assert "not watertight" in objects.loc["open", "notes"]
    assert "empty file" in reasons["empty"]
    assert "no triangles" in reasons["words"]
    assert "NaN" in reasons["nan"]
    assert "exceed the limit" in reasons["enormous"]
    assert "unit unclear" in reasons["centimetres"] and "--units" in reasons["centimetres"]
    assert "no antipodal grasp fits" in reasons["huge_ball"]
    out = capsys.readouterr().out
    for name in ("empty", "words", "nan", "enormous", "centimetres", "huge_ball"):
        assert f"object {name} " in out
    draws = pd.read_parquet(tmp_path / "run" / "draws.parquet")
    assert set(draws.object) == {"good", "open"}


@pytest.mark.parametrize("name", ["demo", "correlation", "contact_settings"])
def test_bundled_sweep_configs_load(name):
    from experiments.sim_stage import variant_configs
    from experiments.sweep import CONFIG_DIR, load_sweep_config, resolve_sources
    config, base = load_sweep_config(CONFIG_DIR / f"{name}.toml", [])
    assert len(resolve_sources(config.objects, base)) >= 6
    assert config.label.gripper_collisions and config.label.prepare.gripper_width == 0.10
    assert len(variant_configs(config)) >= 2


def test_a_failing_simulation_task_becomes_a_failure_row(meshes, cache, tmp_path, monkeypatch):
    import experiments.sim_stage as sim_stage
    real = sim_stage.run_task

    def flaky_run_task(task):
        if task.object_id == "capsule" and task.engine == "mujoco":
            raise RuntimeError("simulated crash in MuJoCo")
        return real(task)
    monkeypatch.setattr(sim_stage, "run_task", flaky_run_task)
    config = _config(tmp_path, meshes, cache)
    assert main(["sweep", str(config), "--out", str(tmp_path / "run"), "--quiet", "--set", "executor.retries=1"]) == 0
    failures = pd.read_parquet(tmp_path / "run" / "failures.parquet")
    assert set(failures.object) == {"capsule"} and set(failures.engine) == {"mujoco"}
    assert (failures.attempts == 2).all() and failures.error.str.contains("simulated crash").all()
    draws = pd.read_parquet(tmp_path / "run" / "draws.parquet")
    assert len(draws[(draws.object == "capsule") & (draws.engine == "mujoco")]) == 0
    assert len(draws[draws.object == "block"]) == 3 * 3 * 2                 # the rest went on
    assert "simulated crash" in (tmp_path / "run" / "report" / "index.html").read_text()


def test_bandit_selection_executes_the_arms_with_the_best_lower_bound(meshes, cache, tmp_path):
    from scipy.special import betaincinv

    from planning.bandits import BanditConfig, LazyClosureOracle, bandit_rng, run_bandit
    from planning.grasp import GraspSet
    from planning.mesh import load_prepared
    config = _config(tmp_path, meshes, cache)
    run = tmp_path / "run"
    assert main(["sweep", str(config), "--out", str(run), "--quiet", "--set", "selection.mode=bandit",
                 "--set", "selection.iterations=60", "--set", "simulation.engines=[\"mujoco\"]"]) == 0
    grasps = pd.read_parquet(run / "grasps.parquet")
    g = grasps[grasps.object == "block"]
    # the same bandit, rerun here, prefers exactly the executed arms
    gs = GraspSet(*(g[[f"{p}_x", f"{p}_y", f"{p}_z"]].to_numpy() for p in ("center", "axis", "approach")),
                  float(g.width.iloc[0]))
    from experiments.sweep import load_sweep_config
    cfg, _ = load_sweep_config(config, ["selection.mode=bandit", "selection.iterations=60"])
    oracle = LazyClosureOracle(load_prepared(run / "objects" / "block" / "prepared"), gs, cfg.label.noise,
                               cfg.label.seed, cfg.label.friction)
    trace = run_bandit(oracle, len(gs), BanditConfig(n_iterations=60), bandit_rng(cfg.label.seed, "block", 0))
    lcb = betaincinv(trace.final.alpha, trace.final.beta, 0.25)
    assert set(g[g.selected].grasp_id) == set(np.argsort(-lcb, kind="stable")[:3])
    assert len(pd.read_parquet(run / "draws.parquet")) == 2 * 3 * 3

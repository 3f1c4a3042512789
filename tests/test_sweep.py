"""The main job: `dexsim sweep` end to end, identical tables on every executor, kill -9 and
resume, a folder of broken meshes, and tables pinned to the ones the previous pipeline wrote."""

from __future__ import annotations

import hashlib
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

TABLES = ("objects", "grasps", "draws", "selection", "trials", "grasp_trials")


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


def _digest(df: pd.DataFrame, cols: list[str], key: list[str], digits: dict[str, int]) -> str:
    df = df[cols].sort_values(key).reset_index(drop=True).copy()
    for col, d in digits.items():
        df[col] = df[col].round(d)
    return hashlib.sha256(df.to_csv(index=False).encode()).hexdigest()[:16]


def test_sweep_tables_are_pinned(serial_run):
    """The same config and seed give the same numbers, run after run and version after version:
    digests of the trials and grasps tables. They were recorded from the pipeline before the
    stage runner (which the stage runner reproduced exactly), and changed deliberately when the
    label moved to exact mesh contacts and bounded-torsion epsilon (issue 10) and the trial to an
    approach phase, success bounds and a relative grip force (issue 9), when free travel was made
    without stepping (issue 18: every one of the 36 outcomes the same, slips within 1.4 mm on dropped
    draws), and when a convex component with few vertices became one piece exactly as it is instead
    of CoACD's copy of it (issue 18: the block's box; every outcome the same as before, the block's
    slip within 0.22 mm). A change here is a change of results: say why in the commit."""
    _, run = serial_run
    t = _tables(run)
    assert _digest(t["trials"], ["object", "grasp_id", "draw", "engine", "outcome", "slip", "closure"],
                   ["object", "grasp_id", "draw", "engine"], {"slip": 6}) == "15dd02631f122af4"
    assert _digest(t["grasps"], ["object", "grasp_id", "pf", "pf_clear", "epsilon", "selected"],
                   ["object", "grasp_id"], {"epsilon": 9}) == "2991887ddbc58293"


def test_sweep_writes_joined_tables_and_a_report(serial_run):
    _, run = serial_run
    t = _tables(run)
    d = t["trials"]
    assert len(d) == 2 * 3 * 3 * 2                             # objects x grasps x draws x engines
    assert set(d.engine) == {"pybullet", "mujoco"}
    assert (d.held == (d.outcome == "held")).all()             # only "held" counts as success
    # each simulated draw carries the analytic label of the very same draw
    labels = pd.read_parquet(next(run.glob("chunks/label_draws/block.parquet")))
    merged = d[d.object == "block"].merge(labels, on=["object", "grasp_id", "draw"], suffixes=("", "_label"))
    assert (merged.closure == merged.closure_label).all() and len(merged) == (d.object == "block").sum()
    assert t["grasps"].selected.sum() == 6
    assert (run / "report" / "index.html").exists() and (run / "report" / "summary.csv").exists()


# 52 s; Ray against the serial executor stays in the default run through tests/test_executors.py.
@pytest.mark.slow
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
    assert main(["sweep", str(config), "--out", str(tmp_path / "run"), "--quiet"]) == 1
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
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("dexsim: error: ")]
    assert len(errors) == 6                                    # one line per unusable object
    for name in ("empty", "words", "nan", "enormous", "centimetres", "huge_ball"):
        assert any(line.startswith(f"dexsim: error: {d / name}.") for line in errors), name
    # Anything else is a warning about a usable object: the open box's convex pieces, cut from its
    # SDF's level set, may miss the fit bounds.
    assert all("open:" in line for line in err if line not in errors)
    trials = pd.read_parquet(tmp_path / "run" / "trials.parquet")
    assert set(trials.object) == {"good", "open"}


@pytest.mark.parametrize("name", ["demo", "correlation", "contact_settings", "gap"])
def test_bundled_sweep_configs_load(name):
    from experiments.pipeline.simulate import variant_configs
    from experiments.pipeline.sweep import CONFIG_DIR, load_sweep_config, resolve_sources
    config, base = load_sweep_config(CONFIG_DIR / f"{name}.toml", [])
    assert len(resolve_sources(config.objects, base)) >= 6
    assert config.label.gripper_collisions and config.label.prepare.gripper_width == 0.10
    assert len(variant_configs(config.simulation)) >= 2


def test_a_failing_simulation_task_becomes_a_failure_row(meshes, cache, tmp_path, monkeypatch):
    import experiments.pipeline.simulate as simulate
    real = simulate.run_task

    def flaky_run_task(task):
        if task.object_id == "capsule" and task.engine == "mujoco":
            raise RuntimeError("simulated crash in MuJoCo")
        return real(task)
    monkeypatch.setattr(simulate, "run_task", flaky_run_task)
    config = _config(tmp_path, meshes, cache)
    run = tmp_path / "run"
    assert main(["sweep", str(config), "--out", str(run), "--quiet", "--set", "executor.retries=1"]) == 1
    failures = pd.read_parquet(run / "failures.parquet")
    assert set(failures.object) == {"capsule"} and set(failures.engine) == {"mujoco"}
    assert (failures.attempts == 2).all() and failures.error.str.contains("simulated crash").all()
    trials = pd.read_parquet(run / "trials.parquet")
    assert len(trials[(trials.object == "capsule") & (trials.engine == "mujoco")]) == 0
    assert len(trials[trials.object == "block"]) == 3 * 3 * 2                 # the rest went on
    assert "simulated crash" in (run / "report" / "index.html").read_text()
    # A rerun retries the failed task; once it succeeds its failure row is gone.
    monkeypatch.setattr(simulate, "run_task", real)
    assert main(["sweep", str(config), "--out", str(run), "--quiet"]) == 0
    assert pd.read_parquet(run / "failures.parquet").empty
    assert len(pd.read_parquet(run / "trials.parquet")) == 2 * 3 * 3 * 2


def test_bandit_selection_executes_the_bandits_picks(meshes, cache, tmp_path):
    from experiments.pipeline.label import grasps_from_table
    from experiments.pipeline.selection import bandit_picks
    from experiments.pipeline.sweep import load_sweep_config
    from planning.mesh import load_prepared
    config = _config(tmp_path, meshes, cache)
    run = tmp_path / "run"
    overrides = ["selection.mode=bandit", "selection.iterations=60", "simulation.engines=[\"mujoco\"]"]
    assert main(["sweep", str(config), "--out", str(run), "--quiet", *[a for o in overrides for a in ("--set", o)]]) == 0
    grasps = pd.read_parquet(run / "grasps.parquet")
    selection = pd.read_parquet(run / "selection.parquet")
    cfg, _ = load_sweep_config(config, overrides)
    for name, g in grasps.groupby("object"):
        picks = bandit_picks(load_prepared(run / "objects" / name / "prepared"),
                             grasps_from_table(g.sort_values("grasp_id")),
                             cfg.label, "thompson", 60, 3)
        rows = selection[selection.object == name].sort_values("rank")
        assert list(rows.grasp_id) == list(picks) and set(rows.selector) == {"thompson"}
        assert set(g[g.selected].grasp_id) == set(picks)
    # After 60 pulls the arms with the best lower bound are better than a typical candidate.
    assert grasps[grasps.selected].pf.mean() > grasps.pf.mean()
    assert len(pd.read_parquet(run / "trials.parquet")) == 2 * 3 * 3


def test_noise_conditions_pair_up_draw_by_draw(meshes, cache, tmp_path):
    config = _config(tmp_path, meshes, cache)
    run = tmp_path / "run"
    assert main(["sweep", str(config), "--out", str(run), "--quiet", "--set", "simulation.engines=[\"mujoco\"]",
                 "--set", 'label.noise_conditions=["full", "pose_only", "friction_only", "none"]',
                 "--set", "report.bootstrap=20"]) == 0
    trials = pd.read_parquet(run / "trials.parquet").set_index(["noise", "object", "grasp_id", "draw"]).sort_index()
    assert set(trials.index.get_level_values("noise")) == {"full", "pose_only", "friction_only", "none"}
    full, pose, fric, none = (trials.loc[n] for n in ("full", "pose_only", "friction_only", "none"))
    twist = [c for c in trials.columns if c.startswith(("object_twist", "gripper_twist"))]
    # The same random numbers: pose-only keeps the full draws' poses, friction-only their friction.
    np.testing.assert_array_equal(pose[twist].to_numpy(), full[twist].to_numpy())
    np.testing.assert_array_equal(fric.friction.to_numpy(), full.friction.to_numpy())
    assert (pose.friction == 0.5).all() and (fric[twist].to_numpy() == 0).all()
    assert (none[twist].to_numpy() == 0).all() and (none.friction == 0.5).all()
    # Without noise every draw of a grasp is the same trial, analytically and in physics.
    assert (none.groupby(level=["object", "grasp_id"]).outcome.nunique() == 1).all()
    assert (none.groupby(level=["object", "grasp_id"]).closure.nunique() == 1).all()
    predictions = pd.read_parquet(run / "predictions.parquet")
    assert len(predictions) == 4 * len(pd.read_parquet(run / "grasps.parquet"))
    decomp = pd.read_csv(run / "report" / "decomposition.csv")
    assert set(decomp.noise) == {"full", "pose_only", "friction_only", "none"}

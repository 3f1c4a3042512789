"""End-to-end `dexsim label`: tables, determinism, resume, bad inputs, help."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import trimesh

from experiments.cli import main

FAST = ["--grasps", "12", "--draws", "20", "--quiet", "--set", "prepare.sdf.resolution=32"]


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box((0.04, 0.05, 0.07)).export(d / "box.stl")
    trimesh.creation.capsule(height=0.05, radius=0.02).export(d / "capsule.obj")
    return d


def test_label_writes_documented_tables(meshes, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["label", str(meshes / "box.stl"), str(meshes / "capsule.obj"), "--out", str(out), *FAST]) == 0
    objects = pd.read_parquet(out / "objects.parquet")
    grasps = pd.read_parquet(out / "grasps.parquet")
    draws = pd.read_parquet(out / "draws.parquet")
    assert list(objects.object) == ["box", "capsule"] and (objects.status == "ok").all()
    assert len(grasps) == 24 and len(draws) == 24 * 20
    assert grasps.pf.between(0, 1).all() and (grasps.pf_ci_low <= grasps.pf).all()
    # P_F is the mean of the per-draw closures
    mean = draws.groupby(["object", "grasp_id"]).closure.mean()
    assert np.allclose(grasps.set_index(["object", "grasp_id"]).pf.loc[mean.index], mean)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "run" and manifest["pinned"]["label"]["config"]["n_draws"] == 20
    assert [s["name"] for s in manifest["sources"]] == ["box", "capsule"]
    assert "numpy" in manifest["versions"]
    summary = capsys.readouterr().out
    assert "box" in summary and "capsule" in summary and str(out) in summary


def test_same_seed_same_bytes(meshes, tmp_path):
    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        assert main(["label", str(meshes / "box.stl"), "--out", str(out), *FAST]) == 0
    # timing.json (wall times) and .lock (who holds the folder) are not results.
    files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*")
                   if p.is_file() and p.name not in ("timing.json", ".lock"))
    assert len(files) > 8
    for rel in files:
        assert (outs[0] / rel).read_bytes() == (outs[1] / rel).read_bytes(), rel


def test_resume_and_changed_config(meshes, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["label", str(meshes / "box.stl"), "--out", str(out), *FAST]
    assert main(args) == 0
    before = (out / "grasps.parquet").read_bytes()
    assert main(args) == 0                                    # everything done: nothing redone
    assert (out / "grasps.parquet").read_bytes() == before
    capsys.readouterr()
    assert main(["label", str(meshes / "box.stl"), "--out", str(out), *FAST, "--seed", "3"]) == 2
    err = capsys.readouterr().err
    assert "different config" in err and "seed" in err


def test_one_bad_file_is_reported_and_the_others_labelled(meshes, tmp_path, capsys):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 nan 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    out = tmp_path / "run"
    code = main(["label", str(meshes / "box.stl"), str(bad), "--out", str(out), *FAST])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"dexsim: error: {bad}: 1 vertices have NaN or infinite coordinates"]
    objects = pd.read_parquet(out / "objects.parquet")
    assert list(objects.status) == ["ok", "error"]
    assert pd.read_parquet(out / "grasps.parquet").object.unique().tolist() == ["box"]


def test_object_without_any_antipodal_grasp_is_an_error(tmp_path, capsys):
    ball = tmp_path / "ball.stl"
    trimesh.creation.icosphere(radius=0.09).export(ball)
    code = main(["label", str(ball), "--out", str(tmp_path / "run"), *FAST, "--set", "prepare.rescale=false",
                 "--set", "sampler.max_rounds=2", "--set", "sampler.batch=200"])
    assert code == 1
    assert "no antipodal grasp fits the 100 mm gripper" in capsys.readouterr().err


def test_bad_config_key_is_named(meshes, tmp_path, capsys):
    code = main(["label", str(meshes / "box.stl"), "--out", str(tmp_path / "r"), *FAST, "--set", "noise.sigma=3"])
    assert code == 2
    assert "noise.sigma" in capsys.readouterr().err


def test_console_script_help():
    for args in ([], ["label"], ["objects"], ["demo"]):
        res = subprocess.run([sys.executable, "-m", "experiments.cli", *args, "--help"],
                             capture_output=True, text=True, check=True)
        assert "usage: dexsim" in res.stdout
    listing = subprocess.run([sys.executable, "-m", "experiments.cli", "objects"], capture_output=True,
                             text=True, check=True).stdout
    assert "bunny" in listing and "mug" in listing


def test_gripper_profile_sets_the_planned_opening(meshes, tmp_path, capsys):
    out = tmp_path / "franka"
    assert main(["label", str(meshes / "box.stl"), "--out", str(out), *FAST, "--gripper", "franka"]) == 0
    assert (pd.read_parquet(out / "grasps.parquet").width == 0.08).all()
    config = json.loads((out / "manifest.json").read_text())["pinned"]["label"]["config"]
    assert config["gripper"] == "franka" and config["prepare"]["gripper_width"] == 0.08
    assert config["sampler"]["jaws"]["pad_length"] == 0.045
    assert main(["label", str(meshes / "box.stl"), "--out", str(tmp_path / "x"), *FAST, "--gripper", "nope"]) == 2
    assert "nope" in capsys.readouterr().err

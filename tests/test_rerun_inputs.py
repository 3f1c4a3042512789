"""What a run folder was made from, checked on every rerun (experiments.pipeline.inputs): a changed mesh,
grasps file, gripper profile or manifest entry is refused in one line naming it, or redone with
--redo-changed; a fixed input that failed is tried again; a file refused for its unit joins its run with
--units; another planner's grasps in the wrong frame are refused naming the offset; the mass comes from
the file or the user, and the default density is said; and nothing is said to be written that was not."""

from __future__ import annotations

import json

import pandas as pd
import pytest
import trimesh

from experiments.cli import main

FAST = ["--grasps", "6", "--draws", "8", "--quiet", "--executor", "serial", "--set", "prepare.sdf.resolution=24"]


def _label(*args):
    return main(["label", *map(str, args), *FAST])


def _errors(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("dexsim: error:")]


def test_a_changed_mesh_is_refused_naming_it_then_redone_with_all_made_from_it(tmp_path, capsys):
    mesh, run, cache = tmp_path / "block.stl", tmp_path / "run", tmp_path / "cache"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(mesh)
    sim = ["simulate", str(run), "--draws", "1", "--engine", "mujoco", "--quiet", "--executor", "serial",
           "--cache", str(cache)]
    assert _label(mesh, "--out", run) == 0 and main(sim) == 0
    trials = pd.read_parquet(run / "trials.parquet")
    assert _label(mesh, "--out", run) == 0 and "label: already done" in capsys.readouterr().err
    trimesh.creation.box((0.06, 0.04, 0.03)).export(mesh)                   # replaced in place
    for command in (["label", str(mesh), "--out", str(run), *FAST], sim):
        assert main(command) == 2
        errors = _errors(capsys)
        assert len(errors) == 1 and f"{mesh}: changed since it was labelled into {run}" in errors[0]
        assert "--redo-changed" in errors[0]
    assert pd.read_parquet(run / "objects.parquet").extent_z.iloc[0] == pytest.approx(0.05)   # nothing touched
    assert _label(mesh, "--out", run, "--redo-changed") == 0
    assert "changed since it was labelled; labelling it again" in capsys.readouterr().err
    assert pd.read_parquet(run / "objects.parquet").extent_z.iloc[0] == pytest.approx(0.06)
    # The old mesh's trials went with it: simulating again makes the new one's.
    assert not list((run / "chunks" / "sim").glob("*.parquet")) and not list((run / "chunks" / "assets").glob("*"))
    assert main(sim) == 0
    assert len(pd.read_parquet(run / "trials.parquet")) == len(trials)


def test_a_fixed_mesh_and_a_fixed_grasps_file_are_tried_again(tmp_path, capsys):
    mesh, run = tmp_path / "block.stl", tmp_path / "run"
    mesh.write_text("not a mesh\n")
    assert _label(mesh, "--out", run) == 1 and _label(mesh, "--out", run) == 1      # unchanged: its error stays
    trimesh.creation.box((0.05, 0.04, 0.03)).export(mesh)
    capsys.readouterr()
    assert _label(mesh, "--out", run) == 0
    assert pd.read_parquet(run / "objects.parquet").status.tolist() == ["ok"]
    # A grasps file: garbage, then the run's own grasps exported.
    assert main(["export", str(run), "--out", str(tmp_path / "good.csv")]) == 0
    grasps = tmp_path / "theirs.csv"
    grasps.write_text("a,b,c\n1,2,3\n")
    sim = ["simulate", str(mesh), "--grasps", str(grasps), "--out", str(tmp_path / "g"), "--draws", "1",
           "--engine", "mujoco", "--quiet", "--executor", "serial", "--cache", str(tmp_path / "cache")]
    assert main(sim) == 1 and "needs columns x, y, z" in _errors(capsys)[0]
    grasps.write_text((tmp_path / "good.csv").read_text())
    assert main(sim) == 0
    assert len(pd.read_parquet(tmp_path / "g" / "trials.parquet")) == 6


def test_a_folder_of_metres_and_centimetres_takes_the_refused_files_back_with_units(tmp_path, capsys):
    folder, run = tmp_path / "mixed", tmp_path / "run"
    folder.mkdir()
    trimesh.creation.box((0.05, 0.04, 0.03)).export(folder / "box_m.stl")
    trimesh.creation.box((5.0, 4.0, 3.0)).export(folder / "box_cm.stl")         # 5 units: cm or inch
    assert _label(folder, "--out", run) == 1
    assert "box_cm.stl: unit unclear" in _errors(capsys)[0]
    assert _label(folder / "box_cm.stl", "--units", "cm", "--out", run) == 0
    objects = pd.read_parquet(run / "objects.parquet").set_index("object")
    assert objects.status.to_dict() == {"box_cm": "ok", "box_m": "ok"}
    assert objects.loc["box_cm", "units"] == "cm" and objects.loc["box_cm", "extent_z"] == pytest.approx(0.05)
    assert [s["units"] for s in json.loads((run / "manifest.json").read_text())["sources"]] == ["cm", ""]
    # The labelled metre file is not silently relabelled in centimetres: one line, naming file and setting.
    assert _label(folder / "box_m.stl", "--units", "cm", "--out", run) == 2
    errors = _errors(capsys)
    assert len(errors) == 1 and "box_m.stl: labelled into" in errors[0] and "units 'auto' -> 'cm'" in errors[0]
    # The whole folder again: every object as it is, nothing redone.
    assert _label(folder / "box_m.stl", "--out", run) == 0 and "label: already done (2 objects)" in \
        capsys.readouterr().err


def test_a_changed_manifest_entry_or_gripper_profile_is_refused_naming_its_file(tmp_path, capsys):
    trimesh.creation.box((0.05, 0.04, 0.03)).export(tmp_path / "block.stl")
    manifest, run = tmp_path / "objects.toml", tmp_path / "run"
    manifest.write_text('[[object]]\npath = "block.stl"\n')
    profile = tmp_path / "gripper.toml"
    from sim.gripper_profiles import GRIPPER_DIR
    profile.write_text((GRIPPER_DIR / "pr2.toml").read_text())
    args = ["--manifest", manifest, "--gripper", profile, "--out", run]
    assert _label(*args) == 0
    manifest.write_text('[[object]]\npath = "block.stl"\nscale = 1.1\n')
    assert _label(*args) == 2
    errors = _errors(capsys)
    assert len(errors) == 1 and f"{manifest}: object 'block'" in errors[0] and "scale 1.0 -> 1.1" in errors[0]
    manifest.write_text('[[object]]\npath = "block.stl"\n')
    # A setting the labels do not show (the grip force is the simulation's) still changes what the folder is.
    text = profile.read_text()
    assert "grip_force = 50.0" in text
    profile.write_text(text.replace("grip_force = 50.0", "grip_force = 55.0"))
    assert _label(*args) == 2
    errors = _errors(capsys)
    assert len(errors) == 1 and f"{profile}: the gripper profile (or a file it names) changed since" in errors[0]
    # One that changes the labels' config too (the opening) is named as well, not as a config key.
    profile.write_text(text.replace("max_opening = 0.10", "max_opening = 0.09"))
    assert _label(*args) == 2
    errors = _errors(capsys)
    assert len(errors) == 1 and f"{profile}: the gripper profile" in errors[0] and "gripper_width" not in errors[0]


def test_grasps_in_another_frame_are_refused_naming_the_offset_and_the_frame(tmp_path, capsys):
    mesh, run = tmp_path / "block.stl", tmp_path / "run"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(mesh)
    assert _label(mesh, "--out", run) == 0
    assert main(["export", str(run), "--out", str(tmp_path / "hand.csv"), "--frame", "franka_hand"]) == 0
    # The same poses with the file's frame lines gone: read as dexsim's own (centre) frame, 103 mm off.
    lines = (tmp_path / "hand.csv").read_text().splitlines()
    frame = ("# frame", "# closing", "# approach", "# depth")
    (tmp_path / "noframe.csv").write_text("\n".join(x for x in lines if not x.startswith(frame)) + "\n")
    sim = ["simulate", str(mesh), "--grasps", str(tmp_path / "noframe.csv"), "--draws", "1", "--engine", "mujoco",
           "--quiet", "--executor", "serial", "--cache", str(tmp_path / "cache")]
    capsys.readouterr()
    assert main([*sim, "--out", str(tmp_path / "wrong")]) == 1
    captured = capsys.readouterr()
    errors = [x for x in captured.err.splitlines() if x.startswith("dexsim: error:")]
    assert len(errors) == 1 and "6 of 6 grasps close on nothing at their nominal pose" in errors[0]
    assert "from the object's centre" in errors[0] and "--grasp-frame franka_hand" in errors[0]
    assert "trials" not in captured.out                                     # nothing was simulated
    assert main([*sim, "--out", str(tmp_path / "right"), "--grasp-frame", "franka_hand"]) == 0


def test_mass_from_the_file_or_the_user_and_the_default_said(tmp_path, capsys):
    (tmp_path / "dense.xml").write_text("<mujoco><worldbody><body><geom type='box' size='0.03 0.02 0.015' "
                                        "density='500'/></body></worldbody></mujoco>")
    trimesh.creation.box((0.06, 0.04, 0.03)).export(tmp_path / "plain.stl")
    trimesh.creation.box((0.06, 0.04, 0.03)).export(tmp_path / "heavy.stl")
    manifest = tmp_path / "objects.toml"
    manifest.write_text('[[object]]\npath = "heavy.stl"\nmass = 0.2\n')
    run = tmp_path / "run"
    assert _label(tmp_path / "dense.xml", tmp_path / "plain.stl", "--manifest", manifest, "--out", run) == 0
    out = capsys.readouterr().out
    objects = pd.read_parquet(run / "objects.parquet").set_index("object")
    assert objects.mass.to_dict() == pytest.approx({"dense": 0.036, "heavy": 0.2, "plain": 0.072})
    assert objects.mass_from.to_dict() == {"dense": "file", "heavy": "given", "plain": "default"}
    assert objects.loc["heavy", "density"] == pytest.approx(0.2 / 72e-6)
    assert "note: mass of plain: a uniform solid of 1000 kg/m^3 (the default" in out
    assert "mass 36 g from the MJCF's geom density (a uniform solid of 500 kg/m^3" in out
    other = tmp_path / "other"
    assert _label(tmp_path / "plain.stl", "--density", "2000", "--out", other) == 0
    assert pd.read_parquet(other / "objects.parquet").mass.iloc[0] == pytest.approx(0.144)


def test_nothing_is_said_to_be_written_that_was_not(tmp_path, capsys):
    assert _label(tmp_path / "nothere.obj", "--out", tmp_path / "x") == 1
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.strip().splitlines() == [f"dexsim: error: {tmp_path / 'nothere.obj'}: "
                                                                        "no such file"]
    mesh, run = tmp_path / "block.stl", tmp_path / "run"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(mesh)
    assert _label(mesh, "--out", run) == 0
    assert f"labels of 1 object in {run}" in capsys.readouterr().out
    assert main(["export", str(run), "--out", str(tmp_path / "grasps.txt")]) == 2
    assert "not a grasps file" in _errors(capsys)[0] and not (tmp_path / "grasps.txt").exists()
    assert main(["replay", str(run), "--object", "block", "--out", str(tmp_path / "film.avi")]) == 2
    assert "give --out a file name ending in .mp4" in _errors(capsys)[0]


def test_simulate_into_a_new_folder_twice_takes_over_only_what_it_lacks(tmp_path, capsys):
    mesh, run, new = tmp_path / "block.stl", tmp_path / "run", tmp_path / "new"
    trimesh.creation.box((0.05, 0.04, 0.03)).export(mesh)
    assert _label(mesh, "--out", run) == 0
    sim = ["simulate", str(run), "--out", str(new), "--draws", "1", "--engine", "mujoco", "--quiet", "--executor",
           "serial", "--cache", str(tmp_path / "cache")]
    assert main(sim) == 0
    first = pd.read_parquet(new / "trials.parquet")
    capsys.readouterr()
    assert main(sim) == 0
    err = capsys.readouterr().err
    assert "simulate: already done (6 trials)" in err and "Traceback" not in err
    pd.testing.assert_frame_equal(pd.read_parquet(new / "trials.parquet"), first)
    # The taken-over chunks are the source's, linked: not copies that could drift.
    chunk = "chunks/label_grasps/block.parquet"
    assert (new / chunk).stat().st_ino == (run / chunk).stat().st_ino

"""Bring your own, end to end through the command line: true sizes and units, URDF and MJCF
objects, grasps from another planner in and out, and every bad input a one-line error or a
reported failure with a consistent exit code, the other inputs processed."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pytest
import trimesh

from experiments.cli import main

FAST = ["--grasps", "10", "--draws", "12", "--quiet", "--executor", "serial", "--set", "prepare.sdf.resolution=32"]


def _label(*args):
    return main(["label", *map(str, args), *FAST])


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    d = tmp_path_factory.mktemp("shapes")
    trimesh.creation.box((0.04, 0.05, 0.07)).export(d / "box_m.stl")                  # metres
    trimesh.creation.box((10.3, 5.3, 2.4)).export(d / "butter_cm.stl")                # a butter pack in cm
    trimesh.creation.box((0.001, 0.001, 0.001)).export(d / "speck.stl")                # 1 mm
    rng = np.random.default_rng(0)
    tris = rng.uniform(-0.03, 0.03, (60, 3, 3))
    trimesh.Trimesh(tris.reshape(-1, 3), np.arange(180).reshape(-1, 3), process=False).export(d / "soup.stl")
    return d


def test_a_metre_mesh_keeps_its_size_and_the_terminal_says_its_unit(shapes, tmp_path, capsys):
    assert _label(shapes / "box_m.stl", "--out", tmp_path / "r") == 0
    objects = pd.read_parquet(tmp_path / "r" / "objects.parquet")
    row = objects.iloc[0]
    assert sorted([row.extent_x, row.extent_y, row.extent_z]) == pytest.approx([0.04, 0.05, 0.07])
    assert row.units == "m" and row.mass == pytest.approx(0.14)
    assert "m (detected)" in capsys.readouterr().out


def test_a_centimetre_mesh_is_refused_naming_the_flag_then_converted_with_it(shapes, tmp_path, capsys):
    assert _label(shapes / "butter_cm.stl", "--out", tmp_path / "a") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "butter_cm.stl" in err[0] and "--units" in err[0] and "cm" in err[0]
    assert _label(shapes / "butter_cm.stl", "--units", "cm", "--out", tmp_path / "b") == 0
    row = pd.read_parquet(tmp_path / "b" / "objects.parquet").iloc[0]
    assert sorted([row.extent_x, row.extent_y, row.extent_z]) == pytest.approx([0.024, 0.053, 0.103])
    assert row.units == "cm" and row.units_how == "given" and row.mass == pytest.approx(0.131, rel=0.01)


def test_bad_objects_fail_one_line_each_and_the_good_one_is_labelled(shapes, tmp_path, capsys):
    empty = tmp_path / "empty_folder"
    empty.mkdir()
    code = _label(shapes / "box_m.stl", shapes / "speck.stl", shapes / "soup.stl", empty, "--out", tmp_path / "r")
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3, err
    assert any("speck.stl" in e and "1 mm" in e and ("too small" in e or "graspable size" in e) for e in err)
    assert any("soup.stl" in e and "triangles" in e for e in err)
    assert any("empty_folder" in e for e in err)
    objects = pd.read_parquet(tmp_path / "r" / "objects.parquet").set_index("object")
    assert objects.loc["box_m", "status"] == "ok" and (objects.status == "error").sum() == 3


@pytest.mark.parametrize("scale", ["0", "-1", "abc"])
def test_a_bad_scale_is_a_usage_error(shapes, tmp_path, capsys, scale):
    with pytest.raises(SystemExit) as exc:
        _label(shapes / "box_m.stl", "--scale", scale, "--out", tmp_path / "r")
    assert exc.value.code == 2 and "--scale" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_out_that_is_a_file_or_not_writable_is_a_usage_error(shapes, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    assert _label(shapes / "box_m.stl", "--out", tmp_path / "afile") == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert _label(shapes / "box_m.stl", "--out", ro / "run") == 2
        assert "not writable" in capsys.readouterr().err


def test_report_on_a_run_without_trials_says_what_to_run(shapes, tmp_path, capsys):
    assert _label(shapes / "box_m.stl", "--out", tmp_path / "r") == 0
    capsys.readouterr()
    assert main(["report", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no simulated trials" in err[0] and "dexsim simulate" in err[0]


def _urdf_and_mjcf(folder, mesh_name):
    (folder / "box.urdf").write_text(f"""<robot name="box"><link name="base">
<visual><geometry><mesh filename="{mesh_name}"/></geometry></visual></link></robot>""")
    (folder / "box.xml").write_text(f"""<mujoco model="box"><asset><mesh name="m" file="{mesh_name}"/></asset>
<worldbody><body name="b"><geom type="mesh" mesh="m"/></body></worldbody></mujoco>""")


def test_urdf_and_mjcf_objects_label_and_simulate_like_their_mesh(tmp_path):
    trimesh.creation.box((0.04, 0.05, 0.07)).export(tmp_path / "box.stl")
    _urdf_and_mjcf(tmp_path, "box.stl")
    runs = {}
    for kind in ("stl", "urdf", "xml"):
        src = tmp_path / f"box.{kind}"
        # The same object name keys the same draws, so the three runs must agree draw by draw.
        named = tmp_path / kind
        named.mkdir()
        link = named / f"box.{kind}"
        link.write_bytes(src.read_bytes())
        if kind != "stl":
            (named / "box.stl").write_bytes((tmp_path / "box.stl").read_bytes())
        run = tmp_path / f"run_{kind}"
        assert _label(link, "--out", run) == 0
        assert main(["simulate", str(run), "--draws", "2", "--engine", "mujoco", "--quiet", "--executor", "serial",
                     "--cache", str(tmp_path / "cache")]) == 0
        runs[kind] = run
    ref = pd.read_parquet(runs["stl"] / "grasps.parquet")
    ref_trials = pd.read_parquet(runs["stl"] / "trials.parquet")
    for kind in ("urdf", "xml"):
        g = pd.read_parquet(runs[kind] / "grasps.parquet")
        np.testing.assert_allclose(g.pf, ref.pf)
        np.testing.assert_allclose(g[["center_x", "center_y", "center_z"]], ref[["center_x", "center_y", "center_z"]],
                                   atol=1e-9)
        t = pd.read_parquet(runs[kind] / "trials.parquet")
        assert list(t.outcome) == list(ref_trials.outcome)


@pytest.mark.parametrize("suffix,frame", [(".h5", None), (".csv", "center"), (".json", "franka_hand")])
def test_exported_grasps_imported_again_give_identical_labels_and_trials(tmp_path, suffix, frame):
    """dexsim export, then dexsim simulate --grasps: the same grasps (to 1e-9), so the same draws,
    the same P_F and the same simulated outcomes; the .h5 case is ACRONYM's layout and frame."""
    mesh = tmp_path / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.06)).export(mesh)
    sim = ["--draws", "2", "--engine", "pybullet", "--quiet", "--executor", "serial", "--cache", str(tmp_path / "c")]
    run = tmp_path / "run"
    assert main(["label", str(mesh), "--out", str(run), "--grasps", "6", "--draws", "100", "--quiet",
                 "--executor", "serial"]) == 0
    assert main(["simulate", str(run), *sim]) == 0
    out = tmp_path / f"grasps{suffix}"
    assert main(["export", str(run), "--out", str(out), *(["--frame", frame] if frame else [])]) == 0
    other = tmp_path / "imported"
    assert main(["simulate", str(mesh), "--grasps", str(out), "--out", str(other), *sim]) == 0
    a, b = (pd.read_parquet(r / "grasps.parquet") for r in (run, other))
    xyz = [f"{p}_{c}" for p in ("center", "axis", "approach") for c in "xyz"]
    np.testing.assert_allclose(b[xyz].to_numpy(), a[xyz].to_numpy(), atol=1e-9)
    np.testing.assert_array_equal(b.pf.to_numpy(), a.pf.to_numpy())
    ta, tb = (pd.read_parquet(r / "trials.parquet") for r in (run, other))
    assert list(tb.outcome) == list(ta.outcome) and list(tb.stage) == list(ta.stage)
    # Poses that went through a file differ in their last bits (1e-16 m); the approach's and the
    # closing's contact dynamics amplify that to a fraction of a millimetre of slip, not more.
    np.testing.assert_allclose(tb.slip.to_numpy(), ta.slip.to_numpy(), atol=1e-3)


def test_grasps_of_another_width_are_refused_in_one_line(tmp_path, capsys):
    from planning.grasp_io import GraspTable, write_grasps
    mesh = tmp_path / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.06)).export(mesh)
    write_grasps(tmp_path / "g.npz", GraspTable(np.eye(4)[None].repeat(3, 0), widths=np.full(3, 0.08)))
    code = main(["simulate", str(mesh), "--grasps", str(tmp_path / "g.npz"), "--out", str(tmp_path / "r"),
                 "--quiet", "--executor", "serial", "--engine", "mujoco", "--draws", "1"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "g.npz" in err[0] and "80 mm wide" in err[0] and "opens 100 mm" in err[0]
    assert "--gripper franka" in err[0] and "--width-policy opening" in err[0]

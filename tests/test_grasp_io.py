"""Grasps in and out: round trips through every layout, ACRONYM's HDF5 layout and hand frame,
the object file's frame, and one clear line for each malformed or mismatched grasps file."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from planning.errors import GraspFileError
from planning.grasp import AntipodalConfig, GraspSet, sample_antipodal
from planning.grasp_io import (CENTER, FRANKA_HAND, GraspTable, GripperFrame, export_grasps, from_grasp_set,
                               import_grasps, read_grasps, to_grasp_set, write_grasps)
from planning.mesh import PrepareConfig, prepare_file
from planning.sdf import SdfConfig

SDF = SdfConfig(resolution=24)
FILE_POSE = trimesh.transformations.compose_matrix(angles=[0.3, -0.8, 1.9], translate=[12.0, -40.0, 7.0])


@pytest.fixture(scope="module")
def mm_box(tmp_path_factory):
    """A 40 x 50 x 70 mm box written in millimetres, turned and moved in its file: the file
    frame, the metre frame and the principal frame all differ."""
    d = tmp_path_factory.mktemp("box")
    box = trimesh.creation.box((40.0, 50.0, 70.0))
    box.apply_transform(FILE_POSE)
    box.export(d / "box_mm.stl")
    return d / "box_mm.stl"


@pytest.fixture(scope="module")
def obj(mm_box):
    return prepare_file(mm_box, config=PrepareConfig(gripper_width=0.08, sdf=SDF))


@pytest.fixture(scope="module")
def grasps(obj):
    return sample_antipodal(obj, AntipodalConfig(n_grasps=12, batch=300), seed=2)


def _same(a: GraspSet, b: GraspSet, tol=1e-9):
    assert len(a) == len(b) and a.width == b.width
    for x, y in ((a.centers, b.centers), (a.axes, b.axes), (a.approaches, b.approaches)):
        assert np.abs(x - y).max() < tol


@pytest.mark.parametrize("suffix", [".csv", ".npz", ".json", ".h5"])
@pytest.mark.parametrize("frame", [CENTER, FRANKA_HAND, GripperFrame(1, 0, 0.02, "custom")])
def test_export_then_import_gives_the_same_grasps(tmp_path, obj, grasps, suffix, frame):
    pf = np.linspace(0, 1, len(grasps))
    ids = np.arange(len(grasps), dtype=np.int64) + 100
    path = tmp_path / f"grasps{suffix}"
    export_grasps(path, grasps, obj, {"pf": pf, "grasp_id": ids}, frame=frame)
    back = import_grasps(path, obj)
    _same(back.grasps, grasps)
    assert np.allclose(back.columns["pf"], pf, rtol=0, atol=1e-15)
    assert np.array_equal(back.columns["grasp_id"], ids)
    assert back.notes == ()


def test_exported_poses_are_in_the_mesh_files_frame_in_metres(tmp_path, obj, grasps, mm_box):
    table = from_grasp_set(grasps, obj)
    # the grasp centres, taken back to the file's millimetres, are where the principal-frame
    # centres are on the file's box
    to_file_mm = np.linalg.inv(obj.transform)
    expected = trimesh.transform_points(grasps.centers, to_file_mm) / obj.unit_scale
    assert np.allclose(table.poses[:, :3, 3] / obj.unit_scale, expected, atol=1e-9)
    # and they lie on the file box's surface region: inside its bounds, grown by the opening
    file_box = trimesh.load(mm_box, force="mesh")
    inside = file_box.bounds[0] - 80 <= expected
    assert inside.all() and (expected <= file_box.bounds[1] + 80).all()
    assert table.object_scale == pytest.approx(0.001) and table.object_file == str(mm_box)
    # the closing axis is the pose's x column, the approach its z, right-handed
    rot = obj.transform[:3, :3]
    assert np.allclose(table.poses[:, :3, 0] @ rot.T, grasps.axes, atol=1e-12)
    assert np.allclose(np.linalg.det(table.poses[:, :3, :3]), 1.0)


def test_the_franka_hand_frame_puts_the_centre_0_1034_m_along_z(obj):
    # a hand pose whose TCP is at the box's centre (the file frame's box centre, in metres)
    centre_file = FILE_POSE[:3, 3] * 0.001
    hand = np.eye(4)
    hand[:3, :3] = FILE_POSE[:3, :3]
    hand[:3, 3] = centre_file - 0.1034 * FILE_POSE[:3, 2]
    table = GraspTable(hand[None], np.array([0.08]), {}, FRANKA_HAND, "", 0.001)
    g = to_grasp_set(table, obj).grasps
    assert np.allclose(g.centers[0], 0.0, atol=1e-8)      # the principal origin: the box centre (float32 STL)
    assert np.allclose(g.axes[0], obj.transform[:3, :3] @ FILE_POSE[:3, 0], atol=1e-12)
    assert np.allclose(g.approaches[0], obj.transform[:3, :3] @ FILE_POSE[:3, 2], atol=1e-12)


def _acronym_file(path, poses, success, scale, opening=0.08):
    with h5py.File(path, "w") as f:
        f["grasps/transforms"] = poses
        f["grasps/qualities/flex/object_in_gripper"] = success
        f["grasps/qualities/flex/object_motion_during_closing_linear"] = np.linspace(0, 0.01, len(poses))
        f["object/file"] = "meshes/Box/box_mm.obj"
        f["object/scale"] = scale
        f["object/mass"] = 0.14
        f["gripper/type"] = "panda"
        f["gripper/configuration"] = np.array([opening / 2])


def test_an_acronym_file_round_trips(tmp_path, obj, grasps):
    hand = from_grasp_set(grasps, obj, FRANKA_HAND).poses
    success = (np.arange(len(hand)) % 2).astype(np.int64)
    original = tmp_path / "Box_0.001.h5"
    _acronym_file(original, hand, success, 0.001)
    table = read_grasps(original)
    assert table.frame == FRANKA_HAND and np.allclose(table.widths, 0.08) and table.object_scale == 0.001
    imported = to_grasp_set(table, obj, str(original))
    _same(imported.grasps, grasps)
    out = tmp_path / "again.h5"
    export_grasps(out, imported.grasps, obj, imported.columns)
    with h5py.File(out) as a, h5py.File(original) as b:
        assert np.abs(a["grasps/transforms"][()] - b["grasps/transforms"][()]).max() < 1e-12
        for name in ("flex/object_in_gripper", "flex/object_motion_during_closing_linear"):
            assert np.array_equal(a[f"grasps/qualities/{name}"][()], b[f"grasps/qualities/{name}"][()])
        assert a["gripper/configuration"][()][0] == pytest.approx(0.04)
        assert a["object/scale"][()] == pytest.approx(0.001)


def test_acronym_json_is_read_in_the_hand_frame(tmp_path, obj, grasps):
    hand = from_grasp_set(grasps, obj, FRANKA_HAND).poses
    path = tmp_path / "acronym.json"
    path.write_text(json.dumps({"transforms": hand.tolist(), "quality_flex_object_in_gripper": [1] * len(hand),
                                "object": "box.obj", "object_scale": 0.001}))
    table = read_grasps(path)
    assert table.frame == FRANKA_HAND
    _same(to_grasp_set(table, obj).grasps, grasps)


def test_quaternions_and_rotation_matrices_in_csv(tmp_path, obj, grasps):
    table = from_grasp_set(grasps, obj)
    rot = table.poses[:, :3, :3]
    q = Rotation.from_matrix(rot).as_quat()
    header = "x,y,z," + ",".join(f"r{i}{j}" for i in range(3) for j in range(3)) + ",width\n"
    rows = [",".join(repr(float(v)) for v in [*p[:3, 3], *p[:3, :3].reshape(-1), 0.08]) for p in table.poses]
    path = tmp_path / "matrix.csv"
    path.write_text("# object_scale: 0.001\n" + header + "\n".join(rows) + "\n")
    _same(import_grasps(path, obj).grasps, grasps)
    assert np.allclose(q[:, 3] ** 2 + (q[:, :3] ** 2).sum(axis=1), 1)


def _write(tmp_path, name, poses, **kw):
    table = GraspTable(poses, kw.pop("widths", np.full(len(poses), 0.08)), kw.pop("columns", {}), CENTER, "",
                       kw.pop("scale", 0.001))
    path = tmp_path / name
    extra = {} if table.object_scale is None else {"object_scale": table.object_scale}
    np.savez(path, poses=table.poses, width=table.widths, **extra)
    return path


def test_malformed_grasps_are_named_by_row(tmp_path, obj, grasps):
    good = from_grasp_set(grasps, obj).poses
    nan = good.copy()
    nan[3, 0, 3] = np.nan
    stretched = good.copy()
    stretched[[1, 4], :3, :3] *= 1.2                      # beyond a measured pose's error
    mirrored = good.copy()
    mirrored[2, :3, 1] *= -1
    cases = [
        (nan, "1 of 12 grasp poses have NaN or infinite values (row 3)"),
        (stretched, "2 of 12 grasp rotations are not orthonormal right-handed rotations (rows 1, 4; row "),
        (mirrored, "1 of 12 grasp rotations are not orthonormal right-handed rotations (row 2; row 2: "),
        (good[:, :3, :], "grasp poses have shape (12, 3, 4), expected (N, 4, 4)"),
        (good[:0], "no grasps in the file"),
    ]
    for i, (poses, expected) in enumerate(cases):
        path = _write(tmp_path, f"bad{i}.npz", poses, widths=np.full(len(poses), 0.08))
        with pytest.raises(GraspFileError) as info:
            import_grasps(path, obj)
        assert str(info.value).startswith(f"{path}: ") and expected in str(info.value), str(info.value)


def _disturbed(rot: np.ndarray, size: float, rng) -> np.ndarray:
    """Rotations (N, 3, 3) with every entry moved by up to ``size``: measured, not exact."""
    return rot + rng.uniform(-size, size, rot.shape)


@pytest.mark.parametrize("suffix", [".csv", ".npz", ".json", ".h5"])
def test_measured_rotations_are_made_exact_with_a_warning_naming_the_rows(tmp_path, obj, grasps, suffix, caplog):
    rng = np.random.default_rng(0)
    table = from_grasp_set(grasps, obj)
    poses = table.poses.copy()
    poses[[2, 7], :3, :3] = _disturbed(poses[[2, 7], :3, :3], 0.01, rng)
    path = tmp_path / f"measured{suffix}"
    if suffix == ".csv":                                   # rotation matrices as a measuring system logs them
        import pandas as pd
        cols = {c: poses[:, i, 3] for i, c in enumerate("xyz")}
        cols |= {f"r{i}{j}": poses[:, i, j] for i in range(3) for j in range(3)}
        pd.DataFrame(cols | {"width": table.widths}).to_csv(path, index=False)
    else:
        from planning import grasp_io
        write = {".npz": "npz", ".json": "json", ".h5": "hdf5"}[suffix]
        # Written as a measuring system would: without the writers' own check.
        getattr(grasp_io, f"_write_{write}")(path, GraspTable(poses, table.widths, {}, table.frame, table.object_file,
                                                               table.object_scale))
    with caplog.at_level("WARNING"):
        back = import_grasps(path, obj)
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any("rotations were" in m and "rows 2, 7" in m for m in warned), warned
    assert any("rotations were" in n for n in back.notes)
    # The nearest rotation: the grasps move by about the disturbance, no more.
    assert np.abs(back.grasps.axes - grasps.axes).max() < 0.03
    assert np.abs(back.grasps.centers - grasps.centers).max() < 0.03 * 0.2


def test_measured_quaternions_are_normalised_with_a_warning(tmp_path, obj, grasps, caplog):
    import pandas as pd
    poses = from_grasp_set(grasps, obj).poses
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()[:, [3, 0, 1, 2]]
    q[4] *= 1.02
    cols = {c: poses[:, i, 3] for i, c in enumerate("xyz")} | {f"q{c}": q[:, i] for i, c in enumerate("wxyz")}
    pd.DataFrame(cols | {"width": np.full(len(q), 0.08)}).to_csv(tmp_path / "q.csv", index=False)
    with caplog.at_level("WARNING"):
        back = import_grasps(tmp_path / "q.csv", obj)
    assert any("quaternions were up to 0.02 off unit length" in r.getMessage() and "row 4" in r.getMessage()
               for r in caplog.records)
    _same(back.grasps, grasps, tol=1e-6)
    q[4] *= 1.2
    pd.DataFrame(cols | {"qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
                         "width": np.full(len(q), 0.08)}).to_csv(tmp_path / "q2.csv", index=False)
    with pytest.raises(GraspFileError, match=r"1 of 12 grasp quaternions are not of unit length \(row 4"):
        import_grasps(tmp_path / "q2.csv", obj)


def test_a_rotation_beyond_the_measured_tolerance_is_refused(tmp_path, obj, grasps):
    poses = from_grasp_set(grasps, obj).poses.copy()
    poses[5, :3, :3] = _disturbed(poses[5, :3, :3][None], 0.2, np.random.default_rng(1))[0]
    path = _write(tmp_path, "off.npz", poses, widths=np.full(len(poses), 0.08))
    with pytest.raises(GraspFileError, match=r"1 of 12 grasp rotations are not orthonormal .*row 5.*within 0.05"):
        import_grasps(path, obj)


@pytest.mark.parametrize("suffix", [".csv", ".npz", ".json", ".h5"])
def test_grasps_in_a_world_frame_with_object_poses_and_the_object_mass(tmp_path, obj, grasps, suffix):
    """Real trials: the object stood somewhere in the robot's world, tilted; the grasps were measured in that
    world. The grasps relative to the object come back, and so does the object's orientation to gravity."""
    table = from_grasp_set(grasps, obj)
    tilt = trimesh.transformations.compose_matrix(angles=[0.0, np.pi / 2, 0.4], translate=[0.5, -0.2, 0.8])
    objects = np.repeat(tilt[None], len(grasps), axis=0)
    world = GraspTable(objects @ table.poses, table.widths, {"success": np.arange(len(grasps)) % 2}, table.frame,
                       table.object_file, table.object_scale, objects, 0.003)
    path = tmp_path / f"trials{suffix}"
    write_grasps(path, world)
    back = import_grasps(path, obj)
    _same(back.grasps, grasps, tol=1e-9)
    assert back.object_mass == pytest.approx(0.003)
    assert back.columns["success"].tolist() == (np.arange(len(grasps)) % 2).tolist()
    # The principal frame's orientation in the world: the file frame's (tilt) after the principal one.
    to_file = np.linalg.inv(obj.transform)[:3, :3] * obj.rescale
    assert np.allclose(back.object_world, tilt[:3, :3] @ to_file, atol=1e-9)


def test_widths_other_than_the_opening_are_refused_or_evaluated_from_the_opening(tmp_path, obj, grasps):
    poses = from_grasp_set(grasps, obj).poses
    widths = np.full(len(poses), 0.08)
    widths[[0, 5]] = [0.05, 0.06]
    path = _write(tmp_path, "widths.npz", poses, widths=widths)
    with pytest.raises(GraspFileError, match=r"2 of 12 grasps have width 0.05 to 0.06 m \(rows 0, 5\), not the "
                                             r"gripper's 0.08 m opening"):
        import_grasps(path, obj)
    opened = import_grasps(path, obj, width_policy="opening")
    _same(opened.grasps, grasps)
    assert opened.notes == ("2 of 12 grasps have width 0.05 to 0.06 m (rows 0, 5), not the gripper's 0.08 m "
                            "opening (within 1 mm): evaluated from the full opening",)
    # Within the tolerance a width is the opening: ACRONYM's Franka (0.08 m) on the Franka URDF's 0.07973 m.
    near = _write(tmp_path, "near.npz", poses, widths=np.full(len(poses), 0.08 - 0.9e-3))
    assert import_grasps(near, obj).notes == ()
    far = _write(tmp_path, "far.npz", poses, widths=np.full(len(poses), 0.08 - 1.1e-3))
    with pytest.raises(GraspFileError, match="12 of 12 grasps have width 0.0789 m"):
        import_grasps(far, obj)


def test_grasps_in_the_wrong_units_or_scale_are_caught(tmp_path, obj, grasps):
    table = from_grasp_set(grasps, obj)
    path = _write(tmp_path, "scale.npz", table.poses, scale=0.01)
    with pytest.raises(GraspFileError, match=r"for the mesh at scale 0.01 .* prepared at scale 0.001; "
                                             r"prepare it with --scale 0.01"):
        import_grasps(path, obj)
    in_mm = table.poses.copy()
    in_mm[:, :3, 3] *= 1000.0                                   # positions written in millimetres
    path = _write(tmp_path, "mm.npz", in_mm, scale=None)
    with pytest.raises(GraspFileError, match=r"12 of 12 grasp centres lie more than 80 mm from the object .*"
                                             r"mesh file's frame, in metres"):
        import_grasps(path, obj)
    # ACRONYM's hand poses read as if they were grasp centres: 103 mm off, caught the same way
    hand = tmp_path / "hand.h5"
    _acronym_file(hand, from_grasp_set(grasps, obj, FRANKA_HAND).poses, np.ones(len(grasps)), 0.001)
    with pytest.raises(GraspFileError, match="with the center gripper frame"):
        import_grasps(hand, obj, frame="center")


def test_bad_grasp_files_give_one_clear_line(tmp_path, obj):
    cases = {
        "missing.csv": (None, "no such file"),
        "grasps.txt": ("x", "unknown grasps format '.txt'"),
        "cols.csv": ("a,b\n1,2\n", "needs columns x, y, z and qw, qx, qy, qz"),
        "noorient.csv": ("x,y,z\n0,0,0\n", "needs grasp orientations"),
        "quat.csv": ("x,y,z,qw,qx,qy,qz\n0,0,0,0.9,0,0,0\n", "1 of 1 grasp quaternions are not of unit length (row 0"),
        "words.csv": ("x,y,z,qw,qx,qy,qz\na,0,0,1,0,0,0\n", "non-numeric pose values"),
        "empty.json": ("", "not a readable JSON file"),
        "list.json": ("[1, 2]", "expected a JSON object"),
        "noposes.json": ('{"format": "dexsim-grasps"}', "needs 'poses'"),
        "ragged.json": ('{"poses": [[[1, 0], [0, 1]]]}', "grasp poses have shape (1, 2, 2)"),
        "junk.npz": ("not a zip", "not a readable NPZ file"),
        "junk.h5": ("not hdf5", "not a readable HDF5 file"),
    }
    for name, (text, expected) in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(GraspFileError) as info:
            import_grasps(path, obj)
        message = str(info.value)
        assert message.startswith(f"{path}: ") and "\n" not in message and expected in message, message
    h5 = tmp_path / "nogrouped.h5"
    with h5py.File(h5, "w") as f:
        f["object/scale"] = 1.0
    with pytest.raises(GraspFileError, match="no dataset grasps/transforms"):
        read_grasps(h5)


def test_rescaled_objects_take_grasps_scaled_with_them(tmp_path):
    big = tmp_path / "big.stl"
    trimesh.creation.box((0.2, 0.3, 0.4)).export(big)
    obj = prepare_file(big, config=PrepareConfig(rescale=True, sdf=SDF))
    assert obj.rescale == pytest.approx(0.4) and obj.unit_scale == pytest.approx(1.0)
    # a grasp across the 200 mm side at the true size's centre lands at the rescaled centre
    hand = np.eye(4)
    table = GraspTable(hand[None], np.array([0.1]), {}, CENTER, "", 1.0)
    g = to_grasp_set(table, obj).grasps
    assert np.allclose(g.centers, 0.0, atol=1e-12)
    export = from_grasp_set(g, obj)
    assert np.allclose(export.poses, hand[None], atol=1e-12)


def test_written_files_are_readable_by_others(tmp_path, obj, grasps):
    import os
    import stat
    old = os.umask(0o022)
    try:
        for suffix in (".csv", ".npz", ".json", ".h5"):
            path = tmp_path / f"g{suffix}"
            export_grasps(path, grasps, obj)
            assert stat.S_IMODE(path.stat().st_mode) & 0o044 == 0o044
        assert not list(tmp_path.glob(".*.tmp"))
    finally:
        os.umask(old)
    with pytest.raises(GraspFileError):
        write_grasps(tmp_path / "x.csv", GraspTable(np.zeros((2, 4, 4))))


def test_damaged_npz_and_hdf5_files_are_one_line_errors(tmp_path, obj, grasps):
    npz, h5 = tmp_path / "g.npz", tmp_path / "g.h5"
    export_grasps(npz, grasps, obj)
    export_grasps(h5, grasps, obj)
    data = bytearray(npz.read_bytes())
    start = data.index(b"poses.npy") + 200                 # inside the stored poses: the CRC no longer matches
    data[start:start + 8] = b"\x00" * 8
    npz.write_bytes(bytes(data))
    with pytest.raises(GraspFileError, match=f"^{npz}: not a readable NPZ file .*CRC"):
        import_grasps(npz, obj)
    h5.write_bytes(h5.read_bytes()[:3000])                  # cut short
    with pytest.raises(GraspFileError, match=f"^{h5}: not a readable HDF5 file"):
        import_grasps(h5, obj)

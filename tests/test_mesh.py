"""Prepared objects: principal frame, rescaling, mass properties, and every kind of bad mesh."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from experiments.objects import pybullet_data_path
from planning.mesh import (MeshError, PrepareConfig, load_prepared, prepare_file, prepare_mesh,
                           save_prepared)
from planning.sdf import SdfConfig

COARSE = PrepareConfig(sdf=SdfConfig(resolution=32))


def _bunny_mesh():
    m = trimesh.load(pybullet_data_path() / "bunny.obj", force="mesh", process=False)
    return trimesh.Trimesh(np.asarray(m.vertices) * 0.075, m.faces, process=False)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_principal_frame_is_invariant_to_rigid_motion(seed):
    mesh = _bunny_mesh()
    rng = np.random.default_rng(seed)
    moved = mesh.copy()
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    pose[:3, 3] = rng.uniform(-1, 1, 3)
    moved.apply_transform(pose)
    a = prepare_mesh(mesh, "a", COARSE)
    b = prepare_mesh(moved, "b", COARSE)
    # The bunny has no symmetry, so the sign rule fixes the frame completely:
    # the same vertices land at the same principal-frame coordinates.
    assert np.abs(a.mesh.vertices - b.mesh.vertices).max() < 1e-9
    assert np.allclose(a.mass.com, b.mass.com, atol=1e-9)
    # and the recorded transforms take each input onto the common frame
    back = trimesh.transform_points(np.asarray(moved.vertices), b.transform)
    assert np.abs(back - b.mesh.vertices).max() < 1e-9


def test_principal_axes_order_and_bounding_box_origin():
    box = trimesh.creation.box((0.03, 0.07, 0.05))
    box.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3)))
    obj = prepare_mesh(box, "box", COARSE)
    assert np.allclose(np.sort(obj.extents), obj.extents, atol=1e-9)     # x smallest, z largest
    assert np.allclose(obj.extents, [0.03, 0.05, 0.07], atol=1e-9)
    assert np.allclose(obj.mesh.bounds.mean(axis=0), 0, atol=1e-12)
    assert np.allclose(np.linalg.det(obj.transform[:3, :3]), 1.0)


def test_mass_properties_of_a_closed_mesh_are_exact():
    box = trimesh.creation.box((0.04, 0.05, 0.08))
    obj = prepare_mesh(box, "box", PrepareConfig(density=500.0, sdf=SdfConfig(resolution=24)))
    assert obj.mass.method == "mesh" and obj.watertight
    assert obj.mass.volume == pytest.approx(1.6e-4)
    assert obj.mass.mass == pytest.approx(0.08)
    ixx = 0.08 * (0.05 ** 2 + 0.08 ** 2) / 12                  # principal x is the 40 mm side
    assert obj.mass.inertia[0, 0] == pytest.approx(ixx)


def test_rescale_only_when_the_smallest_side_does_not_fit():
    big = trimesh.creation.box((0.2, 0.3, 0.4))
    obj = prepare_mesh(big, "big", COARSE)
    assert obj.extents.min() == pytest.approx(0.08)             # 80 % of the 100 mm opening
    assert obj.scale == pytest.approx(0.4)
    assert any("rescaled" in n for n in obj.notes)
    small = prepare_mesh(trimesh.creation.box((0.03, 0.3, 0.4)), "small", COARSE)
    assert small.scale == 1.0 and not small.notes
    kept = prepare_mesh(big, "kept", PrepareConfig(rescale=False, sdf=SdfConfig(resolution=24)))
    assert kept.extents.min() == pytest.approx(0.2)


def test_non_watertight_mesh_is_reported_and_gets_grid_mass(tmp_path):
    # At the default resolution (2.2 mm cells) the flood fill seals the mug's seams; at
    # 5 mm cells its walls would be thinner than a cell and it would become a shell.
    obj = prepare_file(pybullet_data_path() / "objects" / "mug.obj", "mug")
    assert not obj.watertight
    assert obj.mass.method == "sdf-grid"
    assert any("not watertight" in n for n in obj.notes)
    assert 1e-4 < obj.mass.volume < 4e-4                     # a ceramic mug's wall, not its bounding box


def test_cleaning_merges_texture_seams_and_drops_bad_triangles():
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    # split every face's vertices apart (as UV seams do) and add a degenerate and a duplicate face
    verts = box.vertices[box.faces].reshape(-1, 3)
    faces = np.arange(len(verts)).reshape(-1, 3)
    faces = np.vstack([faces, [[0, 0, 1]], faces[:1]])
    obj = prepare_mesh(trimesh.Trimesh(verts, faces, process=False), "seams", COARSE)
    assert obj.watertight and len(obj.mesh.faces) == 12 and len(obj.mesh.vertices) == 8


def test_save_and_load_round_trip(tmp_path, box):
    save_prepared(box, tmp_path / "box")
    back = load_prepared(tmp_path / "box")
    assert np.array_equal(back.mesh.vertices, box.mesh.vertices)
    assert np.array_equal(back.mesh.faces, box.mesh.faces)
    assert np.array_equal(back.sdf.values, box.sdf.values)
    assert np.array_equal(back.mass.inertia, box.mass.inertia)
    pts = np.random.default_rng(0).normal(size=(100, 3)) * 0.03
    assert np.array_equal(back.sdf(pts), box.sdf(pts))


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_bytes(data) if isinstance(data, bytes) else p.write_text(data)
    return p


BAD_INPUTS = {
    "empty.obj": ("", "empty file"),
    "words.obj": ("this is not a mesh\njust words\n", "no triangles"),
    "noise.stl": (bytes(range(256)) * 7, "not"),
    "nan.obj": ("v 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n", "NaN or infinite"),
    "inf.obj": ("v 0 0 0\nv inf 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n", "NaN or infinite"),
    "triangle.obj": ("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nf 1 2 3\n", "triangle"),
    "flat.obj": ("".join(f"v {x * 0.02} {y * 0.02} 0\n" for y in range(3) for x in range(3))
                 + "".join(f"f {a} {a + 1} {a + 4}\nf {a} {a + 4} {a + 3}\n" for a in (1, 2, 4, 5)),
                 "zero volume"),
    "mesh.xyz": ("1 2 3\n", "unsupported format"),
}


@pytest.mark.parametrize("name", sorted(BAD_INPUTS))
def test_bad_inputs_give_one_clear_line(tmp_path, name):
    data, expected = BAD_INPUTS[name]
    path = _write(tmp_path, name, data)
    with pytest.raises(MeshError) as info:
        prepare_file(path, config=COARSE)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path) + ": ")
    assert expected in message


def test_millimetre_files_are_flagged(tmp_path):
    path = tmp_path / "box_mm.stl"
    trimesh.creation.box((40.0, 50.0, 70.0)).export(path)      # a 40 x 50 x 70 mm box written in mm
    with pytest.raises(MeshError, match="in millimetres use scale 0.001"):
        prepare_file(path, config=PrepareConfig(rescale=False, sdf=SdfConfig(resolution=24)))
    obj = prepare_file(path, config=COARSE)                      # rescaled, with the same warning kept
    assert any("millimetres" in n for n in obj.notes) and obj.extents.max() < 0.2
    assert prepare_file(path, config=PrepareConfig(scale=0.001, sdf=SdfConfig(resolution=24))).extents.max() \
        == pytest.approx(0.07)


def test_enormous_meshes_are_refused(tmp_path):
    path = tmp_path / "dense.ply"
    trimesh.creation.icosphere(subdivisions=5, radius=0.03).export(path)    # 20,480 triangles
    with pytest.raises(MeshError, match="triangles exceed the limit of 10000"):
        prepare_file(path, config=PrepareConfig(max_faces=10_000, sdf=SdfConfig(resolution=24)))


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        prepare_file(tmp_path / "nope.obj")


def test_config_validation():
    with pytest.raises(ValueError):
        PrepareConfig(gripper_width=0)
    with pytest.raises(ValueError):
        PrepareConfig(fit_fraction=1.5)
    with pytest.raises(ValueError):
        SdfConfig(resolution=4)

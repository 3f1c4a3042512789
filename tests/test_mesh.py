"""Prepared objects: principal frame, mass properties, cleaning that keeps watertight meshes watertight,
and every kind of bad mesh or folder. Units and sizes: test_units.py."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from experiments.run.objects import pybullet_data_path
from planning.files.load import load_object
from planning.mesh import (MeshError, PrepareConfig, clean, load_prepared, prepare_file, prepare_mesh, save_prepared)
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
    "indices.off": ("OFF\n4 4 0\n0 0 0\n0.05 0 0\n0 0.05 0\n0 0 0.05\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 99\n",
                    "face index outside the range of its vertices"),
    "indices.ply": ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
                    "element face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n0.05 0 0\n0 0.05 0\n"
                    "0 0 0.05\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 99\n",
                    "1 triangle(s) refer to vertices that do not exist (the file has 4 vertices)"),
    "not_mjcf.xml": ("<robot name='x'/>\n", "not MJCF"),
    "broken.urdf": ("<robot><link name='a'>\n", "not valid URDF XML"),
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


def test_enormous_meshes_are_refused(tmp_path):
    path = tmp_path / "dense.ply"
    trimesh.creation.icosphere(subdivisions=5, radius=0.03).export(path)    # 20,480 triangles
    with pytest.raises(MeshError, match="triangles exceed the limit of 10000"):
        prepare_file(path, config=PrepareConfig(max_faces=10_000, sdf=SdfConfig(resolution=24)))


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        prepare_file(tmp_path / "nope.obj")


def test_config_validation():
    with pytest.raises(ValueError, match="gripper_width"):
        PrepareConfig(gripper_width=0)
    with pytest.raises(ValueError, match="fit_fraction"):
        PrepareConfig(fit_fraction=1.5)
    with pytest.raises(ValueError):
        SdfConfig(resolution=4)
    for scale in (0, -1):
        with pytest.raises(ValueError, match=f"scale must be a positive number .*got {scale}"):
            PrepareConfig(scale=scale)


# ---------------------------------------------------------------- cleaning

def _add_sliver(vertices: np.ndarray, faces: np.ndarray, face: int, corner: int, t: float):
    """Put a vertex m on the edge (a, b) of a triangle (a, b, c), split that triangle into
    (a, m, c) and (m, b, c), and close the slit with the zero-area triangle (a, b, m), as
    T-junction repairs leave them. A watertight mesh stays watertight."""
    f = faces[face]
    a, b, c = f[corner], f[(corner + 1) % 3], f[(corner + 2) % 3]
    m = len(vertices)
    vertices = np.vstack([vertices, (1 - t) * vertices[a] + t * vertices[b]])
    faces = np.vstack([np.delete(faces, face, axis=0), [[a, m, c], [m, b, c], [a, b, m]]])
    return vertices, faces


def _sliver_box(n_slivers: int, seed: int = 0, extents=(0.03, 0.12, 0.19)):
    """A watertight cereal-box-sized box with n zero-area slivers on its edges."""
    box = trimesh.creation.box(extents)
    v, f = np.asarray(box.vertices, dtype=float), np.asarray(box.faces)
    rng = np.random.default_rng(seed)
    for _ in range(n_slivers):
        good = trimesh.Trimesh(v, f, process=False).nondegenerate_faces()
        while True:      # an edge between two proper triangles (back-to-back slivers: see below)
            face, corner = int(rng.choice(np.flatnonzero(good))), int(rng.integers(3))
            a, b = f[face][corner], f[face][(corner + 1) % 3]
            across = [i for i in np.flatnonzero((f == a).any(axis=1) & (f == b).any(axis=1)) if i != face]
            if len(across) == 1 and good[across[0]]:
                break
        v, f = _add_sliver(v, f, face, corner, float(rng.uniform(0.2, 0.8)))
    return trimesh.Trimesh(v, f, process=False)


@pytest.mark.parametrize("n_slivers", [1, 7, 20])
def test_cleaning_removes_zero_area_faces_and_keeps_the_mesh_watertight(n_slivers):
    mesh = _sliver_box(n_slivers, seed=n_slivers)
    assert mesh.is_watertight and (~mesh.nondegenerate_faces()).sum() == n_slivers
    # dropping the slivers, as cleaning used to, opens the mesh
    dropped = mesh.copy()
    dropped.update_faces(dropped.nondegenerate_faces())
    assert not dropped.is_watertight
    cleaned, report = clean(mesh)
    assert cleaned.is_watertight and cleaned.is_winding_consistent
    assert cleaned.nondegenerate_faces().all()
    assert report.split_slivers == n_slivers and report.kept_slivers == 0
    assert cleaned.volume == pytest.approx(0.03 * 0.12 * 0.19, rel=1e-12)
    assert cleaned.area == pytest.approx(mesh.area, rel=1e-12)
    obj = prepare_mesh(mesh, "cereal", COARSE)
    assert obj.watertight and obj.mass.method == "mesh"
    assert obj.mass.mass == pytest.approx(0.03 * 0.12 * 0.19 * 1000.0, rel=1e-9)


def test_slivers_stacked_on_one_edge_are_removed_in_passes():
    box = trimesh.creation.box((0.04, 0.05, 0.07))
    v, f = np.asarray(box.vertices, dtype=float), np.asarray(box.faces)
    v, f = _add_sliver(v, f, 0, 0, 0.5)                 # sliver (a, b, m1); the triangle (a, m1, c) is row -3
    v, f = _add_sliver(v, f, len(f) - 3, 0, 0.5)         # a second one on a-m1, against the first
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and (~mesh.nondegenerate_faces()).sum() == 2
    cleaned, report = clean(mesh)
    assert cleaned.is_watertight and cleaned.nondegenerate_faces().all() and report.split_slivers == 2


def test_a_duplicated_vertex_sliver_is_merged_away():
    box = trimesh.creation.box((0.04, 0.05, 0.07))
    v, f = np.asarray(box.vertices, dtype=float), np.asarray(box.faces).copy()
    # vertex 0 duplicated: the faces on one side use the copy, plus a sliver (0, copy, b)
    v = np.vstack([v, v[0]])
    uses = np.flatnonzero((f == 0).any(axis=1))[:2]
    f[uses] = np.where(f[uses] == 0, 8, f[uses])
    mesh = trimesh.Trimesh(v, f, process=False)
    cleaned, _ = clean(mesh)
    assert cleaned.is_watertight and len(cleaned.vertices) == 8 and len(cleaned.faces) == 12


def test_back_to_back_slivers_that_cannot_go_are_kept_and_noted():
    # two slivers on either side of one edge: removing them would leave a zero-width slit
    box = trimesh.creation.box((0.04, 0.05, 0.07))
    v, f = np.asarray(box.vertices, dtype=float), np.asarray(box.faces)
    a, b, c = f[0]
    other = next(i for i in range(1, len(f)) if {a, b} <= set(f[i]))
    d = next(x for x in f[other] if x not in (a, b))
    m, m2 = len(v), len(v) + 1
    v = np.vstack([v, 0.5 * (v[a] + v[b]), 0.3 * v[a] + 0.7 * v[b]])
    rest = np.delete(f, [0, other], axis=0)
    f = np.vstack([rest, [[a, m, c], [m, b, c], [a, b, m], [b, m2, d], [m2, a, d], [b, a, m2]]])
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight
    cleaned, report = clean(mesh)
    assert cleaned.is_watertight and report.kept_slivers == 2
    obj = prepare_mesh(mesh, "slit", COARSE)
    assert obj.watertight and any("kept 2 zero-area triangle(s)" in n for n in obj.notes)


# ---------------------------------------------------------------- more bad inputs

def _soup(n: int = 400, seed: int = 0) -> trimesh.Trimesh:
    """n disconnected triangles scattered in a 50 mm cube."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 0.05, (n, 1, 3))
    return trimesh.Trimesh((centres + rng.normal(scale=0.003, size=(n, 3, 3))).reshape(-1, 3),
                           np.arange(3 * n).reshape(-1, 3), process=False)


def test_a_triangle_soup_is_refused(tmp_path):
    path = tmp_path / "soup.stl"
    _soup().export(path)
    with pytest.raises(MeshError) as info:
        prepare_file(path, config=COARSE)
    message = str(info.value)
    assert message.startswith(f"{path}: a soup of disconnected fragments")
    assert re.search(r"(39\d|400) of its 400 pieces are open", message) and "\n" not in message


def test_scan_specks_beside_a_body_are_not_a_soup():
    # a closed body with a few stray triangles, as scans have: accepted
    body = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    specks = _soup(5, seed=1)
    mesh = trimesh.util.concatenate([body, specks])
    obj = prepare_mesh(mesh, "scan", COARSE)
    assert not obj.watertight and obj.mass.volume == pytest.approx(4 / 3 * np.pi * 0.03 ** 3, rel=0.1)


def test_folders_are_not_mesh_files(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MeshError, match=f"^{empty}: an empty folder, not a mesh file$"):
        prepare_file(empty, config=COARSE)
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "readme.txt").write_text("no meshes here\n")
    with pytest.raises(MeshError, match=r"a folder with no mesh or robot files in it \(1 other file"):
        prepare_file(notes, config=COARSE)
    full = tmp_path / "full"
    full.mkdir()
    trimesh.creation.box((0.04, 0.05, 0.06)).export(full / "a.stl")
    with pytest.raises(MeshError, match="a folder of 1 mesh or robot file"):
        load_object(full)


def test_unreadable_files_are_named(tmp_path, monkeypatch):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(MeshError, match=f"^{bad}: not a readable GLB mesh"):
        prepare_file(bad, config=COARSE)
    truncated = tmp_path / "truncated.stl"
    trimesh.creation.box((0.04, 0.05, 0.06)).export(truncated)
    truncated.write_bytes(truncated.read_bytes()[:200])
    with pytest.raises(MeshError, match=f"^{truncated}: "):
        prepare_file(truncated, config=COARSE)
    # a file the process may not read (tests run as root here, so the denial is simulated)
    locked = tmp_path / "locked.obj"
    locked.write_text("v 0 0 0\n")
    real_open = open

    def deny(path, *args, **kwargs):
        if str(path) == str(locked):
            raise PermissionError(13, "Permission denied")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr("builtins.open", deny)
    with pytest.raises(MeshError, match=f"^{locked}: cannot be read \\(Permission denied\\)$"):
        load_object(locked)


def test_gltf_scenes_are_flattened_with_their_node_transforms(tmp_path):
    scene = trimesh.Scene()
    body = trimesh.creation.box((0.04, 0.05, 0.06))
    lid = trimesh.creation.box((0.04, 0.05, 0.01))
    scene.add_geometry(body, node_name="body")
    scene.add_geometry(lid, node_name="lid", transform=trimesh.transformations.translation_matrix([0, 0, 0.045]))
    path = tmp_path / "boxes.glb"
    scene.export(path)
    loaded = load_object(path)
    assert loaded.declared_unit == "m"
    assert np.allclose(loaded.mesh.bounds, [[-0.02, -0.025, -0.03], [0.02, 0.025, 0.05]])
    obj = prepare_file(path, config=COARSE)
    assert obj.units.how == "declared" and obj.extents.max() == pytest.approx(0.08)
    assert obj.mass.mass == pytest.approx((0.04 * 0.05 * 0.06 + 0.04 * 0.05 * 0.01) * 1000, rel=1e-6)   # float32 in GLB


def test_overlapping_closed_pieces_are_united_not_counted_twice():
    a = trimesh.creation.box((0.04, 0.05, 0.06))
    b = trimesh.creation.box((0.04, 0.05, 0.06))
    b.apply_translation([0.02, 0.0, 0.0])                      # half of each overlaps the other
    obj = prepare_mesh(trimesh.util.concatenate([a, b]), "two", COARSE)
    assert obj.watertight and obj.mass.volume == pytest.approx(0.06 * 0.05 * 0.06, rel=1e-6)
    assert any(n.startswith("united 2 overlapping closed pieces: their overlap, 33.3% of the volume")
               for n in obj.notes)
    # pieces that do not overlap are left exactly as they are
    c = trimesh.creation.box((0.04, 0.05, 0.06))
    c.apply_translation([0.06, 0.0, 0.0])
    apart = prepare_mesh(trimesh.util.concatenate([a, c]), "apart", COARSE)
    assert apart.mass.volume == pytest.approx(2 * 0.04 * 0.05 * 0.06, rel=1e-12)
    assert not any("united" in n for n in apart.notes)

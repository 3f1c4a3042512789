"""Collision assets: CoACD on disk cache, the convex-hull fallback, and mass from planning in both models."""

from __future__ import annotations

import dataclasses
import json
import time

import sim  # noqa: F401  (first: the sim package chooses MUJOCO_GL before mujoco is imported)
import mujoco
import numpy as np
import pybullet as pb
import pytest
import trimesh

from planning.corpus import generate
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig, SignedDistanceField
from planning.mesh import load_prepared, save_prepared
from sim.assets import cache_key, collision_assets
from sim.config import DecompositionConfig
from sim.decompose import (coacd_params, convex_piece, decompose, measure_fit, outside_exact, outside_grid, refined,
                           run_coacd_limited)


@pytest.fixture(scope="module")
def tube():
    """A thick-walled tube (hollow): its convex hull holds far more volume than the object."""
    mesh = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.06, sections=24)
    return prepare_mesh(mesh, "tube", PrepareConfig(sdf=SdfConfig(resolution=24)))


def test_second_call_uses_the_cache(tmp_path, box):
    first = collision_assets(box, tmp_path)
    assert not first.cached and first.method == "coacd" and not first.fell_back
    start = time.perf_counter()
    second = collision_assets(box, tmp_path)
    assert second.cached and time.perf_counter() - start < 0.5
    assert second.folder == first.folder and second.key == first.key
    assert [p.name for p in second.piece_paths] == [p.name for p in first.piece_paths]
    # A different setting is a different entry.
    third = collision_assets(box, tmp_path, DecompositionConfig(threshold=0.2))
    assert third.folder != first.folder and not third.cached


def test_time_limit_falls_back_to_the_hull_and_records_it(tmp_path, tube):
    assets = collision_assets(tube, tmp_path, DecompositionConfig(time_limit=0.01))
    assert assets.fell_back and assets.method == "convex-hull" and len(assets.pieces) == 1
    assert "time limit" in assets.reason
    meta = json.loads((assets.folder / "assets.json").read_text())
    assert meta["fell_back"] is True and "time limit" in meta["reason"]
    assert collision_assets(tube, tmp_path, DecompositionConfig(time_limit=0.01)).fell_back


def test_a_crashing_coacd_is_reported_not_raised(tube):
    # CoACD throws a C++ exception (which aborts its process) for a threshold outside [0.01, 1].
    parts, reason = run_coacd_limited([(tube.mesh.vertices, tube.mesh.faces, {"threshold": 5.0})], 60.0)
    assert parts is None and "crashed" in reason


def test_mass_and_inertia_come_from_planning_not_the_hulls(tmp_path, tube):
    assets = collision_assets(tube, tmp_path, DecompositionConfig(time_limit=0.01))
    hull_mass = assets.pieces[0].volume * 1000.0
    assert tube.mass.mass < 0.7 * hull_mass          # the tube is hollow
    model = mujoco.MjModel.from_xml_path(str(assets.mjcf_path))
    assert model.body_mass[model.body("object").id] == pytest.approx(tube.mass.mass, rel=1e-6)
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(assets.urdf_path), flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
        info = pb.getDynamicsInfo(body, -1, physicsClientId=client)
        assert info[0] == pytest.approx(tube.mass.mass, rel=1e-6)
        assert sorted(info[2]) == pytest.approx(sorted(np.linalg.eigvalsh(tube.mass.inertia)), rel=1e-4)
        np.testing.assert_allclose(info[3], tube.mass.com, atol=1e-6)
    finally:
        pb.disconnect(client)


def test_vertex_cap_is_enforced():
    pts = trimesh.creation.icosphere(subdivisions=3, radius=0.03).vertices
    piece = convex_piece(pts, 20)
    assert len(piece.vertices) <= 20 and piece.is_watertight
    assert piece.volume > 0.6 * (4 / 3 * np.pi * 0.03 ** 3)
    assert convex_piece(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), 20) is None


def test_fit_of_the_tubes_hull_is_its_bore(tube):
    # The hull of a tube (24-sided, bore radius 20 mm, wall 10 mm) adds the bore: r_min^2 / (r_max^2 - r_min^2)
    # = 0.8 of the tube's volume, 19.8 mm deep at the centre of its end faces (the bore's apothem); its
    # vertices are the tube's own.
    hull = convex_piece(tube.mesh.vertices, 200)
    fit = measure_fit(tube, [hull])
    assert fit.outside_fraction == pytest.approx(0.8, rel=1e-3)
    assert 0.018 < fit.max_outside_depth <= 0.0199
    assert fit.max_outside_distance == pytest.approx(0.0, abs=1e-9)
    assert not fit.within(DecompositionConfig())


@pytest.mark.parametrize("category", ["torus", "mug"])
def test_grid_estimate_of_the_outside_volume_matches_the_exact_boolean(category, tmp_path):
    obj = prepare_mesh(generate(category, 1, seed=7), category, PrepareConfig(sdf=SdfConfig(resolution=48)))
    pieces = collision_assets(obj, tmp_path, DecompositionConfig(refinements=0)).pieces
    exact, exact_depth = outside_exact(obj, pieces)
    grid, grid_depth = outside_grid(obj, pieces)
    assert exact > 0.01
    assert grid == pytest.approx(exact, rel=0.15, abs=0.005)
    assert grid_depth == pytest.approx(exact_depth, abs=0.001)


def test_fit_is_recorded_and_a_decomposition_outside_the_bounds_is_refined_then_flagged(tmp_path, tube):
    loose = collision_assets(tube, tmp_path, DecompositionConfig(refinements=0, max_outside_fraction=1.0,
                                                                 max_outside_distance=0.01))
    assert not loose.flagged and loose.refinements == 0
    meta = json.loads((loose.folder / "assets.json").read_text())
    for key in ("outside_fraction", "max_outside_distance", "max_outside_depth", "refinements", "flagged"):
        assert meta[key] == getattr(loose, key)
    # Bounds no decomposition meets: each refinement round runs, the best fit is kept, and it is flagged.
    strict = collision_assets(tube, tmp_path, DecompositionConfig(refinements=1, max_outside_fraction=1e-6))
    assert strict.refinements == 1 and strict.flagged
    assert strict.outside_fraction <= loose.outside_fraction + 1e-12
    assert refined(DecompositionConfig(), 1) == DecompositionConfig(threshold=0.02, max_hulls=64,
                                                                    preprocess_resolution=120)


@pytest.fixture(scope="module")
def two_blocks():
    """Two 30 mm blocks 10 mm apart: a watertight mesh of two convex components."""
    a = trimesh.creation.box((0.03, 0.03, 0.03))
    b = trimesh.creation.box((0.03, 0.03, 0.03))
    b.apply_translation((0.04, 0.0, 0.0))
    return prepare_mesh(trimesh.util.concatenate([a, b]), "two_blocks", PrepareConfig(sdf=SdfConfig(resolution=32)))


def test_convex_components_are_pieces_as_they_are(two_blocks):
    dec = decompose(two_blocks, DecompositionConfig())
    assert dec.method == "coacd" and len(dec.pieces) == 2 and dec.params["coacd"] == []       # CoACD never ran
    assert dec.params["components"] == dec.params["convex_components"] == 2
    assert dec.fit.outside_fraction == pytest.approx(0.0, abs=1e-6) and dec.fit.max_outside_distance < 1e-9
    assert sum(p.volume for p in dec.pieces) == pytest.approx(two_blocks.mass.volume, rel=1e-6)


def test_the_inside_of_overlapping_components_is_inside(two_blocks):
    # Two closed blocks that overlap by 10 mm (a union of hulls, as pybullet's teddy is): a parity test over
    # the whole mesh calls the overlap outside, and with it the vertices of each block that lie in the other.
    a = trimesh.creation.box((0.03, 0.03, 0.03))
    b = trimesh.creation.box((0.03, 0.03, 0.03))
    b.apply_translation((0.02, 0.0, 0.0))
    overlapping = dataclasses.replace(two_blocks, mesh=trimesh.util.concatenate([a, b]))
    assert not overlapping.mesh.contains([[0.01, 0.0, 0.0]])[0]         # what the parity test says
    fit = measure_fit(overlapping, [convex_piece(a.vertices, 48), convex_piece(b.vertices, 48)])
    assert fit.max_outside_distance < 1e-9 and fit.outside_fraction < 1e-6


@pytest.fixture(scope="module")
def open_cup():
    """A cup with 4 mm walls whose surface has a hole (two triangles of its outer wall missing): not
    watertight, so the planner seals it through its SDF."""
    outer = trimesh.creation.cylinder(radius=0.03, height=0.06, sections=32)
    inner = trimesh.creation.cylinder(radius=0.026, height=0.06, sections=32)
    inner.apply_translation((0.0, 0.0, 0.006))
    cup = trimesh.boolean.difference([outer, inner], engine="manifold")
    side = np.flatnonzero(np.abs(cup.face_normals[:, 2]) < 0.1)
    faces = np.delete(cup.faces, side[:2], axis=0)
    return prepare_mesh(trimesh.Trimesh(cup.vertices, faces), "open_cup", PrepareConfig(sdf=SdfConfig(resolution=48)))


def test_an_open_mesh_is_decomposed_as_its_sdf_level_set(open_cup, tmp_path):
    assert not open_cup.watertight
    assets = collision_assets(open_cup, tmp_path)
    meta = json.loads((assets.folder / "assets.json").read_text())
    assert meta["coacd_params"]["solid"].startswith("SDF level set")
    assert all(p["preprocess_mode"] == "off" for p in meta["coacd_params"]["coacd"])     # no manifold pre-pass
    # The cup's walls are kept: CoACD's own pre-pass (a 30^3 grid) thickened such walls into the cavity.
    # Within issue 18's 10 % (7.4 % after the refinement round; over the 5 % that flags it).
    assert assets.outside_fraction <= 0.10 and assets.refinements == 1


def test_the_cache_is_keyed_by_content(tmp_path, two_blocks, open_cup):
    first = collision_assets(two_blocks, tmp_path / "cache")
    # The same object read back from a run folder, and under another name: the same entry.
    save_prepared(two_blocks, tmp_path / "prepared")
    again = load_prepared(tmp_path / "prepared")
    assert cache_key(again, DecompositionConfig()) == first.key
    renamed = collision_assets(dataclasses.replace(again, name="other"), tmp_path / "cache")
    assert renamed.cached and renamed.folder == first.folder
    # What is decomposed changes the key: the mesh, the settings, and an open mesh's SDF (its level set).
    moved = dataclasses.replace(two_blocks, mesh=two_blocks.mesh.copy().apply_translation((1e-4, 0, 0)))
    assert cache_key(moved, DecompositionConfig()) != first.key
    assert cache_key(two_blocks, DecompositionConfig(threshold=0.1)) != first.key
    values = open_cup.sdf.values.copy()
    values[0, 0, 0] += 1e-3
    other_sdf = dataclasses.replace(open_cup, sdf=SignedDistanceField(values, open_cup.sdf.origin, open_cup.sdf.spacing))
    assert cache_key(other_sdf, DecompositionConfig()) != cache_key(open_cup, DecompositionConfig())


def test_a_convex_component_over_the_vertex_cap_goes_to_coacd():
    # A capsule is convex but has more vertices than a piece may keep: CoACD's decimated hull, the pieces
    # the whole mesh got from CoACD before components were split off, not a subset of its vertices.
    capsule = prepare_mesh(trimesh.creation.capsule(height=0.04, radius=0.022), "capsule",
                           PrepareConfig(sdf=SdfConfig(resolution=32)))
    config = DecompositionConfig()
    assert len(capsule.mesh.vertices) > config.max_hull_vertices
    dec = decompose(capsule, config)
    assert dec.params["convex_components"] == 0 and len(dec.params["coacd"]) == 1
    parts, reason = run_coacd_limited([(capsule.mesh.vertices, capsule.mesh.faces, coacd_params(True, config))], 60.0)
    assert reason == ""
    whole = [p for p in (convex_piece(v, config.max_hull_vertices) for v, _ in parts[0]) if p is not None]
    assert len(dec.pieces) == len(whole)
    assert all(np.allclose(a.vertices, b.vertices) for a, b in zip(dec.pieces, whole))

"""Collision assets: CoACD on disk cache, the convex-hull fallback, and mass from planning in both models."""

from __future__ import annotations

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
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import DecompositionConfig
from sim.decompose import convex_piece, measure_fit, outside_exact, outside_grid, refined, run_coacd_limited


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
    parts, reason = run_coacd_limited(tube.mesh.vertices, tube.mesh.faces, {"threshold": 5.0}, 60.0)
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
    assert refined(DecompositionConfig(), 2) == DecompositionConfig(threshold=0.02, max_hulls=64,
                                                                    preprocess_resolution=120)

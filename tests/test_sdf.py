"""Signed distance fields: accuracy, sign, gradient, and the fast ray marcher against its reference."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planning.sdf import SdfConfig, SignedDistanceField, build_sdf, grid_mass_properties


@pytest.fixture(scope="module")
def sphere_sdf():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    return build_sdf(mesh, SdfConfig(resolution=48, padding=3))[0]


def test_sphere_distances_signs_and_normals(sphere_sdf, rng):
    d = rng.normal(size=(5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for radius in (0.035, 0.04, 0.045):
        pts = d * radius
        # The icosphere's facets sit up to ~0.1 mm inside the true sphere.
        assert np.abs(sphere_sdf(pts) - (radius - 0.04)).max() < 2.5e-4
        angle = np.degrees(np.arccos(np.clip((sphere_sdf.surface_normals(pts) * d).sum(1), -1, 1)))
        assert angle.max() < 2.0
    assert (sphere_sdf(d * 0.02) < 0).all() and (sphere_sdf(d * 0.06) > 0).all()


def test_field_stays_positive_far_outside_the_grid(sphere_sdf):
    far = np.array([[1.0, 0, 0], [0, -3.0, 2.0]])
    assert (sphere_sdf(far) > 0.5).all()


def test_grid_layout_and_padding():
    box = trimesh.creation.box((0.1, 0.02, 0.05))
    sdf, repaired = build_sdf(box, SdfConfig(resolution=32, padding=3))
    assert repaired is None
    assert sdf.shape == (32, 32, 32)
    # The longest side spans resolution - 1 - 2 * padding cells.
    assert sdf.spacing == pytest.approx(0.1 / 25)
    lo, hi = sdf.bounds
    assert (lo < box.bounds[0] - 2.9 * sdf.spacing).all() and (hi > box.bounds[1] + 2.9 * sdf.spacing).all()


def test_fast_marcher_matches_dense_reference(bunny, rng):
    n = 400
    origins = bunny.mesh.bounds.mean(0) + rng.normal(size=(n, 3)) * 0.08
    targets = rng.normal(size=(n, 3)) * 0.02
    dirs = targets - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t_fast, s_fast = bunny.sdf.first_crossing(origins, dirs, 0.25)
    t_ref, s_ref = bunny.sdf.first_crossing_reference(origins, dirs, 0.25)
    assert (s_fast == s_ref).mean() >= 0.995
    same = (s_fast == s_ref) & (s_fast == 0)
    assert same.sum() > 100
    assert np.abs(t_fast[same] - t_ref[same]).max() < 1e-6
    # a hit really is on the surface
    hits = origins[same] + t_fast[same, None] * dirs[same]
    assert np.abs(bunny.sdf(hits)).max() < 1e-6


def test_marcher_statuses():
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    sdf = build_sdf(box, SdfConfig(resolution=24))[0]
    origins = np.array([[-0.1, 0, 0], [-0.1, 0.5, 0], [0, 0, 0], [-0.1, 0, 0]])
    dirs = np.array([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    t, status = sdf.first_crossing(origins, dirs, np.array([0.2, 0.2, 0.2, 0.05]))
    assert list(status) == [0, 1, 2, 1]
    assert t[0] == pytest.approx(0.08, abs=1e-6)
    assert t[2] == 0.0 and np.isnan(t[1]) and np.isnan(t[3])


def test_leaky_closed_mesh_is_sealed_and_keeps_its_surface():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    leaky = trimesh.Trimesh(sphere.vertices, sphere.faces[1:])       # one ~8 mm triangle missing
    assert not leaky.is_watertight
    sdf, repair = build_sdf(leaky, SdfConfig(resolution=40))
    assert "sealed" in repair
    d = np.random.default_rng(1).normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert sdf(np.zeros((1, 3)))[0] == pytest.approx(-0.04, abs=3e-3)
    assert np.abs(sdf(d * 0.04)).max() < 0.6 * sdf.spacing
    volume, com, _ = grid_mass_properties(sdf, 1000.0)
    assert volume == pytest.approx(sphere.volume, rel=0.02)
    assert np.linalg.norm(com) < 1e-3


def test_open_sheet_becomes_a_thin_shell():
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2])        # one whole side missing
    sdf, repair = build_sdf(open_box, SdfConfig(resolution=32))
    assert "thickened" in repair
    assert sdf(np.zeros((1, 3)))[0] > 0.015                          # the box's inside is outside
    assert sdf(np.array([[-0.02, 0.0, 0.0]]))[0] < 0                  # its wall is solid (+x is open)
    volume, _, _ = grid_mass_properties(sdf, 1000.0)
    shell = open_box.area * 2 * sdf.spacing
    assert volume == pytest.approx(shell, rel=0.3)


def test_grid_mass_properties_match_the_exact_ones_for_a_closed_mesh():
    box = trimesh.creation.box((0.06, 0.03, 0.04))
    sdf, _ = build_sdf(box, SdfConfig(resolution=48))
    volume, com, inertia = grid_mass_properties(sdf, 1000.0)
    assert volume == pytest.approx(box.volume, rel=0.01)
    assert np.abs(com).max() < 2e-4
    exact = box.moment_inertia * 1000.0
    assert np.allclose(np.diag(inertia), np.diag(exact), rtol=0.03)


def test_rejects_a_grid_that_is_not_3d():
    with pytest.raises(ValueError):
        SignedDistanceField(np.zeros((4, 4)), np.zeros(3), 0.01)


def test_lipschitz_is_the_interpolants_largest_gradient():
    """A linear field's gradient everywhere; a sphere's distance field near 1 outside, whatever is inside;
    a spike raises it only where its cells are counted."""
    from planning.sdf import SignedDistanceField
    g = np.stack(np.meshgrid(*[np.arange(12) * 0.01] * 3, indexing="ij"), axis=-1)
    linear = SignedDistanceField(2 * g[..., 0] + g[..., 1] - 2 * g[..., 2], np.zeros(3), 0.01)
    assert linear.lipschitz() == pytest.approx(3.0)
    sphere = SignedDistanceField(np.linalg.norm(g - 0.055, axis=-1) - 0.03, np.zeros(3), 0.01)
    assert 1.0 <= sphere.lipschitz(0.0) <= np.sqrt(3)
    spiked = sphere.values.copy()
    spiked[5, 5, 5] = -0.5                        # deep inside: counted only when the field there is
    inside = SignedDistanceField(spiked, np.zeros(3), 0.01)
    assert inside.lipschitz(0.0) == pytest.approx(sphere.lipschitz(0.0)) and inside.lipschitz() > 40

"""Exact ray-mesh jaw contacts: known answers, the Embree path against the brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from experiments.run.objects import pybullet_data_path
from planning.contacts import cast_rays, first_hits, first_hits_reference, jaw_contacts, mesh_contacts
from planning.grasp import CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, RAY_HIT, AntipodalConfig, sample_antipodal
from planning.mesh import PrepareConfig, prepare_file, prepare_mesh
from planning.sdf import SdfConfig


def test_jaws_close_exactly_on_the_faces_of_a_box(box):
    c = mesh_contacts(box, np.zeros((3, 3)), np.eye(3), 0.10)
    assert (c.status == CONTACT_OK).all()
    half = box.extents / 2
    for k in range(3):
        assert c.points[k, 0, k] == pytest.approx(-half[k], abs=1e-12)
        assert c.points[k, 1, k] == pytest.approx(half[k], abs=1e-12)
        assert np.allclose(c.normals[k, 0], np.eye(3)[k], atol=1e-12)          # inward, exactly
        assert np.allclose(c.normals[k, 1], -np.eye(3)[k], atol=1e-12)


def test_statuses_match_the_sdf_path(box):
    centers = np.array([[0.0, 0.06, 0.0], [0.0, 0.0, 0.0]])
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # Beside the box: nothing; along its 80 mm side with a 60 mm opening: both jaws inside.
    assert list(mesh_contacts(box, centers, axes, 0.06).status) == [CONTACT_MISSED, CONTACT_START_INSIDE]
    assert list(jaw_contacts(box, centers, axes, 0.06, "sdf").status) == [CONTACT_MISSED, CONTACT_START_INSIDE]


def test_a_sphere_is_met_where_the_line_meets_it(rng):
    # An icosphere of radius 30 mm (5 subdivisions: facets within 0.03 mm of the sphere).
    sphere = prepare_mesh(trimesh.creation.icosphere(subdivisions=5, radius=0.03), "sphere",
                          PrepareConfig(sdf=SdfConfig(resolution=24)))
    offsets = rng.uniform(0.0, 0.025, 200)
    centers = np.stack([np.zeros(200), offsets, np.zeros(200)], axis=1)
    c = mesh_contacts(sphere, centers, np.tile([1.0, 0.0, 0.0], (200, 1)), 0.10)
    assert (c.status == CONTACT_OK).all()
    expect = np.sqrt(0.03 ** 2 - offsets ** 2)
    assert np.abs(c.points[:, 1, 0] - expect).max() < 1e-4
    radial = c.points[:, 1] / np.linalg.norm(c.points[:, 1], axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(-(c.normals[:, 1] * radial).sum(1), -1, 1))).max() < 2.0


@pytest.fixture(scope="module")
def mug():
    """The pybullet_data mug: an open (not watertight) mesh."""
    return prepare_file(pybullet_data_path() / "objects" / "mug.obj", "mug", PrepareConfig())


@pytest.mark.parametrize("name", ["bunny", "mug"])
def test_embree_matches_the_brute_force_reference(request, name):
    obj = request.getfixturevalue(name)
    rng = np.random.default_rng(4)
    n = 300
    origins = obj.mesh.bounds.mean(0) + rng.normal(size=(n, 3)) * 0.06
    targets = obj.mass.com + rng.normal(size=(n, 3)) * 0.02
    dirs = targets - origins
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    length = rng.uniform(0.02, 0.2, n)
    t, st, nrm = first_hits(obj, origins, dirs, length)
    t_ref, st_ref, nrm_ref = first_hits_reference(obj, origins, dirs, length)
    assert np.array_equal(st, st_ref)
    assert (np.bincount(st, minlength=3) >= 10).all()                         # every status occurs
    hit = st == RAY_HIT
    assert hit.sum() > 100
    assert np.abs(t[hit] - t_ref[hit]).max() < 1e-9
    assert np.abs(nrm[hit] - nrm_ref[hit]).max() < 1e-9
    assert ((nrm[hit] * dirs[hit]).sum(1) > 0).all()                         # inward: along the closing jaw


def test_jaw_contacts_match_the_reference_on_perturbed_grasps(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=40), seed=5)
    rng = np.random.default_rng(0)
    centers = grasps.centers + rng.normal(size=grasps.centers.shape) * 0.01
    fast = mesh_contacts(bunny, centers, grasps.axes, grasps.width)
    ref = mesh_contacts(bunny, centers, grasps.axes, grasps.width, reference=True)
    assert np.array_equal(fast.status, ref.status)
    ok = fast.status == CONTACT_OK
    assert ok.sum() > 20
    assert np.abs(fast.points[ok] - ref.points[ok]).max() < 1e-9
    assert np.array_equal(fast.normals[ok], ref.normals[ok])
    # The SDF marcher's contacts lie within a few cells of the exact ones on this 2.5 mm grid.
    sdf = jaw_contacts(bunny, centers, grasps.axes, grasps.width, "sdf")
    both = ok & (sdf.status == CONTACT_OK)
    err = np.linalg.norm(sdf.points[both] - fast.points[both], axis=-1)
    assert np.median(err) < 0.5 * bunny.sdf.spacing


def test_cast_rays_and_bad_method(box):
    o = np.array([[-0.1, 0.0, 0.0]])
    d = np.array([[1.0, 0.0, 0.0]])
    for method in ("mesh", "sdf"):
        t, st = cast_rays(box, o, d, 0.2, method)
        assert st[0] == RAY_HIT and t[0] == pytest.approx(0.08, abs=1e-6)
    with pytest.raises(ValueError, match="contact method"):
        cast_rays(box, o, d, 0.2, "voxels")
    with pytest.raises(ValueError, match="contact method"):
        jaw_contacts(box, o, d, 0.1, "voxels")

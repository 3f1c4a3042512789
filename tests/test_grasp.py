"""Contacts by closing jaws, and the antipodal sampler."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planning.grasp import (CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, AntipodalConfig, GraspSet,
                            NoGraspError, axis_in_cones, default_approaches, find_contacts, grasp_poses,
                            sample_antipodal)
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig


def test_jaws_close_on_the_faces_of_a_box(box):
    c = find_contacts(box, np.zeros((3, 3)), np.eye(3), 0.10)
    assert (c.status == CONTACT_OK).all()
    half = box.extents / 2
    for k in range(3):
        assert c.points[k, 0, k] == pytest.approx(-half[k], abs=1e-6)
        assert c.points[k, 1, k] == pytest.approx(half[k], abs=1e-6)
        assert np.allclose(c.normals[k, 0], np.eye(3)[k], atol=1e-5)      # inward
        assert np.allclose(c.normals[k, 1], -np.eye(3)[k], atol=1e-5)


def test_grasp_beside_the_object_closes_on_nothing(box):
    c = find_contacts(box, np.array([[0.0, 0.06, 0.0]]), np.array([[1.0, 0, 0]]), 0.10)
    assert c.status[0] == CONTACT_MISSED and np.isnan(c.points).all()


def test_jaw_starting_inside_is_reported(box):
    # along z the box is 80 mm: a 60 mm opening starts both jaws inside it
    c = find_contacts(box, np.zeros((1, 3)), np.array([[0, 0, 1.0]]), 0.06)
    assert c.status[0] == CONTACT_START_INSIDE


def test_contacts_are_symmetric_under_jaw_swap(bunny, rng):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=30), seed=3)
    a = find_contacts(bunny, grasps.centers, grasps.axes, grasps.width)
    b = find_contacts(bunny, grasps.centers, -grasps.axes, grasps.width)
    assert np.allclose(a.points, b.points[:, ::-1], atol=1e-9)


def test_fast_contacts_match_the_reference(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=40), seed=5)
    rng = np.random.default_rng(0)
    centers = grasps.centers + rng.normal(size=grasps.centers.shape) * 0.005
    fast = find_contacts(bunny, centers, grasps.axes, grasps.width)
    ref = find_contacts(bunny, centers, grasps.axes, grasps.width, reference=True)
    assert np.array_equal(fast.status, ref.status)
    ok = fast.status == CONTACT_OK
    assert np.abs(fast.points[ok] - ref.points[ok]).max() < 1e-6


def test_sampler_is_deterministic_and_antipodal(bunny):
    config = AntipodalConfig(n_grasps=100)
    a = sample_antipodal(bunny, config, seed=11)
    b = sample_antipodal(bunny, config, seed=11)
    c = sample_antipodal(bunny, config, seed=12)
    assert len(a) == 100
    assert np.array_equal(a.centers, b.centers) and np.array_equal(a.axes, b.axes)
    assert not np.array_equal(a.centers, c.centers)
    contacts = find_contacts(bunny, a.centers, a.axes, a.width)
    assert (contacts.status == CONTACT_OK).all()
    assert axis_in_cones(contacts, a.axes, config.friction, config.cone_facets).all()
    # the jaws fit: contacts lie within the opening
    assert (np.linalg.norm(contacts.points[:, 1] - contacts.points[:, 0], axis=1) < a.width).all()


def test_sampler_prunes_near_duplicates(bunny):
    config = AntipodalConfig(n_grasps=150)
    g = sample_antipodal(bunny, config, seed=1)
    d = np.linalg.norm(g.centers[:, None] - g.centers[None], axis=-1)
    aligned = np.abs(g.axes @ g.axes.T) > np.cos(config.dedupe_angle)
    dup = (d < config.dedupe_distance) & aligned
    np.fill_diagonal(dup, False)
    assert not dup.any()


def test_sampler_gives_up_cleanly_when_nothing_fits():
    big = prepare_mesh(trimesh.creation.icosphere(radius=0.08), "big_ball",
                       PrepareConfig(rescale=False, sdf=SdfConfig(resolution=24)))
    with pytest.raises(NoGraspError, match="no antipodal grasp fits the 100 mm gripper"):
        sample_antipodal(big, AntipodalConfig(n_grasps=10, batch=200, max_rounds=2))


def test_gripper_frames_are_rotations_with_the_axis_as_x(rng):
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    centers = rng.normal(size=(50, 3)) * 0.02
    approaches = default_approaches(centers, axes, np.zeros(3))
    poses = grasp_poses(centers, axes, approaches)
    r = poses[:, :3, :3]
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(r[:, :, 0], axes)
    # the approach points from the grasp centre towards the centre of mass
    to_com = -centers - np.einsum("ki,ki->k", -centers, axes)[:, None] * axes
    assert (np.einsum("ki,ki->k", r[:, :, 2], to_com) > 0).all()
    assert isinstance(GraspSet(centers, axes, approaches, 0.1)[3].pose(), np.ndarray)

"""Grasp features: jaw-swap invariance, known heightmaps on flat faces, fast path vs reference."""

from __future__ import annotations

import numpy as np
import pytest

from planning.features import (FEATURE_NAMES, HeightmapConfig, axis_encoding, contact_heightmaps,
                               contact_heightmaps_reference, feature_dims, grasp_features,
                               grasp_features_reference)
from planning.grasp import GraspSet, default_approaches, sample_antipodal

CFG = HeightmapConfig()


def _grasps(centers, axes, width=0.10):
    c = np.asarray(centers, dtype=float).reshape(-1, 3)
    a = np.asarray(axes, dtype=float).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    return GraspSet(c, a, default_approaches(c, a, np.zeros(3)), width)


def _twin(g: GraspSet) -> GraspSet:
    return GraspSet(g.centers, -g.axes, g.approaches, g.width)


def _tilted_axes(tilt_deg, azimuths_deg):
    """Unit axes tilted by tilt from +x towards the yz plane at each azimuth about x."""
    t = np.deg2rad(tilt_deg)
    a = np.deg2rad(np.asarray(azimuths_deg, dtype=float))
    return np.stack([np.full_like(a, np.cos(t)), np.sin(t) * np.cos(a), np.sin(t) * np.sin(a)], axis=1)


def test_shapes_and_names(box):
    g = sample_antipodal(box, seed=3)
    f = grasp_features(box, g)
    assert tuple(f) == FEATURE_NAMES
    for name, width in feature_dims(CFG).items():
        assert f[name].shape == (len(g), width)
        assert np.isfinite(f[name]).all()
    assert feature_dims(CFG)["heightmaps"] == 2 * 121


@pytest.mark.parametrize("fixture", ["box", "bunny"])
def test_jaw_swapped_twin_has_equal_features(fixture, request):
    obj = request.getfixturevalue(fixture)
    g = sample_antipodal(obj, seed=5)
    f, f_twin = grasp_features(obj, g), grasp_features(obj, _twin(g))
    for name in FEATURE_NAMES:
        np.testing.assert_array_equal(f[name], f_twin[name], err_msg=name)
    # The paper's raw axis would tell the twins apart; the encoding does not.
    assert not np.allclose(g.axes, _twin(g).axes)


def test_axis_encoding_distance_is_twice_sin_squared(rng):
    u = rng.normal(size=(200, 3))
    v = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    d2 = ((axis_encoding(u) - axis_encoding(v)) ** 2).sum(axis=1)
    cos = (u * v).sum(axis=1)
    np.testing.assert_allclose(d2, 2.0 * (1.0 - cos ** 2), atol=1e-12)
    np.testing.assert_allclose(((axis_encoding(u)) ** 2).sum(axis=1), 1.0, atol=1e-12)


def test_moment_arms_known_answer(box):
    # Through the box centre along x: the jaws meet the x = -+20 mm faces.
    g = _grasps([box.mass.com], [[1.0, 0.0, 0.0]])
    arms = grasp_features(box, g)["moment_arms"][0]
    np.testing.assert_allclose(arms, [0.02, 0.02], atol=2e-4)
    # 15 mm up the long side the arms grow to sqrt(20^2 + 15^2) = 25 mm.
    g = _grasps([box.mass.com + [0.0, 0.0, 0.015]], [[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(grasp_features(box, g)["moment_arms"][0], [0.025, 0.025], atol=2e-4)


def test_heightmaps_of_a_flat_face_are_flat(box):
    # The box's 50 x 80 mm faces at x = -+20 mm are wider than the 20 mm patch.
    g = _grasps([box.mass.com, box.mass.com + [0.0, 0.005, -0.01]], [[1.0, 0, 0], [1.0, 0, 0]])
    maps = grasp_features(box, g)["heightmaps"]
    assert np.abs(maps).max() < 1e-4


def test_heightmap_of_a_tilted_face_is_a_plane_and_rotation_invariant(box):
    # An axis tilted by 20 degrees off the face normal sees the face as a plane of slope
    # tan(20 deg); turning the axis about the normal must not change the heightmap.
    axes = _tilted_axes(20.0, [0.0, 37.0, 90.0, 200.0, 301.0])
    g = _grasps(np.repeat(box.mass.com[None], len(axes), axis=0), axes)
    maps = grasp_features(box, g)["heightmaps"].reshape(len(axes), 2, 11, 11)
    for k in range(1, len(axes)):
        np.testing.assert_allclose(maps[k], maps[0], atol=2e-4)
    slope = np.tan(np.deg2rad(20.0)) * CFG.pixel_size
    j = np.arange(-5, 6)
    # Aligned, the plane rises along the second pixel index only, with a positive slope.
    for c in range(2):
        expected = np.broadcast_to(slope * j, (11, 11))
        np.testing.assert_allclose(maps[0, c], expected, atol=3e-4)


def test_heightmap_of_a_sphere_is_rotationally_symmetric(sphere):
    # A jaw closing on a 30 mm sphere through its centre sees a cap h = R - sqrt(R^2 - rho^2).
    d = np.array([[0.0, 0.0, 1.0]])
    c = np.array([[0.0, 0.0, -0.03]])
    h = contact_heightmaps(sphere, c, d)[0].reshape(11, 11)
    i, j = np.meshgrid(np.arange(-5, 6), np.arange(-5, 6), indexing="ij")
    rho2 = (CFG.pixel_size ** 2) * (i ** 2 + j ** 2)
    expected = 0.03 - np.sqrt(0.03 ** 2 - rho2)
    np.testing.assert_allclose(h, expected, atol=6e-4)
    assert h[5, 5] == pytest.approx(0.0, abs=3e-4)
    assert h[0, 0] > h[5, 0] > h[5, 5] + 1e-3


def test_edge_pixels_report_max_depth(box):
    # A contact 4 mm from the box's x = 20 mm / z = 40 mm edge: the pixels beyond the
    # edge see nothing within max_depth.
    c = np.array([[0.02, 0.0, 0.036]]) + box.mass.com
    d = np.array([[-1.0, 0.0, 0.0]])
    h = contact_heightmaps(box, c, d)[0]
    beyond = h == CFG.max_depth
    assert 0.2 < beyond.mean() < 0.5
    assert np.abs(h[~beyond]).max() < 1e-4


@pytest.mark.parametrize("fixture", ["box", "sphere"])
def test_fast_heightmaps_equal_reference(fixture, request):
    obj = request.getfixturevalue(fixture)
    g = sample_antipodal(obj, seed=11).take(np.arange(6))
    fast, slow = grasp_features(obj, g), grasp_features_reference(obj, g)
    for name in FEATURE_NAMES:
        np.testing.assert_allclose(fast[name], slow[name], atol=1e-9, err_msg=name)


def test_fast_heightmaps_match_reference_on_the_bunny(bunny):
    # The sphere tracer of planning.sdf can step over a sliver that the dense reference
    # marcher sees, which then tilts the aligned frame slightly: most pixels agree exactly
    # and the rest by a fraction of a millimetre.
    g = sample_antipodal(bunny, seed=2).take(np.arange(8))
    fast = grasp_features(bunny, g)["heightmaps"]
    slow = grasp_features_reference(bunny, g)["heightmaps"]
    diff = np.abs(fast - slow)
    assert (diff < 1e-9).mean() > 0.8
    assert diff.mean() < 2e-4


def test_missed_grasp_gets_finite_features(box):
    g = _grasps([[0.2, 0.2, 0.2]], [[1.0, 0.0, 0.0]])
    f = grasp_features(box, g)
    for name in FEATURE_NAMES:
        assert np.isfinite(f[name]).all()
    np.testing.assert_allclose(f["moment_arms"][0], np.linalg.norm(g.centers[0] - box.mass.com))
    assert (f["heightmaps"] == CFG.max_depth).all()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="half_width"):
        HeightmapConfig(half_width=0)
    with pytest.raises(ValueError, match="pixel_size"):
        HeightmapConfig(pixel_size=0.0)


def test_reference_heightmaps_agree_on_custom_config(box):
    cfg = HeightmapConfig(half_width=2, pixel_size=0.003, back_up=0.005, max_depth=0.01)
    c = np.array([[0.02, 0.01, 0.03]]) + box.mass.com
    d = _tilted_axes(30.0, [45.0]) * -1.0
    fast = contact_heightmaps(box, c, d, cfg)
    slow = contact_heightmaps_reference(box, c, d, cfg)
    assert fast.shape == (1, 25)
    np.testing.assert_allclose(fast, slow, atol=1e-9)

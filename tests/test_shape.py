"""Global shape descriptors: renders against geometry and a slow reference, PCA, D2, the MV-CNN."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch
import trimesh

from planning.corpus import generate
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from planning.shape.d2 import d2_descriptor
from planning.shape.model import PSI_DIM, ShapeModel, fit_shape_model, nearest_neighbour_accuracy, object_views, \
    shape_feature
from planning.shape.mvcnn import NetConfig, TrainConfig, predict, train_mvcnn
from planning.shape.pca import fit_pca
from planning.shape.views import ViewConfig, camera_directions, render_views, render_views_reference

SMALL = ViewConfig(n_azimuth=3, elevations=(-30.0, 30.0), radius_factors=(1.0, 2.0), image_size=16)


def test_cameras_cover_the_sphere_in_the_documented_order():
    config = ViewConfig()
    dirs, factors = camera_directions(config)
    assert dirs.shape == (config.n_views, 3) == (36, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    np.testing.assert_array_equal(factors, [1.0] * 18 + [2.0] * 18)
    np.testing.assert_allclose(np.rad2deg(np.arcsin(dirs[:18, 2])).round(6), np.repeat([-45.0, 0.0, 45.0], 6))
    np.testing.assert_allclose(dirs[18:], dirs[:18])


@pytest.mark.parametrize("factor", [1.0, 2.0])
def test_a_sphere_renders_as_the_disc_and_depth_geometry_predicts(factor):
    r = 0.03
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=r)
    config = ViewConfig(n_azimuth=4, elevations=(0.0, 60.0), radius_factors=(factor,), image_size=64)
    images = render_views(mesh, config)
    d = factor * 2 * r                               # R = 2 r, the largest bounding-box side
    rho = np.sqrt(3) * r                             # bounding-sphere radius (half the box diagonal)
    tan_alpha = np.tan(np.arcsin(rho / d))
    tan_beta = np.tan(np.arcsin(r / d))
    expected_fill = np.pi * (tan_beta / tan_alpha) ** 2 / 4
    fill = (images > 0).mean(axis=(1, 2))
    np.testing.assert_allclose(fill, expected_fill, rtol=0.03)
    # The pixels at the image centre see the sphere's front point at distance d - r.
    centre = images[:, 31:33, 31:33].mean(axis=(1, 2))
    np.testing.assert_allclose(centre, 1 - (rho - r) / (2 * rho), atol=2e-3)


def test_embree_renders_match_the_pure_numpy_reference():
    mesh = generate("mug", 0)
    fast = render_views(mesh, SMALL)
    slow = render_views_reference(mesh, SMALL)
    assert fast.shape == (SMALL.n_views, 16, 16)
    assert (fast > 0).mean() > 0.2
    close = np.abs(fast - slow) < 1e-4
    assert close.mean() > 0.995


def test_pca_recovers_a_dominant_direction_and_pads_to_the_output_size(rng):
    direction = np.array([3.0, -4.0, 0.0]) / 5.0
    x = rng.normal(size=(200, 1)) * 5.0 * direction + rng.normal(size=(200, 3)) * 0.1 + [1.0, 2.0, 3.0]
    pca = fit_pca(x, 10)
    assert pca.components.shape == (3, 3)
    assert abs(pca.components[0] @ direction) > 0.999
    assert pca.components[0][np.abs(pca.components[0]).argmax()] > 0       # the sign rule
    out = pca.transform(x)
    assert out.shape == (200, 10)
    np.testing.assert_array_equal(out[:, 3:], 0.0)
    np.testing.assert_allclose(out[:, :3] @ pca.components + pca.mean, x, atol=1e-9)
    np.testing.assert_allclose(fit_pca(x, 10).components, pca.components)
    assert fit_pca(rng.normal(size=(5, 10)), 100).components.shape == (4, 10)


def test_d2_of_a_sphere_has_the_analytic_mean():
    # Chord lengths s on a sphere of radius r have density s / (2 r^2) on [0, 2 r]; over R = 2 r that
    # is 2u on [0, 1], with mean 2/3.
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    hist = d2_descriptor(mesh, bins=64, pairs=40000, seed=1)
    centres = (np.arange(64) + 0.5) / 64 * np.sqrt(3)
    assert hist.sum() == pytest.approx(1.0)
    assert (hist @ centres) == pytest.approx(2 / 3, abs=0.01)
    assert hist[centres > 1.0].sum() == 0
    np.testing.assert_array_equal(d2_descriptor(mesh, seed=1), d2_descriptor(mesh, seed=1))


def _toy_views(categories=("sphere", "box", "torus"), per=6):
    coarse = PrepareConfig(sdf=SdfConfig(resolution=16, padding=2))
    views, labels, d2, objs = [], [], [], []
    for ci, cat in enumerate(categories):
        for i in range(per):
            obj = prepare_mesh(generate(cat, i), f"{cat}{i}", coarse)
            objs.append(obj)
            views.append(object_views(obj, SMALL))
            labels.append(ci)
            d2.append(d2_descriptor(obj.mesh, bins=16))
    return np.stack(views), np.array(labels), np.stack(d2), objs


@pytest.fixture(scope="module")
def toy():
    return _toy_views()


def test_mvcnn_training_is_deterministic_and_learns_separable_categories(toy):
    views, labels, _, _ = toy
    config = TrainConfig(epochs=25, batch_objects=6, views_per_step=6, threads=1)
    net = NetConfig(channels=(8, 16), hidden=32)
    a = train_mvcnn(views, labels, 3, config, net)
    b = train_mvcnn(views, labels, 3, config, net)
    for (ka, va), (kb, vb) in zip(a.net.state_dict().items(), b.net.state_dict().items()):
        assert ka == kb
        assert torch.equal(va, vb), ka
    assert a.losses[-1] < 0.5 * a.losses[0]
    assert (predict(a.net, views) == labels).mean() == 1.0


def test_shape_model_psi_is_100_dims_deterministic_and_survives_saving(toy, tmp_path):
    views, labels, d2, objs = toy
    train = np.arange(len(labels)) % 3 != 0
    model, report = fit_shape_model(views, labels, ("sphere", "box", "torus"), SMALL, train, d2,
                                    TrainConfig(epochs=25, batch_objects=6, views_per_step=6, threads=1),
                                    NetConfig(channels=(8, 16), hidden=32))
    assert report.n_train == train.sum() and report.n_held_out == (~train).sum()
    assert report.psi_accuracy >= 5 / 6
    psi = shape_feature(objs[0], model)
    assert psi.shape == (PSI_DIM,)
    np.testing.assert_array_equal(psi, shape_feature(objs[0], model))
    # Fewer training objects than 100: the components beyond them are zero.
    assert np.count_nonzero(psi[len(model.pca.components):]) == 0
    with h5py.File(tmp_path / "m.h5", "w") as f:
        model.save(f.create_group("model"))
    with h5py.File(tmp_path / "m.h5", "r") as f:
        loaded = ShapeModel.load(f["model"])
    assert loaded.classes == ("sphere", "box", "torus") and loaded.views == SMALL
    np.testing.assert_allclose(loaded.embed(views), model.embed(views), atol=1e-12)
    np.testing.assert_allclose(shape_feature(objs[0], loaded), psi, atol=1e-9)


def test_nearest_neighbour_accuracy_counts_label_matches():
    gallery = np.array([[0.0], [10.0]])
    assert nearest_neighbour_accuracy(np.array([[1.0], [9.0], [4.0]]), [0, 1, 1], gallery, [0, 1]) == pytest.approx(2 / 3)

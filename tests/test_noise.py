"""Noise draws: common random numbers, the stated distributions, the SE(3) exponential."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from planning.noise import NoiseModel, draws_for_grasps, nominal_draws, perturbed_grasp_in_object, se3_exp


def test_each_draw_is_a_pure_function_of_its_indices():
    model = NoiseModel()
    block = draws_for_grasps(model, 7, "mug", [0, 1, 2], np.arange(50))
    for g in (0, 2):
        for i in (0, 13, 49):
            one = draws_for_grasps(model, 7, "mug", [g], [i])
            assert np.array_equal(one.object_twist[0, 0], block.object_twist[g, i])
            assert np.array_equal(one.friction[0, 0], block.friction[g, i])
    scattered = draws_for_grasps(model, 7, "mug", [1], [49, 3, 20])
    assert np.array_equal(scattered.gripper_twist[0], block.gripper_twist[1, [49, 3, 20]])
    # other seed, object or grasp: other numbers
    for other in (draws_for_grasps(model, 8, "mug", [0], [0]), draws_for_grasps(model, 7, "cup", [0], [0]),
                  draws_for_grasps(model, 7, "mug", [5], [0])):
        assert not np.array_equal(other.object_twist[0, 0], block.object_twist[0, 0])


def test_sigmas_are_standard_deviations():
    model = NoiseModel(object_translation=0.01, object_rotation=0.2, gripper_translation=0.003,
                       gripper_rotation=0.05, friction_mean=0.6, friction_std=0.15)
    d = draws_for_grasps(model, 0, "x", np.arange(20), np.arange(2000))
    obj = d.object_twist.reshape(-1, 6)
    grip = d.gripper_twist.reshape(-1, 6)
    assert np.allclose(obj[:, :3].std(0), 0.01, rtol=0.03)
    assert np.allclose(obj[:, 3:].std(0), 0.2, rtol=0.03)
    assert np.allclose(grip[:, :3].std(0), 0.003, rtol=0.03)
    assert np.allclose(grip[:, 3:].std(0), 0.05, rtol=0.03)
    assert d.friction.mean() == pytest.approx(0.6, abs=0.005)
    assert d.friction.std() == pytest.approx(0.15, rel=0.03)
    assert abs(np.corrcoef(obj[:, 0], grip[:, 0])[0, 1]) < 0.02


def test_friction_is_clipped_at_zero():
    d = draws_for_grasps(NoiseModel(friction_mean=0.05, friction_std=0.1), 0, "x", [0], np.arange(2000))
    assert d.friction.min() == 0.0 and (d.friction == 0).mean() > 0.2


def test_se3_exp_matches_the_matrix_exponential(rng):
    twists = rng.normal(size=(20, 6)) * [0.01, 0.01, 0.01, 0.5, 0.5, 0.5]
    twists[0, 3:] = 0.0                                          # the small-angle branch
    ours = se3_exp(twists)
    for xi, t in zip(twists, ours):
        rho, phi = xi[:3], xi[3:]
        hat = np.zeros((4, 4))
        hat[:3, :3] = [[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]]
        hat[:3, 3] = rho
        assert np.allclose(expm(hat), t, atol=1e-12)


def test_nominal_draws_leave_the_grasp_alone(rng):
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(4, 3))
    rel = perturbed_grasp_in_object(poses, nominal_draws(NoiseModel(), (4, 3)))
    assert np.allclose(rel, poses[:, None])


def test_object_and_gripper_perturbations_compose(rng):
    d = draws_for_grasps(NoiseModel(), 1, "x", [0], [0])
    g = np.eye(4)
    g[:3, 3] = [0.01, 0.02, 0.0]
    rel = perturbed_grasp_in_object(g[None], d)[0, 0]
    expected = np.linalg.inv(d.object_pose[0, 0]) @ g @ d.gripper_offset[0, 0]
    assert np.allclose(rel, expected)


def test_negative_sigma_is_rejected():
    with pytest.raises(ValueError):
        NoiseModel(object_rotation=-0.1)


def test_the_default_noise_is_said_to_be_large_on_a_small_object():
    noise = NoiseModel()                                       # Dex-Net 1.0's: 5 mm and 0.1 rad
    assert noise.too_large_for(0.10, 0.022) == ""              # a mug on PR2 pads
    small = noise.too_large_for(0.020, 0.022)                  # a 20 mm part: 5 mm against 4 mm
    assert "(5 mm of translation) is over a fifth of the object's smallest side (20 mm)" in small
    assert "a quarter of the pad's width (18 mm)" in noise.too_large_for(0.1, 0.018)
    assert NoiseModel(object_translation=0.001, gripper_translation=0.001).too_large_for(0.020, 0.018) == ""

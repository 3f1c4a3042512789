"""Collision-free approaches for the open gripper, and the analytic gripper-body check."""

from __future__ import annotations

import numpy as np
import pytest

from planning.approach import JawGeometry, choose_approaches, clear_of, clearance_reference, gripper_boxes
from planning.grasp import AntipodalConfig, GraspSet, sample_antipodal
from planning.noise import NoiseModel
from planning.pf import estimate_pf

JAWS = JawGeometry()


def test_gripper_boxes_follow_the_profile():
    centres, halves = gripper_boxes(0.10, JAWS)
    lo, hi = centres - halves, centres + halves
    assert lo[0, 0] == pytest.approx(-0.058) and hi[0, 0] == pytest.approx(-0.05)   # -x pad, outside the opening
    assert hi[0, 2] == pytest.approx(0.02) and lo[0, 2] == pytest.approx(-0.035)     # tips 55 - 35 mm ahead
    assert hi[2, 2] == pytest.approx(-0.035) and lo[2, 2] == pytest.approx(-0.065)   # the palm behind its face


def test_branch_and_bound_matches_the_dense_reference(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=40), seed=8)
    rng = np.random.default_rng(1)
    approaches = grasps.approaches.copy()      # the sampler's (clear) approaches, and
    for i in range(0, 40, 2):                  # random ones, many of them in collision
        a = rng.normal(size=3)
        approaches[i] = a - (a @ grasps.axes[i]) * grasps.axes[i]
    ref = np.array([clearance_reference(bunny, c, v, a, grasps.width, JAWS)
                    for c, v, a in zip(grasps.centers, grasps.axes, approaches)])
    assert (ref < 0).sum() >= 5 and (ref > 0.002).sum() >= 5
    for margin in (-0.001, 0.0, 0.003):
        fast = clear_of(bunny, grasps.centers, grasps.axes, approaches, grasps.width, JAWS, margin)
        # They may differ only where the dense grid (1 mm) and the bound (0.5 mm) resolve the
        # same surface differently: within 1.2 mm of the margin.
        differ = fast != (ref >= margin)
        assert (np.abs(ref[differ] - margin) < 1.2e-3).all()
        assert differ.mean() <= 0.1


def test_box_clearance_levels(box):
    # Box fixture: 40 (x) x 50 (y) x 80 (z) mm. Grasp across x 10 mm below the top
    # face, approaching from above (-z): the palm's face is 35 mm behind the grasp
    # line, so it clears the top face by 25 mm; the pads, 30 mm off the 40 mm sides,
    # clear them by 30 mm. From below, the palm is 20 mm deep in the box.
    centre = np.array([[0.0, 0.0, 0.03]])
    axis = np.array([[1.0, 0, 0]])
    down = np.array([[0.0, 0, -1.0]])
    up = np.array([[0.0, 0, 1.0]])
    assert clear_of(box, centre, axis, down, 0.10, JAWS, 0.024)[0]
    assert not clear_of(box, centre, axis, down, 0.10, JAWS, 0.026)[0]
    assert not clear_of(box, centre, axis, up, 0.10, JAWS, -0.015)[0]
    assert clear_of(box, centre, axis, up, 0.10, JAWS, -0.021)[0]


def test_choose_approaches_avoids_the_long_side(box):
    # Across the box's middle along x: from -+z the palm, 35 mm behind the grasp line,
    # would sit inside the 80 mm length; from -+y it clears the 50 mm width by 10 mm.
    centre = np.zeros((1, 3))
    axis = np.array([[1.0, 0, 0]])
    preferred = np.array([[0.0, 0.0, 1.0]])
    a, level = choose_approaches(box, centre, axis, preferred, 0.10, JAWS)
    assert level[0] == 0.010
    assert abs(a[0, 1]) > np.cos(np.deg2rad(25)) and abs(a[0, 0]) < 1e-9
    assert not clear_of(box, centre, axis, preferred, 0.10, JAWS, 0.0)[0]


def test_sampled_grasps_can_be_approached(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=40), seed=4)
    assert clear_of(bunny, grasps.centers, grasps.axes, grasps.approaches, grasps.width, JAWS, 0.0).all()
    assert np.allclose(np.einsum("ki,ki->k", grasps.approaches, grasps.axes), 0, atol=1e-9)


def test_gripper_body_check_lowers_pf_only_where_the_gripper_collides(box):
    # 25 mm below the top face the palm clears the box by 10 mm at nominal; noise
    # sometimes closes that gap.
    c = np.array([[0.0, 0.0, 0.015]])
    a = np.array([[1.0, 0, 0]])
    grasp = GraspSet(c, a, np.array([[0.0, 0, -1.0]]), 0.10)
    est, out = estimate_pf(box, grasp, NoiseModel().scaled(2.0), 0, 300, jaws=JAWS)
    assert 0 < est.n_collision[0] < 300
    assert est.pf_clear[0] < est.pf[0]
    assert est.pf_clear[0] == pytest.approx((out.closure & out.gripper_clear).mean())
    small, _ = estimate_pf(box, grasp, NoiseModel().scaled(0.1), 0, 100, jaws=JAWS)
    assert small.n_collision[0] == 0 and small.pf_clear[0] == small.pf[0]

"""Collision-free approaches for the open gripper, and the analytic gripper-body check."""

from __future__ import annotations

import numpy as np
import pytest

from planning.approach import JawGeometry, choose_approaches, clearance, gripper_points
from planning.grasp import AntipodalConfig, GraspSet, sample_antipodal
from planning.noise import NoiseModel
from planning.pf import estimate_pf

JAWS = JawGeometry()


def test_gripper_points_fill_the_pads_and_palm():
    pts = gripper_points(0.10, JAWS)
    assert pts[:, 0].min() == pytest.approx(-0.058) and pts[:, 0].max() == pytest.approx(0.058)
    assert pts[:, 2].max() == pytest.approx(0.02)                              # pad tips: 55 - 35 mm
    assert pts[:, 2].min() == pytest.approx(-0.065)                            # palm back: 35 + 30 mm
    assert not ((np.abs(pts[:, 0]) < 0.05) & (pts[:, 2] > -0.035)).any()       # nothing between the open pads


def test_clearance_of_a_box_grasp_is_the_palm_gap(box):
    # Box fixture: 40 (x) x 50 (y) x 80 (z) mm. Grasp across x 10 mm below the top
    # face, approaching from above (-z): the palm's face is 35 mm behind the grasp
    # line, so it clears the top face by 25 mm; the pads, 30 mm off the 40 mm sides,
    # clear them by 30 mm.
    centre = np.array([[0.0, 0.0, 0.03]])
    axis = np.array([[1.0, 0, 0]])
    down = np.array([[0.0, 0, -1.0]])
    gap = clearance(box, centre, axis, down, 0.10, JAWS)[0]
    assert gap == pytest.approx(0.025, abs=1.5e-3)
    up = np.array([[0.0, 0, 1.0]])                        # from below: the palm is deep inside
    assert clearance(box, centre, axis, up, 0.10, JAWS)[0] < -0.015       # (no point is deeper than 20 mm)


def test_choose_approaches_finds_the_only_free_side(box):
    centre = np.array([[0.0, 0.0, 0.03]])
    axis = np.array([[1.0, 0, 0]])
    preferred = np.array([[0.0, 1.0, 0.0]])               # sideways: the palm would hit the box
    a, gap = choose_approaches(box, centre, axis, preferred, 0.10, JAWS)
    assert np.allclose(a[0], [0, 0, -1], atol=1e-9) and gap[0] > 0.02


def test_sampled_grasps_can_be_approached(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=40), seed=4)
    gaps = clearance(bunny, grasps.centers, grasps.axes, grasps.approaches, grasps.width, JAWS)
    assert (gaps > 0).all()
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

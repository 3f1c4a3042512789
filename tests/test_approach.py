"""Collision-free approaches for the open gripper, and the analytic gripper-body check."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from planning.approach import JawGeometry, choose_approaches, clear_of, clearance_reference, gripper_boxes
from planning.grasp import AntipodalConfig, GraspSet, sample_antipodal
from planning.mesh import PrepareConfig, prepare_mesh
from planning.noise import NoiseModel
from planning.pf import estimate_pf
from planning.sdf import SdfConfig

JAWS = JawGeometry()


def test_gripper_boxes_follow_the_profile():
    centres, halves = gripper_boxes(0.10, JAWS.at_pose())
    lo, hi = centres - halves, centres + halves
    assert lo[0, 0] == pytest.approx(-0.058) and hi[0, 0] == pytest.approx(-0.05)   # -x pad, outside the opening
    assert hi[0, 2] == pytest.approx(0.02) and lo[0, 2] == pytest.approx(-0.035)     # tips 55 - 35 mm ahead
    assert hi[2, 2] == pytest.approx(-0.035) and lo[2, 2] == pytest.approx(-0.065)   # the palm behind its face
    # Swept over the 60 mm approach, the palm reaches 60 mm further back; the pads are unchanged.
    swept_c, swept_h = gripper_boxes(0.10, JAWS)
    assert (swept_c - swept_h)[2, 2] == pytest.approx(-0.125) and (swept_c + swept_h)[2, 2] == pytest.approx(-0.035)
    np.testing.assert_allclose((swept_c - swept_h)[:2], lo[:2])


def _swept_reference(obj, center, axis, approach, width, jaws, spacing=0.001):
    """The slow reference for the swept check: the dense-grid minimum over the boxes at the grasp pose
    moved back along the approach in 1 mm steps over the whole standoff."""
    z = approach / np.linalg.norm(approach)
    offsets = np.arange(0.0, jaws.approach_standoff + 1e-9, 0.001)
    return min(clearance_reference(obj, center - d * z, axis, approach, width, jaws.at_pose(), spacing)
               for d in offsets)


def test_swept_check_matches_the_union_of_poses_along_the_approach(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=12, jaws=JAWS.at_pose()), seed=3)
    rng = np.random.default_rng(5)
    approaches = grasps.approaches.copy()
    for i in range(0, 12, 2):                  # the sampler's approaches (clear at the pose) and random ones
        a = rng.normal(size=3)
        approaches[i] = a - (a @ grasps.axes[i]) * grasps.axes[i]
    ref = np.array([_swept_reference(bunny, c, v, a, grasps.width, JAWS, spacing=0.002)
                    for c, v, a in zip(grasps.centers, grasps.axes, approaches)])
    fast = clear_of(bunny, grasps.centers, grasps.axes, approaches, grasps.width, JAWS, 0.0)
    differ = fast != (ref >= 0.0)
    assert (ref < 0).any() and (ref > 0.002).any()
    # A 2 mm reference grid may miss up to ~1.7 mm of overlap that the bound resolves.
    assert (np.abs(ref[differ]) < 2e-3).all() and differ.mean() <= 0.2


def test_a_palm_that_would_sweep_through_the_object_is_not_clear():
    # A 40 mm cube under a plate 95-105 mm above its centre, joined by a post at the side: grasped across
    # the cube from above, the palm (35-65 mm above the grasp at the pose) is clear of the plate, but on
    # the way in from 60 mm back it passes through it.
    cube = trimesh.creation.box((0.04, 0.04, 0.04))
    plate = trimesh.creation.box((0.14, 0.03, 0.01), trimesh.transformations.translation_matrix([0.0, 0, 0.10]))
    post = trimesh.creation.box((0.01, 0.03, 0.10), trimesh.transformations.translation_matrix([0.065, 0, 0.05]))
    bar = trimesh.creation.box((0.05, 0.01, 0.01), trimesh.transformations.translation_matrix([0.04, 0, 0.0]))
    obj = prepare_mesh(trimesh.boolean.union([cube, plate, post, bar]), "gantry",
                       PrepareConfig(sdf=SdfConfig(resolution=96)))
    rot, shift = obj.transform[:3, :3], obj.transform[:3, 3]
    centre = (rot @ np.zeros(3) + shift)[None]
    axis = (rot @ [0.0, 1.0, 0.0])[None]             # closing across the cube's y faces, clear of the bar
    down = (rot @ [0.0, 0.0, -1.0])[None]
    assert clear_of(obj, centre, axis, down, 0.10, JAWS.at_pose(), 0.0)[0]
    assert not clear_of(obj, centre, axis, down, 0.10, JAWS, 0.0)[0]
    # A 29 mm standoff stops short of the plate (the back of the palm reaches 94 mm): clear again.
    assert clear_of(obj, centre, axis, down, 0.10, dataclasses.replace(JAWS, approach_standoff=0.029), 0.0)[0]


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


def _approaches_checking_every_rotation(obj, centers, axes, preferred, width, jaws, n_angles):
    """Reference for choose_approaches: every rotation at every level, the first maximum."""
    from planning.approach import CLEARANCE_LEVELS
    v = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    u = preferred - np.einsum("ki,ki->k", preferred, v)[:, None] * v
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    steps = np.array([0] + [s * k for k in range(1, n_angles // 2 + 1) for s in (1, -1)])[:n_angles]
    theta = 2.0 * np.pi * steps / n_angles
    cands = np.cos(theta)[None, :, None] * u[:, None] + np.sin(theta)[None, :, None] * np.cross(v, u)[:, None]
    level = np.full((len(centers), n_angles), -np.inf)
    for margin in CLEARANCE_LEVELS:
        passed = clear_of(obj, centers[:, None], v[:, None], cands, width, jaws, margin)
        level = np.where(~np.isfinite(level).any(axis=1, keepdims=True) & passed, margin, level)
    best = np.argmax(level, axis=1)
    return cands[np.arange(len(centers)), best], level[np.arange(len(centers)), best]


@pytest.mark.parametrize("n_angles", [8, 16])
def test_choose_approaches_matches_checking_every_rotation(box, bunny, n_angles):
    # Grasps all over both objects, many of them with no clear rotation at the higher levels
    # (or none at all), so every level and the order of the rotations matter.
    rng = np.random.default_rng(n_angles)
    for obj in (box, bunny):
        centers = obj.mass.com + rng.normal(size=(120, 3)) * 0.6 * obj.mesh.extents
        axes = rng.normal(size=(120, 3))
        preferred = rng.normal(size=(120, 3))
        fast = choose_approaches(obj, centers, axes, preferred, 0.10, JAWS, n_angles)
        slow = _approaches_checking_every_rotation(obj, centers, axes, preferred, 0.10, JAWS, n_angles)
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
        assert len(set(fast[1])) >= 3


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


def _clear_of_before(obj, centers, axes, approaches, width, jaws, margin, resolution=0.0005, chunk=2000):
    """clear_of as it was before it gave up poses early and shared its first cells between margins: the
    plain branch and bound, every first cell of every pose looked at, one margin at a time."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    cells_c, cells_h = [], []
    for bc, bh in zip(*gripper_boxes(width, jaws)):          # the boxes cut into cells of at most 16 mm
        k = np.maximum(1, np.ceil(2 * bh / 0.016)).astype(int)
        step = 2 * bh / k
        grid = np.stack(np.meshgrid(*[(np.arange(m) + 0.5) * s - hh for m, s, hh in zip(k, step, bh)],
                                    indexing="ij"), axis=-1).reshape(-1, 3)
        cells_c.append(bc + grid)
        cells_h.append(np.broadcast_to(step / 2, grid.shape))
    cell_c, cell_h = np.concatenate(cells_c), np.concatenate(cells_h)
    shape = np.broadcast_shapes(centers.shape, axes.shape, approaches.shape)[:-1]
    c = np.broadcast_to(centers, (*shape, 3)).reshape(-1, 3)
    x = np.broadcast_to(axes, (*shape, 3)).reshape(-1, 3)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.broadcast_to(approaches, (*shape, 3)).reshape(-1, 3)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    frames = np.stack([x, np.cross(z, x), z], axis=1)
    ok = np.ones(len(c), dtype=bool)
    for start in range(0, len(c), chunk):
        ids = np.arange(start, min(start + chunk, len(c)))
        inst = np.repeat(ids, len(cell_c))
        loc = np.tile(cell_c, (len(ids), 1))
        half = np.tile(cell_h, (len(ids), 1))
        while len(inst):
            f = obj.sdf(c[inst] + np.einsum("ni,nij->nj", loc, frames[inst]))
            ok[inst[f < margin]] = False
            r = np.linalg.norm(half, axis=1)
            split = ok[inst] & (f - r < margin) & (r > resolution)
            half = half[split] / 2
            inst = np.repeat(inst[split], 8)
            loc = (loc[split][:, None, :] + signs[None] * half[:, None, :]).reshape(-1, 3)
            half = np.repeat(half, 8, axis=0)
    return ok.reshape(shape)


@pytest.mark.parametrize("gripper", ["pr2", "franka_panda_urdf"])
def test_the_fast_search_answers_exactly_as_the_plain_one(bunny, gripper):
    """Giving up a pose at its first colliding cell, passing over blocks of cells clear as a whole, leaving
    overlapping boxes' shared cells to one of them and sharing the first cells between margins changes
    no answer here: the same verdicts as the plain branch and bound, pose by pose, at every margin, for a
    box gripper and for the Franka hand's 22 boxes."""
    from sim.gripper_profiles import load_gripper
    spec = load_gripper(gripper)
    jaws = spec.jaw_geometry(0.06)
    rng = np.random.default_rng(11)
    n = 400
    centers = rng.uniform(-0.04, 0.04, (n, 3))
    axes = rng.normal(size=(n, 3))
    approaches = rng.normal(size=(n, 3))
    approaches -= np.einsum("ij,ij->i", approaches, axes)[:, None] * axes / np.einsum("ij,ij->i", axes, axes)[:, None]
    for margin in (0.01, 0.002, 0.0, -0.001):
        fast = clear_of(bunny, centers, axes, approaches, spec.max_opening, jaws, margin)
        plain = _clear_of_before(bunny, centers, axes, approaches, spec.max_opening, jaws, margin)
        assert np.array_equal(fast, plain), margin
        assert 0 < plain.sum() < n or margin > 0                  # both verdicts occur
    # choose_approaches shares one search between its levels: the same as a search per level.
    a, level = choose_approaches(bunny, centers[:60], axes[:60], approaches[:60], spec.max_opening, jaws)
    for k in range(60):
        if np.isfinite(level[k]):
            assert _clear_of_before(bunny, centers[k], axes[k], a[k], spec.max_opening, jaws, level[k])


def test_no_poses_no_answers(bunny):
    assert clear_of(bunny, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), 0.1, JAWS, 0.0).shape == (0,)
    a, level = choose_approaches(bunny, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), 0.1, JAWS)
    assert a.shape == (0, 3) and level.shape == (0,)

"""Flat pads: seating, patches, the load they carry (known answers, fast paths against LPs)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from planning.approach import JawGeometry
from planning.grasp import CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, grasp_poses
from planning.holding import load_cases, object_loads
from planning.mesh import PrepareConfig, prepare_mesh
from planning.noise import NoiseModel, draws_for_grasps, perturbed_grasp_in_object
from planning.pads import (cast_pads, lattice_directions, pad_grid, pads_resist_load, pads_resist_load_lp, seat,
                           seat_lp, seat_pads)
from planning.quality import GRAVITY
from planning.sdf import SdfConfig

JAWS = JawGeometry()
GRID = pad_grid(JAWS, (3, 6))
DEPTH = 0.0005
MAX_SLOPE = 1.0                          # 45 degrees


def _frame(axis, approach, center=(0.0, 0.0, 0.0)):
    axis = np.asarray([axis], dtype=float)
    axis /= np.linalg.norm(axis)
    return grasp_poses(np.asarray([center], dtype=float), axis, np.asarray([approach], dtype=float))


def _tilted_frame(deg):
    """Across the box fixture's 40 mm (x) through its centre, the axis tilted by deg about
    world y, the fingers pointing along world -y (horizontal)."""
    t = np.deg2rad(deg)
    return _frame([np.cos(t), 0.0, np.sin(t)], [0.0, -1.0, 0.0])


def _seated(obj, frames, max_slope=MAX_SLOPE):
    hits = cast_pads(obj, frames, 0.10, GRID)
    return hits, seat_pads(hits, GRID, DEPTH, max_slope)


def _gripper_load(obj, frames, seated, mass=None):
    """The weight (world -z, object at the identity) in each seated gripper frame."""
    rot, origin = frames[:, :3, :3], frames[:, :3, 3]
    rot_t = np.swapaxes(rot, -1, -2)
    com = np.einsum("nij,nj->ni", seated.rotation, np.einsum("nij,nj->ni", rot_t, obj.mass.com - origin))
    force, torque = object_loads(obj.mass.mass if mass is None else mass, com, rot_t, load_cases(0.0, 0.0))
    return force[:, 0], torque[:, 0]


def _holds(obj, frames, seated, mu, grip):
    force, torque = _gripper_load(obj, frames, seated)
    mu = np.full(len(frames), mu)
    kappa = 2.0 / 3.0 * mu * 0.005
    fast = pads_resist_load(seated, GRID, mu, kappa, grip, force, torque)
    exact = [pads_resist_load_lp(seated, GRID, i, mu[i], kappa[i], grip, force[i], torque[i]) for i in range(len(mu))]
    assert list(fast) == exact
    return bool(fast[0])


def test_box_across_its_faces_seats_flush_and_holds_from_mg_over_2mu(box):
    frames = _tilted_frame(0.0)
    hits, seated = _seated(box, frames)
    assert hits.status[0] == CONTACT_OK and seated.seated[0]
    assert seated.tilt[0] == pytest.approx(0.0, abs=1e-9)
    # The pad reaches 35 mm along -y from the palm face: beyond the box's 25 mm the last row misses.
    assert seated.active1[0].sum() == 15 and seated.active2[0].sum() == 15
    assert seated.plane2[0] - seated.plane1[0] == pytest.approx(0.04, abs=1e-9)
    threshold = box.mass.mass * GRAVITY / (2 * 0.5)
    assert not _holds(box, frames, seated, 0.5, 0.98 * threshold)
    assert _holds(box, frames, seated, 0.5, 1.02 * threshold)


def _tilted_threshold(mass, deg, mu):
    """Seated flush with the gripper tilted by deg: the weight has m g sin(deg) along the
    closing axis (pad 1 takes it) and m g cos(deg) along the pads; the pads carry it once
    mu (2 F_g - m g sin) >= m g cos."""
    t = np.deg2rad(deg)
    return mass * GRAVITY * (np.cos(t) / mu + np.sin(t)) / 2.0


@pytest.mark.parametrize("deg,mu", [(5.0, 0.05), (5.0, 0.5), (40.0, 0.5)])
def test_a_tilted_grasp_self_aligns_on_the_pads(box, deg, mu):
    # 5 deg off the face normal at mu = 0.05, or 40 deg at mu = 0.5, is outside the friction
    # cone for a jaw-line contact (tests/test_quality.py); flat pads turn the box flush instead.
    frames = _tilted_frame(deg)
    hits, seated = _seated(box, frames)
    assert seated.seated[0]
    assert np.rad2deg(seated.tilt[0]) == pytest.approx(deg, abs=1e-3)
    assert seated.plane2[0] - seated.plane1[0] == pytest.approx(0.04, abs=1e-6)
    # The turn takes the face normal onto the closing axis.
    t = np.deg2rad(deg)
    face = np.swapaxes(frames[0, :3, :3], 0, 1) @ np.array([1.0, 0.0, 0.0])
    assert np.allclose(seated.rotation[0] @ face, [1.0, 0.0, 0.0], atol=1e-6) and face[0] == pytest.approx(np.cos(t))
    threshold = _tilted_threshold(box.mass.mass, deg, mu)
    assert not _holds(box, frames, seated, mu, 0.97 * threshold)
    assert _holds(box, frames, seated, mu, 1.03 * threshold)


def test_a_seating_beyond_the_bound_is_not_modelled(box):
    _, seated = _seated(box, _tilted_frame(40.0), max_slope=np.tan(np.deg2rad(35.0)))
    assert not seated.seated[0] and np.isnan(seated.tilt[0])
    _, wider = _seated(box, _tilted_frame(40.0), max_slope=np.tan(np.deg2rad(45.0)))
    assert wider.seated[0] and np.rad2deg(wider.tilt[0]) == pytest.approx(40.0, abs=1e-3)


def test_a_bar_grasped_off_its_centre_of_mass_twists_out():
    # A 30 x 30 x 180 mm bar lying along y_g (the pads' width), the fingers coming from
    # above (gravity along the approach, +z_g): the weight at d from the grasp twists the
    # bar about the closing axis, and only the patches' torsion, mu N x their mean radius,
    # holds it: m g d <= 2 mu F_g r_mean, wherever along the bar the grasp is.
    bar = prepare_mesh(trimesh.creation.box((0.03, 0.03, 0.18)), "bar",
                       PrepareConfig(sdf=SdfConfig(resolution=48)))
    mu = 0.5
    grip = bar.mass.mass * GRAVITY / mu                   # twice what friction alone needs
    q = np.stack([GRID.y, GRID.z], axis=1)
    for offset in (0.0, 0.02, 0.05):
        frames = _frame([1.0, 0.0, 0.0], [0.0, -1.0, 0.0], center=[0.0, 0.0, offset])
        _, seated = _seated(bar, frames)
        active = seated.active1[0]
        assert seated.seated[0] and active.sum() == 9 and np.array_equal(active, seated.active2[0])
        radius = np.linalg.norm(q[active] - q[active].mean(axis=0), axis=1).mean()
        force = np.array([[0.0, 0.0, bar.mass.mass * GRAVITY]])
        limit = 2 * mu * grip * radius / (bar.mass.mass * GRAVITY)
        for d, expect in ((0.8 * limit, True), (1.2 * limit, False)):
            # The bar's centre of mass d along -y_g from the grasp (the pads' width runs along the bar).
            torque = np.cross(np.array([[0.0, -d, 0.0]]), force)
            fast = pads_resist_load(seated, GRID, np.array([mu]), np.array([1e-6]), grip, force, torque)[0]
            exact = pads_resist_load_lp(seated, GRID, 0, mu, 1e-6, grip, force[0], torque[0])
            assert fast == exact == expect, (offset, d)


def test_pad_statuses(box):
    hits = cast_pads(box, _frame([0.0, 0.0, 1.0], [0.0, -1.0, 0.0]), 0.06, GRID)   # 80 mm side, 60 mm opening
    assert hits.status[0] == CONTACT_START_INSIDE
    assert not seat_pads(hits, GRID, DEPTH, MAX_SLOPE).seated[0]
    beside = cast_pads(box, _frame([1.0, 0.0, 0.0], [0.0, -1.0, 0.0], center=[0.0, 0.0, 0.2]), 0.10, GRID)
    assert beside.status[0] == CONTACT_MISSED


def _bunny_frames(bunny, grasps_n=30, draws_n=20):
    from planning.grasp import AntipodalConfig, sample_antipodal
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=grasps_n), seed=0)
    draws = draws_for_grasps(NoiseModel(), 0, "bunny", np.arange(len(grasps)), np.arange(draws_n))
    return perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4), draws.friction.reshape(-1), draws


def test_seating_matches_the_lp(bunny):
    frames, _, _ = _bunny_frames(bunny)
    hits = cast_pads(bunny, frames, bunny.gripper_width, GRID)
    touch = np.flatnonzero(hits.status == CONTACT_OK)
    assert len(touch) > 300
    slope, gap = seat(hits.x1[touch], hits.x2[touch], GRID.r, MAX_SLOPE)
    checked = 0
    for j, i in enumerate(touch):
        w, g = seat_lp(hits.x1[i], hits.x2[i], GRID.r, MAX_SLOPE)
        if np.linalg.norm(w) < 0.95 * MAX_SLOPE:       # the LP's square bound is not active
            # Never below the LP's optimum; above it by under a tenth of the contact depth.
            assert g - 1e-9 <= gap[j] <= g + 0.1 * DEPTH
            checked += 1
    assert checked > 250


def test_fast_pad_load_matches_the_lp(bunny):
    frames, mu, draws = _bunny_frames(bunny)
    hits = cast_pads(bunny, frames, bunny.gripper_width, GRID)
    seated = seat_pads(hits, GRID, DEPTH, MAX_SLOPE)
    rot_t = np.swapaxes(frames[:, :3, :3], -1, -2)
    com = np.einsum("nij,nj->ni", seated.rotation, np.einsum("nij,nj->ni", rot_t, bunny.mass.com - frames[:, :3, 3]))
    to_object = np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)
    force, torque = object_loads(bunny.mass.mass, com, rot_t @ to_object, load_cases(1.0, 0.0))
    kappa = 2.0 / 3.0 * mu * 0.005
    held_any = []
    for grip in (2.0, 5.0, 12.0):
        fast = pads_resist_load(seated, GRID, mu, kappa, grip, force[:, 0], torque[:, 0])
        exact = np.array([pads_resist_load_lp(seated, GRID, i, mu[i], kappa[i], grip, force[i, 0], torque[i, 0])
                          for i in range(len(mu))])
        held_any.append(exact.mean())
        for i in np.flatnonzero(fast != exact):
            lo = pads_resist_load_lp(seated, GRID, i, mu[i], kappa[i], grip * (1 - 1e-5), force[i, 0], torque[i, 0])
            hi = pads_resist_load_lp(seated, GRID, i, mu[i], kappa[i], grip * (1 + 1e-5), force[i, 0], torque[i, 0])
            assert lo != hi, f"draw {i} at {grip} N disagrees away from the boundary"
        assert (fast != exact).mean() < 0.003
    assert held_any[0] < 0.2 and held_any[-1] > 0.5


def test_screening_the_pad_loads_changes_no_answer(bunny):
    # The bounds and trial points that settle most draws before the exact polygon test: the
    # same answers as the test alone, over grip forces from hopeless to ample and loads
    # along every direction of the gripper.
    frames, mu, draws = _bunny_frames(bunny, grasps_n=60, draws_n=30)
    hits = cast_pads(bunny, frames, bunny.gripper_width, GRID)
    seated = seat_pads(hits, GRID, DEPTH, MAX_SLOPE)
    rot_t = np.swapaxes(frames[:, :3, :3], -1, -2)
    com = np.einsum("nij,nj->ni", seated.rotation, np.einsum("nij,nj->ni", rot_t, bunny.mass.com - frames[:, :3, 3]))
    to_object = np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)
    force, torque = object_loads(bunny.mass.mass, com, rot_t @ to_object, load_cases(1.0, 4.0))
    kappa = 2.0 / 3.0 * mu * 0.005
    rates = []
    for grip in np.geomspace(0.5, 30.0, 9):
        for case in range(force.shape[1]):
            args = (seated, GRID, mu, kappa, grip, force[:, case], torque[:, case])
            screened = pads_resist_load(*args)
            assert np.array_equal(screened, pads_resist_load(*args, screen=False)), (grip, case)
            rates.append(screened[seated.seated].mean())
    assert min(rates) < 0.1 and max(rates) > 0.9


def test_lattice_directions_contain_every_hull_edge():
    dirs = lattice_directions(GRID)
    assert len(dirs) == 36 and np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    q = np.stack([GRID.y, GRID.z], axis=1)
    rng = np.random.default_rng(2)
    for _ in range(200):
        subset = q[rng.random(len(q)) < rng.uniform(0.2, 0.8)]
        if len(subset) < 3 or np.linalg.matrix_rank(subset - subset[0], tol=1e-9) < 2:
            continue
        hull = ConvexHull(subset)
        for normal in hull.equations[:, :2]:
            assert np.abs(dirs @ normal - 1.0).min() < 1e-9

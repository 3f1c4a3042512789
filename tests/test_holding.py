"""Load-aware wrench resistance: known answers, the fast path against its LP, the 2-D feasibility test."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from planning.holding import feasible_2d, load_cases, object_loads, resists_load, resists_load_lp
from planning.grip import holding_force
from planning.quality import GRAVITY, friction_cone, random_contact_pairs

MASS = 0.16                      # kg, the box fixture at 1000 kg/m^3
# Contacts where an axis through the centre of the box fixture meets its 50 x 80 mm faces.
FACES = np.array([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]])
INWARD = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
KAPPA = 2.0 / 3.0 * 0.5 * 0.005


def _both(contacts, normals, mu, kappa, grip, force, torque, facets=8):
    fast = bool(resists_load(contacts, normals, mu, kappa, grip, force, torque, facets))
    exact = resists_load_lp(contacts, normals, mu, kappa, grip, force, torque, facets)
    assert fast == exact
    return fast


def _weight(com=np.zeros(3), rotation=np.eye(3), lift=0.0, mass=MASS):
    force, torque = object_loads(mass, com, rotation, load_cases(lift, 0.0))
    return force[0], torque[0]


@pytest.mark.parametrize("mu", [0.2, 0.5, 1.0])
def test_box_squeezed_through_its_centre_holds_exactly_above_mg_over_2mu(mu):
    # The tangents of +-x are +-z (planning.quality.tangent_basis), so the polyhedral
    # cone's edge points straight up: the threshold is m g / (2 mu) exactly.
    force, torque = _weight()
    threshold = holding_force(MASS, mu)
    assert threshold == pytest.approx(MASS * GRAVITY / (2 * mu))
    assert not _both(FACES, INWARD, mu, KAPPA, 0.98 * threshold, force, torque)
    assert _both(FACES, INWARD, mu, KAPPA, 1.02 * threshold, force, torque)


def test_the_lift_acceleration_raises_the_threshold():
    force, torque = _weight(lift=2.0)
    threshold = holding_force(MASS, 0.5, acceleration=2.0)
    assert threshold == pytest.approx(MASS * (GRAVITY + 2.0) / (2 * 0.5))
    assert not _both(FACES, INWARD, 0.5, KAPPA, 0.98 * threshold, force, torque)
    assert _both(FACES, INWARD, 0.5, KAPPA, 1.02 * threshold, force, torque)


def test_any_orientation_is_bracketed_by_the_inner_cone():
    # Tilted about the closing axis, the weight points between the polygon's edges: the
    # l-facet inner cone carries mu cos(pi / l) at worst, so the threshold lies in
    # [m g / (2 mu), m g / (2 mu cos(pi / l))].
    rng = np.random.default_rng(3)
    for angle in rng.uniform(0, 2 * np.pi, 12):
        rotation = Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix()
        force, torque = _weight(rotation=rotation.T)
        threshold = holding_force(MASS, 0.5)
        assert not _both(FACES, INWARD, 0.5, KAPPA, 0.999 * threshold, force, torque)
        assert _both(FACES, INWARD, 0.5, KAPPA, 1.001 * threshold / np.cos(np.pi / 8), force, torque)


def test_a_centre_of_mass_off_the_axis_needs_torsion():
    # The weight 30 mm along y from the contact line twists the box about the closing
    # axis; only the two torsions resist it: m g d <= 2 kappa F_g.
    com = np.array([0.0, 0.03, 0.0])
    force, torque = _weight(com=com)
    grip = 5.0 * holding_force(MASS, 0.5)                 # friction is ample
    need = MASS * GRAVITY * 0.03 / (2 * grip)             # the kappa that just suffices
    assert not _both(FACES, INWARD, 0.5, 0.95 * need, grip, force, torque)
    assert _both(FACES, INWARD, 0.5, 1.05 * need, grip, force, torque)


def test_a_grasp_tilted_past_the_cone_still_carries_a_weight_that_presses_it_in():
    # Axis 40 deg off the face normals at mu = 0.5 (26.6 deg): not in force closure,
    # but a load pressing into contact 1 along its normal, through it, is carried by
    # contact 1 alone (up to the grip force).
    t = np.deg2rad(40.0)
    z = 0.02 * np.tan(t)
    contacts = np.array([[-0.02, 0.0, -z], [0.02, 0.0, z]])
    push = np.array([-3.0, 0.0, 0.0])
    assert _both(contacts, INWARD, 0.5, KAPPA, 3.1, push, np.cross(contacts[0], push))
    assert not _both(contacts, INWARD, 0.5, KAPPA, 2.9, push, np.cross(contacts[0], push))
    # A weight along the faces is not carried at any grip force: the torque balance puts
    # the contact forces along the contact line, outside both cones.
    down = np.array([0.0, 0.0, -MASS * GRAVITY])
    assert not _both(contacts, INWARD, 0.5, KAPPA, 1e4 * holding_force(MASS, 0.5), down, np.zeros(3))


def test_object_loads_follow_the_object_pose():
    rotation = Rotation.from_rotvec([0.0, 0.0, 0.7]).as_matrix() @ Rotation.from_rotvec([0.4, 0.0, 0.0]).as_matrix()
    com = np.array([0.01, -0.02, 0.03])
    force, torque = object_loads(0.2, com, rotation.T, load_cases(1.5, 2.0))
    assert force.shape == (5, 3) and torque.shape == (5, 3)
    assert np.allclose(force[0], rotation.T @ [0.0, 0.0, -0.2 * (GRAVITY + 1.5)])
    assert np.allclose(force[1], rotation.T @ [-0.2 * 2.0, 0.0, -0.2 * GRAVITY])
    assert np.allclose(torque, np.cross(com, force))
    assert load_cases(0.0, 0.0).shape == (1, 3)


def _least_grip(contacts, normals, mu, kappa, force, torque, facets=8):
    """The smallest per-contact normal-force bound that carries the load (LP), inf if none."""
    edges = friction_cone(normals, np.full(2, mu), facets)
    l = facets
    nv = 2 * l + 3                                        # lambdas, two torsions, the bound t
    a_eq = np.zeros((6, nv))
    for i in range(2):
        a_eq[:3, i * l:(i + 1) * l] = edges[i].T
        a_eq[3:, i * l:(i + 1) * l] = np.cross(contacts[i], edges[i]).T
        a_eq[3:, 2 * l + i] = normals[i]
    a_ub = np.zeros((6, nv))
    for i in range(2):
        a_ub[i, i * l:(i + 1) * l], a_ub[i, -1] = 1.0, -1.0
        for row, sign in ((2 + 2 * i, 1.0), (3 + 2 * i, -1.0)):
            a_ub[row, i * l:(i + 1) * l] = -kappa
            a_ub[row, 2 * l + i] = sign
    cost = np.zeros(nv)
    cost[-1] = 1.0
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(6), A_eq=a_eq, b_eq=-np.concatenate([force, torque]),
                  bounds=[(0, None)] * (2 * l) + [(None, None)] * 2 + [(0, None)], method="highs")
    return res.fun if res.status == 0 else np.inf


def test_fast_path_matches_the_lp_near_the_threshold():
    rng = np.random.default_rng(11)
    count = 1500
    contacts, normals, mu = random_contact_pairs(rng, count, spread=1.2)
    com = rng.normal(size=(count, 3)) * 0.02
    rotations = Rotation.random(count, random_state=5).as_matrix()
    force, torque = object_loads(0.3, com, np.swapaxes(rotations, 1, 2), load_cases(1.0, 0.0))
    force, torque = force[:, 0], torque[:, 0]
    kappa = 2.0 / 3.0 * mu * 0.005
    least = np.array([_least_grip(c, n, m, k, f, t) for c, n, m, k, f, t in
                      zip(contacts, normals, mu, kappa, force, torque)])
    carried = np.isfinite(least)
    assert carried.mean() > 0.2
    # Grip forces within +-20 % of each pair's least one, so both answers are frequent.
    grip = np.where(carried, least, 5.0) * rng.uniform(0.8, 1.25, count)
    fast = resists_load(contacts, normals, mu, kappa, grip, force, torque)
    exact = np.array([resists_load_lp(c, n, m, k, g, f, t) for c, n, m, k, g, f, t in
                      zip(contacts, normals, mu, kappa, grip, force, torque)])
    assert 0.2 < exact.mean() < 0.8
    # The LP is monotone in the grip force: feasible exactly from the least grip on.
    off = exact != (grip >= least)
    assert (np.abs(grip[off] / least[off] - 1.0) < 1e-6).all()
    disagree = np.flatnonzero(fast != exact)
    assert len(disagree) <= 2, f"{len(disagree)} disagreements"
    for i in disagree:
        assert abs(grip[i] / least[i] - 1.0) < 1e-5


def test_the_torsion_screen_changes_no_answer():
    # Grip forces around the screen's own bound (the axial torque over the torsions' reach),
    # and around each pair's least grip: the screened path decides exactly as the full one.
    rng = np.random.default_rng(12)
    count = 4000
    contacts, normals, mu = random_contact_pairs(rng, count, spread=1.2)
    com = rng.normal(size=(count, 3)) * 0.01
    rotations = Rotation.random(count, random_state=6).as_matrix()
    force, torque = object_loads(0.3, com, np.swapaxes(rotations, 1, 2), load_cases(1.0, 0.0))
    force, torque = force[:, 0], torque[:, 0]
    kappa = 2.0 / 3.0 * mu * 0.005
    axis = contacts[:, 1] - contacts[:, 0]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    axial_torque = np.einsum("ni,ni->n", -(torque - np.cross(contacts[:, 0], force)), axis)
    reach = kappa * np.abs(np.einsum("ni,nki->nk", axis, normals)).sum(axis=1)
    grip = np.abs(axial_torque) / reach * rng.uniform(0.9, 1.1, count)
    screened = resists_load(contacts, normals, mu, kappa, grip, force, torque)
    full = resists_load(contacts, normals, mu, kappa, grip, force, torque, screen=False)
    assert np.array_equal(screened, full)
    assert 0.05 < full.mean() < 0.95


def test_vectorised_shapes_and_bad_input():
    force, torque = _weight()
    grip = 2 * holding_force(MASS, 0.5)
    batch = resists_load(np.broadcast_to(FACES, (4, 3, 2, 3)), np.broadcast_to(INWARD, (4, 3, 2, 3)),
                         np.full((4, 3), 0.5), KAPPA, grip, force, torque)
    assert batch.shape == (4, 3) and batch.all()
    nan = FACES.copy()
    nan[0, 0] = np.nan
    assert not resists_load(nan, INWARD, 0.5, KAPPA, grip, force, torque)
    assert not resists_load(np.zeros((2, 3)), INWARD, 0.5, KAPPA, grip, force, torque)   # coincident contacts
    assert not resists_load(FACES, INWARD, 0.0, 0.0, grip, force, torque)                # no friction


def test_normals_orthogonal_to_the_axis_go_to_the_lp():
    # Both normals along z, the contacts along x: no torsion about the axis at all.
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    up = np.array([0.0, 0.0, -1.0])                       # a load pressing down onto both
    assert _both(FACES, normals, 0.5, KAPPA, 10.0, up, np.zeros(3))
    assert not _both(FACES, normals, 0.5, KAPPA, 10.0, -up, np.zeros(3))


def test_feasible_2d_matches_linprog():
    rng = np.random.default_rng(5)
    n, m = 600, 9
    a = rng.normal(size=(n, m, 2))
    a[:50, :3, 1] = 0.0                                   # rows without x_2
    a[50:80, :2] = 0.0                                    # rows that are constants
    b = rng.normal(size=(n, m)) + 0.8
    fast = feasible_2d(a, b)
    exact = np.array([linprog([0, 0], A_ub=ai, b_ub=bi, bounds=[(None, None)] * 2, method="highs").status == 0
                      for ai, bi in zip(a, b)])
    assert 0.2 < exact.mean() < 0.8
    assert np.array_equal(fast, exact)

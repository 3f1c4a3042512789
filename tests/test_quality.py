"""Force closure: known answers, the fast path against the LP reference, and epsilon."""

from __future__ import annotations

import numpy as np
import pytest

from planning.grasp import GraspSet, default_approaches, find_contacts
from planning.quality import (FrictionModel, ferrari_canny_l1, force_closure, force_closure_lp,
                              friction_cone, friction_cone_facet_normals, wrench_set)

PAPER = FrictionModel()
COUPLED = FrictionModel(soft_finger="coupled")


def _grasp(center, axis, width=0.10):
    c = np.asarray([center], dtype=float)
    a = np.asarray([axis], dtype=float)
    a /= np.linalg.norm(a)
    return GraspSet(c, a, default_approaches(c, a, np.zeros(3)), width)


def _closure(obj, grasp, mu, model=PAPER):
    contacts = find_contacts(obj, grasp.centers, grasp.axes, grasp.width)
    assert contacts.status[0] == 0
    fast = bool(force_closure(contacts.points, contacts.normals, np.array([mu]), model)[0])
    exact = force_closure_lp(contacts.points[0], contacts.normals[0], mu, model)
    assert fast == exact
    return fast


def _tilted(deg):
    t = np.deg2rad(deg)
    return [np.cos(t), 0.0, np.sin(t)]


def _box_face_contacts(deg):
    """Exact contacts and inward normals where an axis through the centre of the box
    fixture, tilted by deg in the xz plane, meets its two 50 x 80 mm faces (x = -+20 mm)."""
    t = np.deg2rad(deg)
    z = 0.02 * np.tan(t)
    return np.array([[-0.02, 0.0, -z], [0.02, 0.0, z]]), np.array([[1.0, 0, 0], [-1.0, 0, 0]])


def _exact_closure(points, normals, mu, model):
    fast = bool(force_closure(points[None], normals[None], np.array([mu]), model)[0])
    assert fast == force_closure_lp(points, normals, mu, model)
    return fast


@pytest.mark.parametrize("model", [PAPER, COUPLED], ids=["paper", "coupled"])
def test_box_across_faces_known_answers(model):
    # Through the centres of the two 50 x 80 mm faces, the axis 5 degrees off the
    # face normal (a real gripper is never perfectly aligned): atan(0.5) = 26.6 deg
    # holds it, atan(0.05) = 2.9 deg does not.
    points, normals = _box_face_contacts(5.0)
    assert _exact_closure(points, normals, 0.5, model)
    assert not _exact_closure(points, normals, 0.05, model)


@pytest.mark.parametrize("model", [PAPER, COUPLED], ids=["paper", "coupled"])
@pytest.mark.parametrize("mu", [0.2, 0.5, 1.0])
def test_axis_tilted_past_friction_angle_is_not_force_closure(model, mu):
    limit = np.rad2deg(np.arctan(mu))
    for deg, expect in [(limit - 3.0, True), (limit + 1.0, False), (limit + 10.0, False)]:
        points, normals = _box_face_contacts(deg)
        assert _exact_closure(points, normals, mu, model) == expect


@pytest.mark.parametrize("mu", [0.2, 0.5, 1.0])
def test_same_answers_through_the_sdf_contacts(box, mu):
    # The full pipeline (jaws closing on the SDF, normals from its gradient) with the
    # coupled model; the paper model is not used here, see the next test.
    limit = np.rad2deg(np.arctan(mu))
    assert _closure(box, _grasp([0, 0, 0], _tilted(limit - 3.0)), mu, COUPLED)
    assert not _closure(box, _grasp([0, 0, 0], _tilted(limit + 1.0)), mu, COUPLED)
    assert not _closure(box, _grasp([0, 0, 0], _tilted(limit + 10.0)), mu, COUPLED)


def test_paper_torsion_gives_a_free_torque_when_normals_are_not_antiparallel():
    # The paper's [0, n_i] wrenches are unbounded, so [0, n1] + [0, n2] = [0, n1 + n2]
    # is a torque the grasp can apply for free. With the faces' normals a mere 1e-6 off
    # antiparallel (as SDF gradients are) a grasp tilted past the friction cone is
    # then in force closure under the paper model, but not under the coupled one.
    points, normals = _box_face_contacts(50.0)
    assert not _exact_closure(points, normals, 1.0, PAPER)
    bent = normals.copy()
    bent[1] = [-1.0, 1e-6, 0.0]
    bent[1] /= np.linalg.norm(bent[1])
    assert _exact_closure(points, bent, 1.0, PAPER)
    assert not _exact_closure(points, bent, 1.0, COUPLED)


def test_exactly_antipodal_box_grasp_is_force_closure_at_any_friction_but_epsilon_shrinks(box):
    # Nguyen: with the line between the contacts inside both cones the grasp is in
    # force closure however small mu is; only the quality (epsilon) tells 0.05 from 0.5.
    g = _grasp([0, 0, 0], [1, 0, 0])
    assert _closure(box, g, 0.05) and _closure(box, g, 0.5)
    contacts = find_contacts(box, g.centers, g.axes, g.width)
    eps = [ferrari_canny_l1(wrench_set(contacts.points[0], contacts.normals[0], mu, box.mass.com,
                                       PAPER, 1.0 / box.characteristic_length)) for mu in (0.05, 0.5)]
    assert 0 < eps[0] < 0.2 * eps[1]


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [0.3, -0.8, 0.2]])
def test_sphere_grasped_through_centre_is_force_closure(sphere, axis):
    assert _closure(sphere, _grasp([0, 0, 0], axis), 0.3)


def test_zero_friction_is_never_force_closure(box):
    contacts = find_contacts(box, np.zeros((1, 3)), np.array([[1.0, 0, 0]]), 0.1)
    assert not force_closure(contacts.points, contacts.normals, np.array([0.0]))[0]
    assert not force_closure_lp(contacts.points[0], contacts.normals[0], 0.0)


def test_facet_normals_are_the_polar_cone():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    mu = rng.uniform(0.1, 1.5, 50)
    edges = friction_cone(n, mu, 8)
    polar = friction_cone_facet_normals(n, mu, 8)
    dots = np.einsum("nji,nki->njk", edges, polar)
    assert (dots <= 1e-12).all()
    # each facet normal is orthogonal to its two edges
    for j in range(8):
        assert np.allclose(dots[:, j, j], 0, atol=1e-12)
        assert np.allclose(dots[:, (j + 1) % 8, j], 0, atol=1e-12)


def _random_pairs(rng, count, spread):
    """Contact pairs near the antipodal configuration; normal tilts are drawn up to
    ``spread`` times the friction angle, so many sit close to the cone boundary."""
    c1 = rng.normal(size=(count, 3)) * 0.02
    a = rng.normal(size=(count, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    length = rng.uniform(0.005, 0.1, count)
    c2 = c1 + a * length[:, None]
    mu = rng.uniform(0.05, 1.2, count)

    def tilt(v, angle):
        w = rng.normal(size=v.shape)
        w -= (w * v).sum(1, keepdims=True) * v
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        return np.cos(angle)[:, None] * v + np.sin(angle)[:, None] * w

    friction_angle = np.arctan(mu)
    # Half the pairs tilt uniformly, half cluster within +-10 % of the friction angle.
    near = rng.random(count) < 0.5
    ang1 = np.where(near, friction_angle * rng.uniform(0.9, 1.1, count), friction_angle * rng.uniform(0, spread, count))
    ang2 = np.where(near, friction_angle * rng.uniform(0.9, 1.1, count), friction_angle * rng.uniform(0, spread, count))
    n1 = tilt(a, ang1)
    n2 = tilt(-a, ang2)
    return np.stack([c1, c2], 1), np.stack([n1, n2], 1), mu


def _boundary_margin(contacts, normals, mu, model, rel=1e-6):
    """Whether a pair's answer flips when mu moves by a relative 1e-6: within rounding of the boundary."""
    lo = force_closure(contacts[None], normals[None], np.array([mu * (1 - rel)]), model)[0]
    hi = force_closure(contacts[None], normals[None], np.array([mu * (1 + rel)]), model)[0]
    return lo != hi


@pytest.mark.parametrize("model,count", [(PAPER, 10_000), (COUPLED, 3_000)], ids=["paper", "coupled"])
def test_fast_path_matches_lp_reference(model, count):
    rng = np.random.default_rng(2024)
    contacts, normals, mu = _random_pairs(rng, count, spread=2.0)
    fast = force_closure(contacts, normals, mu, model)
    exact = np.array([force_closure_lp(c, n, m, model) for c, n, m in zip(contacts, normals, mu)])
    agreement = (fast == exact).mean()
    assert agreement >= 0.999, f"agreement {agreement:.4%}"
    # Both answers occur often, so the comparison is not trivial.
    assert 0.1 < exact.mean() < 0.9
    for i in np.flatnonzero(fast != exact):
        assert _boundary_margin(contacts[i], normals[i], mu[i], model), f"pair {i} disagrees away from the boundary"


def test_line_test_is_sufficient_but_not_necessary_for_the_paper_model():
    rng = np.random.default_rng(7)
    contacts, normals, mu = _random_pairs(rng, 3000, spread=2.0)
    a = contacts[:, 1] - contacts[:, 0]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    p1 = friction_cone_facet_normals(normals[:, 0], mu, 8)
    p2 = friction_cone_facet_normals(normals[:, 1], mu, 8)
    line = (np.einsum("nki,ni->nk", p1, a) < 0).all(1) & (np.einsum("nki,ni->nk", p2, -a) < 0).all(1)
    fc = force_closure(contacts, normals, mu, PAPER)
    assert not (line & ~fc).any()
    extra = (fc & ~line).mean()
    assert 0.01 < extra < 0.2, f"LP-only force closure on {extra:.1%} of pairs"


def test_force_closure_ignores_torque_reference_and_units(rng):
    contacts, normals, mu = _random_pairs(rng, 200, spread=1.5)
    for c, n, m in zip(contacts[:40], normals[:40], mu[:40]):
        from planning.quality import origin_interior_lp
        a = origin_interior_lp(wrench_set(c, n, m, np.zeros(3), PAPER, 1.0))[0]
        b = origin_interior_lp(wrench_set(c, n, m, np.array([0.3, -0.2, 0.1]), PAPER, 25.0))[0]
        assert a == b


def test_epsilon_is_zero_without_force_closure_and_positive_with_it(box):
    com, scale = box.mass.com, 1.0 / box.characteristic_length
    for deg, mu, expect in [(0.0, 0.5, True), (40.0, 0.5, False)]:
        g = _grasp([0, 0, 0], _tilted(deg))
        c = find_contacts(box, g.centers, g.axes, g.width)
        eps = ferrari_canny_l1(wrench_set(c.points[0], c.normals[0], mu, com, PAPER, scale))
        assert (eps > 0) == expect

"""Force closure: known answers, the fast path against the LP reference, and epsilon."""

from __future__ import annotations

import numpy as np
import pytest

from planning.grasp import GraspSet, default_approaches, find_contacts
from planning.quality import (SOFT_FINGER_MODELS, FrictionModel, ferrari_canny_coupled, ferrari_canny_l1, force_closure,
                              force_closure_lp, force_closures, friction_cone, friction_cone_facet_normals,
                              origin_interior_lp, random_contact_pairs, wrench_set)

PAPER = FrictionModel()
LITERAL = FrictionModel(soft_finger="paper_literal")
TWO_SIDED = FrictionModel(soft_finger="two_sided")
COUPLED = FrictionModel(soft_finger="coupled")
ALL_MODELS = [FrictionModel(soft_finger=m) for m in SOFT_FINGER_MODELS]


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


@pytest.mark.parametrize("model", ALL_MODELS, ids=SOFT_FINGER_MODELS)
def test_box_across_faces_known_answers(model):
    # Through the centres of the two 50 x 80 mm faces, the axis 5 degrees off the
    # face normal (a real gripper is never perfectly aligned): atan(0.5) = 26.6 deg
    # holds it, atan(0.05) = 2.9 deg does not.
    points, normals = _box_face_contacts(5.0)
    assert _exact_closure(points, normals, 0.5, model)
    assert not _exact_closure(points, normals, 0.05, model)


@pytest.mark.parametrize("model", ALL_MODELS, ids=SOFT_FINGER_MODELS)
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


def _boundary_margin(contacts, normals, mu, model, rel=1e-6):
    """Whether a pair's answer flips when mu moves by a relative 1e-6: within rounding of the boundary."""
    lo = force_closure(contacts[None], normals[None], np.array([mu * (1 - rel)]), model)[0]
    hi = force_closure(contacts[None], normals[None], np.array([mu * (1 + rel)]), model)[0]
    return lo != hi


@pytest.mark.parametrize("model,count", [(PAPER, 10_000), (LITERAL, 3_000), (TWO_SIDED, 3_000), (COUPLED, 3_000)],
                         ids=SOFT_FINGER_MODELS)
def test_fast_path_matches_lp_reference(model, count):
    rng = np.random.default_rng(2024)
    contacts, normals, mu = random_contact_pairs(rng, count, spread=2.0)
    fast = force_closure(contacts, normals, mu, model)
    exact = np.array([force_closure_lp(c, n, m, model) for c, n, m in zip(contacts, normals, mu)])
    agreement = (fast == exact).mean()
    assert agreement >= 0.999, f"agreement {agreement:.4%}"
    # Both answers occur often, so the comparison is not trivial.
    assert 0.1 < exact.mean() < 0.9
    for i in np.flatnonzero(fast != exact):
        assert _boundary_margin(contacts[i], normals[i], mu[i], model), f"pair {i} disagrees away from the boundary"


def test_all_models_at_once_give_each_models_answers():
    # Random near-antipodal pairs, and exactly opposed normals (a box's parallel faces), where
    # the two-sided filter in front of the coupled model must not change an answer.
    rng = np.random.default_rng(31)
    contacts, normals, mu = random_contact_pairs(rng, 20_000, spread=2.0)
    opposed = rng.random(len(mu)) < 0.3
    normals[opposed, 1] = -normals[opposed, 0]
    kappa = 2.0 / 3.0 * mu * rng.uniform(0.002, 0.01, len(mu))
    together = force_closures(contacts, normals, mu, SOFT_FINGER_MODELS, 8, kappa)
    for name in SOFT_FINGER_MODELS:
        alone = force_closure(contacts, normals, mu, FrictionModel(8, name), torsion_arm=kappa)
        assert np.array_equal(together[name], alone), name
    assert 0.1 < together["coupled"].mean() < together["two_sided"].mean() < 0.9
    assert force_closures(contacts[:7].reshape(7, 1, 2, 3), normals[:7].reshape(7, 1, 2, 3), mu[:7].reshape(7, 1),
                          ("paper",))["paper"].shape == (7, 1)


def test_line_test_is_sufficient_but_not_necessary_for_the_paper_model():
    rng = np.random.default_rng(7)
    contacts, normals, mu = random_contact_pairs(rng, 3000, spread=2.0)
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
    contacts, normals, mu = random_contact_pairs(rng, 200, spread=1.5)
    for c, n, m in zip(contacts[:40], normals[:40], mu[:40]):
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


def test_coupled_fast_path_takes_a_torsion_arm_per_pair():
    rng = np.random.default_rng(31)
    contacts, normals, mu = random_contact_pairs(rng, 1500, spread=1.5)
    kappa = 2.0 / 3.0 * mu * rng.uniform(0.001, 0.02, len(mu))
    fast = force_closure(contacts, normals, mu, COUPLED, torsion_arm=kappa)
    exact = np.array([force_closure_lp(c, n, m, COUPLED, torsion_arm=k) for c, n, m, k in
                      zip(contacts, normals, mu, kappa)])
    assert (fast == exact).mean() >= 0.999 and 0.1 < exact.mean() < 0.9
    # A longer arm only ever helps.
    assert (force_closure(contacts, normals, mu, COUPLED, torsion_arm=2 * kappa) >= fast).all()


def test_the_literal_paper_set_is_the_paper_literal_model():
    # Taken literally the paper uses the outward normal n = grad f / |grad f| for the cone
    # (f = n + mu t), torques f x rho and the torsion [0, n]: the same closure as
    # "paper_literal" (inward normals, rho x f, [0, -n_inward]).
    rng = np.random.default_rng(8)
    contacts, normals, mu = random_contact_pairs(rng, 600, spread=2.0)
    agree = []
    for c, n, m in zip(contacts, normals, mu):
        outward = -n
        forces = friction_cone(outward, np.full(2, m), 8)                              # (2, l, 3)
        rho = c - c.mean(axis=0)
        torques = np.cross(forces, rho[:, None, :])                                    # f x rho
        literal = np.concatenate([np.concatenate([forces, torques], -1).reshape(-1, 6),
                                  np.concatenate([np.zeros((2, 3)), outward], -1)])
        scale = np.concatenate([np.ones(3), np.full(3, 2.0 / np.linalg.norm(c[1] - c[0]))])
        agree.append(origin_interior_lp(literal * scale)[0] == force_closure_lp(c, n, m, LITERAL))
    assert np.mean(agree) >= 0.995


def test_one_sided_torsion_is_a_handedness_two_sided_and_coupled_are_not():
    # Mirroring a grasp (a reflection of space) turns the paper's [0, n] into [0, -n]:
    # the one-sided models give a grasp and its mirror image different answers.
    rng = np.random.default_rng(9)
    contacts, normals, mu = random_contact_pairs(rng, 6000, spread=2.0)
    mirror = np.diag([-1.0, 1.0, 1.0])
    mc, mn = contacts @ mirror, normals @ mirror
    paper, literal = force_closure(contacts, normals, mu, PAPER), force_closure(contacts, normals, mu, LITERAL)
    assert (force_closure(mc, mn, mu, PAPER) == literal).mean() > 0.999
    assert (force_closure(mc, mn, mu, LITERAL) == paper).mean() > 0.999
    assert 0.05 < (paper != literal).mean() < 0.6
    for model in (TWO_SIDED, COUPLED):
        assert (force_closure(mc, mn, mu, model) == force_closure(contacts, normals, mu, model)).mean() > 0.999


def test_two_sided_torsion_admits_everything_the_others_do():
    rng = np.random.default_rng(10)
    contacts, normals, mu = random_contact_pairs(rng, 6000, spread=2.0)
    two = force_closure(contacts, normals, mu, TWO_SIDED)
    for model in (PAPER, LITERAL, COUPLED):
        assert not (force_closure(contacts, normals, mu, model) & ~two).any()
    assert (two & ~force_closure(contacts, normals, mu, PAPER)).mean() > 0.02


def _epsilon_by_subsets(wrenches):
    """Slow reference: the distance from the origin to the nearest hyperplane through six
    affinely independent wrenches with every wrench on one side (a facet's hyperplane)."""
    from itertools import combinations
    idx = np.array(list(combinations(range(len(wrenches)), 6)))
    pts = wrenches[idx]                                              # (S, 6, 6)
    # Hyperplane y . x = 1 through the six points: solve P y = 1 (the origin is inside).
    ok = np.abs(np.linalg.det(pts)) > 1e-14
    y = np.linalg.solve(pts[ok], np.ones((ok.sum(), 6, 1)))[..., 0]
    support = (wrenches @ y.T).max(axis=0)                           # max over all wrenches
    facet = support <= 1.0 + 1e-9
    return float((1.0 / np.linalg.norm(y[facet], axis=1)).min())


@pytest.mark.parametrize("deg", [0.0, 8.0])
def test_bounded_torsion_epsilon_matches_the_facet_reference(deg):
    points, normals = _box_face_contacts(deg)
    coupled4 = FrictionModel(cone_facets=4, soft_finger="coupled")
    w = wrench_set(points, normals, 0.5, np.zeros(3), coupled4, 1 / 0.05, torsion_arm=0.004)
    exact = ferrari_canny_l1(w)
    assert exact > 0
    assert exact == pytest.approx(_epsilon_by_subsets(w), rel=1e-9)
    fast = ferrari_canny_coupled(points[None], normals[None], 0.5, np.zeros(3), 1 / 0.05, 0.004, facets=4)
    assert fast[0] == pytest.approx(exact, rel=1e-9)


@pytest.mark.parametrize("facets", [4, 8, 12])
def test_vectorised_epsilon_matches_the_hull(facets):
    rng = np.random.default_rng(20 + facets)
    contacts, normals, mu = random_contact_pairs(rng, 1200, spread=1.5)
    kappa = 2.0 / 3.0 * mu * rng.uniform(0.002, 0.01, len(mu))
    reference, scale = np.array([0.01, -0.005, 0.02]), 1.0 / 0.06
    model = FrictionModel(cone_facets=facets, soft_finger="coupled")
    fast = ferrari_canny_coupled(contacts, normals, mu, reference, scale, kappa, facets)
    hull = np.array([ferrari_canny_l1(wrench_set(c, n, m, reference, model, scale, torsion_arm=k))
                     for c, n, m, k in zip(contacts, normals, mu, kappa)])
    assert 0.1 < (hull > 0).mean() < 0.9
    assert np.array_equal(fast > 0, hull > 0)
    assert np.allclose(fast, hull, rtol=1e-8, atol=0)
    # The exactly antipodal grasp (many facets at the same distance) too.
    points, inward = _box_face_contacts(0.0)
    w = wrench_set(points, inward, 0.5, np.zeros(3), model, scale, torsion_arm=0.002)
    assert ferrari_canny_coupled(points[None], inward[None], 0.5, np.zeros(3), scale, 0.002, facets)[0] == \
        pytest.approx(ferrari_canny_l1(w), rel=1e-9)


def test_bounded_torsion_epsilon_grows_with_the_arm_and_stays_below_the_papers():
    # The paper's unit torsion wrench [0, n] is as big as a unit force at the torque scale:
    # it sets epsilon's size; bounded torsion scales with kappa.
    points, normals = _box_face_contacts(0.0)
    scale = 1.0 / 0.05
    paper = ferrari_canny_l1(wrench_set(points, normals, 0.5, np.zeros(3), PAPER, scale))
    bounded = [ferrari_canny_l1(wrench_set(points, normals, 0.5, np.zeros(3), COUPLED, scale, torsion_arm=k))
               for k in (0.001, 0.003, 0.01)]
    assert 0 < bounded[0] < bounded[1] < bounded[2] < paper


def test_settling_rows_early_gives_the_full_searchs_answers():
    from planning.quality import _in_open_half_space_3d
    rng = np.random.default_rng(12)
    h = rng.normal(size=(20000, 16, 3)) + np.array([0.0, 0.9, 0.9])
    full = _in_open_half_space_3d(h, settle=False)
    assert 0.1 < full.mean() < 0.9
    assert np.array_equal(_in_open_half_space_3d(h), full)

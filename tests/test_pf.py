"""P_F by Monte Carlo: behaviour under noise, intervals, the fast path against the exact one."""

from __future__ import annotations

import numpy as np
import pytest

from planning.grasp import GraspSet, default_approaches, sample_antipodal, AntipodalConfig
from planning.noise import NoiseModel, draws_for_grasps
from planning.pf import estimate_pf, evaluate_draws, wilson_interval


def _central_box_grasp():
    c = np.zeros((1, 3))
    a = np.array([[1.0, 0, 0]])
    return GraspSet(c, a, default_approaches(c, a, np.zeros(3)), 0.10)


def test_central_box_grasp_pf_is_near_one_at_small_noise_and_falls_as_noise_grows(box):
    grasp = _central_box_grasp()
    pf = [estimate_pf(box, grasp, NoiseModel().scaled(f), 0, 400)[0].pf[0] for f in (0.1, 1.0, 2.0, 3.0)]
    assert pf[0] == 1.0
    assert pf[1] > 0.9
    assert pf[0] >= pf[1] > pf[2] > pf[3]
    assert pf[3] < 0.6


def test_pf_depends_on_the_friction_mean(box):
    grasp = _central_box_grasp()
    low = estimate_pf(box, grasp, NoiseModel(friction_mean=0.05, friction_std=0.02), 0, 400)[0].pf[0]
    high = estimate_pf(box, grasp, NoiseModel(friction_mean=0.5), 0, 400)[0].pf[0]
    assert high > 0.9 and low < 0.4


def test_interval_contains_pf_and_shrinks_as_draws_grow(box):
    grasp = _central_box_grasp()
    widths = []
    for n in (25, 100, 400):
        est = estimate_pf(box, grasp, NoiseModel().scaled(2.0), 0, n)[0]
        assert est.ci_low[0] <= est.pf[0] <= est.ci_high[0]
        widths.append(est.ci_high[0] - est.ci_low[0])
    assert widths[0] > widths[1] > widths[2]


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(np.array([0, 5, 10]), 10)
    assert lo[0] == 0.0 and hi[0] == pytest.approx(0.2775, abs=1e-3)
    assert lo[1] == pytest.approx(0.2366, abs=1e-3) and hi[1] == pytest.approx(0.7634, abs=1e-3)
    assert hi[2] == pytest.approx(1.0) and lo[2] == pytest.approx(0.7225, abs=1e-3)


def test_missed_draws_are_counted_separately(box):
    c = np.array([[0.0, 0.03, 0.0]])            # 5 mm inside the box's 50 mm side: noise often misses
    a = np.array([[1.0, 0, 0]])
    grasp = GraspSet(c, a, default_approaches(c, a, np.zeros(3)), 0.10)
    est, out = estimate_pf(box, grasp, NoiseModel(), 0, 300)
    assert 0 < est.n_missed[0] < 300
    assert not out.closure[out.status == 1].any()


def test_fast_evaluation_matches_the_exact_reference(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=12), seed=2)
    draws = draws_for_grasps(NoiseModel(), 0, "bunny", np.arange(12), np.arange(15))
    fast = evaluate_draws(bunny, grasps, draws)
    exact = evaluate_draws(bunny, grasps, draws, reference=True)
    assert np.array_equal(fast.status, exact.status)
    assert (fast.closure == exact.closure).mean() >= 0.99
    assert 0.05 < exact.closure.mean() < 0.95


def test_same_seed_same_labels(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=20), seed=2)
    a = estimate_pf(bunny, grasps, NoiseModel(), 5, 50)[1]
    b = estimate_pf(bunny, grasps, NoiseModel(), 5, 50)[1]
    c = estimate_pf(bunny, grasps, NoiseModel(), 6, 50)[1]
    assert np.array_equal(a.closure, b.closure)
    assert not np.array_equal(a.closure, c.closure)
    # draws 25..49 alone reproduce the second half of the same labels
    tail = estimate_pf(bunny, grasps, NoiseModel(), 5, 25, first_draw=25)[1]
    assert np.array_equal(tail.closure, a.closure[:, 25:])


# -- every predictor on the same draws -----------------------------------------------------------

from planning.contacts import mesh_contacts  # noqa: E402
from planning.holding import load_cases, object_loads, resists_load_lp  # noqa: E402
from planning.noise import nominal_draws, perturbed_grasp_in_object  # noqa: E402
from planning.pads import cast_pads, pad_grid, pads_resist_load_lp, seat_pads  # noqa: E402
from planning.pf import PredictorConfig, evaluate_predictors, summarise_predictors  # noqa: E402
from planning.quality import GRAVITY, FrictionModel, ferrari_canny_l1, force_closure_lp, wrench_set  # noqa: E402


@pytest.mark.parametrize("key,value", [("contacts", "voxels"), ("soft_fingers", ("paper", "hard")),
                                       ("soft_fingers", ("paper", "paper")), ("cone_facets", 2),
                                       ("torsion_patch_radius", 0.0), ("grip_force", -1.0),
                                       ("lift_acceleration", -0.5), ("disturbance_acceleration", float("nan")),
                                       ("pad_grid", (1, 6)), ("pad_contact_depth", 0.0),
                                       ("max_seating_angle", 2.0), ("epsilon_draws", -1),
                                       ("epsilon_draws", 2.5), ("grip_force", "50"), ("load", "yes"),
                                       ("pad_grid", (3.0, 6))])
def test_predictor_config_names_the_bad_key(key, value):
    with pytest.raises(ValueError, match=f"predictors.{key}"):
        PredictorConfig(**{key: value})


def test_predictor_config_from_toml_lists():
    config = PredictorConfig(soft_fingers=["paper", "coupled"], pad_grid=[4, 8])
    assert config.soft_fingers == ("paper", "coupled") and config.pad_grid == (4, 8)
    assert hash(config) == hash(PredictorConfig(soft_fingers=("paper", "coupled"), pad_grid=(4, 8)))


def _box_grasp_across_x(box):
    c = np.zeros((1, 3))
    a = np.array([[1.0, 0.0, 0.0]])
    return GraspSet(c, a, np.array([[0.0, -1.0, 0.0]]), 0.10)


def test_the_central_box_grasp_under_nominal_draws(box):
    grasp = _box_grasp_across_x(box)
    draws = nominal_draws(NoiseModel(friction_mean=0.5), (1, 4))
    threshold = box.mass.mass * GRAVITY / (2 * 0.5)
    for factor, held in ((0.98, False), (1.02, True)):
        config = PredictorConfig(grip_force=factor * threshold)
        pred = evaluate_predictors(box, grasp, draws, config, nominal_friction=0.5)
        cols = summarise_predictors(pred).columns
        assert set(cols) == {"pf_paper", "pf_paper_literal", "pf_two_sided", "pf_coupled", "pf_load",
                             "pf_pads_closure", "pf_pads", "epsilon_robust", "epsilon_coupled"}
        for name in ("pf_paper", "pf_paper_literal", "pf_two_sided", "pf_coupled", "pf_pads_closure"):
            assert cols[name][0] == 1.0
        assert cols["pf_load"][0] == cols["pf_pads"][0] == float(held)
        assert cols["epsilon_robust"][0] == pytest.approx(cols["epsilon_coupled"][0]) and cols["epsilon_coupled"][0] > 0
    # The lift's acceleration raises the bar.
    config = PredictorConfig(grip_force=1.02 * threshold, lift_acceleration=1.0)
    assert not summarise_predictors(evaluate_predictors(box, grasp, draws, config)).columns["pf_load"][0]


def test_the_objects_orientation_in_the_world_turns_the_load(box):
    """Turned so that the closing axis is vertical, the box rests on the lower jaw: the weight presses it into
    that jaw's normal, and the load is carried at a friction where, upright, it slides out."""
    grasp = _box_grasp_across_x(box)
    draws = nominal_draws(NoiseModel(friction_mean=0.05), (1, 2))
    config = PredictorConfig(grip_force=box.mass.mass * GRAVITY)          # 10x too weak for friction alone
    upright = summarise_predictors(evaluate_predictors(box, grasp, draws, config)).columns
    x_up = np.array([[[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]])      # principal x -> world z
    turned = summarise_predictors(evaluate_predictors(box, grasp, draws, config, object_world=x_up)).columns
    assert upright["pf_load"][0] == upright["pf_pads"][0] == 0.0
    assert turned["pf_load"][0] == turned["pf_pads"][0] == 1.0
    assert turned["pf_paper"][0] == upright["pf_paper"][0]          # force closure has no gravity


def test_predictors_match_their_references_draw_by_draw(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=8), seed=2)
    draws = draws_for_grasps(NoiseModel(), 0, "bunny", np.arange(8), np.arange(12))
    config = PredictorConfig(grip_force=6.0, lift_acceleration=1.0, epsilon_draws=3)
    pred = evaluate_predictors(bunny, grasps, draws, config)
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    mu = draws.friction.reshape(-1)
    kappa = config.torsion_arm(mu)
    ref = mesh_contacts(bunny, rel[:, :3, 3], rel[:, :3, 0], grasps.width, reference=True)
    assert np.array_equal(pred.status.reshape(-1), ref.status)
    ok = ref.status == 0
    to_object = np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)
    force, torque = object_loads(bunny.mass.mass, bunny.mass.com, to_object, load_cases(1.0, 0.0))
    for i in np.flatnonzero(ok):
        for name, closure in pred.closure.items():
            expect = force_closure_lp(ref.points[i], ref.normals[i], mu[i], FrictionModel(8, name), kappa[i])
            assert closure.reshape(-1)[i] == expect, (name, i)
        expect = resists_load_lp(ref.points[i], ref.normals[i], mu[i], kappa[i], 6.0, force[i, 0], torque[i, 0])
        assert pred.load_held.reshape(-1)[i] == expect
    assert not pred.load_held.reshape(-1)[~ok].any()
    grid = pad_grid(config.jaws, config.pad_grid)
    seated = seat_pads(cast_pads(bunny, rel, grasps.width, grid), grid, config.pad_contact_depth,
                       np.tan(config.max_seating_angle))
    rot_t = np.swapaxes(rel[:, :3, :3], -1, -2)
    com = np.einsum("nij,nj->ni", seated.rotation, np.einsum("nij,nj->ni", rot_t, bunny.mass.com - rel[:, :3, 3]))
    pf, pt = object_loads(bunny.mass.mass, com, rot_t @ to_object, load_cases(1.0, 0.0))
    pads = [pads_resist_load_lp(seated, grid, i, mu[i], kappa[i], 6.0, pf[i, 0], pt[i, 0]) for i in range(len(mu))]
    assert np.array_equal(pred.pads_held.reshape(-1), pads)
    assert 0.05 < np.mean(pads) < 0.95
    assert np.isnan(pred.epsilon[:, 3:]).all() and np.isfinite(pred.epsilon[:, :3]).all()
    assert ((pred.epsilon[:, :3] > 0) == pred.closure["coupled"][:, :3]).all()
    coupled = FrictionModel(8, "coupled")
    for g in range(8):
        for j in range(3):                                   # the evaluated draws, against one hull each
            flat = g * 12 + j
            hull = 0.0 if not ok[flat] else ferrari_canny_l1(wrench_set(
                ref.points[flat], ref.normals[flat], mu[flat], bunny.mass.com, coupled,
                1.0 / bunny.characteristic_length, torsion_arm=kappa[flat]))
            assert pred.epsilon[g, j] == pytest.approx(hull, rel=1e-8, abs=1e-15)


def test_summary_with_the_gripper_clearance(bunny):
    grasps = sample_antipodal(bunny, AntipodalConfig(n_grasps=10), seed=3)
    draws = draws_for_grasps(NoiseModel(), 0, "bunny", np.arange(10), np.arange(30))
    pred = evaluate_predictors(bunny, grasps, draws, PredictorConfig(grip_force=8.0))
    clear = evaluate_draws(bunny, grasps, draws, jaws=PredictorConfig().jaws).gripper_clear
    assert 0 < clear.mean() < 1
    cols = summarise_predictors(pred, clear).columns
    for name, per_draw in pred.closure.items():
        assert np.array_equal(cols[f"pf_{name}"], per_draw.mean(axis=1))
        assert np.array_equal(cols[f"pf_{name}_clear"], (per_draw & clear).mean(axis=1))
    assert (cols["pf_pads_clear"] <= cols["pf_pads"]).all() and (cols["pf_load_clear"] <= cols["pf_load"]).all()
    assert np.isfinite(pred.epsilon).all()                       # every draw (epsilon_draws >= M)
    assert np.allclose(cols["epsilon_robust"], pred.epsilon.mean(axis=1))
    assert np.isnan(cols["epsilon_coupled"]).all()
    with pytest.raises(ValueError, match="gripper_clear"):
        summarise_predictors(pred, clear[:, :5])
    # The draw-table columns, named.
    assert set(pred.columns()) == {"closure_paper", "closure_paper_literal", "closure_two_sided",
                                   "closure_coupled", "load_held", "pad_contact", "pad_seated", "pad_tilt",
                                   "pads_held", "epsilon"}


def test_only_the_asked_predictors_are_evaluated(box):
    grasp = _box_grasp_across_x(box)
    draws = nominal_draws(NoiseModel(), (1, 2))
    pred = evaluate_predictors(box, grasp, draws, PredictorConfig(soft_fingers=("coupled",), load=False, pads=False,
                                                                  epsilon_draws=0, contacts="sdf"))
    assert set(summarise_predictors(pred).columns) == {"pf_coupled", "epsilon_robust", "epsilon_coupled"}
    assert pred.contact_method == "sdf" and np.isnan(pred.epsilon).all()


def test_a_grasp_that_closes_on_nothing_and_an_empty_grasp_set(box):
    far = GraspSet(np.array([[0.0, 0.0, 0.5]]), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, -1.0, 0.0]]), 0.10)
    draws = draws_for_grasps(NoiseModel(), 0, "box", [0], np.arange(5))
    pred = evaluate_predictors(box, far, draws, nominal_friction=0.5)
    assert (pred.status == 1).all() and (pred.pad_status == 1).all()
    cols = summarise_predictors(pred).columns
    assert all(v[0] == 0.0 for v in cols.values())
    empty = evaluate_predictors(box, far.take(np.arange(0)), draws_for_grasps(NoiseModel(), 0, "box", [], [0, 1]),
                                nominal_friction=0.5)
    assert all(v.shape == (0,) for v in summarise_predictors(empty).columns.values())

"""The planner on meshes the database has never seen: posterior means that track the
label-draw P_F, a single-shape database that cannot trap it, the budget list against
shorter runs, determinism, and bad configs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import spearmanr

from experiments.run.config import build
from experiments.studies.database import BuildConfig, build_database
from planning.bandits import BanditConfig, LazyClosureOracle, bandit_rng, run_bandit
from planning.corpus import generate
from planning.database import GraspDatabase
from planning.features import grasp_features
from planning.mesh import prepare_mesh
from planning.pf import estimate_pf
from planning.planner import (DEFAULT_GATE_MULTIPLE, PLAN_POLICIES, PriorFit, PriorFitConfig, PlanConfig, fit_prior,
                              candidate_grasps, nearest_spacing, plan_grasps)
from planning.priors import KernelWeights, PriorStrength, kernel_matrix, strength_prior
from planning.shape.model import shape_feature

SMALL_DB = {
    "database": {"n_draws": 40, "sampler": {"n_grasps": 60}, "prepare": {"sdf": {"resolution": 32}},
                 "views": {"n_azimuth": 3, "elevations": [0.0], "radius_factors": [1.0], "image_size": 16},
                 "train": {"epochs": 2, "threads": 1}, "net": {"channels": [4, 8], "hidden": 16}},
    "executor": {"kind": "serial"},
}
# A coarse grid keeps the weight search to a second.
GRID = {"center": [0.0, 50.0], "axis": [0.0, 4.0], "moment_arms": [0.0], "heightmaps": [0.0, 20.0],
        "shape": [0.0, 0.05]}
TRUTH_DRAWS = 400


def _db(tmp_path_factory, name, categories, per_category):
    folder = tmp_path_factory.mktemp(name)
    config = SMALL_DB | {"objects": {"categories": categories, "per_category": per_category, "n_random": 0}}
    build_database(build(BuildConfig, config), folder)
    return folder


@pytest.fixture(scope="module")
def mixed_db(tmp_path_factory):
    """Boxes, cans and bottles (three of each), 60 grasps labelled with 40 draws each."""
    return _db(tmp_path_factory, "mixed", ["box", "can", "bottle"], 3)


@pytest.fixture(scope="module")
def boxes_db(tmp_path_factory):
    """Only boxes: the database of one shape."""
    return _db(tmp_path_factory, "boxes", ["box"], 8)


def _unseen(db, category="mug", index=500):
    """A corpus object of a category the database does not hold, prepared as its objects are."""
    obj = prepare_mesh(generate(category, index), f"{category}_{index:04d}", db.config.prepare)
    return obj, candidate_grasps(obj, db)


def _truth(db, obj, grasps):
    """Label-draw P_F (K,) from the first TRUTH_DRAWS draws: those the planner's pulls read."""
    est, _ = estimate_pf(obj, grasps, db.noise, db.seed, TRUTH_DRAWS, db.config.friction)
    return est.pf


def _fitted(db, fit: dict | None = None, **overrides) -> PlanConfig:
    cal = fit_prior(db, build(PriorFitConfig, {"validation_objects": 6, "search_grasps": 16, "grid": GRID} | (fit or {})))
    return cal.apply(dataclasses.replace(PlanConfig(), **overrides))


# The correlated planner with a prior on every object: the capped rule, no novelty gate (the default gate
# would send a mug against boxes, cans and bottles to Thompson sampling).
UNGATED = {"strength": {"rule": "capped"}, "gate_multiple": float("inf")}


def test_posterior_means_track_label_pf_on_an_unseen_mesh(mixed_db):
    with GraspDatabase.open(mixed_db) as db:
        obj, grasps = _unseen(db)
        assert obj.name not in db.names and "mug" not in db.categories
        config = _fitted(db, UNGATED, n_iterations=400, budgets=(0, 400))
        result = plan_grasps(obj, grasps, db, config)
        pf = _truth(db, obj, grasps)
    assert {n.category for n in result.neighbours} <= {"box", "can", "bottle"}
    assert len(result.neighbours) == config.n_neighbours or len(result.neighbours) == 9
    # Grasps evaluated at least 5 times: their posterior means estimate P_F closely.
    seen = result.pulls >= 5
    assert seen.sum() >= 10
    r = np.corrcoef(result.mean[seen], pf[seen])[0, 1]
    # Measured over bandit seeds 0-2: 0.57-0.70; shuffled means give 0.03-0.26 (Spearman).
    assert r > 0.5, f"correlation of posterior means and label P_F on evaluated grasps: {r:.3f}"
    # Over every grasp (most learned only through the kernel) the ranking still agrees.
    rho = spearmanr(result.mean, pf).statistic
    assert rho > 0.5, f"Spearman correlation over all grasps: {rho:.3f}"
    # The returned grasp is among the good ones.
    assert pf[result.best] >= 0.8 * pf.max()
    # The result's per-grasp arrays agree with its trace.
    np.testing.assert_array_equal(result.pulls, np.bincount(result.trace.arms, minlength=len(grasps)))
    assert result.ranking[0] == int(np.lexsort((np.arange(len(grasps)), -result.mean, -result.lcb))[0])
    assert np.all(np.diff(result.lcb[result.ranking]) <= 0)


def test_single_shape_database_does_not_trap_the_planner(boxes_db):
    """Priors from boxes only, a mug to plan: the capped, calibrated prior, never gated (the default gate
    would plan the mug by Thompson sampling itself), must return grasps as good as Thompson sampling's (no database) at the same
    budgets, within 0.05 of normalised P_F averaged over 16 seeded trials (Thompson
    sampling's own standard error there is 0.002-0.02)."""
    budgets, trials, tolerance = (100, 300), 16, 0.05
    with GraspDatabase.open(boxes_db) as db:
        obj, grasps = _unseen(db, "mug", 501)
        pf = _truth(db, obj, grasps)
        base = _fitted(db, UNGATED, n_iterations=max(budgets), budgets=budgets)
        features = grasp_features(obj, grasps)
        psi = shape_feature(obj, db.shape_model)
        assert {n.category for n in plan_grasps(obj, grasps, db, dataclasses.replace(base, n_iterations=0, budgets=(0,)),
                                                features=features, psi=psi).neighbours} == {"box"}

        def npf(policy):
            out = [pf[list(plan_grasps(obj, grasps, db, dataclasses.replace(base, policy=policy, trial=trial),
                                       features=features, psi=psi).returned)] / pf.max() for trial in range(trials)]
            return np.mean(out, axis=0)

        thompson = npf("thompson")
        planner = npf("dexnet")
    assert (planner >= thompson - tolerance).all(), (planner, thompson)


def test_budgets_return_the_grasp_each_policy_held(mixed_db):
    with GraspDatabase.open(mixed_db) as db:
        obj, grasps = _unseen(db, "torus", 502)
        base = _fitted(db, n_iterations=120, budgets=(0, 1, 7, 50, 120))
        features = grasp_features(obj, grasps)
        psi = shape_feature(obj, db.shape_model)
        for policy in PLAN_POLICIES:
            cfg = dataclasses.replace(base, policy=policy, seed=3)
            result = plan_grasps(obj, grasps, db, cfg, features=features, psi=psi)
            assert result.returned == tuple(int(result.trace.best_lcb[b]) for b in cfg.budgets)
            assert result.returned_mean == tuple(int(result.trace.best_mean[b]) for b in cfg.budgets)
            # A run stopped at a budget returns what the long run held there: the same stream,
            # the same draws, so the short trace is a prefix of the long one.
            for b, want in zip(cfg.budgets, result.returned):
                short = plan_grasps(obj, grasps, db, dataclasses.replace(cfg, n_iterations=b, budgets=(b,)),
                                    features=features, psi=psi)
                assert short.returned == (want,), (policy, b)
                np.testing.assert_array_equal(short.trace.arms, result.trace.arms[:b])
        # The budget list reads an independent run of the bandit on the lazy oracle.
        cfg = dataclasses.replace(base, policy="dexnet_no_prior", seed=3)
        result = plan_grasps(obj, grasps, db, cfg, features=features, psi=psi)
        kernel = kernel_matrix(features, features, cfg.weights)
        direct = run_bandit(LazyClosureOracle(obj, grasps, db.noise, db.seed, db.config.friction), len(grasps),
                            BanditConfig(policy="thompson", n_iterations=120), bandit_rng(3, obj.name, 0),
                            kernel=kernel)
        assert result.returned == tuple(int(direct.best_lcb[b]) for b in cfg.budgets)


def test_planning_is_deterministic_and_reports_its_stages(mixed_db):
    with GraspDatabase.open(mixed_db) as db:
        obj, grasps = _unseen(db, "drill", 503)
        cfg = PlanConfig(n_iterations=80, budgets=(1, 80), weights=KernelWeights(shape=0.05))
        a = plan_grasps(obj, grasps, db, cfg)
        b = plan_grasps(obj, grasps, db, cfg)
        other = plan_grasps(obj, grasps, db, dataclasses.replace(cfg, seed=1))
    np.testing.assert_array_equal(a.trace.arms, b.trace.arms)
    np.testing.assert_array_equal(a.posterior.alpha, b.posterior.alpha)
    assert a.returned == b.returned and a.neighbours == b.neighbours
    assert not np.array_equal(a.trace.arms, other.trace.arms)
    assert set(a.seconds) == {"features", "shape", "neighbours", "priors", "kernel", "closure", "bandit"}
    assert all(v >= 0 for v in a.seconds.values())
    assert a.psi.shape == (100,) and a.neighbours[0].distance <= a.neighbours[-1].distance
    # The pulls read the database's draws: grasp k's n-th pull is its n-th label draw.
    _, outcomes = estimate_pf(obj, grasps, db.noise, db.seed, 80, db.config.friction)
    for t in range(80):
        assert a.trace.outcomes[t] == outcomes.closure[a.trace.arms[t], a.trace.draw_index[t]]


def test_policies_without_the_database_skip_it(mixed_db):
    with GraspDatabase.open(mixed_db) as db:
        obj, grasps = _unseen(db, "mug", 504)
        r = plan_grasps(obj, grasps, db, PlanConfig(policy="thompson", n_iterations=30, budgets=(30,)))
    assert r.neighbours == () and r.psi.size == 0 and "shape" not in r.seconds
    np.testing.assert_array_equal(r.prior.alpha, np.ones(len(grasps)))
    assert r.prior_pseudo_observations == 0


def test_calibration_picks_a_scale_from_its_candidates(mixed_db):
    with GraspDatabase.open(mixed_db) as db:
        cal = fit_prior(db, build(PriorFitConfig, {"validation_objects": 4, "search_grasps": 8, "grid": GRID}))
    assert isinstance(cal, PriorFit)
    assert cal.fitted_scale in [t["scale"] for t in cal.report["scale_fit"]["tried"]]
    assert cal.fitted_cap in [t["cap"] for t in cal.report["cap_fit"]["tried"]]
    # The default rule is the scaled one at the empirical-Bayes scale, gated at DEFAULT_GATE_MULTIPLE times the
    # database's nearest-neighbour spacing, with Thompson sampling beyond the gate.
    with GraspDatabase.open(mixed_db) as db:
        spacing = nearest_spacing(db)
    assert cal.strength == PriorStrength("scaled", scale=cal.fitted_scale, gate=cal.gate, beyond_gate="thompson")
    assert cal.gate == pytest.approx(DEFAULT_GATE_MULTIPLE * spacing) and np.isfinite(cal.gate)
    best = max(cal.report["cap_fit"]["tried"], key=lambda t: t["log_likelihood"])
    assert (best["cap"], best["novelty_scale"]) == (cal.fitted_cap, cal.fitted_novelty_scale)
    # Every validation object was also fitted with its own category held out of its neighbours.
    assert len(cal.report["validation"]) == 4 and cal.report["held_out_categories"] == 4
    with GraspDatabase.open(mixed_db) as db:
        capped = fit_prior(db, build(PriorFitConfig, {"validation_objects": 4, "search_grasps": 8, "grid": GRID,
                                                         "strength": {"rule": "capped"}, "gate_multiple": float("inf")}))
    # The capped rule takes the fitted cap and novelty scale (scale 1); no gate asked, none set.
    assert capped.strength == PriorStrength("capped", scale=1.0, cap=cal.fitted_cap,
                                            novelty_scale=cal.fitted_novelty_scale)
    assert capped.weights == cal.weights


@pytest.mark.parametrize("overrides, message", [
    ({"policy": "greedy"}, "policy must be one of"),
    ({"n_iterations": 50}, "budgets [100, 1000] lie outside"),
    ({"n_neighbours": 0}, "n_neighbours must be at least 1"),
    ({"confidence": 1.5}, "confidence must be in"),
])
def test_bad_plan_configs_are_rejected(overrides, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        PlanConfig(**overrides)


def test_an_objective_plans_on_its_own_verdicts_with_priors_from_its_labels(mixed_db):
    from planning.noise import draws_for_grasps
    from planning.objectives import evaluate_objective, objective
    from planning.planner import nearest_neighbours, neighbour_sums, prior_object
    goal = objective("pads_clear")
    with GraspDatabase.open(mixed_db) as db:
        obj, grasps = _unseen(db, "mug", 505)
        config = _fitted(db, n_iterations=150, budgets=(0, 150), objective=goal.name)
        r = plan_grasps(obj, grasps, db, config)
        assert r.objective == "pads_clear"
        # The pulls are the objective's verdicts on the database's draws, at its stated grip rule.
        jaws = db.config.sampler.jaws
        settings = db.config.predictors.config_for(obj, jaws, db.noise.friction_mean)
        draws = draws_for_grasps(db.noise, db.seed, obj.name, np.arange(len(grasps)), np.arange(150))
        truth = evaluate_objective(obj, grasps, draws, goal, settings, jaws)
        for t in range(150):
            assert r.trace.outcomes[t] == truth[r.trace.arms[t], r.trace.draw_index[t]]
        # The prior: kernel sums over the neighbours' stored pads-and-clear labels (25 draws a grasp).
        rec = db.grasp_record(r.neighbours[0].name)
        s, n = rec.counts(goal)
        assert (n == 25).all() and 0 < s.sum() < rec.counts(objective("fc_paper"))[0].sum()
        np.testing.assert_array_equal(s, rec.outcomes(goal).sum(axis=1))
        np.testing.assert_array_equal(prior_object(db, r.neighbours[0].name, goal.name).successes, s)
        found = nearest_neighbours(db, r.psi, config.n_neighbours)
        succ, fail = neighbour_sums(db, grasp_features(obj, grasps), r.psi, found, config.weights, goal=goal.name)
        paper = neighbour_sums(db, grasp_features(obj, grasps), r.psi, found, config.weights)
        np.testing.assert_allclose(r.prior.alpha, strength_prior(succ, fail, config.strength,
                                                                 nearest_distance=found[0].distance).alpha)
        assert not np.allclose(succ, paper[0])
        # On the same draws the objective's verdicts are not force closure's (a pad seats where the jaw
        # line does not close, and the reverse).
        closure = evaluate_objective(obj, grasps, draws, objective("fc_paper"), settings)
        assert (truth & ~closure).any() and (closure & ~truth).any()


def test_the_fitted_gate_is_a_multiple_of_the_databases_spacing(mixed_db):
    with GraspDatabase.open(mixed_db) as db:
        spacing = nearest_spacing(db)
        cal = fit_prior(db, build(PriorFitConfig, {"validation_objects": 4, "search_grasps": 8, "grid": GRID,
                                                   "gate_multiple": 2.0, "objective": "load"}))
        assert spacing == np.median([db.neighbours(n, 1)[0][1] for n in db.names]) > 0
        assert cal.gate == cal.strength.gate == pytest.approx(2.0 * spacing)
        assert cal.report["objective"] == "load" and cal.report["gate"]["median_nearest_distance"] == spacing
        # An unseen shape farther from its nearest prior object than the gate plans without a prior.
        obj, grasps = _unseen(db, "drill", 506)
        base = cal.apply(PlanConfig(n_iterations=10, budgets=(10,)))
        near = plan_grasps(obj, grasps, db, dataclasses.replace(base, strength=dataclasses.replace(
            cal.strength, gate=np.inf)))
        gate = near.neighbours[0].distance / 2
        far = plan_grasps(obj, grasps, db, dataclasses.replace(base, strength=dataclasses.replace(
            cal.strength, gate=gate)))
        correlated = plan_grasps(obj, grasps, db, dataclasses.replace(base, strength=dataclasses.replace(
            cal.strength, gate=gate, beyond_gate="correlated")))
        # Beyond the gate the default plans by independent Thompson sampling, pull for pull; "correlated"
        # keeps the grasp kernel (the correlated bandit without a prior).
        thompson = plan_grasps(obj, grasps, db, dataclasses.replace(base, policy="thompson"))
        no_prior = plan_grasps(obj, grasps, db, dataclasses.replace(base, policy="dexnet_no_prior"))
    assert near.prior_pseudo_observations > 0 and far.prior_pseudo_observations == 0
    assert cal.strength.beyond_gate == "thompson" and far.neighbours == near.neighbours
    np.testing.assert_array_equal(far.trace.arms, thompson.trace.arms)
    np.testing.assert_array_equal(far.posterior.alpha, thompson.posterior.alpha)
    np.testing.assert_array_equal(correlated.posterior.alpha, no_prior.posterior.alpha)
    assert not np.array_equal(correlated.posterior.alpha, far.posterior.alpha)

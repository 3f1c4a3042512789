"""Kernel limits, fast kernels and priors against the reference, priors that recover
known P_F, and the weight grid search on a problem with a known best weight."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planning.bandits import BanditConfig, Beliefs, TableOracle, bandit_rng, run_bandit
from planning.features import FEATURE_NAMES, grasp_features
from planning.grasp import sample_antipodal
from planning.noise import NoiseModel
from planning.pf import estimate_pf
from planning.priors import (DEFAULT_CAPS, DEFAULT_NOVELTY_SCALES, KernelWeights, PriorObject, PriorStrength, ValidationObject, WeightGrid,
                             ccbp_prior, ccbp_prior_reference, fit_prior_cap, fit_prior_scale, kernel_matrix,
                             kernel_matrix_reference, log_likelihood, prior_sums, select_weights,
                             select_weights_reference, strength_prior)

ZERO = KernelWeights(0.0, 0.0, 0.0, 0.0, 0.0)
INF = KernelWeights(*([np.inf] * 5))


def _random_features(rng, k):
    return {"center": rng.normal(scale=0.02, size=(k, 3)), "axis": rng.normal(size=(k, 6)),
            "moment_arms": rng.uniform(0.01, 0.05, (k, 2)), "heightmaps": rng.normal(scale=0.003, size=(k, 20))}


@pytest.fixture(scope="module")
def labelled_box(box):
    grasps = sample_antipodal(box, seed=4).take(np.arange(40))
    feats = grasp_features(box, grasps)
    est, out = estimate_pf(box, grasps, NoiseModel(), seed=0, n_draws=100)
    return grasps, feats, est, out


def test_kernel_known_values(rng):
    fa, fb = _random_features(rng, 3), _random_features(rng, 4)
    w = KernelWeights(10.0, 0.0, 0.0, 0.0, 0.0)
    d2 = ((fa["center"][:, None] - fb["center"][None]) ** 2).sum(-1)
    np.testing.assert_allclose(kernel_matrix(fa, fb, w), np.exp(-0.5 * 100.0 * d2), rtol=1e-12)
    psi_a, psi_b = np.zeros(100), np.full(100, 0.1)
    w = KernelWeights(0.0, 0.0, 0.0, 0.0, 2.0)
    # ||psi_a - psi_b||^2 = 1, so the shape factor alone is exp(-0.5 * 4) everywhere.
    np.testing.assert_allclose(kernel_matrix(fa, fb, w, psi_a, psi_b), np.exp(-2.0))


def test_kernel_limits(rng):
    fa = _random_features(rng, 5)
    fb = {m: v.copy() for m, v in fa.items()}
    fb["center"][2] += 1e-4
    np.testing.assert_array_equal(kernel_matrix(fa, fa, ZERO), np.ones((5, 5)))
    k_inf = kernel_matrix(fa, fa, INF)
    np.testing.assert_array_equal(k_inf, np.eye(5))
    # Infinite weights: any difference at all decorrelates, even 0.1 mm.
    assert kernel_matrix(fa, fb, INF)[2, 2] == 0.0
    assert kernel_matrix(fa, fb, INF)[1, 1] == 1.0


def test_kernel_matches_reference(rng):
    fa, fb = _random_features(rng, 6), _random_features(rng, 7)
    w = KernelWeights(30.0, 0.5, 20.0, 15.0, 0.7)
    psi_a, psi_b = rng.normal(size=100) * 0.1, rng.normal(size=100) * 0.1
    np.testing.assert_allclose(kernel_matrix(fa, fb, w, psi_a, psi_b),
                               kernel_matrix_reference(fa, fb, w, psi_a, psi_b), rtol=1e-10, atol=1e-300)
    np.testing.assert_array_equal(kernel_matrix(fa, fb, INF), kernel_matrix_reference(fa, fb, INF))


def test_ccbp_prior_matches_reference(rng):
    fa = _random_features(rng, 8)
    priors = [PriorObject(f"p{i}", _random_features(rng, 9), rng.normal(size=100) * 0.05,
                          rng.integers(0, 50, 9).astype(float), np.full(9, 50.0)) for i in range(3)]
    w = KernelWeights(20.0, 0.5, 20.0, 10.0, 1.0)
    fast = ccbp_prior(fa, np.zeros(100), priors, w)
    slow = ccbp_prior_reference(fa, np.zeros(100), priors, w)
    np.testing.assert_allclose(fast.alpha, slow.alpha, rtol=1e-12)
    np.testing.assert_allclose(fast.beta, slow.beta, rtol=1e-12)
    none = ccbp_prior(fa, np.zeros(100), [], w)
    np.testing.assert_array_equal(none.alpha, np.ones(8))


def test_prior_from_copies_recovers_pf(labelled_box):
    grasps, feats, est, out = labelled_box
    psi = np.linspace(0, 1, 100)
    s = out.closure.sum(axis=1).astype(float)
    copy = PriorObject("copy", {m: v.copy() for m, v in feats.items()}, psi.copy(), s, np.full(len(s), 100.0))
    # Infinite weights: each grasp sees only its own copy, so the prior is Beta(1 + S, 1 + N - S).
    prior = ccbp_prior(feats, psi, [copy], INF)
    np.testing.assert_array_equal(prior.alpha, 1.0 + s)
    np.testing.assert_array_equal(prior.beta, 1.0 + 100.0 - s)
    assert np.abs(prior.mean - est.pf).max() <= 1.0 / 102 + 1e-12
    # Sharp finite weights over real features still recover P_F closely.
    sharp = KernelWeights(2000.0, 200.0, 2000.0, 2000.0, 1.0)
    prior = ccbp_prior(feats, psi, [copy], sharp)
    assert np.abs(prior.mean - est.pf).mean() < 0.03
    # And a prior built from copies makes the best grasp the returned one before any evaluation.
    trace = run_bandit(TableOracle(out.closure), len(grasps), BanditConfig(n_iterations=0),
                       bandit_rng(0, "box", 0), prior=ccbp_prior(feats, psi, [copy], INF))
    assert est.pf[trace.best_lcb[0]] >= est.pf.max() - 0.05


def test_shape_weight_discounts_dissimilar_objects(labelled_box):
    _, feats, _, out = labelled_box
    s = out.closure.sum(axis=1).astype(float)
    near = PriorObject("near", feats, np.zeros(100), s, np.full(len(s), 100.0))
    far = PriorObject("far", feats, np.full(100, 0.3), np.zeros(len(s)), np.full(len(s), 100.0))
    w = KernelWeights(np.inf, np.inf, np.inf, np.inf, 1.0)
    # ||psi_far - psi_new||^2 = 9 with weight 1: factor exp(-4.5) = 0.011 against 1 for near.
    prior = ccbp_prior(feats, np.zeros(100), [near, far], w)
    np.testing.assert_allclose(prior.alpha, 1 + s, rtol=1e-12)
    np.testing.assert_allclose(prior.beta, 1 + (100 - s) + np.exp(-4.5) * 100, rtol=1e-12)


def test_log_likelihood_prefers_the_right_mean():
    pf = np.array([0.9, 0.1])
    good = Beliefs(np.array([9.0, 1.0]), np.array([1.0, 9.0]))
    bad = Beliefs(np.array([1.0, 9.0]), np.array([9.0, 1.0]))
    assert log_likelihood(pf, good) == pytest.approx(0.9 * np.log(0.9) + 0.1 * np.log(0.1))
    assert log_likelihood(pf, good) > log_likelihood(pf, bad)


def test_grid_search_recovers_the_generating_length_scale():
    # P_F is a smooth function of the grasp centre with a 2 cm length scale; the other
    # features are noise. The best centre weight is near 1 / 2 cm, the others zero-ish.
    rng = np.random.default_rng(9)

    def make(name, k=60):
        f = _random_features(rng, k)
        f["center"] = rng.uniform(-0.05, 0.05, (k, 3))
        pf = 0.5 + 0.45 * np.sin(f["center"][:, 0] / 0.02)
        return f, pf

    train = []
    for i in range(6):
        f, pf = make(f"t{i}")
        s = rng.binomial(100, pf).astype(float)
        train.append(PriorObject(f"t{i}", f, np.zeros(100), s, np.full(len(s), 100.0)))
    val = []
    for i in range(3):
        f, pf = make(f"v{i}")
        val.append(ValidationObject(f"v{i}", f, np.zeros(100), pf, train))
    grid = WeightGrid(center=(0.0, 5.0, 50.0, 500.0), axis=(0.0, 5.0), moment_arms=(0.0, 200.0),
                      heightmaps=(0.0, 300.0), shape=(0.0,))
    search = select_weights(val, grid, max_grasps=None)
    assert len(search.tried) == 4 * 2 * 2 * 2
    assert search.best.center == 50.0
    assert search.best.axis == 0.0 and search.best.heightmaps == 0.0
    assert search.score == max(score for _, score in search.tried)
    # The score is the log-likelihood of the prior the search would build.
    v = val[0]
    direct = log_likelihood(v.pf, ccbp_prior(v.features, v.shape, train, search.best))
    w0 = dataclasses.replace(search.best, center=0.0)
    assert direct > log_likelihood(v.pf, ccbp_prior(v.features, v.shape, train, w0))


def test_bad_weights_and_priors_are_rejected(rng):
    with pytest.raises(ValueError, match="non-negative"):
        KernelWeights(center=-1.0)
    f = _random_features(rng, 3)
    with pytest.raises(ValueError, match="disagree"):
        PriorObject("x", f, np.zeros(100), np.ones(4), np.ones(4))
    with pytest.raises(ValueError, match="both objects"):
        kernel_matrix(f, f, KernelWeights(), np.zeros(100), None)
    with pytest.raises(ValueError, match="at least one"):
        select_weights([])


def test_feature_names_are_the_kernel_maps():
    assert set(FEATURE_NAMES) | {"shape"} == set(KernelWeights().as_dict())


def _scale_problem(strength_right: bool):
    """Validation objects whose neighbours are their exact copies (right means) or copies
    with P_F mirrored (wrong means): a confident prior is right in the first case only."""
    rng = np.random.default_rng(21)
    items = []
    for i in range(4):
        f = _random_features(rng, 40)
        pf = rng.uniform(0.05, 0.95, 40)
        s = np.rint(pf * 100)
        prior_s = s if strength_right else 100 - s
        neighbour = PriorObject(f"n{i}", f, np.zeros(100), prior_s, np.full(40, 100.0))
        items.append(ValidationObject(f"v{i}", f, np.zeros(100), s / 100, [neighbour], np.full(40, 100.0)))
    return items


def test_fitted_scale_trusts_a_right_prior_and_distrusts_a_wrong_one():
    w = KernelWeights(*([np.inf] * 4), 0.0)
    right = fit_prior_scale(_scale_problem(True), w, max_grasps=None)
    wrong = fit_prior_scale(_scale_problem(False), w, max_grasps=None)
    assert right.best == 1.0
    assert wrong.best == min(c for c, _ in wrong.tried)
    assert right.score > wrong.score
    assert len(right.tried) == 17


def test_prior_scale_multiplies_the_sums(labelled_box):
    _, feats, _, out = labelled_box
    s = out.closure.sum(axis=1).astype(float)
    copy = PriorObject("copy", feats, np.zeros(100), s, np.full(len(s), 100.0))
    succ, fail = prior_sums(feats, np.zeros(100), [copy], INF)
    np.testing.assert_array_equal(succ, s)
    half = ccbp_prior(feats, np.zeros(100), [copy], INF, scale=0.5)
    np.testing.assert_allclose(half.alpha, 1 + 0.5 * s)
    np.testing.assert_allclose(half.beta, 1 + 0.5 * (100 - s))
    with pytest.raises(ValueError, match="scale"):
        ccbp_prior(feats, np.zeros(100), [copy], INF, scale=-1.0)


def test_weights_limits_drive_the_correlated_bandit(labelled_box):
    grasps, feats, _, out = labelled_box
    k = len(grasps)
    cfg = BanditConfig(policy="thompson", n_iterations=80)
    # Zero weights: one observation counts for every grasp, so all beliefs stay equal.
    ones = run_bandit(TableOracle(out.closure), k, cfg, bandit_rng(1, "box", 0), kernel=kernel_matrix(feats, feats, ZERO))
    assert np.all(ones.final.alpha == ones.final.alpha[0]) and np.all(ones.final.beta == ones.final.beta[0])
    # Infinite weights: the kernel is the identity and the run is independent Thompson sampling.
    sharp = run_bandit(TableOracle(out.closure), k, cfg, bandit_rng(1, "box", 0), kernel=kernel_matrix(feats, feats, INF))
    plain = run_bandit(TableOracle(out.closure), k, cfg, bandit_rng(1, "box", 0))
    np.testing.assert_array_equal(sharp.arms, plain.arms)
    np.testing.assert_array_equal(sharp.best_lcb, plain.best_lcb)


def test_strength_rules_against_a_per_grasp_reference(rng):
    s = rng.uniform(0, 300, 50)
    f = rng.uniform(0, 300, 50)
    s[:5], f[:5] = 0.0, 0.0          # grasps with no similar labelled grasp at all
    for strength in (PriorStrength("paper"), PriorStrength("scaled", scale=0.3), PriorStrength("capped", cap=25.0),
                     PriorStrength("capped", scale=0.05, cap=25.0)):
        fast = strength_prior(s, f, strength)
        for k in range(50):
            c = 1.0 if strength.rule == "paper" else strength.scale
            a, b = c * s[k], c * f[k]
            if strength.rule == "capped" and a + b > strength.cap:
                a, b = strength.cap * s[k] / (s[k] + f[k]), strength.cap * f[k] / (s[k] + f[k])
            assert fast.alpha[k] == pytest.approx(1.0 + a, rel=1e-12)
            assert fast.beta[k] == pytest.approx(1.0 + b, rel=1e-12)
    capped = strength_prior(s, f, PriorStrength("capped", cap=25.0))
    paper = strength_prior(s, f, PriorStrength("paper"))
    # The cap keeps the paper's means and holds at most 25 pseudo-observations.
    np.testing.assert_allclose(capped.mean[5:], (s[5:] + 1) / (s[5:] + f[5:] + 2), atol=0.03)
    assert (capped.alpha + capped.beta - 2 <= 25.0 + 1e-9).all()
    np.testing.assert_array_equal(capped.alpha[:5], paper.alpha[:5])
    for bad, message in (({"rule": "strong"}, "rule"), ({"scale": -1.0}, "scale"), ({"cap": 0.0}, "cap")):
        with pytest.raises(ValueError, match=message):
            PriorStrength(**bad)


def _population_problem(n_true: float, masses: np.ndarray, seed: int = 3, distance: float = 0.0, count: int = 4):
    """Validation objects whose grasps' true P_F vary around their neighbour's (exact-feature
    copy's) rate with concentration n_true: theta ~ Beta(mu n_true, (1 - mu) n_true), the
    neighbour labelled with `masses` trials at rate mu, the object with 100 draws at theta;
    the neighbour's psi lies at squared distance `distance` from the object's."""
    rng = np.random.default_rng(seed)
    items = []
    for i in range(count):
        k = len(masses)
        f = _random_features(rng, k)
        mu = rng.uniform(0.2, 0.8, k)
        theta = rng.beta(mu * n_true, (1 - mu) * n_true)
        labels = rng.binomial(100, theta)
        psi = np.zeros(100)
        psi[0] = np.sqrt(distance)
        neighbour = PriorObject(f"n{i}", f, psi, np.rint(mu * masses), masses.astype(float))
        items.append(ValidationObject(f"v{i}", f, np.zeros(100), labels / 100, [neighbour], np.full(k, 100.0)))
    return items


def test_fitted_cap_recovers_the_between_object_concentration():
    w = KernelWeights(*([np.inf] * 4), 0.0)
    # Neighbour evidence of 50 to 5,000 trials a grasp, but the object's P_F differs from the
    # neighbour's with concentration 20: the evidence is worth ~20 pseudo-observations, however large.
    masses = np.geomspace(50, 5000, 200).round()
    items = _population_problem(20.0, masses)
    cap = fit_prior_cap(items, w, max_grasps=None)
    assert cap.cap in (15.0, 20.0, 30.0), cap.cap
    assert cap.novelty_scale == np.inf and len(cap.tried) == len(DEFAULT_CAPS)
    assert cap.score == max(v for _, _, v in cap.tried)
    # A cap fits such data better than any single scale can (masses vary 100-fold).
    scale = fit_prior_scale(items, w, max_grasps=None)
    assert cap.score > scale.score + 0.05
    # With right priors (the object is its neighbour: n_true huge) the largest cap wins.
    right = fit_prior_cap(_population_problem(1e6, np.full(200, 5000.0)), w, max_grasps=None)
    assert right.cap == max(DEFAULT_CAPS)


def test_fitted_novelty_scale_discounts_distant_neighbours():
    # Near neighbours (squared psi distance 0) are worth 30 pseudo-observations, distant ones
    # (100) only 3: cap exp(-100 / d0) = 3 / 30 gives d0 = 100 / ln 10 = 43, between the
    # candidates 30 and 100. (Concentrations well above the 100 draws per label are not
    # identifiable, so the test stays below them.)
    w = KernelWeights(*([np.inf] * 4), 0.0)
    masses = np.full(200, 3000.0)
    items = (_population_problem(30.0, masses, seed=4) +
             _population_problem(3.0, masses, seed=5, distance=100.0))
    fit = fit_prior_cap(items, w, novelty_scales=DEFAULT_NOVELTY_SCALES, max_grasps=None)
    assert fit.novelty_scale in (30.0, 100.0) and fit.cap in (20.0, 30.0, 50.0), (fit.cap, fit.novelty_scale)
    flat = fit_prior_cap(items, w, max_grasps=None)
    assert flat.novelty_scale == np.inf and fit.score > flat.score + 0.1
    assert PriorStrength("capped", cap=fit.cap, novelty_scale=fit.novelty_scale).cap_at(100.0) < 0.4 * fit.cap
    # The distance enters strength_prior through nearest_distance.
    s, f = np.array([600.0]), np.array([2400.0])
    near = strength_prior(s, f, PriorStrength("capped", cap=100.0, novelty_scale=50.0))
    far = strength_prior(s, f, PriorStrength("capped", cap=100.0, novelty_scale=50.0), nearest_distance=50.0)
    assert near.alpha[0] + near.beta[0] - 2 == pytest.approx(100.0)
    assert far.alpha[0] + far.beta[0] - 2 == pytest.approx(100.0 / np.e)
    assert far.mean[0] == pytest.approx((1 + 0.2 * 100 / np.e) / (2 + 100 / np.e))


def test_fast_weight_search_equals_the_reference(rng):
    train = [PriorObject(f"t{i}", _random_features(rng, 30), rng.normal(size=100) * 0.2,
                         rng.integers(0, 51, 30).astype(float), np.full(30, 50.0)) for i in range(4)]
    val = [ValidationObject(f"v{i}", _random_features(rng, 25), rng.normal(size=100) * 0.2, rng.uniform(0, 1, 25),
                            train[i:i + 3]) for i in range(2)]
    grid = WeightGrid(center=(0.0, 20.0, np.inf), axis=(0.0, 2.0), moment_arms=(0.0, 50.0),
                      heightmaps=(0.0, 100.0), shape=(0.0, 1.0, np.inf))
    fast = select_weights(val, grid, max_grasps=20, seed=2)
    slow = select_weights_reference(val, grid, max_grasps=20, seed=2)
    assert [w for w, _ in fast.tried] == [w for w, _ in slow.tried] == grid.combinations()
    np.testing.assert_allclose([v for _, v in fast.tried], [v for _, v in slow.tried], rtol=1e-10, atol=1e-12)
    assert fast.best == slow.best


def test_a_novelty_gate_drops_the_prior_of_every_rule_beyond_it():
    s, f = np.array([600.0, 0.0]), np.array([2400.0, 30.0])
    for rule in ("paper", "scaled", "capped"):
        gated = PriorStrength(rule, scale=0.5, cap=50.0, gate=80.0)
        within = strength_prior(s, f, gated, nearest_distance=80.0)
        np.testing.assert_array_equal(within.alpha, strength_prior(s, f, PriorStrength(rule, scale=0.5,
                                                                                        cap=50.0)).alpha)
        beyond = strength_prior(s, f, gated, alpha0=2.0, beta0=3.0, nearest_distance=80.5)
        np.testing.assert_array_equal(beyond.alpha, [2.0, 2.0])
        np.testing.assert_array_equal(beyond.beta, [3.0, 3.0])
    with pytest.raises(ValueError, match="gate"):
        PriorStrength(gate=0.0)

"""Report statistics against known answers and independent implementations."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.report.metrics import Estimate, cohen_kappa, roc_auc, spearman, top_k_success


def _auc_by_pairs(scores, labels):
    pos, neg = scores[labels], scores[~labels]
    diff = pos[:, None] - neg[None, :]
    return ((diff > 0) + 0.5 * (diff == 0)).mean()


def _grasp_bootstrap(statistic, x: np.ndarray, y: np.ndarray, reps: int = 400, seed: int = 0) -> Estimate:
    """The naive interval: resample grasps as if independent (what ObjectBootstrap must not do)."""
    rng = np.random.default_rng(seed)
    samples = [statistic(x[pick], y[pick]) for pick in rng.integers(0, len(x), (reps, len(x)))]
    lo, hi = np.percentile(samples, [2.5, 97.5])
    return Estimate(statistic(x, y), float(lo), float(hi))


def test_auc_matches_the_pairwise_definition(rng):
    scores = rng.integers(0, 10, 300) / 10.0          # many ties
    labels = rng.random(300) < 0.3 + 0.5 * scores
    assert roc_auc(scores, labels) == pytest.approx(_auc_by_pairs(scores, labels))
    assert roc_auc(np.array([0.1, 0.9]), np.array([False, True])) == 1.0
    assert np.isnan(roc_auc(scores, np.ones(300, bool)))


def test_kappa_known_values():
    a = np.array([1, 1, 0, 0, 1, 0, 1, 0, 1, 1], bool)
    assert cohen_kappa(a, a) == 1.0
    assert cohen_kappa(a, ~a) == pytest.approx(-0.48 / 0.52)        # never agree: below chance
    # textbook example: 20 yes/yes, 5 yes/no, 10 no/yes, 15 no/no -> kappa = 0.4
    x = np.array([1] * 25 + [0] * 25, bool)
    y = np.array([1] * 20 + [0] * 5 + [1] * 10 + [0] * 15, bool)
    assert cohen_kappa(x, y) == pytest.approx(0.4)


def test_rank_correlations_and_degenerate_inputs():
    x = np.arange(10.0)
    assert spearman(x, x ** 3) == pytest.approx(1.0) and spearman(x, -x) == pytest.approx(-1.0)
    assert np.isnan(spearman(x, np.ones(10)))


def test_top_k_success_per_group():
    groups = np.array(["a"] * 4 + ["b"] * 4)
    scores = np.array([0.9, 0.8, 0.1, 0.2, 0.7, 0.1, 0.6, 0.3])
    success = np.array([1.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.6, 0.0])
    mean, precision = top_k_success(groups, scores, success, k=2)
    assert mean == pytest.approx((0.5 + 0.8) / 2) and precision == pytest.approx(0.75)


# -- weighted statistics and the object bootstrap ----------------------------------------------------------

def _expanded(x, y, pos, neg, w):
    """The sample that multiplicities w stand for, spelled out grasp by grasp and draw by draw."""
    idx = np.repeat(np.arange(len(x)), w)
    scores = np.concatenate([[x[i]] * (pos[i] + neg[i]) for i in idx])
    labels = np.concatenate([[True] * pos[i] + [False] * neg[i] for i in idx])
    return idx, scores, labels


def test_weighted_statistics_equal_the_same_statistics_on_the_expanded_sample(rng):
    from experiments.report.metrics import weighted_auc, weighted_kappa, weighted_spearman
    g = 40
    x = rng.integers(0, 6, g) / 6.0                          # ties
    y = x + rng.normal(0, 0.3, g)
    pos = rng.integers(0, 8, g)
    neg = 8 - pos
    for w in (np.ones(g, int), rng.integers(0, 4, g)):
        idx, scores, labels = _expanded(x, y, pos, neg, w)
        assert weighted_spearman(x, y, w[None])[0] == pytest.approx(spearman(x[idx], y[idx]))
        assert weighted_auc(x, pos, neg, w[None])[0] == pytest.approx(roc_auc(scores, labels))
        predicted = np.concatenate([[x[i] > 0.4] * 8 for i in idx])
        tp = np.where(x > 0.4, pos, 0)
        fn = np.where(x > 0.4, 0, pos)
        fp = np.where(x > 0.4, neg, 0)
        tn = np.where(x > 0.4, 0, neg)
        assert weighted_kappa(tp, fp, fn, tn, w[None])[0] == pytest.approx(cohen_kappa(predicted, labels))


def test_object_bootstrap_resamples_objects_then_grasps_within_them():
    from experiments.report.metrics import ObjectBootstrap
    objects = np.repeat(["a", "b", "c", "d"], [3, 5, 2, 10])
    boot = ObjectBootstrap(objects, reps=300, seed=1)
    w = boot.weights
    assert w.shape == (300, 20) and (w >= 0).all()
    # Each drawn object brings as many grasps as it has: the sample size per object is a
    # multiple of that object's grasp count, and some replicates leave an object out.
    for name, n in (("a", 3), ("b", 5), ("d", 10)):
        per = w[:, objects == name].sum(axis=1)
        assert (per % n == 0).all() and (per == 0).any()
    assert (ObjectBootstrap(objects, reps=300, seed=1).weights == w).all()     # seeded


def test_object_clustered_intervals_widen_when_objects_are_few(rng):
    from experiments.report.metrics import ObjectBootstrap, weighted_spearman
    def sample(n_objects, per_object):
        # Each object shifts all its grasps' success: grasps inside an object are not independent.
        obj = np.repeat(np.arange(n_objects), per_object)
        x = rng.random(len(obj))
        y = 0.5 * x + rng.normal(0, 1.0, n_objects)[obj] + rng.normal(0, 0.1, len(obj))
        return obj, x, y
    few = sample(4, 50)
    many = sample(40, 5)
    e_few = ObjectBootstrap(few[0], reps=400, seed=2).estimate(weighted_spearman, few[1], few[2])
    e_many = ObjectBootstrap(many[0], reps=400, seed=2).estimate(weighted_spearman, many[1], many[2])
    assert (e_few.high - e_few.low) > 1.5 * (e_many.high - e_many.low)
    # Resampling grasps as if independent would call the 4-object interval far too narrow.
    naive = _grasp_bootstrap(spearman, few[1], few[2])
    assert (e_few.high - e_few.low) > 2 * (naive.high - naive.low)
    two = ObjectBootstrap(np.repeat([0, 1], 20), reps=50).estimate(weighted_spearman, few[1][:40], few[2][:40])
    assert np.isnan(two.low)                                  # two objects: no honest interval

"""Report statistics against known answers and independent implementations."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.metrics import (calibration, cluster_bootstrap, cohen_kappa, confusion, kendall, roc_auc,
                                 spearman, top_k_success)


def _auc_by_pairs(scores, labels):
    pos, neg = scores[labels], scores[~labels]
    diff = pos[:, None] - neg[None, :]
    return ((diff > 0) + 0.5 * (diff == 0)).mean()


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


def test_confusion_layout():
    m = confusion(np.array([1, 1, 0, 0], bool), np.array([1, 0, 1, 0], bool))
    assert m.tolist() == [[1, 1], [1, 1]]
    assert confusion(np.array([1, 1, 1], bool), np.array([1, 1, 0], bool)).tolist() == [[0, 1], [0, 2]]


def test_rank_correlations_and_degenerate_inputs():
    x = np.arange(10.0)
    assert spearman(x, x ** 3) == pytest.approx(1.0) and kendall(x, -x) == pytest.approx(-1.0)
    assert np.isnan(spearman(x, np.ones(10)))


def test_cluster_bootstrap_interval_covers_and_shrinks(rng):
    def stat(a, b):
        return spearman(a, b)
    small = rng.normal(size=(40, 2)) @ [[1, 0.6], [0, 0.8]]
    big = rng.normal(size=(1000, 2)) @ [[1, 0.6], [0, 0.8]]
    e_small = cluster_bootstrap(stat, np.arange(40), (small[:, 0], small[:, 1]), reps=400)
    e_big = cluster_bootstrap(stat, np.arange(1000), (big[:, 0], big[:, 1]), reps=400)
    assert e_small.low < e_small.value < e_small.high
    assert e_big.low < 0.6 < e_big.high
    assert (e_big.high - e_big.low) < (e_small.high - e_small.low)


def test_calibration_of_a_calibrated_predictor(rng):
    pf = rng.random(20000)
    success = (rng.random(20000) < pf).astype(float)
    table = calibration(pf, success, bins=5)
    assert table["count"].sum() == 20000
    assert np.allclose(table["mean_success"], table["mean_pf"], atol=0.02)


def test_top_k_success_per_group():
    groups = np.array(["a"] * 4 + ["b"] * 4)
    scores = np.array([0.9, 0.8, 0.1, 0.2, 0.7, 0.1, 0.6, 0.3])
    success = np.array([1.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.6, 0.0])
    mean, precision = top_k_success(groups, scores, success, k=2)
    assert mean == pytest.approx((0.5 + 0.8) / 2) and precision == pytest.approx(0.75)

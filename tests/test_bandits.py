"""Bandit policies on synthetic arms with known probabilities, the correlated limits,
the fast loop against the per-arm reference, and the lazy force-closure oracle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import betaincinv

from planning.bandits import (POLICIES, BanditConfig, Beliefs, LazyClosureOracle, TableOracle,
                              bandit_rng, beta_quantile_argmax, cumulative_regret, normalised_pf,
                              run_bandit, run_bandit_reference, simple_regret)
from planning.grasp import sample_antipodal
from planning.noise import NoiseModel
from planning.pf import estimate_pf


BEST = 7


def _synthetic(n_arms=50, n_draws=3000, seed=0):
    """Arms with known success probabilities, arm BEST clearly best (0.9 vs at most 0.7)."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.05, 0.7, n_arms)
    theta[BEST] = 0.9
    table = rng.random((n_arms, n_draws)) < theta[:, None]
    return theta, table


@pytest.mark.parametrize("policy", POLICIES)
def test_every_policy_finds_the_best_arm(policy):
    theta, table = _synthetic()
    cfg = BanditConfig(policy=policy, n_iterations=2500)
    found = 0
    for trial in range(5):
        trace = run_bandit(TableOracle(table), len(theta), cfg, bandit_rng(0, "synthetic", trial))
        found += trace.best_lcb[-1] == BEST and trace.best_mean[-1] == BEST
    assert found >= 4, f"{policy} found the best arm in {found} of 5 trials"


def test_thompson_regret_is_below_uniform():
    theta, table = _synthetic()
    regret = {}
    for policy in ("uniform", "thompson"):
        cfg = BanditConfig(policy=policy, n_iterations=1500)
        cum = [cumulative_regret(run_bandit(TableOracle(table), len(theta), cfg,
                                            bandit_rng(1, "synthetic", t)).arms, theta)[-1] for t in range(5)]
        regret[policy] = np.mean(cum)
    # Uniform allocation pays the mean gap on every pull; Thompson sampling stops paying it.
    assert regret["uniform"] == pytest.approx(1500 * (theta.max() - theta.mean()), rel=0.1)
    assert regret["thompson"] < 0.5 * regret["uniform"]


def test_thompson_simple_regret_converges_faster_than_uniform():
    theta, table = _synthetic()
    curves = {}
    for policy in ("uniform", "thompson"):
        cfg = BanditConfig(policy=policy, n_iterations=800)
        curves[policy] = np.mean([simple_regret(run_bandit(TableOracle(table), len(theta), cfg,
                                                           bandit_rng(2, "s", t)).best_lcb, theta)
                                  for t in range(8)], axis=0)
    assert curves["thompson"][200:].mean() < curves["uniform"][200:].mean()


def test_identity_kernel_reduces_to_independent_thompson():
    theta, table = _synthetic()
    cfg = BanditConfig(policy="thompson", n_iterations=600)
    a = run_bandit(TableOracle(table), len(theta), cfg, bandit_rng(3, "o", 0))
    b = run_bandit(TableOracle(table), len(theta), cfg, bandit_rng(3, "o", 0), kernel=np.eye(len(theta)))
    np.testing.assert_array_equal(a.arms, b.arms)
    np.testing.assert_array_equal(a.outcomes, b.outcomes)
    np.testing.assert_array_equal(a.best_lcb, b.best_lcb)
    np.testing.assert_array_equal(a.best_mean, b.best_mean)
    np.testing.assert_array_equal(a.final.alpha, b.final.alpha)


def test_all_ones_kernel_correlates_every_arm():
    theta, table = _synthetic(n_arms=20)
    cfg = BanditConfig(policy="thompson", n_iterations=300)
    trace = run_bandit(TableOracle(table), 20, cfg, bandit_rng(4, "o", 0), kernel=np.ones((20, 20)))
    # Every observation counts fully for every arm: all beliefs are the same.
    assert np.all(trace.final.alpha == trace.final.alpha[0])
    assert np.all(trace.final.beta == trace.final.beta[0])
    assert trace.final.alpha[0] + trace.final.beta[0] == pytest.approx(2 + 300)
    assert trace.final.alpha[0] - 1 == trace.outcomes.sum()
    # With identical beliefs the picks are spread over the arms, not stuck on the best.
    assert len(np.unique(trace.arms)) == 20


def test_correlated_kernel_spreads_evidence_between_twins():
    # Arms come in identical pairs (2i, 2i+1); a kernel linking each pair lets the bandit
    # learn a pair from the evaluations of either member.
    rng = np.random.default_rng(5)
    theta = np.repeat(rng.uniform(0.1, 0.6, 10), 2)
    theta[6:8] = 0.95
    table = rng.random((20, 3000)) < theta[:, None]
    kernel = np.kron(np.eye(10), np.ones((2, 2)))
    cfg = BanditConfig(policy="thompson", n_iterations=400)
    trace = run_bandit(TableOracle(table), 20, cfg, bandit_rng(5, "o", 0), kernel=kernel)
    np.testing.assert_array_equal(trace.final.alpha[0::2], trace.final.alpha[1::2])
    assert trace.best_lcb[-1] in (6, 7)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("correlated", [False, True])
def test_fast_loop_equals_reference(policy, correlated):
    rng = np.random.default_rng(6)
    n = 25
    theta = rng.uniform(0.1, 0.9, n)
    table = rng.random((n, 400)) < theta[:, None]
    kernel = None
    if correlated:
        x = rng.normal(size=(n, 2))
        kernel = np.exp(-0.5 * ((x[:, None] - x[None]) ** 2).sum(-1) * 4.0)
    prior = Beliefs(rng.uniform(1, 5, n), rng.uniform(1, 5, n))
    cfg = BanditConfig(policy=policy, n_iterations=150)
    fast = run_bandit(TableOracle(table), n, cfg, bandit_rng(7, "o", 1), prior=prior, kernel=kernel)
    slow = run_bandit_reference(TableOracle(table), n, cfg, bandit_rng(7, "o", 1), prior=prior, kernel=kernel)
    for name in ("arms", "outcomes", "draw_index", "best_lcb", "best_mean"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
    np.testing.assert_allclose(fast.final.alpha, slow.final.alpha, rtol=1e-12)
    np.testing.assert_allclose(fast.final.beta, slow.final.beta, rtol=1e-12)


def test_draw_index_counts_each_arms_evaluations():
    theta, table = _synthetic(n_arms=10)
    trace = run_bandit(TableOracle(table), 10, BanditConfig(n_iterations=200), bandit_rng(8, "o", 0))
    for k in range(10):
        picks = np.flatnonzero(trace.arms == k)
        np.testing.assert_array_equal(trace.draw_index[picks], np.arange(len(picks)))
        np.testing.assert_array_equal(trace.outcomes[picks], table[k, :len(picks)])


def test_returned_grasp_uses_the_75_percent_lower_bound():
    # Zero iterations: the returned grasp comes from the prior alone.
    prior = Beliefs(np.array([1.0, 40.0]), np.array([1.0, 12.0]))
    oracle = TableOracle(np.array([[True] * 4, [True] * 4]))
    trace = run_bandit(oracle, 2, BanditConfig(policy="uniform", n_iterations=0), bandit_rng(0, "o", 0), prior)
    # Beta(1, 1): mean 0.5, 25 % quantile 0.25; Beta(40, 12): mean 0.77, quantile 0.72.
    assert trace.best_lcb[0] == 1 and trace.best_mean[0] == 1
    prior = Beliefs(np.array([4.0, 40.0]), np.array([1.0, 12.0]))
    trace = run_bandit(oracle, 2, BanditConfig(policy="uniform", n_iterations=0), bandit_rng(0, "o", 0), prior)
    # Beta(4, 1): mean 0.8 > 0.77 but 25 % quantile 0.707 < 0.72: the two rules disagree.
    assert betaincinv(4.0, 1.0, 0.25) < betaincinv(40.0, 12.0, 0.25)
    assert trace.best_mean[0] == 0 and trace.best_lcb[0] == 1


def test_beta_quantile_argmax_is_exact(rng):
    for level in (0.25, 0.5, 0.9, 1 - 1 / 2000):
        for _ in range(40):
            n = int(rng.integers(1, 300))
            a = rng.uniform(0.5, 200, n)
            b = rng.uniform(0.5, 200, n)
            assert beta_quantile_argmax(a, b, level) == int(np.argmax(betaincinv(a, b, level)))
    # Many identical arms (the start of every run): the first one.
    assert beta_quantile_argmax(np.ones(250), np.ones(250), 0.25) == 0


def test_beta_quantile_bound_holds():
    a, b = np.meshgrid(np.geomspace(0.05, 1e5, 80), np.geomspace(0.05, 1e5, 80))
    a, b = a.ravel(), b.ravel()
    for level in (0.01, 0.25, 0.75, 0.999):
        total = a + b
        mean, sd = a / total, np.sqrt(a * b / (total ** 2 * (total + 1)))
        bound = mean + np.minimum(np.sqrt(level / (1 - level)) * sd,
                                  np.sqrt(-np.log1p(-level) / (2 * (total + 1))))
        assert (betaincinv(a, b, level) <= bound).all()


def test_table_oracle_refuses_to_run_past_its_draws():
    oracle = TableOracle(np.ones((3, 5), dtype=bool))
    with pytest.raises(IndexError, match="table holds 5 draws"):
        run_bandit(oracle, 3, BanditConfig(policy="thompson", n_iterations=50), bandit_rng(0, "o", 0))


def test_bad_inputs_are_rejected():
    oracle = TableOracle(np.ones((3, 5), dtype=bool))
    cfg = BanditConfig(n_iterations=2)
    with pytest.raises(ValueError, match="kernel must be"):
        run_bandit(oracle, 3, cfg, bandit_rng(0, "o", 0), kernel=np.eye(2))
    with pytest.raises(ValueError, match="positive"):
        run_bandit(oracle, 3, cfg, bandit_rng(0, "o", 0), prior=Beliefs(np.zeros(3), np.ones(3)))
    with pytest.raises(ValueError, match="policy"):
        BanditConfig(policy="greedy")
    with pytest.raises(ValueError, match="confidence"):
        BanditConfig(confidence=1.0)


def test_normalised_pf():
    pf = np.array([0.2, 0.8, 0.4])
    np.testing.assert_allclose(normalised_pf(np.array([0, 1, 2]), pf), [0.25, 1.0, 0.5])
    assert np.isnan(normalised_pf(np.array([0]), np.zeros(3))).all()


def test_lazy_oracle_uses_the_label_draws(box):
    grasps = sample_antipodal(box, seed=0).take(np.arange(12))
    noise = NoiseModel()
    _, outcomes = estimate_pf(box, grasps, noise, seed=3, n_draws=150)
    for prefetch in (False, True):
        lazy = LazyClosureOracle(box, grasps, noise, seed=3, chunk=40, prefetch=prefetch)
        for k in (0, 5, 11):
            got = [lazy.outcome(k, n) for n in range(150)]
            np.testing.assert_array_equal(got, outcomes.closure[k])
        # Chunks of 40, then geometric growth: 40 + 40 + 80 = 160 draws for 150 pulls.
        assert lazy.computed[0] == 160
        # Prefetching gave every arm its first chunk in the first call.
        assert lazy.computed[1] == (40 if prefetch else 0)
        assert lazy.evaluated == 3 * 160 + (9 * 40 if prefetch else 0)
    # Seeded with the first 100 draws, it evaluates only what lies beyond them.
    seeded = LazyClosureOracle(box, grasps, noise, seed=3, chunk=40, table=outcomes.closure[:, :100])
    assert [seeded.outcome(4, n) for n in range(150)] == list(outcomes.closure[4])
    assert seeded.evaluated == 100
    # A bandit on the lazy oracle sees the same outcomes as on the full table.
    cfg = BanditConfig(policy="thompson", n_iterations=300)
    a = run_bandit(LazyClosureOracle(box, grasps, noise, seed=3), 12, cfg, bandit_rng(3, "box", 0))
    b = run_bandit(TableOracle(estimate_pf(box, grasps, noise, 3, 301)[1].closure), 12, cfg,
                   bandit_rng(3, "box", 0))
    np.testing.assert_array_equal(a.arms, b.arms)
    np.testing.assert_array_equal(a.outcomes, b.outcomes)

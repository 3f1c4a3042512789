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

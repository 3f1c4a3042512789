"""Agreement statistics between analytic labels and simulated outcomes.

Rank correlations come from scipy.stats; ROC-AUC is the Mann-Whitney
statistic (ties count one half), Cohen's kappa the usual chance-corrected
agreement. Intervals are percentile bootstraps over objects, then grasps inside
them (ObjectBootstrap: neither the draws of a grasp nor the grasps of an object are
independent), seeded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class Estimate:
    """A statistic with a bootstrap interval (NaN when undefined, e.g. constant inputs)."""

    value: float
    low: float
    high: float

    def __str__(self) -> str:
        if np.isnan(self.value):
            return "n/a"
        return f"{self.value:.3f} [{self.low:.3f}, {self.high:.3f}]"


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(stats.spearmanr(x, y).statistic)


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (ties: 1/2)."""
    labels = np.asarray(labels, dtype=bool)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = stats.rankdata(scores)
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def cohen_kappa(a: np.ndarray, b: np.ndarray) -> float:
    """Chance-corrected agreement of two binary labelings (NaN if chance agreement is total)."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if not len(a):
        return float("nan")
    observed = (a == b).mean()
    chance = a.mean() * b.mean() + (1 - a.mean()) * (1 - b.mean())
    return float("nan") if chance >= 1.0 else float((observed - chance) / (1 - chance))


def top_k_success(groups: np.ndarray, scores: np.ndarray, success: np.ndarray, k: int,
                  threshold: float = 0.5) -> tuple[float, float]:
    """Within each group (object) take the k highest-scoring grasps; return their mean
    success rate and their precision (fraction with success rate >= threshold),
    averaged over groups that have at least k grasps."""
    means, precisions = [], []
    for g in np.unique(groups):
        sel = groups == g
        if sel.sum() < k:
            continue
        order = np.argsort(-scores[sel], kind="stable")[:k]
        top = success[sel][order]
        means.append(top.mean())
        precisions.append((top >= threshold).mean())
    if not means:
        return float("nan"), float("nan")
    return float(np.mean(means)), float(np.mean(precisions))


# -- per-grasp statistics under bootstrap weights ------------------------------------------------------
#
# A run's numbers come in clusters: draws of one grasp share its geometry, and grasps of one
# object share its shape. Resampling draws or grasps as if independent gives intervals that
# are too narrow, so intervals resample objects, and grasps inside each resampled object
# (a two-stage bootstrap), keeping each grasp's draws together. Every statistic below takes
# per-grasp inputs and per-grasp multiplicities w (R, G), and is exact for w = 1 (the
# unweighted statistic over all grasps and their draws), so all R replicates are computed at
# once, vectorised: no per-replicate Python loop over grasps.

class ObjectBootstrap:
    """Multiplicities (R, G) of G grasps in R two-stage bootstrap replicates: objects drawn
    with replacement, then, for every drawn object, its grasps drawn with replacement.

    objects: (G,) the object of each grasp. reps: R. Seeded: the same inputs give the same
    replicates, so every statistic of one report is resampled alike."""

    def __init__(self, objects: np.ndarray, reps: int = 1000, seed: int = 0, level: float = 0.95):
        objects = np.asarray(objects)
        self.level = level
        names, inverse = np.unique(objects, return_inverse=True)
        self.n_objects = len(names)
        rng = np.random.default_rng(seed)
        weights = np.zeros((reps, len(objects)), dtype=np.int64)
        members = [np.flatnonzero(inverse == o) for o in range(len(names))]
        picks = rng.integers(0, len(names), size=(reps, len(names)))
        for o, idx in enumerate(members):
            copies = (picks == o).sum(axis=1)                             # (R,) times object o was drawn
            for r in np.flatnonzero(copies):
                weights[r, idx] = rng.multinomial(copies[r] * len(idx), np.full(len(idx), 1.0 / len(idx)))
        self.weights = weights

    def estimate(self, statistic, *arrays) -> Estimate:
        """statistic(*arrays, weights) evaluated at weights 1 and at every replicate (weights (R, G)
        -> (R,)); the percentile interval of the finite replicates. NaN interval with fewer than
        three objects (no interval can be honest)."""
        g = self.weights.shape[1]
        value = float(statistic(*arrays, np.ones((1, g)))[0])
        if self.n_objects < 3 or np.isnan(value):
            return Estimate(value, float("nan"), float("nan"))
        samples = np.asarray(statistic(*arrays, self.weights), dtype=float)
        samples = samples[np.isfinite(samples)]
        if not len(samples):
            return Estimate(value, float("nan"), float("nan"))
        lo, hi = np.percentile(samples, [50 * (1 - self.level), 50 * (1 + self.level)])
        return Estimate(value, float(lo), float(hi))


def _weighted_ranks(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Mid-ranks (R, G) of values x (G,) in samples where value g appears w[r, g] times."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    ws = w[:, order].astype(float)
    # Ties share one rank: sum the weights over each run of equal values.
    starts = np.r_[True, xs[1:] != xs[:-1]]
    group = np.cumsum(starts) - 1
    group_w = np.zeros((w.shape[0], group[-1] + 1))
    np.add.at(group_w.T, group, ws.T)
    below = np.cumsum(group_w, axis=1) - group_w
    mid = below + (group_w + 1.0) / 2.0
    ranks = np.empty_like(ws)
    ranks[:, order] = mid[:, group]
    return ranks


def weighted_spearman(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spearman's rho (R,) of per-grasp x, y (G,) in samples with multiplicities w (R, G); NaN
    where either variable is constant in the sample."""
    w = np.atleast_2d(w).astype(float)
    rx, ry = _weighted_ranks(np.asarray(x, float), w), _weighted_ranks(np.asarray(y, float), w)
    total = w.sum(axis=1, keepdims=True)
    mx, my = (w * rx).sum(1, keepdims=True) / total, (w * ry).sum(1, keepdims=True) / total
    cov = (w * (rx - mx) * (ry - my)).sum(1)
    vx, vy = (w * (rx - mx) ** 2).sum(1), (w * (ry - my) ** 2).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((vx > 1e-12) & (vy > 1e-12), cov / np.sqrt(vx * vy), np.nan)


def weighted_auc(score: np.ndarray, positives: np.ndarray, negatives: np.ndarray, w: np.ndarray) -> np.ndarray:
    """ROC-AUC (R,) of a per-grasp score (G,) for per-draw outcomes, each grasp contributing
    positives[g] and negatives[g] draws, in samples with multiplicities w (R, G); ties count one
    half (the Mann-Whitney statistic). NaN where a sample has no positive or no negative."""
    w = np.atleast_2d(w).astype(float)
    score = np.asarray(score, float)
    order = np.argsort(score, kind="stable")
    s = score[order]
    pos = w[:, order] * np.asarray(positives, float)[order]
    neg = w[:, order] * np.asarray(negatives, float)[order]
    starts = np.r_[True, s[1:] != s[:-1]]
    group = np.cumsum(starts) - 1
    gp = np.zeros((w.shape[0], group[-1] + 1))
    gn = np.zeros_like(gp)
    np.add.at(gp.T, group, pos.T)
    np.add.at(gn.T, group, neg.T)
    below = np.cumsum(gn, axis=1) - gn
    n_pos, n_neg = gp.sum(1), gn.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((n_pos > 0) & (n_neg > 0), (gp * (below + 0.5 * gn)).sum(1) / (n_pos * n_neg), np.nan)


def weighted_kappa(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray, tn: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Cohen's kappa (R,) of a per-draw binary prediction against per-draw outcomes, from each
    grasp's counts of true/false positives/negatives (G,), in samples with multiplicities w (R, G)."""
    w = np.atleast_2d(w).astype(float)
    a, b, c, d = (w @ np.asarray(v, float) for v in (tp, fp, fn, tn))
    n = a + b + c + d
    with np.errstate(invalid="ignore", divide="ignore"):
        observed = (a + d) / n
        chance = ((a + b) * (a + c) + (c + d) * (b + d)) / n ** 2
        return np.where(chance < 1.0, (observed - chance) / (1.0 - chance), np.nan)

"""Agreement statistics between analytic labels and simulated outcomes.

Rank correlations come from scipy.stats; ROC-AUC is the Mann-Whitney
statistic (ties count one half), Cohen's kappa the usual chance-corrected
agreement. Intervals are percentile bootstraps over clusters (grasps, not
draws, since draws of one grasp are not independent), seeded.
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


def kendall(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(stats.kendalltau(x, y).statistic)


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


def confusion(predicted: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """2 x 2 counts [[TN, FP], [FN, TP]] with rows = actual, columns = predicted."""
    p = np.asarray(predicted, dtype=bool)
    a = np.asarray(actual, dtype=bool)
    return np.array([[(~a & ~p).sum(), (~a & p).sum()], [(a & ~p).sum(), (a & p).sum()]])


def cluster_bootstrap(statistic, clusters: np.ndarray, arrays: tuple[np.ndarray, ...],
                      reps: int = 1000, seed: int = 0, level: float = 0.95) -> Estimate:
    """statistic(*arrays) with a percentile interval from resampling whole clusters.

    clusters: (n,) labels (e.g. grasp keys); arrays: equal-length (n,) inputs.
    """
    value = statistic(*arrays)
    uniq, inverse = np.unique(clusters, return_inverse=True)
    if len(uniq) < 3 or np.isnan(value):
        return Estimate(value, float("nan"), float("nan"))
    members = [np.flatnonzero(inverse == c) for c in range(len(uniq))]
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(reps):
        pick = np.concatenate([members[c] for c in rng.integers(0, len(uniq), len(uniq))])
        s = statistic(*(a[pick] for a in arrays))
        if not np.isnan(s):
            samples.append(s)
    if not samples:
        return Estimate(value, float("nan"), float("nan"))
    lo, hi = np.percentile(samples, [50 * (1 - level), 50 * (1 + level)])
    return Estimate(float(value), float(lo), float(hi))


def calibration(pf: np.ndarray, success: np.ndarray, bins: int = 10) -> dict[str, np.ndarray]:
    """Reliability table: per P_F bin, the mean P_F, the mean success rate and the count."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(pf, edges[1:-1]), 0, bins - 1)
    count = np.bincount(idx, minlength=bins)
    with np.errstate(invalid="ignore"):
        mean_pf = np.bincount(idx, weights=pf, minlength=bins) / count
        mean_success = np.bincount(idx, weights=success, minlength=bins) / count
    return {"bin_low": edges[:-1], "bin_high": edges[1:], "mean_pf": mean_pf,
            "mean_success": mean_success, "count": count}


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

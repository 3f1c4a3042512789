"""Similarity kernel and CCBP priors from prior objects (Sections IV-A, IV-C).

The kernel between grasp-object pairs Y_p, Y_q is the unit-bandwidth squared exponential

    k(Y_p, Y_q) = exp(-1/2 sum_m w_m^2 ||phi_m(Y_p) - phi_m(Y_q)||^2)

over the grasp feature maps of ``planning.features`` ("center", "axis", "moment_arms",
"heightmaps") and the object's global shape feature psi(O) ("shape", a (100,) vector
per object supplied by the caller, e.g. the database's). A weight of 0 drops a feature
(all weights 0: every pair fully correlated, k = 1); a weight of +inf makes any
difference in that feature decorrelate completely (all +inf: k is 1 for identical
features and 0 otherwise).

Before the first iteration every candidate grasp k of the new object gets the prior
(Equations IV.1, IV.2)

    alpha_k = alpha0 + sum_{j, l} k(Y_k, Y_jl) S_jl,   beta_k = beta0 + sum_{j, l} k(Y_k, Y_jl) (N_jl - S_jl)

over the grasps l of the prior objects j (in practice the N_n nearest by psi), with
S successes out of N trials each. The weights are chosen by grid search maximising the
mean log-likelihood of the true P_F mu under the prior means (Section IV-C's
cross-entropy), (1/M) sum_i mu_i log m_i + (1 - mu_i) log(1 - m_i), m = alpha / (alpha + beta),
over a validation split (:func:`select_weights`).

That objective sees only the prior means, not how many pseudo-observations stand behind
them: with 10 neighbours of 250 grasps labelled with 100 draws each, a grasp's prior can
hold thousands, which no bandit run of 2,000 iterations can overturn. An optional
extension (not in the paper) scales the kernel sums by a factor c, alpha = alpha0 + c
sum k S, and :func:`fit_prior_scale` picks c by maximising the beta-binomial marginal
likelihood of the validation grasps' own labels (empirical Bayes); c = 1 is the paper.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from scipy.spatial.distance import cdist
from scipy.stats import betabinom

from planning.bandits import Beliefs
from planning.choices import check_choices
from planning.features import FEATURE_NAMES

KERNEL_FEATURES = (*FEATURE_NAMES, "shape")


@dataclass(frozen=True)
class KernelWeights:
    """w_m per feature map, in inverse units of the feature (center, moment_arms and
    heightmaps are metres, so 1/m; axis and shape are unitless). The defaults are
    starting points of roughly one length scale each (2 cm centres, about 8 degrees
    of axis, 2 cm moment arms, a few mm of heightmap difference, a squared psi distance
    of a few hundred, typical of the nearest neighbours in the database's MV-CNN space);
    choose them for a database with :func:`select_weights`."""

    center: float = 50.0
    axis: float = 5.0
    moment_arms: float = 50.0
    heightmaps: float = 20.0
    shape: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            w = getattr(self, f.name)
            if np.isnan(w) or w < 0:
                raise ValueError(f"kernel weight {f.name} must be non-negative, got {w}")

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class PriorObject:
    """One prior object: its grasps' features (dict of (L, d_m) arrays, the keys of
    FEATURE_NAMES), its global shape feature psi (D,), and per grasp the successes S (L,)
    and trials N (L,) of its brute-force labels."""

    name: str
    features: dict[str, np.ndarray]
    shape: np.ndarray
    successes: np.ndarray
    trials: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.successes)
        if len(self.trials) != n or any(len(self.features[m]) != n for m in FEATURE_NAMES):
            raise ValueError(f"prior object {self.name}: features, successes and trials disagree in length")


def _term(weight: float, d2: np.ndarray) -> np.ndarray:
    """w^2 d^2 with the limits w = 0 (always 0) and w = inf (0 where d = 0, else inf)."""
    if weight == 0:
        return np.zeros_like(d2)
    if np.isinf(weight):
        return np.where(d2 == 0, 0.0, np.inf)
    return weight * weight * d2


def squared_distances(features_a: dict[str, np.ndarray], features_b: dict[str, np.ndarray],
                      names=FEATURE_NAMES) -> dict[str, np.ndarray]:
    """||phi_m(a) - phi_m(b)||^2 (K_a, K_b) per feature map m (scipy's cdist: exact
    differences, so identical features give exactly 0)."""
    return {m: cdist(np.asarray(features_a[m], dtype=float), np.asarray(features_b[m], dtype=float),
                     "sqeuclidean") for m in names}


def kernel_from_distances(d2: dict[str, np.ndarray], weights: KernelWeights,
                          shape_d2: float | np.ndarray = 0.0) -> np.ndarray:
    """The kernel (K_a, K_b) from per-feature squared distances and the squared shape
    distance (a scalar, or broadcastable to (K_a, K_b))."""
    w = weights.as_dict()
    exponent = sum(_term(w[m], d2[m]) for m in d2)
    exponent = exponent + _term(w["shape"], np.asarray(shape_d2, dtype=float))
    return np.exp(-0.5 * exponent)


def kernel_matrix(features_a: dict[str, np.ndarray], features_b: dict[str, np.ndarray],
                  weights: KernelWeights, shape_a: np.ndarray | None = None,
                  shape_b: np.ndarray | None = None) -> np.ndarray:
    """Kernel (K_a, K_b) between the grasps of two sets of features (dicts of (K, d_m)
    arrays). shape_a, shape_b: the objects' psi (D,); None for both means the same object
    (no shape term). Vectorised over both grasp sets."""
    if (shape_a is None) != (shape_b is None):
        raise ValueError("give the shape feature of both objects or of neither")
    shape_d2 = 0.0 if shape_a is None else float(((np.asarray(shape_a) - np.asarray(shape_b)) ** 2).sum())
    return kernel_from_distances(squared_distances(features_a, features_b), weights, shape_d2)


def kernel_matrix_reference(features_a, features_b, weights: KernelWeights, shape_a=None, shape_b=None):
    """Slow reference for :func:`kernel_matrix`: one pair and one feature at a time."""
    w = weights.as_dict()
    ka, kb = len(features_a[FEATURE_NAMES[0]]), len(features_b[FEATURE_NAMES[0]])
    out = np.zeros((ka, kb))
    for p in range(ka):
        for q in range(kb):
            pairs = [(w[m], np.asarray(features_a[m][p], float) - np.asarray(features_b[m][q], float))
                     for m in FEATURE_NAMES]
            if shape_a is not None:
                pairs.append((w["shape"], np.asarray(shape_a, float) - np.asarray(shape_b, float)))
            total = 0.0
            for weight, diff in pairs:
                d2 = float(diff @ diff)
                if weight == 0 or d2 == 0:
                    continue
                total += np.inf if np.isinf(weight) else weight * weight * d2
            out[p, q] = np.exp(-0.5 * total)
    return out


def prior_sums(features: dict[str, np.ndarray], shape: np.ndarray, priors: list[PriorObject],
               weights: KernelWeights) -> tuple[np.ndarray, np.ndarray]:
    """The kernel-weighted successes and failures (K,), (K,) of Equations IV.1 / IV.2:
    sum_{j, l} k S_jl and sum_{j, l} k (N_jl - S_jl), for a new object's K grasps (features:
    dict of (K, d_m); shape: its psi (D,)) against the labelled grasps of prior objects."""
    k = len(features[FEATURE_NAMES[0]])
    succ, fail = np.zeros(k), np.zeros(k)
    for obj in priors:
        kern = kernel_matrix(features, obj.features, weights, shape, obj.shape)
        s = np.asarray(obj.successes, dtype=float)
        succ += kern @ s
        fail += kern @ (np.asarray(obj.trials, dtype=float) - s)
    return succ, fail


def ccbp_prior(features: dict[str, np.ndarray], shape: np.ndarray, priors: list[PriorObject],
               weights: KernelWeights, alpha0: float = 1.0, beta0: float = 1.0, scale: float = 1.0) -> Beliefs:
    """Equations IV.1 / IV.2: Beta priors (K,) of a new object's K grasps from the labelled
    grasps of prior objects (see :func:`prior_sums`), the sums multiplied by scale (1: the
    paper). With no prior objects this is Beta(alpha0, beta0) for every grasp."""
    if not scale >= 0:
        raise ValueError(f"prior scale must be non-negative, got {scale}")
    succ, fail = prior_sums(features, shape, priors, weights)
    return Beliefs(alpha0 + scale * succ, beta0 + scale * fail)


def ccbp_prior_reference(features, shape, priors: list[PriorObject], weights: KernelWeights,
                         alpha0: float = 1.0, beta0: float = 1.0) -> Beliefs:
    """Slow reference for :func:`ccbp_prior`: the double sums of IV.1 / IV.2 term by term."""
    k = len(features[FEATURE_NAMES[0]])
    alpha, beta = np.full(k, float(alpha0)), np.full(k, float(beta0))
    for obj in priors:
        kern = kernel_matrix_reference(features, obj.features, weights, shape, obj.shape)
        for i in range(k):
            for l in range(len(obj.successes)):
                alpha[i] += kern[i, l] * obj.successes[l]
                beta[i] += kern[i, l] * (obj.trials[l] - obj.successes[l])
    return Beliefs(alpha, beta)


def log_likelihood(pf: np.ndarray, prior: Beliefs) -> float:
    """Mean of mu log m + (1 - mu) log(1 - m) over grasps, mu = pf (K,) the true P_F and
    m the prior means (the negated cross-entropy of Section IV-C)."""
    mu = np.asarray(pf, dtype=float)
    total = prior.alpha + prior.beta
    return float(np.mean(mu * np.log(prior.alpha / total) + (1.0 - mu) * np.log(prior.beta / total)))


@dataclass(frozen=True)
class ValidationObject:
    """One validation object for :func:`select_weights`: its grasps' features (dict of
    (K, d_m)), psi (D,), true P_F (K,), the prior objects its prior is built from (its
    nearest neighbours in the training split), and the trials (K,) behind pf (needed by
    :func:`fit_prior_scale` only)."""

    name: str
    features: dict[str, np.ndarray]
    shape: np.ndarray
    pf: np.ndarray
    neighbours: list[PriorObject]
    trials: np.ndarray | None = None


@dataclass(frozen=True)
class WeightGrid:
    """Candidate values of each weight; the search tries every combination."""

    center: tuple[float, ...] = (0.0, 12.5, 25.0, 50.0, 100.0, 200.0)
    axis: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0, 8.0)
    moment_arms: tuple[float, ...] = (0.0, 25.0, 50.0, 100.0, 200.0)
    heightmaps: tuple[float, ...] = (0.0, 10.0, 20.0, 40.0, 80.0)
    shape: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1, 0.2)

    def combinations(self) -> list[KernelWeights]:
        names = [f.name for f in fields(self)]
        return [KernelWeights(**dict(zip(names, values)))
                for values in itertools.product(*(getattr(self, n) for n in names))]


@dataclass(frozen=True)
class WeightSearch:
    """Result of :func:`select_weights`: the best weights, their mean log-likelihood,
    and every combination tried with its score (in grid order)."""

    best: KernelWeights
    score: float
    tried: list[tuple[KernelWeights, float]]


def _validation_terms(item: ValidationObject, max_grasps: int | None, rng: np.random.Generator):
    """Squared distances per map (k, L) from the (subsampled) grasps to the neighbours' L
    grasps, squared shape distances (1, L), the neighbours' successes and failures (L,),
    and the indices (k,) of the grasps used."""
    k = len(item.pf)
    idx = np.arange(k) if max_grasps is None or k <= max_grasps else np.sort(rng.choice(k, max_grasps, replace=False))
    feats = {m: np.asarray(item.features[m])[idx] for m in FEATURE_NAMES}
    d2 = {m: np.concatenate([squared_distances(feats, n.features, (m,))[m] for n in item.neighbours], axis=1)
          for m in FEATURE_NAMES}
    shape_d2 = np.concatenate([np.full(len(n.successes), float(((item.shape - n.shape) ** 2).sum()))
                               for n in item.neighbours])
    s = np.concatenate([np.asarray(n.successes, dtype=float) for n in item.neighbours])
    f = np.concatenate([np.asarray(n.trials, dtype=float) for n in item.neighbours]) - s
    return d2, shape_d2[None, :], s, f, idx


def _search_terms(validation: list[ValidationObject], max_grasps: int | None, seed: int):
    if not validation:
        raise ValueError("weight selection needs at least one validation object")
    rng = np.random.default_rng(seed)
    terms = []
    for item in validation:
        if item.neighbours:
            d2, shape_d2, s, f, idx = _validation_terms(item, max_grasps, rng)
            terms.append((d2, shape_d2, s, f, np.asarray(item.pf, dtype=float)[idx]))
    if not terms:
        raise ValueError("no validation object has neighbours to build a prior from")
    return terms


def select_weights(validation: list[ValidationObject], grid: WeightGrid = WeightGrid(),
                   alpha0: float = 1.0, beta0: float = 1.0, max_grasps: int | None = 64,
                   seed: int = 0, progress=None) -> WeightSearch:
    """Grid search for the kernel weights maximising the mean log-likelihood of the true
    P_F of the validation objects' grasps under their CCBP prior means (Section IV-C).

    Each validation object's pairwise squared distances to its neighbours' grasps are
    computed once; max_grasps (None: all) subsamples its grasps, seeded, to bound memory
    (64 x 2,500 prior grasps x 4 maps of float64 is 5 MB an object). progress: an optional
    wrapper for the iterable of validation objects (e.g. tqdm).

    Fast path: the kernel factorises over the maps, exp(-1/2 sum_m w_m^2 d_m^2) =
    prod_m exp(-1/2 w_m^2 d_m^2), so each map's factor is computed once per candidate
    weight and the grid is walked as nested products (one multiply per combination
    instead of a sum and an exp); the shape factor is constant per neighbour and folds into
    the vectors S and N - S. :func:`select_weights_reference` evaluates every combination
    directly; the two agree to rounding.
    """
    terms = _search_terms(validation, max_grasps, seed)
    combos = grid.combinations()
    names = [f.name for f in fields(grid)]
    maps = names[:-1]
    total = np.zeros(len(combos))
    count = 0
    for d2, shape_d2, s, f, mu in (progress(terms) if progress else terms):
        factors = [[np.exp(-0.5 * _term(w, d2[m])) for w in getattr(grid, m)] for m in maps]
        shape_factor = [np.exp(-0.5 * _term(w, shape_d2[0])) for w in grid.shape]
        scores = []

        def walk(level: int, product: np.ndarray | None) -> None:
            if level == len(maps):
                for sf in shape_factor:
                    prior = Beliefs(alpha0 + product @ (sf * s), beta0 + product @ (sf * f))
                    scores.append(log_likelihood(mu, prior))
                return
            for factor in factors[level]:
                walk(level + 1, factor if product is None else product * factor)

        walk(0, None)
        total += np.asarray(scores) * len(mu)
        count += len(mu)
    tried = [(w, float(v / count)) for w, v in zip(combos, total)]
    best_w, best_score = max(tried, key=lambda x: x[1])
    return WeightSearch(best_w, best_score, tried)


def select_weights_reference(validation: list[ValidationObject], grid: WeightGrid = WeightGrid(),
                             alpha0: float = 1.0, beta0: float = 1.0, max_grasps: int | None = 64,
                             seed: int = 0) -> WeightSearch:
    """Slow reference for :func:`select_weights`: the kernel of every combination from its
    definition, one combination and one validation object at a time."""
    terms = _search_terms(validation, max_grasps, seed)
    tried = []
    for w in grid.combinations():
        num, count = 0.0, 0
        for d2, shape_d2, s, f, mu in terms:
            kern = kernel_from_distances(d2, w, shape_d2)
            prior = Beliefs(alpha0 + kern @ s, beta0 + kern @ f)
            num += log_likelihood(mu, prior) * len(mu)
            count += len(mu)
        tried.append((w, num / count))
    best_w, best_score = max(tried, key=lambda x: x[1])
    return WeightSearch(best_w, best_score, tried)


@dataclass(frozen=True)
class ScaleFit:
    """Result of :func:`fit_prior_scale`: the best scale, its mean beta-binomial
    log-likelihood per validation grasp, and every scale tried with its score."""

    best: float
    score: float
    tried: list[tuple[float, float]]


DEFAULT_SCALES = tuple(float(c) for c in np.geomspace(1e-4, 1.0, 17))


def _strength_terms(validation: list[ValidationObject], weights: KernelWeights, max_grasps: int | None,
                    seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]]:
    """Per validation object: the kernel sums (k,), (k,) of its (subsampled) grasps' priors,
    their labels, successes (k,) of trials (k,), and its squared psi distance to its nearest
    neighbour."""
    if any(item.trials is None for item in validation):
        raise ValueError("fitting the prior strength needs every validation object's trials")
    rng = np.random.default_rng(seed)
    terms = []
    for item in validation:
        if not item.neighbours:
            continue
        d2, shape_d2, s, f, idx = _validation_terms(item, max_grasps, rng)
        kern = kernel_from_distances(d2, weights, shape_d2)
        n = np.asarray(item.trials, dtype=float)[idx]
        nearest = min(float(((np.asarray(item.shape) - np.asarray(nb.shape)) ** 2).sum()) for nb in item.neighbours)
        terms.append((kern @ s, kern @ f, np.rint(np.asarray(item.pf, dtype=float)[idx] * n), n, nearest))
    if not terms:
        raise ValueError("no validation object has neighbours to build a prior from")
    return terms


def _mean_log_likelihood(terms, strength: "PriorStrength", alpha0: float, beta0: float) -> float:
    """Mean beta-binomial log-likelihood per validation grasp of its labels under its prior."""
    total = 0.0
    for a, b, k, n, nearest in terms:
        prior = strength_prior(a, b, strength, alpha0, beta0, nearest_distance=nearest)
        total += betabinom.logpmf(k, n, prior.alpha, prior.beta).sum()
    return float(total / sum(len(t[3]) for t in terms))


def fit_prior_scale(validation: list[ValidationObject], weights: KernelWeights,
                    scales: tuple[float, ...] = DEFAULT_SCALES, alpha0: float = 1.0, beta0: float = 1.0,
                    max_grasps: int | None = 64, seed: int = 0) -> ScaleFit:
    """The factor c on the kernel sums of IV.1 / IV.2 that maximises the mean beta-binomial
    log-likelihood of the validation grasps' labels, S_i = pf_i N_i successes out of
    N_i trials, under Beta(alpha0 + c sum k S, beta0 + c sum k (N - S)) (empirical Bayes;
    an extension, the paper has c = 1). Grasps are subsampled as in :func:`select_weights`."""
    terms = _strength_terms(validation, weights, max_grasps, seed)
    tried = [(float(c), _mean_log_likelihood(terms, PriorStrength("scaled", scale=c), alpha0, beta0)) for c in scales]
    best, score = max(tried, key=lambda x: x[1])
    return ScaleFit(best, score, tried)


DEFAULT_CAPS = tuple(float(c) for c in (1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 70, 100, 150, 200, 300, 500, 1000))
# Squared psi distances over which the cap falls by e (inf: it does not depend on distance).
DEFAULT_NOVELTY_SCALES = (float("inf"), 3000.0, 1000.0, 300.0, 100.0, 30.0, 10.0)


@dataclass(frozen=True)
class CapFit:
    """Result of :func:`fit_prior_cap`: the best cap and novelty scale, their mean
    beta-binomial log-likelihood per validation grasp, and every pair tried with its score."""

    cap: float
    novelty_scale: float
    score: float
    tried: list[tuple[float, float, float]]


def fit_prior_cap(validation: list[ValidationObject], weights: KernelWeights,
                  caps: tuple[float, ...] = DEFAULT_CAPS, novelty_scales: tuple[float, ...] = (float("inf"),),
                  alpha0: float = 1.0, beta0: float = 1.0, max_grasps: int | None = 64, seed: int = 0) -> CapFit:
    """The cap on pseudo-observations per grasp, and how it falls with the object's squared
    psi distance to its nearest neighbour (cap exp(-d / novelty_scale); the "capped" rule with
    scale 1), that maximise the mean beta-binomial log-likelihood of the validation grasps'
    labels, as :func:`fit_prior_scale` does for the scale (empirical Bayes). Every pair of
    the two grids is tried; novelty_scales (inf only: no dependence on distance) are only
    identifiable if the validation objects' neighbours lie at a range of distances (e.g.
    with their own category held out, as ``planning.planner.fit_prior`` does)."""
    terms = _strength_terms(validation, weights, max_grasps, seed)
    tried = [(float(c), float(d0), _mean_log_likelihood(terms, PriorStrength("capped", cap=c, novelty_scale=d0),
                                                         alpha0, beta0))
             for c in caps for d0 in novelty_scales]
    cap, d0, score = max(tried, key=lambda x: x[2])
    return CapFit(cap, d0, score, tried)


StrengthRule = Literal["paper", "scaled", "capped"]
BeyondGate = Literal["thompson", "correlated"]


@dataclass(frozen=True)
class PriorStrength:
    """How many pseudo-observations a grasp's CCBP prior holds. The paper keeps all of its
    kernel sums (c = 1): with the default database a grasp's prior holds hundreds to
    thousands, and the few grasps with the most similar labelled neighbours hold the most,
    which is what traps the planner on shapes the database does not know (docs/bandits.md).

    rule: "paper": Beta(alpha0 + sum k S, beta0 + sum k (N - S)), Equations IV.1 / IV.2;
    "scaled": the sums times scale (e.g. the empirical-Bayes fit, :func:`fit_prior_scale`);
    "capped": the sums times scale, then each grasp's shrunk, its mean kept, to at most cap
    pseudo-observations, cap exp(-d / novelty_scale) for an object whose nearest prior
    object lies at squared psi distance d (:func:`fit_prior_cap` fits both). scale: c >= 0
    ("scaled", "capped"); cap: pseudo-observations per grasp at most ("capped");
    novelty_scale: the squared psi distance over which the cap falls by a factor e (inf: the
    cap does not depend on the shape's novelty). gate: the squared psi distance to the nearest
    prior object beyond which the shape is novel and gets no prior at all, every rule (inf: none):
    a database that holds nothing like the object can only cost exploration (docs/bandits.md).
    beyond_gate: how a planner plans such a shape: "thompson" (independent Thompson sampling,
    which assumes nothing: neither the database's labels nor the grasp kernel's correlations) or
    "correlated" (correlated Thompson sampling without a prior, the kernel kept).
    """

    rule: StrengthRule = "capped"
    scale: float = 1.0
    cap: float = 20.0
    novelty_scale: float = float("inf")
    gate: float = float("inf")
    beyond_gate: BeyondGate = "thompson"

    def __post_init__(self) -> None:
        check_choices(self, "strength")
        if not (self.scale >= 0 and np.isfinite(self.scale)):
            raise ValueError(f"strength scale must be finite and non-negative, got {self.scale}")
        if not (self.cap > 0 and np.isfinite(self.cap)):
            raise ValueError(f"strength cap must be positive and finite, got {self.cap}")
        if not self.novelty_scale > 0:
            raise ValueError(f"strength novelty_scale must be positive (inf: none), got {self.novelty_scale}")
        if not self.gate > 0:
            raise ValueError(f"strength gate must be positive (inf: none), got {self.gate}")

    def gated(self, nearest_distance: float) -> bool:
        """Whether an object at squared psi distance nearest_distance from its nearest prior object is novel."""
        return nearest_distance > self.gate

    def uncorrelated(self, nearest_distance: float) -> bool:
        """Whether such an object is planned by independent Thompson sampling (gated, beyond_gate "thompson")."""
        return self.gated(nearest_distance) and self.beyond_gate == "thompson"

    def cap_at(self, nearest_distance: float) -> float:
        """The cap for an object at squared psi distance nearest_distance from its nearest prior object."""
        return self.cap * float(np.exp(-max(nearest_distance, 0.0) / self.novelty_scale))


def strength_prior(successes: np.ndarray, failures: np.ndarray, strength: PriorStrength,
                   alpha0: float = 1.0, beta0: float = 1.0, nearest_distance: float = 0.0) -> Beliefs:
    """The Beta priors (K,) from the kernel sums (K,), (K,) of :func:`prior_sums` under a
    strength rule (see :class:`PriorStrength`); nearest_distance: the object's squared psi
    distance to its nearest prior object (used by a "capped" rule with a finite novelty_scale, and by
    every rule's gate: farther than the gate, every grasp gets Beta(alpha0, beta0))."""
    s, f = np.asarray(successes, dtype=float), np.asarray(failures, dtype=float)
    if strength.gated(nearest_distance):
        return Beliefs(np.full(s.shape, float(alpha0)), np.full(s.shape, float(beta0)))
    if strength.rule == "paper":
        return Beliefs(alpha0 + s, beta0 + f)
    factor = np.full(s.shape, strength.scale)
    if strength.rule == "capped":
        cap = strength.cap_at(nearest_distance)
        mass = strength.scale * (s + f)
        over = mass > cap
        factor[over] = cap / (s + f)[over]
    return Beliefs(alpha0 + factor * s, beta0 + factor * f)

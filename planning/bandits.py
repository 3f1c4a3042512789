"""Multi-armed bandits over K candidate grasps with Beta-Bernoulli beliefs (Sections IV-A, V).

Each arm k is a grasp with unknown probability of force closure theta_k and belief
Beta(alpha_k, beta_k) (alpha0 = beta0 = 1 unless a prior is given). One loop,
:func:`run_bandit`, drives every policy; each iteration

1. selects an arm j by the policy's rule,
2. evaluates one noise draw of it: the n-th evaluation of arm j uses draw n of grasp j,
   the same draws as ``dexsim label`` (see :class:`LazyClosureOracle`),
3. updates the beliefs: independently (alpha_j += F, beta_j += 1 - F), or, given a K x K
   kernel matrix, correlated as in Equations IV.3 / IV.4 (alpha += kernel[j] F,
   beta += kernel[j] (1 - F)) -- a continuous correlated Beta process,
4. records the current best grasp two ways: the arm with the highest lower confidence
   bound containing p = 75 % of its belief (the Beta quantile at 0.25; the published
   paper's rule) and the arm with the highest posterior mean (the draft's Algorithm 1).

Selection rules (``BanditConfig.policy``):

* ``"uniform"``: an arm uniformly at random (uniform allocation, Laskey et al.).
* ``"thompson"``: theta_k ~ Beta(alpha_k, beta_k) for all arms, argmax (Section V-B).
  With a kernel this is correlated Thompson sampling, the Dex-Net 1.0 policy.
* ``"bayes_ucb"``: argmax of the Beta quantile at level 1 - 1/(t + 1) at iteration
  t = 1, 2, ... (Kaufmann, Cappe and Garivier 2012 with c = 0; counting from t + 1
  avoids the all-zero quantiles of level 0 at t = 1).

Randomness (Thompson samples, uniform picks) comes from the generator passed in;
:func:`bandit_rng` gives the named stream ``stream_seed(seed, object, "bandit", trial)``.
Each iteration is vectorised over arms: the per-arm work is whole-array numpy, and the
arg-max of Beta quantiles, whose exact evaluation (scipy's betaincinv) costs ~0.7 us an
arm, is computed exactly only for the arms that a distribution-free bound cannot rule
out (:func:`beta_quantile_argmax`). :func:`run_bandit_reference` is the slow per-arm loop
the fast one is tested against.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, get_args

import numpy as np
from scipy.special import betaincinv, ndtri
from scipy.stats import beta as beta_dist

from planning.choices import check_choices
from planning.grasp import GraspSet
from planning.mesh import PreparedObject
from planning.noise import NoiseModel, draws_for_grasps, stream_seed
from planning.pf import evaluate_draws
from planning.quality import FrictionModel

Policy = Literal["uniform", "thompson", "bayes_ucb"]
POLICIES: tuple[str, ...] = get_args(Policy)

# Slack for rounding in the pruning bound of beta_quantile_argmax.
_BOUND_SLACK = 1e-12


@dataclass(frozen=True)
class BanditConfig:
    """policy: the selection rule (see the module docstring); n_iterations: T;
    alpha0, beta0: the Beta prior of every arm when no prior is given;
    confidence: p, the belief mass above the lower confidence bound used to pick the
    returned grasp (0.75: the bound is the 25 % quantile)."""

    policy: Policy = "thompson"
    n_iterations: int = 2000
    alpha0: float = 1.0
    beta0: float = 1.0
    confidence: float = 0.75

    def __post_init__(self) -> None:
        check_choices(self)
        if self.n_iterations < 0:
            raise ValueError(f"n_iterations must be non-negative, got {self.n_iterations}")
        if not (self.alpha0 > 0 and self.beta0 > 0):
            raise ValueError(f"alpha0 and beta0 must be positive, got {self.alpha0}, {self.beta0}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")


@dataclass(frozen=True)
class Beliefs:
    """Beta shape parameters alpha (K,) and beta (K,), all positive."""

    alpha: np.ndarray
    beta: np.ndarray

    @classmethod
    def uniform(cls, n_arms: int, alpha0: float = 1.0, beta0: float = 1.0) -> "Beliefs":
        return cls(np.full(n_arms, float(alpha0)), np.full(n_arms, float(beta0)))

    @property
    def mean(self) -> np.ndarray:
        """Posterior means (K,)."""
        return self.alpha / (self.alpha + self.beta)


@dataclass(frozen=True)
class BanditTrace:
    """One bandit run of T iterations on K arms.

    arms (T,) int: the arm evaluated at iteration t (0-based); outcomes (T,) bool: its
    force closure; draw_index (T,) int: which of its draws it was; best_lcb (T + 1,) and
    best_mean (T + 1,) int: the returned grasp after t iterations (index 0: the prior
    alone) by the lower-confidence-bound rule and by the posterior-mean rule;
    final: the beliefs after the last iteration.
    """

    arms: np.ndarray
    outcomes: np.ndarray
    draw_index: np.ndarray
    best_lcb: np.ndarray
    best_mean: np.ndarray
    final: Beliefs


class Oracle(Protocol):
    """Force closure of the n-th evaluation of an arm (a pure function of arm and n)."""

    def outcome(self, arm: int, n: int) -> bool: ...


class TableOracle:
    """Outcomes looked up in a precomputed closure array (K, N) bool: evaluation n of arm k
    is closure[k, n]. Raises IndexError past the N-th evaluation of an arm."""

    def __init__(self, closure: np.ndarray):
        self.closure = np.asarray(closure, dtype=bool)
        if self.closure.ndim != 2:
            raise ValueError(f"closure table must be (K, N), got shape {self.closure.shape}")

    def outcome(self, arm: int, n: int) -> bool:
        if n >= self.closure.shape[1]:
            raise IndexError(f"arm {arm} evaluated {n + 1} times but the table holds "
                             f"{self.closure.shape[1]} draws per arm")
        return bool(self.closure[arm, n])


class LazyOracle:
    """Outcomes of draw n of arm k, computed on demand in chunks and cached.

    evaluate(arms, first, count) -> (len(arms), count) bool: the outcomes of draws first ..
    first + count - 1 of each of the arms (an int array), a pure function of its arguments.
    When arm k needs a draw it has not got, the next max(chunk, computed so far) draws of that
    arm are evaluated at once (geometric growth: an arm pulled n times costs O(log n) calls).
    prefetch: the first such request evaluates the first ``chunk`` draws of every arm that has
    none, in one call vectorised over arms (a per-arm call costs milliseconds of fixed
    overhead, more than its 64 draws). table (K, N) bool, if given, holds draws 0 .. N - 1
    already computed (e.g. a label run's verdicts) and starts the cache.
    """

    def __init__(self, n_arms: int, evaluate, chunk: int = 64, table: np.ndarray | None = None,
                 prefetch: bool = True):
        if chunk < 1:
            raise ValueError(f"chunk must be at least 1, got {chunk}")
        self.evaluate = evaluate
        self.chunk = int(chunk)
        self.prefetch = prefetch
        start = np.zeros((n_arms, 0), dtype=bool) if table is None else np.asarray(table, dtype=bool)
        if start.shape[0] != n_arms:
            raise ValueError(f"table has {start.shape[0]} rows for {n_arms} grasps")
        self._cache = np.zeros((n_arms, max(start.shape[1], self.chunk)), dtype=bool)
        self._cache[:, :start.shape[1]] = start
        self.computed = np.full(n_arms, start.shape[1], dtype=np.int64)
        self.evaluated = 0   # grasp-draws evaluated here (not taken from the table)

    @property
    def cached(self) -> np.ndarray:
        """Outcomes computed so far, (K, C) bool; row k is valid up to ``computed[k]``."""
        return self._cache

    def outcome(self, arm: int, n: int) -> bool:
        if n >= self.computed[arm]:
            self._extend(arm, n)
        return bool(self._cache[arm, n])

    def _extend(self, arm: int, n: int) -> None:
        first = int(self.computed[arm])
        if self.prefetch and first == 0:
            arms = np.flatnonzero(self.computed == 0)
            count = max(self.chunk, n + 1)
        else:
            arms = np.array([arm])
            count = max(self.chunk, first, n + 1 - first)
        if first + count > self._cache.shape[1]:
            grown = np.zeros((len(self._cache), max(2 * self._cache.shape[1], first + count)), dtype=bool)
            grown[:, :self._cache.shape[1]] = self._cache
            self._cache = grown
        self._cache[arms, first:first + count] = self.evaluate(arms, first, count)
        self.computed[arms] = first + count
        self.evaluated += count * len(arms)


class LazyClosureOracle(LazyOracle):
    """Force closure of draw n of grasp k, computed on demand (a :class:`LazyOracle`).

    The draws are ``draws_for_grasps(noise, seed, obj.name, [k], [n])``, as in
    ``dexsim label``, evaluated by ``planning.pf.evaluate_draws``; chunk, table and prefetch
    as :class:`LazyOracle`'s.
    """

    def __init__(self, obj: PreparedObject, grasps: GraspSet, noise: NoiseModel, seed: int,
                 model: FrictionModel = FrictionModel(), chunk: int = 64, table: np.ndarray | None = None,
                 prefetch: bool = True):
        self.obj, self.grasps, self.noise, self.seed, self.model = obj, grasps, noise, int(seed), model
        super().__init__(len(grasps), self._closure, chunk, table, prefetch)

    def _closure(self, arms: np.ndarray, first: int, count: int) -> np.ndarray:
        draws = draws_for_grasps(self.noise, self.seed, self.obj.name, arms, np.arange(first, first + count))
        return evaluate_draws(self.obj, self.grasps.take(arms), draws, self.model).closure


def bandit_rng(seed: int, object_id: str, trial: int) -> np.random.Generator:
    """The bandit's own random stream for one trial on one object."""
    return np.random.default_rng(stream_seed(seed, object_id, "bandit", trial))


def beta_quantile_argmax(alpha: np.ndarray, beta: np.ndarray, level: float) -> int:
    """The arm (first on ties) with the largest Beta(alpha, beta) quantile at ``level``,
    exactly, without evaluating every quantile.

    A candidate (the best normal approximation) is evaluated exactly, q*. Every arm's
    quantile is at most mean + s, with s the smaller of two tail bounds that hold for
    every Beta distribution: Cantelli's, sqrt(level / (1 - level)) sd, and the
    sub-Gaussian one, sqrt(log(1 / (1 - level)) / (2 (alpha + beta + 1))) (Beta(alpha, beta)
    is 1 / (4 (alpha + beta + 1))-sub-Gaussian; Marchal and Arbel 2017). Only arms whose
    bound reaches q* can beat it, and only those are evaluated exactly. alpha, beta: (K,).
    """
    total = alpha + beta
    mean = alpha / total
    sd = np.sqrt(mean * (1.0 - mean) / (total + 1.0))
    candidate = int(np.argmax(mean + ndtri(level) * sd))
    q_star = betaincinv(alpha[candidate], beta[candidate], level)
    bound = mean + np.minimum(np.sqrt(level / (1.0 - level)) * sd,
                              np.sqrt(-np.log1p(-level) / (2.0 * (total + 1.0))))
    contenders = np.flatnonzero(bound >= q_star - _BOUND_SLACK)
    if contenders.size == 1:
        return int(contenders[0])
    q = betaincinv(alpha[contenders], beta[contenders], level)
    return int(contenders[np.argmax(q)])


def _check_inputs(n_arms: int, prior: Beliefs | None, kernel: np.ndarray | None, config: BanditConfig):
    if n_arms < 1:
        raise ValueError(f"a bandit needs at least one arm, got {n_arms}")
    if prior is None:
        prior = Beliefs.uniform(n_arms, config.alpha0, config.beta0)
    alpha = np.array(prior.alpha, dtype=float)
    beta = np.array(prior.beta, dtype=float)
    if alpha.shape != (n_arms,) or beta.shape != (n_arms,):
        raise ValueError(f"prior must have shape ({n_arms},), got {alpha.shape} and {beta.shape}")
    if not ((alpha > 0).all() and (beta > 0).all() and np.isfinite(alpha).all() and np.isfinite(beta).all()):
        raise ValueError("prior shape parameters must be positive and finite")
    if kernel is not None:
        kernel = np.ascontiguousarray(kernel, dtype=float)
        if kernel.shape != (n_arms, n_arms):
            raise ValueError(f"kernel must be ({n_arms}, {n_arms}), got {kernel.shape}")
        if not (np.isfinite(kernel).all() and (kernel >= 0).all()):
            raise ValueError("kernel entries must be finite and non-negative")
    return alpha, beta, kernel


def run_bandit(oracle: Oracle, n_arms: int, config: BanditConfig, rng: np.random.Generator,
               prior: Beliefs | None = None, kernel: np.ndarray | None = None) -> BanditTrace:
    """Run one bandit (see the module docstring).

    oracle: force closure of evaluation n of arm k; n_arms: K; rng: the bandit's stream;
    prior: initial beliefs (default Beta(alpha0, beta0) for every arm), e.g. the CCBP
    prior of ``planning.priors``; kernel: (K, K) similarities for correlated updates
    (None: independent arms).
    """
    alpha, beta, kernel = _check_inputs(n_arms, prior, kernel, config)
    t_max = config.n_iterations
    lcb_level = 1.0 - config.confidence
    arms = np.empty(t_max, dtype=np.int64)
    outcomes = np.empty(t_max, dtype=bool)
    draw_index = np.empty(t_max, dtype=np.int64)
    best_lcb = np.empty(t_max + 1, dtype=np.int64)
    best_mean = np.empty(t_max + 1, dtype=np.int64)
    counts = np.zeros(n_arms, dtype=np.int64)
    policy = config.policy

    # Independent updates change one arm, so its quantile and mean are kept up to date
    # one entry at a time; correlated updates change every arm the kernel reaches.
    lcb = betaincinv(alpha, beta, lcb_level)
    mean = alpha / (alpha + beta)
    best_lcb[0] = int(np.argmax(lcb))
    best_mean[0] = int(np.argmax(mean))
    for t in range(t_max):
        if policy == "thompson":
            j = int(np.argmax(rng.beta(alpha, beta)))
        elif policy == "uniform":
            j = int(rng.integers(n_arms))
        else:
            j = beta_quantile_argmax(alpha, beta, 1.0 - 1.0 / (t + 2))
        n = int(counts[j])
        f = oracle.outcome(j, n)
        counts[j] = n + 1
        arms[t], outcomes[t], draw_index[t] = j, f, n
        if kernel is None:
            if f:
                alpha[j] += 1.0
            else:
                beta[j] += 1.0
            lcb[j] = betaincinv(alpha[j], beta[j], lcb_level)
            mean[j] = alpha[j] / (alpha[j] + beta[j])
            best_lcb[t + 1] = int(np.argmax(lcb))
            best_mean[t + 1] = int(np.argmax(mean))
        else:
            if f:
                alpha += kernel[j]
            else:
                beta += kernel[j]
            best_lcb[t + 1] = beta_quantile_argmax(alpha, beta, lcb_level)
            best_mean[t + 1] = int(np.argmax(alpha / (alpha + beta)))
    return BanditTrace(arms, outcomes, draw_index, best_lcb, best_mean, Beliefs(alpha, beta))


def run_bandit_reference(oracle: Oracle, n_arms: int, config: BanditConfig, rng: np.random.Generator,
                         prior: Beliefs | None = None, kernel: np.ndarray | None = None) -> BanditTrace:
    """Slow reference for :func:`run_bandit`: per-arm Python loops, every quantile from
    scipy.stats.beta.ppf. Consumes the random stream identically, so traces must be equal."""
    alpha, beta, kernel = _check_inputs(n_arms, prior, kernel, config)
    alpha, beta = list(alpha), list(beta)
    t_max = config.n_iterations
    counts = [0] * n_arms
    arms, outcomes, draw_index = [], [], []

    def first_max(values):
        best = 0
        for k in range(1, n_arms):
            if values[k] > values[best]:
                best = k
        return best

    def bests():
        lcb = [beta_dist.ppf(1.0 - config.confidence, alpha[k], beta[k]) for k in range(n_arms)]
        mean = [alpha[k] / (alpha[k] + beta[k]) for k in range(n_arms)]
        return first_max(lcb), first_max(mean)

    best_lcb, best_mean = [], []
    b = bests()
    best_lcb.append(b[0])
    best_mean.append(b[1])
    for t in range(t_max):
        if config.policy == "thompson":
            samples = [rng.beta(alpha[k], beta[k]) for k in range(n_arms)]
            j = first_max(samples)
        elif config.policy == "uniform":
            j = int(rng.integers(n_arms))
        else:
            level = 1.0 - 1.0 / (t + 2)
            j = first_max([beta_dist.ppf(level, alpha[k], beta[k]) for k in range(n_arms)])
        f = oracle.outcome(j, counts[j])
        arms.append(j)
        outcomes.append(f)
        draw_index.append(counts[j])
        counts[j] += 1
        for k in range(n_arms):
            weight = (1.0 if k == j else 0.0) if kernel is None else kernel[j, k]
            if f:
                alpha[k] += weight
            else:
                beta[k] += weight
        b = bests()
        best_lcb.append(b[0])
        best_mean.append(b[1])
    return BanditTrace(np.array(arms, dtype=np.int64), np.array(outcomes, dtype=bool),
                       np.array(draw_index, dtype=np.int64), np.array(best_lcb, dtype=np.int64),
                       np.array(best_mean, dtype=np.int64), Beliefs(np.array(alpha), np.array(beta)))


def normalised_pf(trace_best: np.ndarray, pf: np.ndarray) -> np.ndarray:
    """P_F of the recorded best grasp at each iteration over the best P_F among the arms:
    trace_best (T + 1,) arm indices, pf (K,) brute-force P_F. Returns (T + 1,), all NaN
    when no arm has a positive P_F (the ratio is undefined)."""
    pf = np.asarray(pf, dtype=float)
    top = pf.max()
    if not top > 0:
        return np.full(len(trace_best), np.nan)
    return pf[np.asarray(trace_best)] / top


def simple_regret(trace_best: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """theta.max() - theta[best] at each iteration, (T + 1,), for known arm probabilities theta (K,)."""
    theta = np.asarray(theta, dtype=float)
    return theta.max() - theta[np.asarray(trace_best)]


def cumulative_regret(arms: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Cumulative regret of the evaluated arms, sum_t (theta.max() - theta[arm_t]), (T,)
    (Equation III.1's objective, as a loss)."""
    theta = np.asarray(theta, dtype=float)
    return np.cumsum(theta.max() - theta[np.asarray(arms)])

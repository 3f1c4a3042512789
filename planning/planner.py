"""Plan grasps for a prepared object with a prior-object database, as Dex-Net 1.0 does
(Sections IV and V of the paper).

:func:`plan_grasps` takes a prepared object, its K candidate grasps (drawn with the
database's sampler: :func:`candidate_grasps`), an open :class:`planning.database.GraspDatabase`
and a :class:`PlanConfig`, and

1. computes the grasp features (``planning.features``) and the object's shape feature psi
   with the database's shape model,
2. finds the object's N_n nearest prior objects in psi space,
3. builds the CCBP priors (Equations IV.1 / IV.2) and applies the prior-strength rule
   (``planning.priors.PriorStrength``; default: at most ``cap`` pseudo-observations per
   grasp, the cap fitted by empirical Bayes on the database, so that no prior holds more
   than the object's own draws can overturn: docs/bandits.md has the measurements),
4. runs the policy for the budget on the object's own label draws: the n-th pull of grasp
   k is draw n of ``planning.noise.draws_for_grasps(db.noise, db.seed, obj.name, [k], [n])``,
   the draws of ``dexsim label`` and of both simulators (a lazy oracle of the objective: force
   closure as the paper, or any other per-draw predictor, planning.objectives, whose priors then
   come from the same predictor's labels in the database),
5. returns a :class:`PlanResult`: per-grasp posterior, lower confidence bound and prior,
   the ranking, the neighbours, the grasp the policy returned at each budget of a list, and
   stage timings.

The kernel weights and the strength rule's parameters are per database (psi's scale is
set by its trained network): :func:`fit_prior` chooses them on the database's own objects
(the grid search of Section IV-C and the empirical-Bayes fit of the cap, or of the scale
for the "scaled" rule) and
``PlanConfig(weights=..., strength=...)`` takes them. Nothing here looks at the object's
category, so meshes outside the database's categories plan the same way.

Determinism: the same object, grasps, database and config give the same result; the
bandit's random stream is ``bandit_rng(config.seed, obj.name, config.trial)``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
from scipy.special import betaincinv

from planning.bandits import (BanditConfig, BanditTrace, Beliefs, LazyClosureOracle, LazyOracle, Oracle, bandit_rng,
                              run_bandit)
from planning.choices import check_choices
from planning.features import grasp_features
from planning.grasp import AntipodalConfig, GraspSet, sample_antipodal
from planning.mesh import PreparedObject
from planning.noise import draws_for_grasps, stream_seed
from planning.objectives import DEFAULT_OBJECTIVE, Objective, evaluate_objective, objective
from planning.priors import (DEFAULT_CAPS, DEFAULT_NOVELTY_SCALES, DEFAULT_SCALES, KernelWeights, PriorObject,
                             PriorStrength, ValidationObject, WeightGrid, fit_prior_cap, fit_prior_scale,
                             kernel_matrix, prior_sums, select_weights, strength_prior)

log = logging.getLogger(__name__)
# The novelty gate's default, as a multiple of the database's median nearest-neighbour distance
# (PriorFitConfig.gate_multiple). Chosen on the validation corpus seed 7 (docs/bandits.md, "The
# novelty gate"): with Thompson sampling beyond the gate and the fitted scale, the largest of
# 2, 3, 5 and 10 that met all three of issue 19's targets there.
DEFAULT_GATE_MULTIPLE = 5.0

PlanPolicy = Literal["dexnet", "dexnet_no_prior", "thompson", "uniform", "bayes_ucb"]
PLAN_POLICIES: tuple[str, ...] = get_args(PlanPolicy)


@dataclass(frozen=True)
class PlanConfig:
    """policy: "dexnet" (Dex-Net 1.0: correlated Thompson sampling with CCBP priors from the
    database), "dexnet_no_prior" (correlated Thompson sampling, no prior: the paper's
    Fig. 8), "thompson", "uniform", "bayes_ucb" (independent arms, no database).
    n_iterations: the budget T (force-closure evaluations); budgets: iteration counts
    (each 0 .. T; 0 = the prior alone) at which the returned grasp is reported.
    n_neighbours: N_n prior objects; among: restrict them to these database objects
    (empty: all). weights: the kernel weights (choose them per database with
    :func:`fit_prior`); strength: the prior-strength rule. confidence: p of the lower
    confidence bound that picks the returned grasp. seed, trial: the bandit's stream.
    objective: what the bandit's pulls observe and the returned grasp maximises
    (planning.objectives; "fc_paper", force closure, is the paper's), the priors built from the
    same predictor's labels in the database (fit the weights and strength for it too)."""

    policy: PlanPolicy = "dexnet"
    n_iterations: int = 1000
    budgets: tuple[int, ...] = (1, 10, 100, 1000)
    n_neighbours: int = 10
    among: tuple[str, ...] = ()
    weights: KernelWeights = field(default_factory=KernelWeights)
    strength: PriorStrength = field(default_factory=PriorStrength)
    confidence: float = 0.75
    seed: int = 0
    trial: int = 0
    objective: str = DEFAULT_OBJECTIVE

    def __post_init__(self) -> None:
        check_choices(self)
        objective(self.objective)
        if self.n_iterations < 0:
            raise ValueError(f"n_iterations must be non-negative, got {self.n_iterations}")
        bad = [b for b in self.budgets if not 0 <= b <= self.n_iterations]
        if bad:
            raise ValueError(f"budgets {bad} lie outside 0 .. n_iterations ({self.n_iterations})")
        if self.n_neighbours < 1:
            raise ValueError(f"n_neighbours must be at least 1, got {self.n_neighbours}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")

    @property
    def uses_database(self) -> bool:
        return self.policy == "dexnet"

    @property
    def correlated(self) -> bool:
        return self.policy in ("dexnet", "dexnet_no_prior")


@dataclass(frozen=True)
class Neighbour:
    """A prior object: its database name, category and squared psi distance to the object."""

    name: str
    category: str
    distance: float


@dataclass(frozen=True)
class PlanResult:
    """A planned object (arrays over its K candidate grasps, in the order of ``grasps``).

    grasps: the candidates (principal frame, m). prior, posterior: Beta beliefs (K,) before
    the first and after the last iteration. mean (K,): posterior means, estimates of P_F; lcb (K,): the posterior's
    lower confidence bound at ``confidence`` (its 1 - p quantile). ranking (K,) int: grasp
    indices by lcb, best first (ties by mean, then index). pulls, successes (K,) int: the
    evaluations of each grasp and how many were in force closure. neighbours: the prior
    objects used, nearest first. psi (100,): the object's shape feature (empty when the
    policy uses no database). budgets and returned, returned_mean: the grasp the policy
    returned after each budget by the lower-confidence-bound rule (the published one) and by
    the posterior mean. prior_pseudo_observations: mean alpha + beta - alpha0 - beta0 of the
    prior. trace: the bandit run (``planning.bandits.BanditTrace``). seconds: wall-clock per
    stage ("features", "shape", "neighbours", "priors", "kernel", "closure", "bandit"; the
    bandit's time excludes the objective's evaluations, which are "closure"). objective: the
    objective's name (planning.objectives).
    """

    name: str
    policy: str
    grasps: GraspSet
    prior: Beliefs
    posterior: Beliefs
    mean: np.ndarray
    lcb: np.ndarray
    ranking: np.ndarray
    pulls: np.ndarray
    successes: np.ndarray
    neighbours: tuple[Neighbour, ...]
    psi: np.ndarray
    budgets: tuple[int, ...]
    returned: tuple[int, ...]
    returned_mean: tuple[int, ...]
    prior_pseudo_observations: float
    confidence: float
    trace: BanditTrace
    seconds: dict[str, float]
    objective: str = DEFAULT_OBJECTIVE

    @property
    def best(self) -> int:
        """The grasp returned after the whole budget (lower-confidence-bound rule)."""
        return int(self.trace.best_lcb[-1])


def database_sampler(db) -> AntipodalConfig:
    """The sampler the database's objects were drawn with, so a new object gets candidates
    of the same kind. ``db.config`` fills keys absent from the stored config with today's
    defaults; the approach check is a sampler feature newer than some databases, and its
    absence from the stored config means it was off when they were built."""
    stored = json.loads(db.attrs["config"]).get("sampler", {})
    if "require_clear_approach" not in stored:
        return dataclasses.replace(db.config.sampler, require_clear_approach=False)
    return db.config.sampler


def candidate_grasps(obj: PreparedObject, db, seed: int | None = None) -> GraspSet:
    """K antipodal candidates with the database's sampler config; seed defaults to the
    database's own rule, ``stream_seed(db.seed, obj.name, "antipodal")``. Raises NoGraspError."""
    if seed is None:
        seed = stream_seed(db.seed, obj.name, "antipodal")
    return sample_antipodal(obj, database_sampler(db), seed=seed)


def prior_object(db, name: str, goal: str = DEFAULT_OBJECTIVE) -> PriorObject:
    """A database object as a prior object: its grasps' features, psi, and the S and N of the
    objective ``goal``'s per-draw labels. Raises KeyError when the database does not store them."""
    r = db.grasp_record(name)
    successes, trials = r.counts(objective(goal))
    return PriorObject(name, r.features, db.psi(name), np.asarray(successes, dtype=float),
                       np.asarray(trials, dtype=float))


def nearest_neighbours(db, psi: np.ndarray, n: int, among=()) -> tuple[Neighbour, ...]:
    """The n database objects nearest to psi (100,), nearest first (among: restrict to these)."""
    found = db.nearest(psi, n, among=tuple(among) or None) if len(db) else []
    return tuple(Neighbour(m, db.category(m), float(d)) for m, d in found)


def neighbour_sums(db, features: dict[str, np.ndarray], psi: np.ndarray, neighbours, weights: KernelWeights,
                   cache: dict | None = None, goal: str = DEFAULT_OBJECTIVE) -> tuple[np.ndarray, np.ndarray]:
    """The kernel sums (K,), (K,) of Equations IV.1 / IV.2 over the neighbours' grasps labelled with
    the objective ``goal`` (``planning.priors.prior_sums``). cache: prior objects already read, by
    (objective, name) (filled)."""
    cache = {} if cache is None else cache
    for nb in neighbours:
        if (goal, nb.name) not in cache:
            cache[(goal, nb.name)] = prior_object(db, nb.name, goal)
    return prior_sums(features, psi, [cache[(goal, nb.name)] for nb in neighbours], weights)


def objective_oracle(obj: PreparedObject, grasps: GraspSet, db, goal: Objective) -> Oracle:
    """The lazy oracle of an objective on the object's own draws with the database's noise, seed
    and settings: force closure as the database labels it (planning.bandits.LazyClosureOracle), or
    the objective's predictor at the database's stored predictor settings (its grip-force rule on
    this object's mass, the sampler's jaws)."""
    if goal.column == "closure" and not goal.clear:
        return LazyClosureOracle(obj, grasps, db.noise, db.seed, db.config.friction)
    jaws = db.config.sampler.jaws
    predictors = db.config.predictors.config_for(obj, jaws, db.noise.friction_mean)

    def evaluate(arms: np.ndarray, first: int, count: int) -> np.ndarray:
        draws = draws_for_grasps(db.noise, db.seed, obj.name, arms, np.arange(first, first + count))
        return evaluate_objective(obj, grasps.take(arms), draws, goal, predictors, jaws)

    return LazyOracle(len(grasps), evaluate)


class _TimedOracle:
    """Wraps an oracle and adds up the seconds its outcome calls take."""

    def __init__(self, oracle):
        self.oracle = oracle
        self.seconds = 0.0

    def outcome(self, arm: int, n: int) -> bool:
        start = time.perf_counter()
        out = self.oracle.outcome(arm, n)
        self.seconds += time.perf_counter() - start
        return out


def plan_grasps(obj: PreparedObject, grasps: GraspSet, db, config: PlanConfig = PlanConfig(),
                features: dict[str, np.ndarray] | None = None, psi: np.ndarray | None = None,
                oracle: Oracle | None = None) -> PlanResult:
    """Plan grasps for a prepared object with a database (see the module docstring).

    obj: the prepared object (its name keys its draws); grasps: its K candidates (e.g.
    :func:`candidate_grasps`); db: an open GraspDatabase (its noise, seed and friction model
    label the object's draws; its shape model embeds the object); features, psi: the
    object's grasp features and shape feature if already computed (they are otherwise
    computed here and timed); oracle: the objective's verdict on evaluation n of grasp k (e.g. a
    run's own label draws and settings); default :func:`objective_oracle` with the database's.
    """
    k = len(grasps)
    if k < 1:
        raise ValueError(f"{obj.name}: no candidate grasps to plan over")
    seconds: dict[str, float] = {}

    def timed(stage, fn, *args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        seconds[stage] = seconds.get(stage, 0.0) + time.perf_counter() - start
        return out

    if config.correlated and features is None:
        features = timed("features", grasp_features, obj, grasps)
    neighbours: tuple[Neighbour, ...] = ()
    prior: Beliefs | None = None
    uncorrelated = False
    if config.uses_database:
        if psi is None:
            from planning.shape.model import shape_feature
            psi = timed("shape", shape_feature, obj, db.shape_model)
        neighbours = timed("neighbours", nearest_neighbours, db, psi, config.n_neighbours, config.among)
        if len(neighbours) < config.n_neighbours:
            log.info("%s: %d prior objects, not %d: the database (or `among`) holds no more", obj.name,
                     len(neighbours), config.n_neighbours)
        succ, fail = timed("priors", neighbour_sums, db, features, psi, neighbours, config.weights,
                           goal=config.objective)
        nearest = neighbours[0].distance if neighbours else 0.0
        uncorrelated = config.strength.uncorrelated(nearest)
        if uncorrelated:
            log.info("%s: nearest prior object at squared psi distance %.3g, beyond the gate %.3g: planned by "
                     "Thompson sampling", obj.name, nearest, config.strength.gate)
        else:
            prior = strength_prior(succ, fail, config.strength, nearest_distance=nearest)
    correlated = config.correlated and not uncorrelated
    kernel = timed("kernel", kernel_matrix, features, features, config.weights) if correlated else None
    policy = "thompson" if config.correlated else config.policy
    bandit = BanditConfig(policy=policy, n_iterations=config.n_iterations, confidence=config.confidence)
    oracle = _TimedOracle(oracle or objective_oracle(obj, grasps, db, objective(config.objective)))
    start = time.perf_counter()
    trace = run_bandit(oracle, k, bandit, bandit_rng(config.seed, obj.name, config.trial), prior=prior, kernel=kernel)
    seconds["closure"] = oracle.seconds
    seconds["bandit"] = time.perf_counter() - start - oracle.seconds

    start_beliefs = Beliefs.uniform(k, bandit.alpha0, bandit.beta0) if prior is None else prior
    post = trace.final
    mean = post.mean
    lcb = betaincinv(post.alpha, post.beta, 1.0 - config.confidence)
    ranking = np.lexsort((np.arange(k), -mean, -lcb))
    pulls = np.bincount(trace.arms, minlength=k)
    successes = np.bincount(trace.arms, weights=trace.outcomes, minlength=k).astype(np.int64)
    pseudo = float(np.mean(start_beliefs.alpha + start_beliefs.beta - bandit.alpha0 - bandit.beta0))
    budgets = tuple(int(b) for b in config.budgets)
    return PlanResult(
        name=obj.name, policy=config.policy, grasps=grasps, prior=start_beliefs, posterior=post, mean=mean, lcb=lcb,
        ranking=ranking, pulls=pulls, successes=successes, neighbours=neighbours,
        psi=np.asarray(psi, dtype=float) if psi is not None else np.zeros(0), budgets=budgets,
        returned=tuple(int(trace.best_lcb[b]) for b in budgets),
        returned_mean=tuple(int(trace.best_mean[b]) for b in budgets),
        prior_pseudo_observations=pseudo, confidence=config.confidence, trace=trace, seconds=seconds,
        objective=config.objective)


@dataclass(frozen=True)
class PriorFitConfig:
    """How :func:`fit_prior` chooses a database's kernel weights and prior strength.

    validation_objects: database objects (round-robin over categories, seeded) the choices
    are scored on, each with the prior from its n_neighbours nearest other objects (among:
    restrict those to these names; empty: all); search_weights: run the grid search of
    Section IV-C over ``grid`` (else keep ``weights``); search_grasps: grasps subsampled
    per validation object; strength: the rule whose parameters the empirical-Bayes fits set
    (the cap of "capped" and its novelty scale, from ``caps`` x ``novelty_scales``; the scale
    of "scaled", from ``scales``; "paper" has none, and both fits are reported whatever the
    rule). hold_out_categories: fit the cap also on each validation object with its own
    category held out of its neighbours (the database's own novel shapes: without them the
    fit sees only near neighbours and cannot tell how fast trust should fall with distance).
    seed. objective: the predictor whose per-draw labels the priors are built from and scored
    against (planning.objectives; the paper's force closure by default). gate_multiple: an object
    whose nearest prior object lies farther than this multiple of the median squared psi distance
    between database objects and their nearest neighbours gets no prior (PriorStrength.gate; psi's
    scale is the database's own, so the gate is set relative to it; inf: no gate)."""

    validation_objects: int = 20
    n_neighbours: int = 10
    among: tuple[str, ...] = ()
    search_weights: bool = True
    weights: KernelWeights = field(default_factory=KernelWeights)
    grid: WeightGrid = field(default_factory=WeightGrid)
    search_grasps: int = 64
    scales: tuple[float, ...] = DEFAULT_SCALES
    caps: tuple[float, ...] = DEFAULT_CAPS
    novelty_scales: tuple[float, ...] = DEFAULT_NOVELTY_SCALES
    hold_out_categories: bool = True
    # The planner's default rule: the empirical-Bayes scale, with the novelty gate (DEFAULT_GATE_MULTIPLE).
    strength: PriorStrength = field(default_factory=lambda: PriorStrength("scaled"))
    seed: int = 0
    objective: str = DEFAULT_OBJECTIVE
    gate_multiple: float = DEFAULT_GATE_MULTIPLE

    def __post_init__(self) -> None:
        objective(self.objective)
        if not self.gate_multiple > 0:
            raise ValueError(f"gate_multiple must be positive (inf: no gate), got {self.gate_multiple}")
        if self.validation_objects < 1:
            raise ValueError(f"validation_objects must be at least 1, got {self.validation_objects}")
        if self.n_neighbours < 1:
            raise ValueError(f"n_neighbours must be at least 1, got {self.n_neighbours}")
        if self.search_grasps < 1:
            raise ValueError(f"search_grasps must be at least 1, got {self.search_grasps}")
        if not self.scales or min(self.scales) < 0:
            raise ValueError("scales must be a non-empty list of non-negative numbers")
        if not self.caps or min(self.caps) <= 0:
            raise ValueError("caps must be a non-empty list of positive numbers")
        if not self.novelty_scales or min(self.novelty_scales) <= 0:
            raise ValueError("novelty_scales must be a non-empty list of positive numbers (inf allowed)")


@dataclass(frozen=True)
class PriorFit:
    """A database's kernel weights and prior strength (:func:`fit_prior`): the fitted scale
    and cap (empirical Bayes), the strength they give the configured rule, the report
    of how they were chosen (validation objects, the search's best combinations, both fits'
    likelihood curves; JSON-able), and the novelty gate (squared psi distance)."""

    weights: KernelWeights
    strength: PriorStrength
    fitted_scale: float
    fitted_cap: float
    fitted_novelty_scale: float
    report: dict
    gate: float = float("inf")

    def apply(self, config: PlanConfig) -> PlanConfig:
        """config with these weights and this strength."""
        return dataclasses.replace(config, weights=self.weights, strength=self.strength)


def validation_names(db, count: int, seed: int) -> list[str]:
    """Database objects for fitting the prior, round-robin over categories, seeded."""
    rng = np.random.default_rng(stream_seed(seed, "converge", "validation"))
    by_cat: dict[str, list[str]] = {}
    for name, cat in zip(db.names, db.categories):
        by_cat.setdefault(cat, []).append(name)
    pools = [list(rng.permutation(by_cat[c])) for c in sorted(by_cat)]
    out: list[str] = []
    while len(out) < min(count, len(db.names)):
        for pool in pools:
            if pool and len(out) < count:
                out.append(str(pool.pop()))
    return out


def fit_prior(db, config: PriorFitConfig = PriorFitConfig(), progress=None) -> PriorFit:
    """Choose a database's kernel weights (grid search, Section IV-C) and the parameters of its
    prior-strength rules (empirical Bayes: ``planning.priors.fit_prior_scale`` and
    ``fit_prior_cap``) on its own objects: each validation object gets the prior from its
    n_neighbours nearest others, and, for the cap fit, also from its n_neighbours nearest
    objects of other categories (``hold_out_categories``). progress: an optional wrapper for
    the iterable of validation objects of the weight search (e.g. tqdm)."""
    cache: dict[str, PriorObject] = {}

    def prior(name: str) -> PriorObject:
        if name not in cache:
            cache[name] = prior_object(db, name, config.objective)
        return cache[name]

    pool = set(config.among) if config.among else set(db.names)
    items, held_out = [], []
    names = validation_names(db, config.validation_objects, config.seed)
    for name in names:
        own = prior(name)
        pf = own.successes / np.maximum(own.trials, 1)
        found = db.nearest(own.shape, config.n_neighbours, exclude=(name,), among=tuple(sorted(pool)))
        items.append(ValidationObject(name, own.features, own.shape, pf, [prior(m) for m, _ in found], own.trials))
        if config.hold_out_categories:
            others = tuple(sorted(m for m in pool if db.category(m) != db.category(name)))
            if others:
                found = db.nearest(own.shape, config.n_neighbours, among=others)
                held_out.append(ValidationObject(name, own.features, own.shape, pf, [prior(m) for m, _ in found],
                                                 own.trials))
    report: dict = {"validation": names, "searched": config.search_weights, "held_out_categories": len(held_out),
                    "objective": config.objective}
    weights = config.weights
    if config.search_weights:
        search = select_weights(items, config.grid, max_grasps=config.search_grasps, seed=config.seed,
                                progress=progress)
        weights = search.best
        ranked = sorted(search.tried, key=lambda x: -x[1])
        report |= {"score": search.score,
                   "top": [{"weights": w.as_dict(), "log_likelihood": s} for w, s in ranked[:10]]}
    scale = fit_prior_scale(items, weights, config.scales, max_grasps=config.search_grasps, seed=config.seed)
    cap = fit_prior_cap(items + held_out, weights, config.caps, config.novelty_scales,
                        max_grasps=config.search_grasps, seed=config.seed)
    report["scale_fit"] = {"best": scale.best, "beta_binomial_log_likelihood": scale.score,
                           "tried": [{"scale": c, "log_likelihood": v} for c, v in scale.tried]}
    report["cap_fit"] = {"best": cap.cap, "novelty_scale": cap.novelty_scale, "beta_binomial_log_likelihood": cap.score,
                         "tried": [{"cap": c, "novelty_scale": d0, "log_likelihood": v} for c, d0, v in cap.tried]}
    spacing = nearest_spacing(db)
    gate = config.gate_multiple * spacing if np.isfinite(config.gate_multiple) and spacing > 0 else float("inf")
    report["gate"] = {"multiple": config.gate_multiple, "median_nearest_distance": spacing, "gate": gate}
    strength = dataclasses.replace(config.strength, gate=gate)
    if strength.rule == "scaled":
        strength = dataclasses.replace(strength, scale=scale.best)
    elif strength.rule == "capped":
        strength = dataclasses.replace(strength, scale=1.0, cap=cap.cap, novelty_scale=cap.novelty_scale)
    return PriorFit(weights, strength, scale.best, cap.cap, cap.novelty_scale, report, gate)


def nearest_spacing(db) -> float:
    """The median over a database's objects of the squared psi distance to their nearest other
    object: the scale of "near" in its psi space (0 for a database of fewer than two objects)."""
    if len(db) < 2:
        return 0.0
    return float(np.median([db.neighbours(name, 1)[0][1] for name in db.names]))

"""The convergence experiments of the paper's Figs. 8 and 9 (`dexsim converge CONFIG`).

For held-out test objects it runs uniform allocation, Thompson sampling and Dex-Net 1.0
(correlated Thompson sampling with CCBP priors from the N_n nearest of 0, 15, 150, 1,500
prior objects) for many trials, and reports the normalised P_F of the returned grasp
(its brute-force P_F over the best brute-force P_F among the candidates) against
iteration, with bootstrap intervals over objects.

The test objects are new: corpus objects of the database's categories with indices the
database does not hold (for each of the ``test.corpus_seeds``), objects of categories it
does not hold at all (the drill, the paper's shape with no near neighbour), and any mesh
files of ``test.paths``. Each is prepared, sampled and labelled exactly as the database's
objects are (its config, seed and noise; mesh files at their true size unless
``test.rescale``), and embedded with the database's shape model. The prior objects are
nested random subsets of the database. The kernel weights and the prior strength are
chosen on database objects (``planning.planner.fit_prior``: the grid search of Section
IV-C and the empirical-Bayes fits), and the priors are built exactly as the planner
builds them (``planning.planner.neighbour_sums``, ``planning.priors.strength_prior``).

Stages, each resumable (a rerun redoes only what is missing):

1. ``weights.json``: the fitted prior (or the configured weights) and the fitted strengths.
2. ``objects/<name>/setup.npz``: per test object, the brute-force closure of draws
   0..truth_draws-1 of its candidates (the bandits' n-th pull of grasp k is draw n, as in
   ``dexsim label``), the kernel sums of its prior per prior size and the K x K kernel.
3. ``chunks/runs/<object>__<method>.parquet``: every trial's returned grasp per iteration.
4. ``curves.csv``, ``iterations.csv``, ``curves.png``, ``summary.json`` rebuilt from 2-3.

Stages 2 and 3 run through the stage runner (experiments.run.stages) on one executor for the
whole run (``executor``); the folder is locked while the experiment writes it.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from experiments.run.config import ConfigError, build, to_dict
from experiments.run.executors import Executor, ExecutorConfig, Task
from experiments.run.objects import (ObjectSource, corpus_sources, load_manifest, prepare_source, sources_from_paths,
                                     unique_names)
from experiments.run.stages import SILENT, Reporter, TaskFailure, run_stage
from experiments.run.store import RunFolderError, RunStore, atomic_write_bytes, atomic_write_json, atomic_write_text
from planning.bandits import BanditConfig, Beliefs, TableOracle, bandit_rng, normalised_pf, run_bandit
from planning.choices import check_choices
from planning.noise import stream_seed
from planning.planner import DEFAULT_GATE_MULTIPLE, PriorFitConfig, fit_prior, nearest_neighbours, neighbour_sums
from planning.priors import (DEFAULT_CAPS, DEFAULT_NOVELTY_SCALES, DEFAULT_SCALES, BeyondGate, KernelWeights,
                             PriorStrength, WeightGrid, kernel_matrix, strength_prior)

BASELINES = ("uniform", "thompson", "bayes_ucb")
log = logging.getLogger(__name__)
_DEXNET = re.compile(r"^dexnet_(\d+)(_fitted|_capped|_nogate)?$")
LEVELS = (0.90, 0.95)
RULES = ("lcb", "mean")
GROUPS = ("known categories", "novel categories", "mesh files")
BOOTSTRAP_REPS = 1000


@dataclass(frozen=True)
class SplitConfig:
    """Test objects: per_category new corpus objects of each database category (indices
    from first_index on; categories: restrict to these, empty: all corpus categories in the
    database) and novel_per_category (default: per_category) objects of each novel category
    (corpus categories the database must not hold), for each corpus seed of corpus_seeds
    (seed 0 keeps the corpus names, e.g. "drill_1000"; seed s > 0 appends "_s<s>"); plus
    the mesh files of paths (files, folders of mesh files, or TOML manifests such as
    assets/objects.toml), their coordinates times scale (manifests give their own), kept at
    their true size unless rescale (then shrunk to fit the gripper as the database does)."""

    per_category: int = 1
    categories: tuple[str, ...] = ()
    novel_categories: tuple[str, ...] = ("drill",)
    novel_per_category: int | None = None
    first_index: int = 1000
    corpus_seeds: tuple[int, ...] = (0,)
    paths: tuple[str, ...] = ()
    scale: float = 1.0
    rescale: bool = False

    def __post_init__(self) -> None:
        if self.per_category < 0 or (self.novel_per_category is not None and self.novel_per_category < 0):
            raise ValueError("per_category and novel_per_category must be non-negative")
        if not self.corpus_seeds or len(set(self.corpus_seeds)) != len(self.corpus_seeds) \
                or min(self.corpus_seeds) < 0:
            raise ValueError("corpus_seeds must be a non-empty list of distinct non-negative seeds")
        if not self.scale > 0:
            raise ValueError(f"scale must be positive, got {self.scale}")


@dataclass(frozen=True)
class ConvergeConfig:
    """database: the folder or file of ``dexsim db build``. methods: "uniform", "thompson",
    "bayes_ucb" (independent arms) and "dexnet_<n>" (correlated Thompson sampling, prior
    from the n_neighbours nearest of n prior objects; n = 0: no prior, correlated updates
    only) with the prior's strength: "dexnet_<n>" the paper's kernel sums times prior_scale
    (1: the paper), "dexnet_<n>_fitted" times the empirical-Bayes scale, "dexnet_<n>_capped"
    at most prior_cap pseudo-observations per grasp (empty: the empirical-Bayes cap, falling
    with the object's psi distance to its nearest prior object by the fitted novelty scale;
    see planning.priors.PriorStrength); "_fitted" and "_capped" take the novelty gate gate_multiple,
    none by default: an object whose nearest prior object lies farther than gate_multiple times the
    database's median nearest-neighbour distance gets no prior and is planned as beyond_gate says
    ("thompson": independent Thompson sampling; "correlated": the correlated bandit, no prior);
    "dexnet_<n>_nogate" is "_capped" never gated, "dexnet_<n>" never gated either.
    gate_multiples: candidate gates whose effect ``gates.csv`` reports (each ungated dexnet method
    of the largest prior with, beyond the gate, the curve of "thompson" or of "dexnet_0" as
    beyond_gate says; needs that method). truth_draws: brute-force
    draws per grasp (at least n_iterations, so no arm runs out). scales, caps,
    novelty_scales: candidates of the fits. weights: used as given when search_weights is
    false. validation_objects: database objects (across categories) the weights and
    strengths are fitted on; search_grasps: grasps sampled from each. figure_categories: categories whose test
    objects get their own panels (the paper's figures). margin_from: the first budget at
    which the novel-category target (never worse than Thompson sampling beyond its
    interval) is checked (none past n_iterations)."""

    database: str = "results/db"
    seed: int = 0
    n_trials: int = 25
    n_iterations: int = 2000
    methods: tuple[str, ...] = ("uniform", "thompson", "dexnet_0", "dexnet_15", "dexnet_150", "dexnet_1500")
    n_neighbours: int = 10
    truth_draws: int = 2000
    prior_scale: float = 1.0
    prior_cap: float | None = None
    scales: tuple[float, ...] = DEFAULT_SCALES
    caps: tuple[float, ...] = DEFAULT_CAPS
    novelty_scales: tuple[float, ...] = DEFAULT_NOVELTY_SCALES
    confidence: float = 0.75
    test: SplitConfig = field(default_factory=SplitConfig)
    search_weights: bool = True
    weights: KernelWeights = field(default_factory=KernelWeights)
    grid: WeightGrid = field(default_factory=WeightGrid)
    validation_objects: int = 20
    search_grasps: int = 64
    figure_categories: tuple[str, ...] = ()
    margin_from: int = 100
    gate_multiple: float = DEFAULT_GATE_MULTIPLE
    gate_multiples: tuple[float, ...] = ()
    beyond_gate: BeyondGate = PriorStrength().beyond_gate
    executor: ExecutorConfig = field(default_factory=lambda: ExecutorConfig(kind="pool", workers=2))

    def __post_init__(self) -> None:
        for m in self.methods:
            if m not in BASELINES and not _DEXNET.match(m):
                raise ValueError(f"unknown method {m!r} (use {', '.join(BASELINES)}, dexnet_<n>, dexnet_<n>_fitted "
                                 "or dexnet_<n>_capped)")
        if len(set(self.methods)) != len(self.methods) or not self.methods:
            raise ValueError("methods must be a non-empty list without repeats")
        if self.n_trials < 1 or self.n_iterations < 1:
            raise ValueError("n_trials and n_iterations must be at least 1")
        if self.truth_draws < self.n_iterations:
            raise ValueError(f"truth_draws ({self.truth_draws}) must be at least n_iterations ({self.n_iterations})")
        if self.n_neighbours < 1:
            raise ValueError("n_neighbours must be at least 1")
        if not self.prior_scale >= 0 or not self.scales or min(self.scales) < 0:
            raise ValueError("prior_scale and every candidate in scales must be non-negative")
        if (self.prior_cap is not None and not self.prior_cap > 0) or not self.caps or min(self.caps) <= 0:
            raise ValueError("prior_cap and every candidate in caps must be positive")
        if self.margin_from < 0:
            raise ValueError(f"margin_from must be non-negative, got {self.margin_from}")
        if not self.gate_multiple > 0 or any(not g > 0 for g in self.gate_multiples):
            raise ValueError("gate_multiple and every gate_multiples must be positive (inf: no gate)")
        check_choices(self, "converge")
        if self.gate_multiples and self.fallback_method not in self.methods:
            raise ValueError(f"gate_multiples with beyond_gate = {self.beyond_gate!r} needs the method "
                             f"{self.fallback_method} (the curve beyond a gate)")

    @property
    def fallback_method(self) -> str:
        """The method whose curve an object beyond a gate follows."""
        return "thompson" if self.beyond_gate == "thompson" else "dexnet_0"

    @property
    def prior_sizes(self) -> list[int]:
        return sorted({int(_DEXNET.match(m).group(1)) for m in self.methods if _DEXNET.match(m)})


@dataclass(frozen=True)
class TestObject:
    """A test object: where it comes from (a corpus object or a file) and how it stands to the database."""

    source: ObjectSource
    kind: str
    """"known" (its category is in the database), "novel" (a corpus category the database does
    not hold) or "file"."""

    @property
    def name(self) -> str:
        return self.source.name

    @property
    def category(self) -> str:
        return self.source.category

    @property
    def corpus_seed(self) -> int:
        return self.source.corpus_seed

    @property
    def novel(self) -> bool:
        return self.kind == "novel"


def method_label(method: str) -> str:
    m = _DEXNET.match(method)
    if m:
        suffix = {"_fitted": " (fitted strength)", "_capped": " (capped strength)",
                  "_nogate": " (capped strength, no gate)"}.get(m.group(2) or "", "")
        return f"Dex-Net 1.0, {m.group(1)} prior objects{suffix}"
    return {"uniform": "uniform allocation", "thompson": "Thompson sampling", "bayes_ucb": "Bayes-UCB"}[method]


def _file_objects(split: SplitConfig) -> list[TestObject]:
    """The mesh files of test.paths (files, folders, manifests), with unique names."""
    sources = []
    for raw in split.paths:
        p = Path(raw)
        if not p.exists():
            raise ConfigError(f"test.paths: {raw}: no such file or folder")
        if p.suffix == ".toml":
            sources += load_manifest(p)
            continue
        found = sources_from_paths([p], split.scale)
        if not found:
            raise ConfigError(f"test.paths: {raw}: no mesh files in this folder")
        sources += found
    return [TestObject(dataclasses.replace(s, category=s.category or "file"), "file") for s in unique_names(sources)]


def select_test_objects(db, split: SplitConfig) -> list[TestObject]:
    """The test objects of a split against a database (names never in the database)."""
    from planning.corpus import CATEGORY_NAMES
    held = set(db.categories)
    known = [c for c in CATEGORY_NAMES if c in held and (not split.categories or c in split.categories)]
    for c in split.novel_categories:
        if c not in CATEGORY_NAMES:
            raise ConfigError(f"test.novel_categories: {c!r} is not a corpus category")
        if c in held:
            raise ConfigError(f"test.novel_categories: the database holds {c!r} objects, so it is not novel")
    unknown = sorted(set(split.categories) - set(CATEGORY_NAMES))
    if unknown:
        raise ConfigError(f"test.categories: not corpus categories: {', '.join(unknown)}")
    novel_count = split.per_category if split.novel_per_category is None else split.novel_per_category
    out = []
    for seed in split.corpus_seeds:
        out += [TestObject(s, "known") for s in corpus_sources(known, split.per_category, split.first_index, [seed])]
        out += [TestObject(s, "novel") for s in corpus_sources(split.novel_categories, novel_count, split.first_index,
                                                                [seed])]
    out += _file_objects(split)
    names = [t.name for t in out]
    clash = [n for n in names if n in set(db.names)]
    if clash:
        raise ConfigError(f"test objects {', '.join(clash)} are in the database; raise test.first_index "
                          "(or rename the mesh files)")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"test objects named twice: {', '.join(repeated)}")
    return out


def prior_subsets(db, sizes: list[int], seed: int) -> tuple[dict[int, list[str]], list[str]]:
    """Nested random subsets of the database's objects for each prior size (capped at its
    size), and notes about sizes that had to be capped."""
    rng = np.random.default_rng(stream_seed(seed, "converge", "prior_subsets"))
    order = [db.names[i] for i in rng.permutation(len(db.names))]
    notes = [f"{n} prior objects requested, the database has {len(order)}" for n in sizes if n > len(order)]
    return {n: order[:min(n, len(order))] for n in sizes}, notes


def choose_weights(db, config: ConvergeConfig, progress: bool) -> tuple[KernelWeights, dict]:
    """The kernel weights (the configured ones, or the grid search on validation objects) and
    the fitted prior scale and cap (``planning.planner.fit_prior``). A validation object's
    prior comes from its n_neighbours nearest among the largest prior subset, itself excluded.
    Returns the weights and the record for weights.json."""
    subsets, _ = prior_subsets(db, config.prior_sizes or [len(db.names)], config.seed)
    among = subsets[max(subsets)] if subsets else db.names
    cal_config = PriorFitConfig(validation_objects=config.validation_objects, n_neighbours=config.n_neighbours,
                                   among=tuple(among), search_weights=config.search_weights, weights=config.weights,
                                   grid=config.grid, search_grasps=config.search_grasps, scales=config.scales,
                                   caps=config.caps, novelty_scales=config.novelty_scales, seed=config.seed,
                                   gate_multiple=config.gate_multiple)
    cal = fit_prior(db, cal_config, progress=lambda it: tqdm(it, desc="weight search", unit="object",
                                                             disable=not progress))
    return cal.weights, {"weights": cal.weights.as_dict(), "prior_scale_fitted": cal.fitted_scale,
                         "prior_cap_fitted": cal.fitted_cap, "prior_novelty_scale_fitted": cal.fitted_novelty_scale,
                         "prior_gate_fitted": cal.gate,
                         **cal.report}


def method_strength(method: str, config: ConvergeConfig, fitted: dict) -> PriorStrength:
    """The prior-strength rule of a dexnet method (fitted: weights.json's record)."""
    suffix = _DEXNET.match(method).group(2) or ""
    gate = fitted.get("prior_gate_fitted", float("inf")) if suffix in ("_fitted", "_capped") else float("inf")
    if suffix == "_fitted":
        return PriorStrength("scaled", scale=fitted["prior_scale_fitted"], gate=gate, beyond_gate=config.beyond_gate)
    if suffix in ("_capped", "_nogate"):
        if config.prior_cap is not None:
            return PriorStrength("capped", scale=1.0, cap=config.prior_cap, gate=gate, beyond_gate=config.beyond_gate)
        return PriorStrength("capped", scale=1.0, cap=fitted["prior_cap_fitted"],
                             novelty_scale=fitted["prior_novelty_scale_fitted"], gate=gate,
                             beyond_gate=config.beyond_gate)
    return PriorStrength("paper") if config.prior_scale == 1.0 else PriorStrength("scaled", scale=config.prior_scale)


def _prepare_test_object(test: TestObject, split: SplitConfig, dbc):
    """A test object prepared as the database's objects are (mesh files at their true size
    unless split.rescale)."""
    base = dbc.prepare if test.source.generated else dataclasses.replace(dbc.prepare, rescale=split.rescale)
    return prepare_source(test.source, base)


def setup_object(db_path: str, test: TestObject, config_json: str, weights_json: str, out_path: str) -> dict:
    """Stage 2 for one test object (a pool task): prepare, sample, label by brute force,
    embed, build the prior sums and the kernel; writes out_path (npz) atomically."""
    from planning.database import GraspDatabase
    from planning.features import grasp_features
    from planning.pf import estimate_pf
    from planning.planner import candidate_grasps
    from planning.shape.model import shape_feature

    config = build(ConvergeConfig, json.loads(config_json))
    fitted = json.loads(weights_json)
    weights = KernelWeights(**fitted["weights"])
    start = time.perf_counter()
    with GraspDatabase.open(db_path) as db:
        dbc = db.config
        obj = _prepare_test_object(test, config.test, dbc)
        grasps = candidate_grasps(obj, db)
        closure = np.concatenate([estimate_pf(obj, grasps, dbc.noise, dbc.seed, min(250, config.truth_draws - first),
                                              dbc.friction, first_draw=first)[1].closure
                                  for first in range(0, config.truth_draws, 250)], axis=1)
        features = grasp_features(obj, grasps)
        psi = shape_feature(obj, db.shape_model)
        subsets, _ = prior_subsets(db, config.prior_sizes, config.seed)
        arrays = {"closure": np.packbits(closure, axis=1), "n_draws": np.array(closure.shape[1]),
                  "pf": closure.mean(axis=1), "psi": psi, "kernel": kernel_matrix(features, features, weights)}
        neighbours, quality, cache = {}, {}, {}
        for n, among in subsets.items():
            found = nearest_neighbours(db, psi, config.n_neighbours, among) if among else ()
            succ, fail = neighbour_sums(db, features, psi, found, weights, cache)
            nearest = found[0].distance if found else 0.0
            arrays[f"succ_{n}"], arrays[f"fail_{n}"], arrays[f"nearest_{n}"] = succ, fail, np.array(nearest)
            neighbours[n] = [(nb.name, nb.category, nb.distance) for nb in found]
            for method in config.methods:
                m = _DEXNET.match(method)
                if m and int(m.group(1)) == n:
                    prior = strength_prior(succ, fail, method_strength(method, config, fitted), nearest_distance=nearest)
                    quality[method] = _prior_quality(prior, arrays["pf"], config.confidence)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(out_path, buf.getvalue())
    return {"object": test.name, "category": test.category, "kind": test.kind, "novel": test.novel,
            "corpus_seed": test.corpus_seed, "source": obj.source, "n_grasps": len(grasps),
            "extents_m": [float(e) for e in obj.extents], "notes": list(obj.notes),
            "pf_max": float(arrays["pf"].max()), "pf_mean": float(arrays["pf"].mean()),
            "neighbours": {str(n): v for n, v in neighbours.items()},
            "priors": quality, "seconds": time.perf_counter() - start}


def _prior_quality(prior: Beliefs, pf: np.ndarray, confidence: float) -> dict:
    """How informative and how right a prior is: its mean pseudo-observations per grasp
    (alpha + beta - 2), the correlation of its means with the brute-force P_F, and the
    normalised P_F of the grasp it returns before any evaluation."""
    from scipy.special import betaincinv
    mean = prior.mean
    corr = float(np.corrcoef(mean, pf)[0, 1]) if mean.std() > 0 and pf.std() > 0 else float("nan")
    best = int(np.argmax(betaincinv(prior.alpha, prior.beta, 1.0 - confidence)))
    return {"pseudo_observations": float(np.mean(prior.alpha + prior.beta - 2.0)), "mean_vs_pf_correlation": corr,
            "returned_npf": float(pf[best] / pf.max()) if pf.max() > 0 else float("nan")}


def _load_setup(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["closure"] = np.unpackbits(data["closure"], axis=1, count=int(data["n_draws"])).astype(bool)
    return data


def run_method(setup_path: str, name: str, method: str, config_json: str, weights_json: str) -> pa.Table:
    """Stage 3 for one (object, method) (a pool task): every trial, returned grasp per iteration."""
    config = build(ConvergeConfig, json.loads(config_json))
    data = _load_setup(setup_path)
    k = len(data["pf"])
    m = _DEXNET.match(method)
    policy = "thompson" if m else method
    prior = kernel = None
    if m:
        n = int(m.group(1))
        strength = method_strength(method, config, json.loads(weights_json))
        nearest = float(data[f"nearest_{n}"])
        if strength.uncorrelated(nearest):
            policy = "thompson"                       # independent arms: no prior, no kernel
        else:
            prior = strength_prior(data[f"succ_{n}"], data[f"fail_{n}"], strength, nearest_distance=nearest)
            kernel = data["kernel"]
    cfg = BanditConfig(policy=policy, n_iterations=config.n_iterations, confidence=config.confidence)
    oracle = TableOracle(data["closure"])
    rows = {"object": [], "method": [], "trial": [], "best_lcb": [], "best_mean": []}
    for trial in range(config.n_trials):
        trace = run_bandit(oracle, k, cfg, bandit_rng(config.seed, name, trial), prior=prior, kernel=kernel)
        rows["object"].append(name)
        rows["method"].append(method)
        rows["trial"].append(trial)
        rows["best_lcb"].append(trace.best_lcb.astype(np.int16))
        rows["best_mean"].append(trace.best_mean.astype(np.int16))
    return pa.table({"object": rows["object"], "method": rows["method"], "trial": pa.array(rows["trial"], pa.int32()),
                     "best_lcb": pa.array(rows["best_lcb"], pa.list_(pa.int16())),
                     "best_mean": pa.array(rows["best_mean"], pa.list_(pa.int16()))})


def iterations_to(curve: np.ndarray, level: float) -> int:
    """First iteration t (0 = the prior alone) at which a curve reaches level; -1 if never."""
    hit = np.flatnonzero(np.asarray(curve) >= level - 1e-12)
    return int(hit[0]) if hit.size else -1


def _first_hits(curves: np.ndarray, level: np.ndarray | float) -> np.ndarray:
    """iterations_to for each row of curves (R, T + 1) (level: scalar or (R,)); -1 if never."""
    hit = curves >= np.asarray(level, dtype=float).reshape(-1, 1) - 1e-12
    return np.where(hit.any(axis=1), hit.argmax(axis=1), -1)


def _speedup(reference: np.ndarray, own: np.ndarray, never: int) -> np.ndarray:
    """max(reference, 1) / max(own, 1) with "never reached" (-1) counted as never (T + 1)."""
    ref = np.where(reference < 0, never, np.maximum(reference, 1))
    return ref / np.where(own < 0, never, np.maximum(own, 1))


def _interval(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.percentile(samples, 2.5, axis=0), np.percentile(samples, 97.5, axis=0)


def summarise_curves(npf: dict[tuple[str, str], np.ndarray], groups: dict[str, list[str]],
                     methods: tuple[str, ...], margin_from: int = 100, reps: int = BOOTSTRAP_REPS,
                     seed: int = 0) -> tuple[list[dict], list[dict]]:
    """Mean curves, iteration counts and their 95 % bootstrap intervals per group of objects.

    npf: {(object, method): (R, T + 1)} normalised P_F of one rule; groups: {group: objects}.
    Objects are averaged over trials first, so each object counts once; intervals resample
    objects (trials, for a group of one object), the same resamples for every method, so
    that differences between methods are paired. Returns the curve rows (group, method,
    iteration, mean, sem, low, high, n_objects) and the iteration rows: first (iteration 1),
    final, iterations to 90 / 95 %, iterations to Thompson sampling's final value and the
    speed-up over it, the speed-up to 90 % over Thompson sampling (never reached counts as
    T + 1), each with its interval, and the worst margin from iteration margin_from on of the
    method's mean over the lower end of Thompson sampling's interval (negative: worse than
    Thompson sampling beyond its interval) with the iteration where it is worst.
    """
    curves, iters = [], []
    rng = np.random.default_rng(seed)
    for group, names in groups.items():
        per = {m: [npf[(o, m)] for o in names if (o, m) in npf] for m in methods}
        per = {m: v for m, v in per.items() if v}
        if not per:
            continue
        n_units = {m: (len(v) if len(v) > 1 else len(v[0])) for m, v in per.items()}
        counts = {}
        for size in sorted(set(n_units.values())):
            counts[size] = rng.multinomial(size, np.full(size, 1.0 / size), size=reps) / size
        means, boot = {}, {}
        for method, runs in per.items():
            # Average over trials within an object first; the spread is across objects, or
            # across trials for a single object.
            spread = np.stack([r.mean(axis=0) for r in runs]) if len(runs) > 1 else runs[0]
            mean = spread.mean(axis=0)
            sem = spread.std(axis=0, ddof=1) / np.sqrt(len(spread)) if len(spread) > 1 else np.zeros_like(mean)
            samples = counts[n_units[method]] @ spread
            low, high = _interval(samples)
            means[method], boot[method] = mean, samples
            curves += [{"group": group, "method": method, "iteration": t, "mean": float(mean[t]), "sem": float(sem[t]),
                        "low": float(low[t]), "high": float(high[t]), "n_objects": len(runs)}
                       for t in range(len(mean))]
        ts = means.get("thompson")
        ts_final = ts[-1] if ts is not None else None
        ts_iters = iterations_to(ts, ts_final) if ts is not None else -1
        for method, mean in means.items():
            samples = boot[method]
            never = samples.shape[1]
            row = {"group": group, "method": method, "n_objects": len(per[method]), "prior_only": float(mean[0]),
                   "first": float(mean[1]) if len(mean) > 1 else float("nan"), "final": float(mean[-1])}
            lo, hi = _interval(samples[:, [1 if len(mean) > 1 else 0, -1]])
            row |= {"first_low": float(lo[0]), "first_high": float(hi[0]), "final_low": float(lo[1]),
                    "final_high": float(hi[1])}
            for level in LEVELS:
                key = f"iterations_to_{int(level * 100)}"
                row[key] = iterations_to(mean, level)
                hits = _first_hits(samples, level)
                reached = np.where(hits < 0, never, hits)
                row[f"{key}_low"], row[f"{key}_high"] = (int(np.percentile(reached, 2.5)),
                                                         int(np.percentile(reached, 97.5)))
            if ts is not None:
                own = iterations_to(mean, ts_final)
                row["iterations_to_thompson_final"] = own
                # A method already there before any evaluation (own = 0) is counted as needing one.
                row["speedup_vs_thompson"] = max(ts_iters, 1) / max(own, 1) if own >= 0 else float("nan")
                speed = _speedup(_first_hits(boot["thompson"], LEVELS[0]), _first_hits(samples, LEVELS[0]), never)
                row["speedup_to_90"] = float(_speedup(np.array([iterations_to(ts, LEVELS[0])]),
                                                      np.array([iterations_to(mean, LEVELS[0])]), never)[0])
                row["speedup_to_90_low"], row["speedup_to_90_high"] = (float(np.percentile(speed, 2.5)),
                                                                       float(np.percentile(speed, 97.5)))
                ts_low = _interval(boot["thompson"])[0]
                margin = mean[margin_from:] - ts_low[margin_from:]
                if margin.size:
                    row["margin_vs_thompson_low"] = float(margin.min())
                    row["margin_worst_at"] = margin_from + int(np.argmin(margin))
            iters.append(row)
    return curves, iters


def plot_curves(curves: list[dict], panels: list[str], methods: tuple[str, ...], path: Path, titles: dict) -> None:
    """One panel per group: mean normalised P_F against iteration (log axis), with its 95 %
    bootstrap interval."""
    from matplotlib.figure import Figure
    panels = [p for p in panels if any(c["group"] == p for c in curves)]
    cols = min(2, len(panels))
    rows = -(-len(panels) // cols)
    fig = Figure(figsize=(6.5 * cols, 4.2 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, group in zip(axes.flat, panels):
        for method in methods:
            pts = [c for c in curves if c["group"] == group and c["method"] == method and c["iteration"] >= 1]
            if not pts:
                continue
            t = np.array([c["iteration"] for c in pts])
            m = np.array([c["mean"] for c in pts])
            line, = ax.plot(t, m, label=method_label(method), lw=1.6)
            ax.fill_between(t, [c["low"] for c in pts], [c["high"] for c in pts], color=line.get_color(),
                            alpha=0.15, lw=0)
        ax.set_xscale("log")
        ax.set_ylim(0.0, 1.02)
        ax.axhline(0.9, color="0.6", lw=0.8, ls="--")
        ax.set_xlabel("iteration")
        ax.set_ylabel("normalised P_F of the returned grasp")
        ax.set_title(titles.get(group, group), fontsize=10)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())


def _csv(rows: list[dict]) -> str:
    import pandas as pd
    return pd.DataFrame(rows).to_csv(index=False, float_format="%.6g")


@dataclass
class ConvergeResult:
    folder: Path
    iterations: list[dict]
    targets: dict
    failures: list[TaskFailure]
    notes: list[str]
    seconds: float


def open_database(path: str | Path):
    """The database a convergence experiment draws its priors from. Raises RunFolderError."""
    from planning.database import GraspDatabase
    try:
        return GraspDatabase.open(path)
    except (FileNotFoundError, ValueError, OSError) as exc:
        raise RunFolderError(str(exc)) from None


def run_converge(config: ConvergeConfig, out: str | Path, reporter: Reporter = SILENT,
                 progress: bool = False) -> ConvergeResult:
    """Run (or resume) the experiment into folder out; see the module docstring."""
    start = time.perf_counter()
    db = open_database(config.database)
    # The executor decides where tasks run, never their numbers: a rerun may change it.
    pinned = {k: v for k, v in to_dict(config).items() if k != "executor"}
    with RunStore(out, "converge", {"converge": pinned}) as store, \
            Executor(config.executor, ray_temp_dir=store.folder / "ray") as executor:
        folder = store.folder
        config_json = json.dumps(to_dict(config))
        with db:
            tests = select_test_objects(db, config.test)
            _, notes = prior_subsets(db, config.prior_sizes, config.seed)
            weights_path = folder / "weights.json"
            if not weights_path.exists():
                _, record = choose_weights(db, config, progress)
                atomic_write_json(weights_path, record)
            fitted = json.loads(weights_path.read_text())
        db_path = str(db.path)
        weights_json = json.dumps({k: fitted.get(k, float("inf")) for k in (
            "weights", "prior_scale_fitted", "prior_cap_fitted", "prior_novelty_scale_fitted", "prior_gate_fitted")})

        def setup_path(name: str) -> Path:
            return folder / "objects" / name / "setup.npz"

        def info_path(name: str) -> Path:
            return folder / "objects" / name / "setup.json"

        setup_tasks = [Task(f"setup:{t.name}", setup_object, (db_path, t, config_json, weights_json,
                                                              str(setup_path(t.name))), labels={"object": t.name})
                       for t in tests]
        setup = run_stage(store, executor, "converge setup", setup_tasks,
                          lambda r: atomic_write_json(info_path(r.task.args[1].name), r.value), reporter,
                          unit="object",
                          is_done=lambda t: setup_path(t.args[1].name).exists() and info_path(t.args[1].name).exists())
        setups = {t.name: json.loads(info_path(t.name).read_text()) for t in tests if info_path(t.name).exists()}
        runs = [Task(f"{name}__{m}", run_method, (str(setup_path(name)), name, m, config_json, weights_json),
                     labels={"object": name, "variant": m})
                for name in [t.name for t in tests if t.name in setups] for m in config.methods]
        trials = run_stage(store, executor, "converge runs", runs,
                           lambda r: store.write_chunk("runs", r.task.id, r.value), reporter, unit="run",
                           is_done=lambda t: store.has_chunk("runs", t.id))
        failures = setup.failures + trials.failures
        iterations, targets = _report(store, config, tests, setups, fitted, notes, failures,
                                      time.perf_counter() - start)
    return ConvergeResult(folder, iterations, targets, failures, notes, time.perf_counter() - start)


def report_groups(tests: list[TestObject], usable: set[str], seeds: tuple[int, ...]) -> dict[str, list[str]]:
    """Pooled groups (known categories, novel categories, mesh files), the same per corpus
    seed when there are several ("known categories, seed 1"), and one group per object."""
    kinds = {"known": GROUPS[0], "novel": GROUPS[1], "file": GROUPS[2]}
    groups = {g: [t.name for t in tests if t.name in usable and kinds[t.kind] == g] for g in GROUPS}
    if len(seeds) > 1:
        for seed in seeds:
            for kind in ("known", "novel"):
                groups[f"{kinds[kind]}, seed {seed}"] = [t.name for t in tests if t.name in usable
                                                        and t.kind == kind and t.corpus_seed == seed]
    groups = {g: v for g, v in groups.items() if v}
    return groups | {t.name: [t.name] for t in tests if t.name in usable}


def _report(store: RunStore, config: ConvergeConfig, tests: list[TestObject], setups: dict, fitted: dict,
            notes: list[str], failures: list[TaskFailure], seconds: float) -> tuple[list[dict], dict]:
    folder = store.folder
    table = store.read_stage("runs", ["object", "method", "trial"])
    pf = {name: _load_setup(folder / "objects" / name / "setup.npz")["pf"] for name in setups}
    npf: dict[str, dict[tuple[str, str], np.ndarray]] = {rule: {} for rule in RULES}
    if table is not None:
        df = table.to_pandas()
        for (obj, method), part in df.groupby(["object", "method"], sort=True):
            if not pf[obj].max() > 0:
                continue
            for rule in RULES:
                npf[rule][(obj, method)] = np.stack([normalised_pf(np.asarray(b, dtype=np.int64), pf[obj])
                                                     for b in part[f"best_{rule}"]])
    usable = {t.name for t in tests if t.name in setups and pf[t.name].max() > 0}
    for t in tests:
        if t.name in setups and t.name not in usable:
            notes.append(f"{t.name}: no candidate grasp has P_F > 0, left out of the curves")
    groups = report_groups(tests, usable, config.test.corpus_seeds)
    curve_rows, iter_rows = [], []
    for rule in RULES:
        c, i = summarise_curves(npf[rule], groups, config.methods, config.margin_from, seed=config.seed)
        curve_rows += [r | {"rule": rule} for r in c]
        iter_rows += [r | {"rule": rule} for r in i]
    atomic_write_text(folder / "curves.csv", _csv(curve_rows))
    atomic_write_text(folder / "iterations.csv", _csv(iter_rows))
    if config.gate_multiples:
        nearest = {name: float(_load_setup(folder / "objects" / name / "setup.npz")[f"nearest_{max(config.prior_sizes)}"])
                   for name in usable}
        spacing = fitted.get("gate", {}).get("median_nearest_distance", float("nan"))
        atomic_write_text(folder / "gates.csv", _csv(gate_rows(npf["lcb"], groups, nearest, spacing, config, fitted)))
    failure_rows = [{"stage": f.stage, "object": f.labels.get("object", ""), "method": f.labels.get("variant", ""),
                     "reason": f.error} for f in failures]
    atomic_write_text(folder / "failures.csv", _csv(failure_rows) if failure_rows else "stage,object,method,reason\n")
    lcb_curves = [r for r in curve_rows if r["rule"] == "lcb"]
    pooled = [g for g in GROUPS if g in groups]
    singles = {groups[g][0] for g in pooled if len(groups[g]) == 1}
    panels = pooled + [t.name for t in tests if t.name in usable and t.name not in singles
                       and (t.category in config.figure_categories or t.novel)][:6]
    titles = {g: f"{g} ({len(v)} objects)" for g, v in groups.items() if len(v) > 1}
    if lcb_curves:
        plot_curves(lcb_curves, panels, config.methods, folder / "curves.png", titles)
    targets = _targets(iter_rows, config)
    summary = {"targets": targets, "n_test_objects": len(tests), "n_usable": len(usable), "n_trials": config.n_trials,
               "n_iterations": config.n_iterations, "weights": fitted["weights"],
               "prior_scale_fitted": fitted["prior_scale_fitted"], "prior_cap_fitted": fitted["prior_cap_fitted"],
               "prior_novelty_scale_fitted": fitted["prior_novelty_scale_fitted"],
               "notes": notes, "failures": failure_rows, "seconds_this_run": seconds,
               "objects": {n: {k: v for k, v in s.items() if k != "neighbours"} for n, s in setups.items()},
               "neighbours": {n: s.get("neighbours") for n, s in setups.items()}}
    atomic_write_json(folder / "summary.json", summary)
    return iter_rows, targets


def gate_rows(npf: dict[tuple[str, str], np.ndarray], groups: dict[str, list[str]], nearest: dict[str, float],
              spacing: float, config: ConvergeConfig, fitted: dict) -> list[dict]:
    """What each candidate novelty gate (config.gate_multiples, times the database's median
    nearest-neighbour distance ``spacing``) would give each ungated Dex-Net method of the largest
    prior (``fitted``: weights.json's record): its curve on the objects whose nearest prior object
    (``nearest``: squared psi distance) lies within the gate, beyond it the curve of
    config.fallback_method (Thompson sampling, or the correlated bandit without a prior), on the
    same trials. One row per (method, multiple) with the targets as _targets measures them on the
    pooled groups, and how many known and novel objects the gate turned away."""
    top = max(config.prior_sizes)
    bases = [m for m in config.methods if _DEXNET.match(m) and int(_DEXNET.match(m).group(1)) == top
             and not np.isfinite(method_strength(m, config, fitted).gate) and top > 0]
    pooled = {g: v for g, v in groups.items() if g in GROUPS[:2]}
    fallback = config.fallback_method
    rows = []
    for multiple in config.gate_multiples:
        gate = multiple * spacing
        gated = {(o, m): v for (o, m), v in npf.items() if m in ("thompson", fallback)}
        for base in bases:
            for o in nearest:
                source = base if nearest[o] <= gate else fallback
                if (o, source) in npf:
                    gated[(o, f"{base}@{multiple:g}")] = npf[(o, source)]
        methods = tuple(dict.fromkeys(("thompson", fallback, *(f"{b}@{multiple:g}" for b in bases))))
        _, iters = summarise_curves(gated, pooled, methods, config.margin_from, seed=config.seed)
        for base in bases:
            name = f"{base}@{multiple:g}"
            by_group = {r["group"]: r for r in iters if r["method"] == name}
            known, novel = by_group.get(GROUPS[0], {}), by_group.get(GROUPS[1], {})
            turned = {g: sum(nearest.get(o, 0.0) > gate for o in v) for g, v in pooled.items()}
            rows.append({"method": base, "gate_multiple": multiple, "gate": gate,
                         "known_gated": turned.get(GROUPS[0], 0), "novel_gated": turned.get(GROUPS[1], 0),
                         "known_first": known.get("first", np.nan), "known_first_low": known.get("first_low", np.nan),
                         "known_speedup_to_90": known.get("speedup_to_90", np.nan),
                         "known_speedup_to_90_low": known.get("speedup_to_90_low", np.nan),
                         "novel_final": novel.get("final", np.nan),
                         "novel_margin": novel.get("margin_vs_thompson_low", np.nan),
                         "novel_margin_at": novel.get("margin_worst_at", -1)})
    return rows


def _targets(iter_rows: list[dict], config: ConvergeConfig) -> dict:
    """The issue's targets, measured for every Dex-Net method with the most prior objects
    (published rule): on known categories mean normalised P_F >= 0.90 at iteration 1 and
    >= 2x fewer iterations than Thompson sampling to 90 %; on novel categories never below
    the lower end of Thompson sampling's interval from iteration margin_from on."""
    sizes = config.prior_sizes
    out = {}
    if not sizes:
        return out
    top = max(sizes)
    for method in [m for m in config.methods if _DEXNET.match(m) and int(_DEXNET.match(m).group(1)) == top]:
        rows = {r["group"]: r for r in iter_rows if r["rule"] == "lcb" and r["method"] == method}
        t = {}
        known = rows.get(GROUPS[0])
        if known is not None:
            t |= {"first_iteration": known["first"], "first_iteration_interval": [known["first_low"],
                                                                                 known["first_high"]],
                  "first_iteration_at_least_0.90": bool(known["first"] >= 0.90)}
            if "speedup_to_90" in known:
                t |= {"speedup_to_90": known["speedup_to_90"],
                      "speedup_to_90_interval": [known["speedup_to_90_low"], known["speedup_to_90_high"]],
                      "speedup_to_90_at_least_2": bool(known["speedup_to_90"] >= 2.0),
                      "speedup_vs_thompson_final": known["speedup_vs_thompson"]}
        novel = rows.get(GROUPS[1])
        if novel is not None and "margin_vs_thompson_low" in novel:
            t |= {"novel_margin_vs_thompson_low": novel["margin_vs_thompson_low"],
                  "novel_margin_worst_at": novel["margin_worst_at"],
                  "novel_never_worse_than_thompson": bool(novel["margin_vs_thompson_low"] >= 0.0)}
        if t:
            out[method] = t
    return out

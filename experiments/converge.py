"""The convergence experiments of the paper's Figs. 8 and 9 (`dexsim converge CONFIG`).

For held-out test objects it runs uniform allocation, Thompson sampling and Dex-Net 1.0
(correlated Thompson sampling with CCBP priors from the N_n nearest of 0, 15, 150, 1,500
prior objects) for many trials, and reports the normalised P_F of the returned grasp
(its brute-force P_F over the best brute-force P_F among the candidates) against
iteration.

The test objects are new: corpus objects of the database's categories with indices the
database does not hold, plus objects of categories it does not hold at all (the drill,
the paper's shape with no near neighbour). Each is prepared, sampled and labelled exactly
as the database's objects are (its config, seed and noise), and embedded with the
database's shape model. The prior objects are nested random subsets of the database.
The kernel weights are chosen by grid search on database objects (validation split),
each with the prior from its neighbours among the others (Section IV-C).

Stages, each resumable (a rerun redoes only what is missing):

1. ``weights.json``: the grid search (or the configured weights).
2. ``objects/<name>/setup.npz``: per test object, the candidate grasps, brute-force
   closure of draws 0..truth_draws-1 (the bandits' n-th pull of grasp k is draw n, as in
   ``dexsim label``), the CCBP prior per prior size and the K x K kernel.
3. ``chunks/runs/<object>__<method>.parquet``: every trial's returned grasp per iteration.
4. ``curves.csv``, ``iterations.csv``, ``curves.png``, ``summary.json`` rebuilt from 2-3.

Stages 2 and 3 run through the stage runner (experiments.stages) on one executor for the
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

from experiments.config import ConfigError, build, to_dict
from experiments.executors import Executor, ExecutorConfig, Task
from experiments.stages import SILENT, Reporter, TaskFailure, run_stage
from experiments.store import RunFolderError, RunStore, atomic_write_bytes, atomic_write_json, atomic_write_text
from planning.bandits import BanditConfig, Beliefs, TableOracle, bandit_rng, normalised_pf, run_bandit
from planning.grasp import AntipodalConfig
from planning.noise import stream_seed
from planning.priors import (DEFAULT_SCALES, KernelWeights, PriorObject, ValidationObject, WeightGrid,
                             fit_prior_scale, kernel_matrix, prior_sums, select_weights)

BASELINES = ("uniform", "thompson", "bayes_ucb")
log = logging.getLogger(__name__)
_DEXNET = re.compile(r"^dexnet_(\d+)(_fitted)?$")
LEVELS = (0.90, 0.95)
RULES = ("lcb", "mean")


@dataclass(frozen=True)
class SplitConfig:
    """Test objects: per_category new corpus objects of each database category (indices
    from first_index on, corpus seed corpus_seed; categories: restrict to these, empty: all
    corpus categories in the database), plus per_category objects of each novel category
    (corpus categories the database must not hold)."""

    per_category: int = 1
    categories: tuple[str, ...] = ()
    novel_categories: tuple[str, ...] = ("drill",)
    first_index: int = 1000
    corpus_seed: int = 0


@dataclass(frozen=True)
class ConvergeConfig:
    """database: the folder or file of ``dexsim db build``. methods: "uniform", "thompson",
    "bayes_ucb" (independent arms) and "dexnet_<n>" (correlated Thompson sampling, prior
    from the n_neighbours nearest of n prior objects; n = 0: no prior, correlated updates
    only); "dexnet_<n>_fitted" is the same with the prior's kernel sums scaled by the
    factor fitted on the validation objects (planning.priors.fit_prior_scale, an extension:
    the paper's prior can hold thousands of pseudo-observations per grasp). truth_draws:
    brute-force draws per grasp (at least n_iterations, so no arm runs out). prior_scale:
    the factor for "dexnet_<n>" (1: the paper); scales: the candidates of the fit. weights: used as given when
    search_weights is false. validation_objects: database objects (across categories) the
    weights are scored on; search_grasps: grasps sampled from each. figure_categories:
    categories whose test objects get their own panels (the paper's figures)."""

    database: str = "results/db"
    seed: int = 0
    n_trials: int = 25
    n_iterations: int = 2000
    methods: tuple[str, ...] = ("uniform", "thompson", "dexnet_0", "dexnet_15", "dexnet_150", "dexnet_1500")
    n_neighbours: int = 10
    truth_draws: int = 2000
    prior_scale: float = 1.0
    scales: tuple[float, ...] = DEFAULT_SCALES
    confidence: float = 0.75
    test: SplitConfig = field(default_factory=SplitConfig)
    search_weights: bool = True
    weights: KernelWeights = field(default_factory=KernelWeights)
    grid: WeightGrid = field(default_factory=WeightGrid)
    validation_objects: int = 20
    search_grasps: int = 64
    figure_categories: tuple[str, ...] = ()
    executor: ExecutorConfig = field(default_factory=lambda: ExecutorConfig(kind="pool", workers=2))

    def __post_init__(self) -> None:
        for m in self.methods:
            if m not in BASELINES and not _DEXNET.match(m):
                raise ValueError(f"unknown method {m!r} (use {', '.join(BASELINES)}, dexnet_<n> or dexnet_<n>_fitted)")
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

    @property
    def prior_sizes(self) -> list[int]:
        return sorted({int(_DEXNET.match(m).group(1)) for m in self.methods if _DEXNET.match(m)})

    @property
    def fits_scale(self) -> bool:
        return any(m.endswith("_fitted") for m in self.methods)


@dataclass(frozen=True)
class HeldOutObject:
    """A test object to generate: corpus category and index; novel: its category is not in the database."""

    name: str
    category: str
    index: int
    novel: bool


def method_label(method: str) -> str:
    m = _DEXNET.match(method)
    if m:
        return f"Dex-Net 1.0, {m.group(1)} prior objects" + (" (fitted strength)" if m.group(2) else "")
    return {"uniform": "uniform allocation", "thompson": "Thompson sampling", "bayes_ucb": "Bayes-UCB"}[method]


def select_test_objects(db, split: SplitConfig) -> list[HeldOutObject]:
    """The test objects of a split against a database (names never in the database)."""
    from planning.corpus import CATEGORY_NAMES, object_name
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
    out = [HeldOutObject(object_name(c, split.first_index + i), c, split.first_index + i, c in split.novel_categories)
           for c in [*known, *split.novel_categories] for i in range(split.per_category)]
    clash = [t.name for t in out if t.name in set(db.names)]
    if clash:
        raise ConfigError(f"test objects {', '.join(clash)} are in the database; raise test.first_index")
    return out


def prior_subsets(db, sizes: list[int], seed: int) -> tuple[dict[int, list[str]], list[str]]:
    """Nested random subsets of the database's objects for each prior size (capped at its
    size), and notes about sizes that had to be capped."""
    rng = np.random.default_rng(stream_seed(seed, "converge", "prior_subsets"))
    order = [db.names[i] for i in rng.permutation(len(db.names))]
    notes = [f"{n} prior objects requested, the database has {len(order)}" for n in sizes if n > len(order)]
    return {n: order[:min(n, len(order))] for n in sizes}, notes


def _prior_object(db, name: str) -> PriorObject:
    r = db.grasp_record(name)
    return PriorObject(name, r.features, db.psi(name), np.asarray(r.successes, dtype=float),
                       np.asarray(r.trials, dtype=float))


def validation_names(db, count: int, seed: int) -> list[str]:
    """Database objects for the weight search, round-robin over categories, seeded."""
    rng = np.random.default_rng(stream_seed(seed, "converge", "validation"))
    by_cat: dict[str, list[str]] = {}
    for name, cat in zip(db.names, db.categories):
        by_cat.setdefault(cat, []).append(name)
    pools = [list(rng.permutation(by_cat[c])) for c in sorted(by_cat)]
    out = []
    while len(out) < min(count, len(db.names)):
        for pool in pools:
            if pool and len(out) < count:
                out.append(str(pool.pop()))
    return out


def choose_weights(db, config: ConvergeConfig, progress: bool) -> tuple[KernelWeights, float | None, dict]:
    """The kernel weights (the configured ones, or the grid search on validation objects)
    and, for "_fitted" methods, the fitted prior scale. A validation object's prior comes
    from its n_neighbours nearest among the largest prior subset, itself excluded."""
    info: dict = {"searched": config.search_weights}
    items = []
    if config.search_weights or config.fits_scale:
        subsets, _ = prior_subsets(db, config.prior_sizes or [len(db.names)], config.seed)
        among = subsets[max(subsets)] if subsets else db.names
        for name in validation_names(db, config.validation_objects, config.seed):
            neighbours = [_prior_object(db, n) for n, _ in
                          db.nearest(db.psi(name), config.n_neighbours, exclude=(name,), among=among)]
            r = db.grasp_record(name)
            items.append(ValidationObject(name, r.features, db.psi(name), r.pf, neighbours, r.trials))
        info["validation"] = [i.name for i in items]
    weights = config.weights
    if config.search_weights:
        search = select_weights(items, config.grid, max_grasps=config.search_grasps, seed=config.seed,
                                progress=lambda it: tqdm(it, desc="weight search", unit="combo", disable=not progress))
        ranked = sorted(search.tried, key=lambda x: -x[1])
        weights = search.best
        info |= {"score": search.score,
                 "top": [{"weights": w.as_dict(), "log_likelihood": s} for w, s in ranked[:10]]}
    scale = None
    if config.fits_scale:
        fit = fit_prior_scale(items, weights, config.scales, max_grasps=config.search_grasps, seed=config.seed)
        scale = fit.best
        info["scale_fit"] = {"best": fit.best, "beta_binomial_log_likelihood": fit.score,
                             "tried": [{"scale": c, "log_likelihood": v} for c, v in fit.tried]}
    return weights, scale, info


def setup_object(db_path: str, test: HeldOutObject, config_json: str, weights_json: str,
                 fitted_scale: float | None, out_path: str) -> dict:
    """Stage 2 for one test object (a pool task): generate, prepare, sample, label by brute
    force, embed, build the priors and the kernel; writes out_path (npz) atomically."""
    from planning.corpus import generate
    from planning.database import GraspDatabase
    from planning.features import grasp_features
    from planning.grasp import sample_antipodal
    from planning.mesh import prepare_mesh
    from planning.pf import estimate_pf
    from planning.shape.model import shape_feature

    config = build(ConvergeConfig, json.loads(config_json))
    weights = KernelWeights(**json.loads(weights_json))
    start = time.perf_counter()
    with GraspDatabase.open(db_path) as db:
        dbc = db.config
        mesh = generate(test.category, test.index, seed=config.test.corpus_seed)
        source = f"corpus:{test.category}/{test.index}?seed={config.test.corpus_seed}"
        obj = prepare_mesh(mesh, test.name, dbc.prepare, source=source)
        grasps = sample_antipodal(obj, database_sampler(db), seed=stream_seed(dbc.seed, obj.name, "antipodal"))
        closure = np.concatenate([estimate_pf(obj, grasps, dbc.noise, dbc.seed, min(250, config.truth_draws - first),
                                              dbc.friction, first_draw=first)[1].closure
                                  for first in range(0, config.truth_draws, 250)], axis=1)
        features = grasp_features(obj, grasps)
        psi = shape_feature(obj, db.shape_model)
        subsets, _ = prior_subsets(db, config.prior_sizes, config.seed)
        arrays = {"closure": np.packbits(closure, axis=1), "n_draws": np.array(closure.shape[1]),
                  "pf": closure.mean(axis=1), "psi": psi, "kernel": kernel_matrix(features, features, weights)}
        neighbours, quality = {}, {}
        scales = {"": config.prior_scale} | ({"_fitted": fitted_scale} if fitted_scale is not None else {})
        for n, among in subsets.items():
            found = db.nearest(psi, config.n_neighbours, among=among) if among else []
            succ, fail = prior_sums(features, psi, [_prior_object(db, m) for m, _ in found], weights)
            neighbours[n] = [(m, db.category(m), d) for m, d in found]
            for suffix, c in scales.items():
                prior = Beliefs(1.0 + c * succ, 1.0 + c * fail)
                arrays[f"alpha_{n}{suffix}"], arrays[f"beta_{n}{suffix}"] = prior.alpha, prior.beta
                quality[f"{n}{suffix}"] = _prior_quality(prior, arrays["pf"], config.confidence)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(out_path, buf.getvalue())
    return {"object": test.name, "category": test.category, "novel": test.novel, "n_grasps": len(grasps),
            "pf_max": float(arrays["pf"].max()), "pf_mean": float(arrays["pf"].mean()),
            "neighbours": {str(n): v for n, v in neighbours.items()},
            "priors": {str(n): v for n, v in quality.items()}, "seconds": time.perf_counter() - start}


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


def database_sampler(db) -> AntipodalConfig:
    """The sampler the database's objects were drawn with, so test objects get candidates
    of the same kind. ``db.config`` fills keys absent from the stored config with today's
    defaults; the approach check is a sampler feature newer than some databases, and its
    absence from the stored config means it was off when they were built."""
    stored = json.loads(db.attrs["config"]).get("sampler", {})
    if "require_clear_approach" not in stored:
        return dataclasses.replace(db.config.sampler, require_clear_approach=False)
    return db.config.sampler


def _load_setup(path: str | Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["closure"] = np.unpackbits(data["closure"], axis=1, count=int(data["n_draws"])).astype(bool)
    return data


def run_method(setup_path: str, name: str, method: str, config_json: str) -> pa.Table:
    """Stage 3 for one (object, method) (a pool task): every trial, returned grasp per iteration."""
    config = build(ConvergeConfig, json.loads(config_json))
    data = _load_setup(setup_path)
    k = len(data["pf"])
    m = _DEXNET.match(method)
    policy = "thompson" if m else method
    key = f"{m.group(1)}{m.group(2) or ''}" if m else ""
    prior = Beliefs(data[f"alpha_{key}"], data[f"beta_{key}"]) if m else None
    kernel = data["kernel"] if m else None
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


def summarise_curves(npf: dict[tuple[str, str], np.ndarray], groups: dict[str, list[str]],
                     methods: tuple[str, ...]) -> tuple[list[dict], list[dict]]:
    """Mean curves and iteration counts per group of objects.

    npf: {(object, method): (R, T + 1)} normalised P_F of one rule; groups: {group: objects}.
    Returns the curve rows (group, method, iteration, mean, sem, n_runs) and the iteration
    rows (first, final, iterations to 90 / 95 %, iterations to Thompson sampling's final
    value and the speed-up over it).
    """
    curves, iters = [], []
    for group, names in groups.items():
        means = {}
        for method in methods:
            runs = [npf[(o, method)] for o in names if (o, method) in npf]
            if not runs:
                continue
            # Average over trials within an object first, so each object counts once.
            # The spread is across objects, or across trials for a single object.
            spread = np.stack([r.mean(axis=0) for r in runs]) if len(runs) > 1 else runs[0]
            mean = spread.mean(axis=0)
            sem = spread.std(axis=0, ddof=1) / np.sqrt(len(spread)) if len(spread) > 1 else np.zeros_like(mean)
            means[method] = mean
            curves += [{"group": group, "method": method, "iteration": t, "mean": float(mean[t]),
                        "sem": float(sem[t]), "n_objects": len(runs)} for t in range(len(mean))]
        ts_final = means["thompson"][-1] if "thompson" in means else None
        ts_iters = iterations_to(means["thompson"], ts_final) if ts_final is not None else -1
        for method, mean in means.items():
            row = {"group": group, "method": method, "n_objects": len(names), "prior_only": float(mean[0]),
                   "first": float(mean[1]) if len(mean) > 1 else float("nan"), "final": float(mean[-1])}
            for level in LEVELS:
                row[f"iterations_to_{int(level * 100)}"] = iterations_to(mean, level)
            if ts_final is not None:
                own = iterations_to(mean, ts_final)
                row["iterations_to_thompson_final"] = own
                # A method already there before any evaluation (own = 0) is counted as needing one.
                row["speedup_vs_thompson"] = max(ts_iters, 1) / max(own, 1) if own >= 0 else float("nan")
            iters.append(row)
    return curves, iters


def plot_curves(curves: list[dict], panels: list[str], methods: tuple[str, ...], path: Path, titles: dict) -> None:
    """One panel per group: mean normalised P_F against iteration (log axis), with +-1 s.e.m."""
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
            s = np.array([c["sem"] for c in pts])
            line, = ax.plot(t, m, label=method_label(method), lw=1.6)
            ax.fill_between(t, m - s, m + s, color=line.get_color(), alpha=0.15, lw=0)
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
            if weights_path.exists():
                stored = json.loads(weights_path.read_text())
                weights, fitted = KernelWeights(**stored["weights"]), stored["prior_scale_fitted"]
            else:
                weights, fitted, info = choose_weights(db, config, progress)
                atomic_write_json(weights_path, {"weights": weights.as_dict(), "prior_scale_fitted": fitted, **info})
        db_path = str(db.path)

        def setup_path(name: str) -> Path:
            return folder / "objects" / name / "setup.npz"

        def info_path(name: str) -> Path:
            return folder / "objects" / name / "setup.json"

        setup_tasks = [Task(f"setup:{t.name}", setup_object, (db_path, t, config_json, json.dumps(weights.as_dict()),
                                                              fitted, str(setup_path(t.name))), labels={"object": t.name})
                       for t in tests]
        setup = run_stage(store, executor, "converge setup", setup_tasks,
                          lambda r: atomic_write_json(info_path(r.task.args[1].name), r.value), reporter,
                          unit="object",
                          is_done=lambda t: setup_path(t.args[1].name).exists() and info_path(t.args[1].name).exists())
        setups = {t.name: json.loads(info_path(t.name).read_text()) for t in tests if info_path(t.name).exists()}
        runs = [Task(f"{name}__{m}", run_method, (str(setup_path(name)), name, m, config_json),
                     labels={"object": name, "variant": m})
                for name in [t.name for t in tests if t.name in setups] for m in config.methods]
        trials = run_stage(store, executor, "converge runs", runs,
                           lambda r: store.write_chunk("runs", r.task.id, r.value), reporter, unit="run",
                           is_done=lambda t: store.has_chunk("runs", t.id))
        failures = setup.failures + trials.failures
        iterations, targets = _report(store, config, tests, setups, weights, notes, failures,
                                      time.perf_counter() - start)
    return ConvergeResult(folder, iterations, targets, failures, notes, time.perf_counter() - start)


def _report(store: RunStore, config: ConvergeConfig, tests: list[HeldOutObject], setups: dict, weights: KernelWeights,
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
    usable = [t for t in tests if t.name in setups and pf[t.name].max() > 0]
    for t in tests:
        if t.name in setups and not pf[t.name].max() > 0:
            notes.append(f"{t.name}: no candidate grasp has P_F > 0, left out of the curves")
    groups = {"known categories": [t.name for t in usable if not t.novel],
              "novel categories": [t.name for t in usable if t.novel]}
    groups = {g: v for g, v in groups.items() if v}
    groups |= {t.name: [t.name] for t in usable}
    curve_rows, iter_rows = [], []
    for rule in RULES:
        c, i = summarise_curves(npf[rule], groups, config.methods)
        curve_rows += [r | {"rule": rule} for r in c]
        iter_rows += [r | {"rule": rule} for r in i]
    atomic_write_text(folder / "curves.csv", _csv(curve_rows))
    atomic_write_text(folder / "iterations.csv", _csv(iter_rows))
    failure_rows = [{"stage": f.stage, "object": f.labels.get("object", ""), "method": f.labels.get("variant", ""),
                     "reason": f.error} for f in failures]
    atomic_write_text(folder / "failures.csv", _csv(failure_rows) if failure_rows else "stage,object,method,reason\n")
    lcb_curves = [r for r in curve_rows if r["rule"] == "lcb"]
    singles = {v[0] for g, v in groups.items() if g.endswith("categories") and len(v) == 1}
    panels = list(groups)[:2] + [t.name for t in usable if (t.category in config.figure_categories or t.novel)
                                 and t.name not in singles]
    titles = {g: f"{g} ({len(v)} objects)" for g, v in groups.items() if len(v) > 1}
    if lcb_curves:
        plot_curves(lcb_curves, panels, config.methods, folder / "curves.png", titles)
    targets = _targets(iter_rows, config)
    summary = {"targets": targets, "n_test_objects": len(tests), "n_usable": len(usable), "n_trials": config.n_trials,
               "n_iterations": config.n_iterations, "weights": weights.as_dict(),
               "prior_scale_fitted": json.loads((folder / "weights.json").read_text())["prior_scale_fitted"],
               "notes": notes,
               "failures": failure_rows, "seconds_this_run": seconds,
               "objects": {n: {k: v for k, v in s.items() if k != "neighbours"} for n, s in setups.items()},
               "neighbours": {n: s.get("neighbours") for n, s in setups.items()}}
    atomic_write_json(folder / "summary.json", summary)
    return iter_rows, targets


def _targets(iter_rows: list[dict], config: ConvergeConfig) -> dict:
    """The issue's targets, measured for Dex-Net with the most prior objects (and its
    fitted-strength variant) on known categories: mean normalised P_F >= 0.90 from the
    first iteration, and >= 2x fewer iterations than Thompson sampling to reach Thompson
    sampling's final value."""
    sizes = config.prior_sizes
    out = {}
    for method in ([f"dexnet_{max(sizes)}", f"dexnet_{max(sizes)}_fitted"] if sizes else []):
        row = next((r for r in iter_rows if r["rule"] == "lcb" and r["group"] == "known categories"
                    and r["method"] == method), None)
        if row is None:
            continue
        t = {"first_iteration": row["first"], "first_iteration_at_least_0.90": bool(row["first"] >= 0.90)}
        if "speedup_vs_thompson" in row:
            t |= {"speedup_vs_thompson": row["speedup_vs_thompson"],
                  "speedup_at_least_2": bool(row["speedup_vs_thompson"] >= 2.0)}
        out[method] = t
    return out

"""Why does analytic P_F predict a simulated hold as well (or as badly) as it does? The numbers
behind `dexsim report RUN`, computed from a run's tables.

A *simulated condition* is (noise condition, grip force, support, engine, contact/gripper variant,
protocol, success criterion); the *main* conditions use the full noise model, the main grip
(planning.grip.GripForce.order: the smallest relative multiple), the floating object, the default
variant, the first protocol and the strict criterion, one per engine. Grip force, support and
criterion are study axes: every predictor is scored under each, on the same draws. Every
analytic *predictor* (PREDICTORS: clearance alone, force closure under each soft-finger model,
the same with clearance, load-aware, pad contacts, ...) is scored against the simulated
outcome of the very same draws: ROC-AUC of its per-grasp probability for a per-trial hold,
Spearman of its per-grasp probability with the per-grasp success rate, and Cohen's kappa of
its per-draw verdict against held. Intervals are 95 % from a bootstrap over objects, and over
grasps inside the resampled objects (experiments.report.metrics.ObjectBootstrap). Metrics condition
only on what the planner knows, never on the simulator's outcome. A trial succeeds only when
its outcome is "held".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.report.metrics import (Estimate, ObjectBootstrap, spearman, top_k_success, weighted_auc,
                                        weighted_kappa, weighted_spearman)
from experiments.run import schema
from experiments.run.store import RunFolderError
from planning.grip import GripForce

CONDITION = ["noise", "grip", "support", "engine", "variant", "protocol", "criterion"]
# The nested success criteria (sim.trial): each a column of the trials table; "strict" is the main one.
CRITERIA = {"strict": "held", "loose": "held_loose", "in gripper": "held_in_gripper"}
TOP_K = (1, 5, 10)
# How many of the most surprising trials the report lists.
SURPRISING = 12


# A trial's condition: every part but the criterion (each criterion judges the same trial).
TRIAL_CONDITION = CONDITION[:-1]


def part(key: tuple, name: str):
    """One part of a condition key (a tuple in CONDITION's order), by name."""
    return key[CONDITION.index(name)]


@dataclass(frozen=True)
class Predictor:
    """An analytic predictor of a simulated hold: its key and label, its per-grasp probability
    (a column of predictions.parquet), its per-draw verdict (from the trials table), and, when it
    is another predictor plus one modelling element, that predictor's key and the element."""

    key: str
    label: str
    grasp_column: str
    draw: Callable[[pd.DataFrame], pd.Series]
    base: str = ""
    element: str = ""


def _col(name: str) -> Callable[[pd.DataFrame], pd.Series]:
    return lambda d: d[name].astype("boolean")


def _clear(p: "Predictor") -> "Predictor":
    """``p`` with the gripper-clearance check added."""
    return Predictor(f"{p.key}_clear", f"{p.label} + gripper clear", f"{p.grasp_column}_clear",
                     lambda d, f=p.draw: f(d) & d.gripper_clear.astype("boolean"), base=p.key,
                     element="the gripper-body clearance check")


_FC_PAPER = Predictor("fc_paper", "force closure (paper soft finger)", "pf", _col("closure"))
_FC_COUPLED = Predictor("fc_coupled", "force closure, bounded torsion", "pf_coupled", _col("closure_coupled"),
                        base="fc_paper", element="torsion bounded by the normal force")
_LOAD = Predictor("load", "load carried by the jaw-line contacts", "pf_load", _col("load_held"), base="fc_coupled",
                  element="the load (weight, lift, grip-force limit)")
_PADS_SEATED = Predictor("pads_seated", "object seats on the flat pads", "pf_pads_closure", _col("pad_seated"),
                         base="fc_coupled", element="contacts over the flat pads")
_PADS = Predictor("pads", "load carried by the seated pads", "pf_pads", _col("pads_held"), base="pads_seated",
                  element="the load on the pads")
PREDICTORS = (
    Predictor("clearance", "gripper clear (clearance alone)", "p_clear", _col("gripper_clear")),
    _FC_PAPER,
    Predictor("fc_literal", "force closure, literal torsion sign", "pf_paper_literal", _col("closure_paper_literal"),
              base="fc_paper", element="the paper's literal torsion sign [0, -n]"),
    Predictor("fc_two_sided", "force closure, two-sided torsion", "pf_two_sided", _col("closure_two_sided"),
              base="fc_paper", element="torsion of either sign"),
    _FC_COUPLED, _LOAD, _PADS_SEATED, _PADS,
    Predictor("epsilon", "robust Ferrari-Canny epsilon", "epsilon_robust",
              lambda d: (d.epsilon > 0).astype("boolean").where(d.epsilon.notna(), pd.NA)),
    _clear(_FC_PAPER), _clear(_FC_COUPLED), _clear(_LOAD), _clear(_PADS),
)
BASELINE = "fc_paper"


@dataclass
class RunTables:
    objects: pd.DataFrame
    grasps: pd.DataFrame
    predictions: pd.DataFrame
    trials: pd.DataFrame
    failures: pd.DataFrame
    assets: pd.DataFrame
    selection: pd.DataFrame


def load_tables(run: Path) -> RunTables:
    """The tables the report reads. Raises RunFolderError when the run has no simulated trials."""
    trials = schema.read(run, schema.TRIALS, required=False)
    if trials.empty:
        raise RunFolderError(f"{run}: no simulated trials to report on (run `dexsim simulate {run}` first)")
    return RunTables(*(schema.read(run, spec, required=False) for spec in
                       (schema.OBJECTS, schema.GRASPS, schema.PREDICTIONS)), trials,
                     *(schema.read(run, spec, required=False) for spec in
                       (schema.FAILURES, schema.ASSETS, schema.SELECTION)))


def available_predictors(t: RunTables) -> list[Predictor]:
    """The predictors this run can score: their per-grasp column exists and is not all missing."""
    out = []
    for p in PREDICTORS:
        if p.grasp_column in t.predictions and t.predictions[p.grasp_column].notna().any():
            out.append(p)
    return out


NOISE_LABELS = {"full": "", "pose_only": "pose noise only", "friction_only": "friction noise only", "none": "no noise"}


def condition_label(key: tuple, main_grip: str = "") -> str:
    """A condition in words: the engine, then whatever differs from the main conditions (the grip is named
    unless it is ``main_grip``)."""
    c = dict(zip(CONDITION, key))
    parts = [c["engine"], c["variant"] if c["variant"] != "default" else "",
             c["protocol"] if c["protocol"] != "lift" else "", NOISE_LABELS.get(c["noise"], c["noise"]),
             f"grip {c['grip']}" if c["grip"] != main_grip else "", "on a table" if c["support"] == "table" else "",
             f"{c['criterion']} criterion" if c["criterion"] != "strict" else ""]
    return " / ".join(p for p in parts if p) or c["engine"]


def _main(values, preferred: str, order=None) -> str:
    values = set(values)
    return preferred if preferred in values else sorted(values, key=order)[0]


def main_grip(df: pd.DataFrame) -> str:
    return _main(df.grip, "", GripForce.order)


def main_conditions(df: pd.DataFrame) -> list[tuple]:
    """The headline conditions, one per engine: the full noise model, the main grip, the floating object,
    the default variant, the first protocol and the strict criterion (or the first there are)."""
    fixed = {"noise": _main(df.noise, "full"), "grip": main_grip(df), "support": _main(df.support, "none"),
             "variant": _main(df.variant, "default"), "protocol": _main(df.protocol, ""),
             "criterion": _main(df.criterion, "strict") if "criterion" in df else "strict"}
    return [tuple(e if name == "engine" else fixed[name] for name in CONDITION) for e in sorted(df.engine.unique())]


def axis_conditions(df: pd.DataFrame, axis: str) -> list[tuple]:
    """The main conditions with ``axis`` (grip, criterion, noise, support) set to each of its values in turn:
    the conditions a finding is checked under, one axis at a time."""
    values = sorted(set(df[axis]), key=GripForce.order if axis == "grip" else None)
    if axis == "criterion":
        values = [c for c in CRITERIA if c in values]
    i = CONDITION.index(axis)
    return [k[:i] + (v,) + k[i + 1:] for k in main_conditions(df) for v in values]


# -- per-grasp tables -------------------------------------------------------------------------------------

def _by_criterion(trials: pd.DataFrame) -> pd.DataFrame:
    """The trials once per success criterion the table records (a ``criterion`` column; ``held`` is that
    criterion's verdict); a criterion whose column is all null (trials from before it) is left out."""
    parts = [trials.assign(criterion=name, held=trials[column].astype(bool))
             for name, column in CRITERIA.items() if column in trials and trials[column].notna().any()]
    return pd.concat(parts, ignore_index=True)


def grasp_outcomes(t: RunTables, predictors: list[Predictor]) -> pd.DataFrame:
    """Per (condition, object, grasp): trials, held, success rate, P_F, epsilon, each predictor's
    per-grasp probability (score_<key>) and its per-draw counts against held (tp_/fp_/fn_/tn_<key>);
    every success criterion is a condition of its own."""
    d = _by_criterion(t.trials)
    cols = {}
    for p in predictors:
        verdict = p.draw(d).fillna(False).to_numpy(bool)
        held = d.held.to_numpy(bool)
        cols |= {f"tp_{p.key}": verdict & held, f"fp_{p.key}": verdict & ~held,
                 f"fn_{p.key}": ~verdict & held, f"tn_{p.key}": ~verdict & ~held}
    d = pd.concat([d, pd.DataFrame(cols, index=d.index)], axis=1)
    agg = {"trials": ("held", "size"), "held": ("held", "sum"), "epsilon": ("grasp_epsilon", "first")}
    agg |= {c: (c, "sum") for c in cols}
    g = d.groupby(CONDITION + ["object", "grasp_id"], sort=True).agg(**agg).reset_index()
    g["success"] = g.held / g.trials
    key = list(schema.PREDICTIONS.key)
    scores = t.predictions[key + [p.grasp_column for p in predictors]]
    scores = scores.loc[:, ~scores.columns.duplicated()]
    g = g.merge(scores, on=key, how="left", validate="many_to_one")
    for p in predictors:
        g[f"score_{p.key}"] = g[p.grasp_column]
    if "pf" not in g:
        g = g.merge(t.predictions[key + ["pf"]], on=key)
    return g


class _Bootstraps:
    """One ObjectBootstrap per set of grasps (conditions with the same grasps share replicates)."""

    def __init__(self, reps: int, seed: int):
        self.reps, self.seed, self._cache = reps, seed, {}

    def __call__(self, g: pd.DataFrame) -> ObjectBootstrap:
        key = tuple(zip(g.object, g.grasp_id))
        if key not in self._cache:
            self._cache[key] = ObjectBootstrap(g.object.to_numpy(), self.reps, self.seed)
        return self._cache[key]


def _estimates(boot: ObjectBootstrap, g: pd.DataFrame, p: Predictor) -> dict[str, Estimate]:
    score = g[f"score_{p.key}"].to_numpy(float)
    ok = np.isfinite(score)
    if not ok.all():
        g, score = g[ok], score[ok]
        boot = ObjectBootstrap(g.object.to_numpy(), boot.weights.shape[0])
    held, trials = g.held.to_numpy(float), g.trials.to_numpy(float)
    counts = [g[f"{c}_{p.key}"].to_numpy(float) for c in ("tp", "fp", "fn", "tn")]
    return {"auc": boot.estimate(weighted_auc, score, held, trials - held),
            "spearman": boot.estimate(weighted_spearman, score, held / trials),
            "kappa": boot.estimate(weighted_kappa, *counts)}


def decomposition(per_grasp: pd.DataFrame, predictors: list[Predictor], reps: int = 1000,
                  seed: int = 0) -> pd.DataFrame:
    """One row per (predictor, simulated condition): ROC-AUC, Spearman and kappa with 95 % intervals
    from the bootstrap over objects, and the counts behind them."""
    grip = main_grip(per_grasp)
    boots = _Bootstraps(reps, seed)
    rows = []
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        boot = boots(g)
        for p in predictors:
            est = _estimates(boot, g, p)
            row = dict(zip(CONDITION, key)) | {"condition": condition_label(key, grip), "predictor": p.key,
                                               "predictor_label": p.label, "objects": g.object.nunique(),
                                               "grasps": len(g), "trials": int(g.trials.sum())}
            for name, e in est.items():
                row |= {name: e.value, f"{name}_low": e.low, f"{name}_high": e.high}
            rows.append(row)
    return pd.DataFrame(rows)


def _paired_auc_difference(boot: ObjectBootstrap, g: pd.DataFrame, a: np.ndarray, b: np.ndarray) -> Estimate:
    """AUC(a) - AUC(b) of two per-grasp scores (G,) for the same draws of grasps g, with its interval
    from the same replicates for both, so what the two share (objects, grasps, draws) cancels."""
    held, trials = g.held.to_numpy(float), g.trials.to_numpy(float)
    return boot.estimate(lambda x, y, h, n, w: weighted_auc(x, h, n - h, w) - weighted_auc(y, h, n - h, w),
                         a, b, held, trials)


def element_effects(per_grasp: pd.DataFrame, predictors: list[Predictor], reps: int = 1000,
                    seed: int = 0) -> pd.DataFrame:
    """One row per (simulated condition, predictor that adds one modelling element to another):
    the change in ROC-AUC the element makes, with a paired 95 % interval over objects, and the share
    of the gap to a perfect predictor (1 - AUC of the base) it closes."""
    keys = {p.key for p in predictors}
    labels = {p.key: p.label for p in predictors}
    boots = _Bootstraps(reps, seed)
    rows = []
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        for p in [p for p in predictors if p.base in keys]:
            a, b = g[f"score_{p.key}"].to_numpy(float), g[f"score_{p.base}"].to_numpy(float)
            ok = np.isfinite(a) & np.isfinite(b)
            sub = g[ok]
            if sub.empty:
                continue
            d = _paired_auc_difference(boots(sub), sub, a[ok], b[ok])
            base_auc = float(weighted_auc(b[ok], sub.held.to_numpy(float), (sub.trials - sub.held).to_numpy(float),
                                          np.ones((1, len(sub))))[0])
            rows.append(dict(zip(CONDITION, key)) | {
                "element": p.element, "predictor": p.key, "predictor_label": p.label, "base": p.base,
                "base_label": labels[p.base], "base_auc": base_auc, "delta_auc": d.value,
                "delta_auc_low": d.low, "delta_auc_high": d.high,
                "gap_share": d.value / (1.0 - base_auc) if base_auc < 1 else np.nan})
    return pd.DataFrame(rows)


def condition_effects(per_grasp: pd.DataFrame, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """The baseline's ROC-AUC in every other noise condition or variant against the main condition
    of the same engine and protocol, on the grasps both have, with a paired 95 % interval."""
    rows = []
    score = f"score_{BASELINE}"
    if score not in per_grasp:
        return pd.DataFrame(rows)
    mains = {(part(k, "engine"), part(k, "protocol")): k for k in main_conditions(per_grasp)}
    indexed = per_grasp.set_index(CONDITION)
    grip = main_grip(per_grasp)
    boots = _Bootstraps(reps, seed)
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        main = mains.get((part(key, "engine"), part(key, "protocol")))
        if main is None or key == main:
            continue
        both = g.merge(indexed.loc[[main]].reset_index()[["object", "grasp_id", "held", "trials", score]],
                       on=["object", "grasp_id"], suffixes=("", "_main"))
        both = both[np.isfinite(both[score]) & np.isfinite(both[f"{score}_main"])]
        if both.empty:
            continue
        boot = boots(both)
        h, n = both.held.to_numpy(float), both.trials.to_numpy(float)
        hm, nm = both.held_main.to_numpy(float), both.trials_main.to_numpy(float)
        d = boot.estimate(lambda x, y, w: weighted_auc(x, h, n - h, w) - weighted_auc(y, hm, nm - hm, w),
                          both[score].to_numpy(float), both[f"{score}_main"].to_numpy(float))
        rows.append(dict(zip(CONDITION, key)) | {"condition": condition_label(key, grip), "grasps": len(both),
                                                 "delta_auc": d.value, "delta_auc_low": d.low,
                                                 "delta_auc_high": d.high})
    return pd.DataFrame(rows)


# The protocol choices a finding rests on, checked one at a time: grip force, success criterion, support,
# noise condition.
AXES = ("grip", "criterion", "support", "noise")


def robustness(per_grasp: pd.DataFrame, decomp: pd.DataFrame, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """Does the headline survive a change of protocol? For each engine, its main condition's best predictor
    (the headline) against the baseline P_F, in the main condition with one axis (AXES) set to each of its
    values: both ROC-AUCs and their paired difference with a 95 % interval over objects, and whether the
    interval excludes zero. Axes with one value are left out."""
    score = f"score_{BASELINE}"
    if decomp.empty or score not in per_grasp:
        return pd.DataFrame()
    grip = main_grip(per_grasp)
    boots = _Bootstraps(reps, seed)
    indexed = per_grasp.set_index(CONDITION)
    scored = decomp.set_index(CONDITION)
    rows = []
    for main in main_conditions(per_grasp):
        if main not in scored.index:
            continue
        best = scored.loc[[main]].reset_index()
        best = best[np.isfinite(best.auc) & (best.predictor != BASELINE)]
        if best.empty:
            continue
        headline = best.loc[best.auc.idxmax()]
        for axis in AXES:
            if per_grasp[axis].nunique() < 2:
                continue
            i = CONDITION.index(axis)
            for value in [k[i] for k in axis_conditions(per_grasp, axis) if part(k, "engine") == part(main, "engine")]:
                key = main[:i] + (value,) + main[i + 1:]
                if key not in indexed.index:
                    continue
                g = indexed.loc[[key]].reset_index()
                a, b = g[f"score_{headline.predictor}"].to_numpy(float), g[score].to_numpy(float)
                ok = np.isfinite(a) & np.isfinite(b)
                sub = g[ok]
                if sub.empty:
                    continue
                h, n = sub.held.to_numpy(float), sub.trials.to_numpy(float)
                boot = boots(sub)
                auc_a, auc_b = (boot.estimate(weighted_auc, x[ok], h, n - h) for x in (a, b))
                d = _paired_auc_difference(boot, sub, a[ok], b[ok])
                rows.append({"axis": axis, "value": value, "engine": part(main, "engine"),
                             "condition": condition_label(key, grip), "predictor": headline.predictor,
                             "predictor_label": headline.predictor_label, "held": float(h.sum() / n.sum()),
                             "auc": auc_a.value, "auc_low": auc_a.low, "auc_high": auc_a.high,
                             "baseline_auc": auc_b.value, "baseline_auc_low": auc_b.low,
                             "baseline_auc_high": auc_b.high, "delta_auc": d.value, "delta_auc_low": d.low,
                             "delta_auc_high": d.high,
                             "resolved": bool(np.isfinite(d.low) and (d.low > 0 or d.high < 0))})
    return pd.DataFrame(rows)


def condition_summary(per_grasp: pd.DataFrame, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """One row per simulated condition: trials, success rate, mean P_F (each with an interval over
    objects), top-k precision of P_F per object."""
    grip = main_grip(per_grasp)
    boots = _Bootstraps(reps, seed)
    rows = []
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        boot = boots(g)
        success = boot.estimate(lambda h, n, w: (w @ h) / (w @ n), g.held.to_numpy(float), g.trials.to_numpy(float))
        row = dict(zip(CONDITION, key)) | {"condition": condition_label(key, grip), "objects": g.object.nunique(),
                                           "grasps": len(g), "trials": int(g.trials.sum()),
                                           "success_rate": success.value, "success_rate_low": success.low,
                                           "success_rate_high": success.high, "mean_pf": float(g.pf.mean())}
        for k in TOP_K:
            mean, precision = top_k_success(g.object.to_numpy(), g.pf.to_numpy(), g.success.to_numpy(), k)
            row |= {f"top{k}_success": mean, f"top{k}_precision": precision}
        rows.append(row)
    return pd.DataFrame(rows)


def calibration_table(per_grasp: pd.DataFrame, column: str = "pf", bins: int = 10, reps: int = 1000,
                      seed: int = 0) -> pd.DataFrame:
    """Per condition and bin of a per-grasp probability: grasps, trials, mean probability, mean
    simulated success with its 95 % interval (bootstrap over objects)."""
    rows = []
    edges = np.linspace(0.0, 1.0, bins + 1)
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        which = np.clip(np.digitize(g[column].to_numpy(float), edges[1:-1]), 0, bins - 1)
        boot = ObjectBootstrap(g.object.to_numpy(), reps, seed)
        for b in range(bins):
            sel = which == b
            row = dict(zip(CONDITION, key)) | {"bin_low": edges[b], "bin_high": edges[b + 1], "grasps": int(sel.sum()),
                                               "trials": int(g.trials[sel].sum())}
            if sel.any():
                mask = sel.astype(float)
                est = boot.estimate(lambda s, m, w: _masked_mean(s, m, w), g.success.to_numpy(float), mask)
                row |= {"mean_predicted": float(g[column][sel].mean()), "success": est.value,
                        "success_low": est.low, "success_high": est.high}
            else:
                row |= {"mean_predicted": np.nan, "success": np.nan, "success_low": np.nan, "success_high": np.nan}
            rows.append(row)
    return pd.DataFrame(rows)


def _masked_mean(x: np.ndarray, mask: np.ndarray, w: np.ndarray) -> np.ndarray:
    ww = np.atleast_2d(w) * mask
    with np.errstate(invalid="ignore", divide="ignore"):
        return (ww @ x) / ww.sum(axis=1)


def outcome_bins(trials: pd.DataFrame, bins: int = 5) -> pd.DataFrame:
    """Fractions of each outcome per P_F bin, per condition (trials counted in each bin)."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    d = trials.assign(bin=pd.cut(trials.pf, edges, include_lowest=True).astype(str))
    counts = d.groupby(TRIAL_CONDITION + ["bin"], observed=True).outcome.value_counts().unstack(fill_value=0)
    total = counts.sum(axis=1)
    out = counts.div(total, axis=0).reset_index()
    out["trials"] = total.to_numpy()
    return out


# A trial whose gripper sank deeper than this (m) into the object is flagged: the engine was not physical
# there (a pad through a light object), so it is left out of the engines' agreement, with a count.
DEEP_PENETRATION = 0.002
AGREEMENT_SHARED = ["noise", "grip", "support", "variant", "protocol"]
SUBSETS = ("all draws", "clear start in both", "clear start, no deep penetration")


def _engine_pairs(trials: pd.DataFrame):
    """(a, b, held, subsets) for each pair of engines: held (D, 2) bool per shared draw, indexed by
    AGREEMENT_SHARED + object, grasp_id, draw, and a (D,) mask per subset of SUBSETS."""
    index = AGREEMENT_SHARED + ["object", "grasp_id", "draw"]
    marks = trials.assign(clear=trials.outcome != "start_in_collision",
                          deep=trials.max_penetration.fillna(0.0) > DEEP_PENETRATION
                          if "max_penetration" in trials else False)
    held = marks.pivot_table(index=index, columns="engine", values="held", aggfunc="first")
    clear = marks.pivot_table(index=index, columns="engine", values="clear", aggfunc="first")
    deep = marks.pivot_table(index=index, columns="engine", values="deep", aggfunc="first")
    engines = sorted(trials.engine.unique())
    for i, a in enumerate(engines):
        for b in engines[i + 1:]:
            pair = held[[a, b]].dropna().astype(bool)
            both_clear = clear[[a, b]].reindex(pair.index).fillna(False).astype(bool).all(axis=1).to_numpy()
            shallow = ~deep[[a, b]].reindex(pair.index).fillna(False).astype(bool).any(axis=1).to_numpy()
            yield a, b, pair, dict(zip(SUBSETS, (np.ones(len(pair), bool), both_clear, both_clear & shallow)))


def engine_agreement(trials: pd.DataFrame, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """One engine against the other on the same (object, grasp, label condition, draw), per variant and
    protocol, on all draws, on the draws that started clear of the object in both, and on those less the
    trials either engine sank deeper than DEEP_PENETRATION into (counted in ``deep_excluded``): agreement and
    Cohen's kappa with 95 % intervals from a bootstrap over objects (then grasps)."""
    rows = []
    for a, b, pair, subsets in _engine_pairs(trials):
        for key, sub in pair.groupby(level=AGREEMENT_SHARED):
            at = pair.index.get_indexer(sub.index)
            for subset, mask in subsets.items():
                m = mask[at]
                x, y = sub[a].to_numpy(bool)[m], sub[b].to_numpy(bool)[m]
                cells = pd.DataFrame({"object": sub.index.get_level_values("object")[m],
                                      "grasp_id": sub.index.get_level_values("grasp_id")[m],
                                      "tp": x & y, "fp": x & ~y, "fn": ~x & y, "tn": ~x & ~y})
                g = cells.groupby(["object", "grasp_id"], sort=True).sum().reset_index()
                counts = [g[c].to_numpy(float) for c in ("tp", "fp", "fn", "tn")]
                boot = ObjectBootstrap(g.object.to_numpy(), reps, seed)
                kappa = boot.estimate(weighted_kappa, *counts) if len(g) else Estimate(np.nan, np.nan, np.nan)
                agree = (boot.estimate(lambda tp, fp, fn, tn, w: (w @ (tp + tn)) / (w @ (tp + fp + fn + tn)), *counts)
                         if len(g) else Estimate(np.nan, np.nan, np.nan))
                rows.append(dict(zip(AGREEMENT_SHARED, key)) | {
                    "draws": subset, "n": int(m.sum()), "agreement": agree.value, "agreement_low": agree.low,
                    "agreement_high": agree.high, "kappa": kappa.value, "kappa_low": kappa.low,
                    "kappa_high": kappa.high, f"held in {a} only": int((x & ~y).sum()),
                    f"held in {b} only": int((~x & y).sum()), "held in both": int((x & y).sum()),
                    "held in neither": int((~x & ~y).sum()),
                    "deep_excluded": int((subsets[SUBSETS[1]][at] & ~subsets[SUBSETS[2]][at]).sum())})
    return pd.DataFrame(rows)


def engine_disagreements(trials: pd.DataFrame, mains: list[tuple]) -> pd.DataFrame:
    """Where the engines disagree, in the main conditions on clear starts without deep penetration: per
    object, the draws, the share on which one engine holds and the other does not, and the phases in
    which the engine that dropped lost the object (most frequent first), so a reader sees which objects
    and which part of the protocol the engines see differently."""
    keep = {tuple(part(k, c) for c in AGREEMENT_SHARED) for k in mains}
    phases = trials.set_index(AGREEMENT_SHARED + ["object", "grasp_id", "draw", "engine"]).end_phase
    rows = []
    for a, b, pair, subsets in _engine_pairs(trials):
        sub = pair[subsets[SUBSETS[2]]]
        sub = sub[np.array([k[:len(AGREEMENT_SHARED)] in keep for k in sub.index], dtype=bool)]
        for obj, o in sub.groupby(level="object", sort=True):
            x, y = o[a].to_numpy(bool), o[b].to_numpy(bool)
            lost = [phases.loc[k + ((b,) if xi else (a,))] for k, xi, yi in zip(o.index, x, y) if xi != yi]
            top = pd.Series(lost, dtype=object).value_counts()
            rows.append({"object": obj, "engines": f"{a} / {b}", "draws": len(o),
                         "disagree": float((x != y).mean()), f"held in {a} only": int((x & ~y).sum()),
                         f"held in {b} only": int((~x & y).sum()),
                         "lost in": ", ".join(f"{p} {n}" for p, n in top.head(3).items())})
    out = pd.DataFrame(rows)
    return out.sort_values("disagree", ascending=False).reset_index(drop=True) if len(out) else out


def variant_spread(per_grasp: pd.DataFrame) -> pd.DataFrame:
    """Per condition but the variant: success per variant, and how far each grasp's success rate
    moves across variants (mean over grasps of the per-grasp standard deviation)."""
    rows = []
    others = [c for c in CONDITION if c != "variant"]
    for key, d in per_grasp.groupby(others, sort=True):
        if d.variant.nunique() < 2:
            continue
        per = d.pivot_table(index=["object", "grasp_id"], columns="variant", values="success")
        spread = float(per.std(axis=1, ddof=0).mean())
        base = per["default"] if "default" in per else per.iloc[:, 0]
        for variant in per.columns:
            rows.append(dict(zip(others, key)) | {"variant": variant,
                         "success_rate": float(per[variant].mean()),
                         "spearman_vs_default": spearman(base.to_numpy(), per[variant].to_numpy()),
                         "mean_grasp_spread": spread})
    return pd.DataFrame(rows)


def per_object(per_grasp: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for key, sub in per_grasp.groupby(CONDITION + ["object"], sort=True):
        rows.append(dict(zip(CONDITION + ["object"], key)) | {
            "grasps": len(sub), "trials": int(sub.trials.sum()), "mean_pf": sub.pf.mean(),
            "success_rate": sub.held.sum() / sub.trials.sum(),
            "spearman": spearman(sub.pf.to_numpy(), sub.success.to_numpy())})
    return pd.DataFrame(rows)


def budget_table(t: RunTables, per_grasp: pd.DataFrame, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """The paper's Fig. 9 in physics: per planning policy, budget and main condition, the simulated
    success rate of the grasp the policy returned (mean over objects of the mean over trials, with a
    95 % interval from a bootstrap over objects) beside its analytic normalised P_F (its P_F over the
    best P_F among the object's candidates)."""
    picks = t.selection[t.selection.budget >= 0] if len(t.selection) else t.selection
    if picks.empty:
        return pd.DataFrame()
    full = t.predictions[t.predictions.noise == "full"]
    best = full.groupby("object").pf.max()
    pf = full.set_index(["object", "grasp_id"]).pf
    rows = []
    for key in main_conditions(t.trials):
        g = per_grasp.set_index(CONDITION).loc[[key]].set_index(["object", "grasp_id"]).success
        d = picks.assign(success=[g.get((o, i), np.nan) for o, i in zip(picks.object, picks.grasp_id)],
                         npf=[pf.get((o, i), np.nan) / best.get(o, np.nan) if best.get(o, 0) > 0 else np.nan
                              for o, i in zip(picks.object, picks.grasp_id)])
        for (policy, budget), sub in d.groupby(["selector", "budget"], sort=True):
            per_object = sub.groupby("object")[["success", "npf"]].mean().dropna(subset=["success"])
            if per_object.empty:
                continue
            boot = ObjectBootstrap(per_object.index.to_numpy(), reps, seed)
            e = boot.estimate(lambda x, w: (w @ x) / w.sum(axis=1), per_object.success.to_numpy(float))
            rows.append({"policy": policy, "budget": int(budget), "engine": part(key, "engine"), "objects": len(per_object),
                         "trials": int(sub.trial.nunique()), "success": e.value, "success_low": e.low,
                         "success_high": e.high, "npf": float(per_object.npf.mean())})
    return pd.DataFrame(rows)


def surprising_draws(trials: pd.DataFrame, n: int) -> pd.DataFrame:
    """Up to n trials where P_F was most wrong, at most one per grasp (distinct grasps): held with
    the lowest P_F, dropped with the highest, in the main conditions. Only held and dropped
    outcomes qualify (a miss or a blow-up is not a surprise about P_F)."""
    mains = {k[:-1] for k in main_conditions(trials)}
    keep = np.array([k in mains for k in zip(*(trials[c] for c in TRIAL_CONDITION))], dtype=bool)
    d = trials[keep & trials.outcome.isin(["held", "dropped"]).to_numpy()].copy()
    d["surprise"] = np.where(d.held, 1.0 - d.pf, d.pf)
    d = d.sort_values(["surprise", "object", "grasp_id", "draw", "engine"], ascending=[False, True, True, True, True])
    d = d.drop_duplicates(["object", "grasp_id"])
    high = d[~d.held].head((n + 1) // 2)
    low = d[d.held].head(n - len(high))
    return pd.concat([high, low]).head(n)


def _accuracy(score: np.ndarray, positives: np.ndarray, negatives: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Accuracy (R,) of the verdict score >= 0.5 against per-trial outcomes (see weighted_auc's inputs)."""
    w = np.atleast_2d(w).astype(float)
    right = np.where(np.asarray(score) >= 0.5, positives, negatives).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (w @ right) / (w @ (np.asarray(positives, float) + np.asarray(negatives, float)))


def real_agreement(t: RunTables, per_grasp: pd.DataFrame, predictors: list[Predictor], reps: int = 1000,
                   seed: int = 0) -> pd.DataFrame:
    """Agreement with real robot outcomes (grasps files' success columns): one row per judge, each engine's
    simulated success rate in its main condition and each predictor's probability, scored against the real
    trials: ROC-AUC and accuracy (the verdict judge >= 0.5) with 95 % intervals from a bootstrap over the
    real grasps, and the confusion counts (real trials). Empty for a run without real outcomes."""
    if "real_trials" not in t.grasps or not (t.grasps.real_trials > 0).any():
        return pd.DataFrame()
    real = t.grasps.loc[t.grasps.real_trials > 0, ["object", "grasp_id", "real_trials", "real_successes"]]
    judges = []
    for key in main_conditions(t.trials):
        g = per_grasp.set_index(CONDITION).loc[[key]].reset_index().merge(real, on=["object", "grasp_id"])
        judges.append((f"{part(key, 'engine')} (simulated success rate)", g, g.success.to_numpy(float)))
        if len(judges) == 1:
            judges += [(p.label, g, g[f"score_{p.key}"].to_numpy(float)) for p in predictors]
    rows = []
    for label, g, score in judges:
        ok = np.isfinite(score)
        g, score = g[ok], score[ok]
        if g.empty:
            continue
        pos, n = g.real_successes.to_numpy(float), g.real_trials.to_numpy(float)
        boot = ObjectBootstrap((g.object + "/" + g.grasp_id.astype(str)).to_numpy(), reps, seed)
        auc, acc = (boot.estimate(f, score, pos, n - pos) for f in (weighted_auc, _accuracy))
        says = score >= 0.5
        rows.append({"judge": label, "grasps": len(g), "real_trials": int(n.sum()),
                     "real_success": float(pos.sum() / n.sum()),
                     "auc": auc.value, "auc_low": auc.low, "auc_high": auc.high,
                     "accuracy": acc.value, "accuracy_low": acc.low, "accuracy_high": acc.high,
                     "says held, held": float(pos[says].sum()), "says held, dropped": float((n - pos)[says].sum()),
                     "says dropped, held": float(pos[~says].sum()),
                     "says dropped, dropped": float((n - pos)[~says].sum())})
    return pd.DataFrame(rows)


def real_per_grasp(t: RunTables, per_grasp: pd.DataFrame) -> pd.DataFrame:
    """The real grasps one row each: the real success rate beside each engine's simulated one and P_F."""
    if "real_trials" not in t.grasps or not (t.grasps.real_trials > 0).any():
        return pd.DataFrame()
    real = t.grasps.loc[t.grasps.real_trials > 0, ["object", "grasp_id", "real_trials", "real_successes"]]
    out = real.assign(real_success=real.real_successes / real.real_trials).drop(columns="real_successes")
    for key in main_conditions(t.trials):
        g = per_grasp.set_index(CONDITION).loc[[key]].reset_index()[["object", "grasp_id", "success", "pf"]]
        out = out.merge(g.rename(columns={"success": f"{part(key, 'engine')} success"}), on=["object", "grasp_id"],
                        how="left",
                        suffixes=("", "_dup")).drop(columns=["pf_dup"], errors="ignore")
    return out


@dataclass
class Analysis:
    """Every table of a run's report (one home for what build_report writes and shows): the run's
    tables, the predictors it can score, the per-grasp outcomes and each metric table; mains are the
    main conditions, main_grasps the per-grasp rows in them."""

    tables: RunTables
    predictors: list[Predictor]
    per_grasp: pd.DataFrame
    decomposition: pd.DataFrame
    summary: pd.DataFrame
    agreement: pd.DataFrame
    disagreements: pd.DataFrame
    spread: pd.DataFrame
    objects: pd.DataFrame
    mains: list[tuple]
    main_grasps: pd.DataFrame
    calibration: pd.DataFrame
    bins: pd.DataFrame
    surprising: pd.DataFrame
    budgets: pd.DataFrame
    effects: pd.DataFrame
    condition_deltas: pd.DataFrame
    real: pd.DataFrame
    real_grasps: pd.DataFrame
    robustness: pd.DataFrame

    def csv_tables(self) -> dict[str, pd.DataFrame]:
        """The tables written beside the page, by file name (without .csv)."""
        return {"decomposition": self.decomposition, "summary": self.summary, "engine_agreement": self.agreement,
                "engine_disagreements": self.disagreements,
                "contact_variants": self.spread, "per_object": self.objects, "calibration": self.calibration,
                "outcomes_by_pf": self.bins, "surprising": self.surprising, "per_grasp": self.per_grasp,
                "budgets": self.budgets, "element_effects": self.effects, "condition_effects": self.condition_deltas,
                "real_agreement": self.real, "real_grasps": self.real_grasps, "robustness": self.robustness}

    def in_main_conditions(self, df: pd.DataFrame) -> pd.DataFrame:
        """The rows of a table keyed by CONDITION (or, for trials, TRIAL_CONDITION) in the main conditions."""
        keys = CONDITION if "criterion" in df else TRIAL_CONDITION
        mains = [k if keys is CONDITION else k[:-1] for k in self.mains]
        indexed = df.set_index(keys)
        return indexed.loc[[k for k in mains if k in set(indexed.index)]].reset_index()


def analyse(t: RunTables, reps: int = 1000) -> Analysis:
    """Every table of the report of a run's tables, intervals from ``reps`` bootstrap resamples."""
    predictors = available_predictors(t)
    per_grasp = grasp_outcomes(t, predictors)
    mains = main_conditions(t.trials)
    main_grasps = per_grasp.set_index(CONDITION).loc[mains].reset_index()
    main_trials = t.trials.set_index(TRIAL_CONDITION).loc[[k[:-1] for k in mains]].reset_index()
    decomp = decomposition(per_grasp, predictors, reps)
    return Analysis(
        tables=t, predictors=predictors, per_grasp=per_grasp,
        decomposition=decomp, summary=condition_summary(per_grasp, reps),
        agreement=engine_agreement(t.trials, reps), disagreements=engine_disagreements(t.trials, mains),
        spread=variant_spread(per_grasp), objects=per_object(per_grasp),
        mains=mains, main_grasps=main_grasps, calibration=calibration_table(main_grasps, reps=reps),
        bins=outcome_bins(main_trials), surprising=surprising_draws(t.trials, SURPRISING),
        budgets=budget_table(t, per_grasp, reps), effects=element_effects(per_grasp, predictors, reps),
        condition_deltas=condition_effects(per_grasp, reps), real=real_agreement(t, per_grasp, predictors, reps),
        real_grasps=real_per_grasp(t, per_grasp), robustness=robustness(per_grasp, decomp, reps))

"""`dexsim report RUN`: why does analytic P_F predict a simulated hold as well (or as badly) as it
does? An HTML page that states its conclusion first, PNG plots, and every number as CSV.

A *simulated condition* is (noise condition, engine, contact/gripper variant, protocol); the
*main* conditions use the full noise model, the default variant and the first protocol. Every
analytic *predictor* (PREDICTORS: clearance alone, force closure under each soft-finger model,
the same with clearance, load-aware, pad contacts, ...) is scored against the simulated
outcome of the very same draws: ROC-AUC of its per-grasp probability for a per-trial hold,
Spearman of its per-grasp probability with the per-grasp success rate, and Cohen's kappa of
its per-draw verdict against held. Intervals are 95 % from a bootstrap over objects, and over
grasps inside the resampled objects (experiments.metrics.ObjectBootstrap). Metrics condition
only on what the planner knows, never on the simulator's outcome. A trial succeeds only when
its outcome is "held".
"""

from __future__ import annotations

import html
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments import plots, schema
from experiments.metrics import (Estimate, ObjectBootstrap, cohen_kappa, spearman, top_k_success, weighted_auc,
                                 weighted_kappa, weighted_spearman)
from experiments.store import RunFolderError, atomic_write_text

log = logging.getLogger(__name__)

CONDITION = ["noise", "engine", "variant", "protocol"]
TOP_K = (1, 5, 10)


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


def condition_label(key: tuple) -> str:
    noise, engine, variant, protocol = key
    parts = [engine, variant if variant != "default" else "", protocol if protocol != "lift" else "",
             {"full": "", "pose_only": "pose noise only", "friction_only": "friction noise only",
              "none": "no noise"}.get(noise, noise)]
    return " / ".join(p for p in parts if p) or engine


def main_conditions(trials: pd.DataFrame) -> list[tuple]:
    """The headline conditions: full noise (or the first there is), default variant, first protocol."""
    noise = "full" if "full" in set(trials.noise) else sorted(trials.noise.unique())[0]
    variant = "default" if "default" in set(trials.variant) else sorted(trials.variant.unique())[0]
    protocol = sorted(trials.protocol.unique())[0]
    return [(noise, e, variant, protocol) for e in sorted(trials.engine.unique())]


# -- per-grasp tables -------------------------------------------------------------------------------------

def grasp_outcomes(t: RunTables, predictors: list[Predictor]) -> pd.DataFrame:
    """Per (condition, object, grasp): trials, held, success rate, P_F, epsilon, each predictor's
    per-grasp probability (score_<key>) and its per-draw counts against held (tp_/fp_/fn_/tn_<key>)."""
    d = t.trials.copy()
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
    scores = t.predictions[["object", "grasp_id", "noise"] + [p.grasp_column for p in predictors]]
    scores = scores.loc[:, ~scores.columns.duplicated()]
    g = g.merge(scores, on=["object", "grasp_id", "noise"], how="left", validate="many_to_one")
    for p in predictors:
        g[f"score_{p.key}"] = g[p.grasp_column]
    if "pf" not in g:
        g = g.merge(t.predictions[["object", "grasp_id", "noise", "pf"]], on=["object", "grasp_id", "noise"])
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
    boots = _Bootstraps(reps, seed)
    rows = []
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        boot = boots(g)
        for p in predictors:
            est = _estimates(boot, g, p)
            row = dict(zip(CONDITION, key)) | {"condition": condition_label(key), "predictor": p.key,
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
    mains = {(k[1], k[3]): k for k in main_conditions(per_grasp)}
    indexed = per_grasp.set_index(CONDITION)
    boots = _Bootstraps(reps, seed)
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        main = mains.get((key[1], key[3]))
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
        rows.append(dict(zip(CONDITION, key)) | {"condition": condition_label(key), "grasps": len(both),
                                                 "delta_auc": d.value, "delta_auc_low": d.low,
                                                 "delta_auc_high": d.high})
    return pd.DataFrame(rows)


def condition_summary(per_grasp: pd.DataFrame, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """One row per simulated condition: trials, success rate, mean P_F (each with an interval over
    objects), top-k precision of P_F per object."""
    boots = _Bootstraps(reps, seed)
    rows = []
    for key, g in per_grasp.groupby(CONDITION, sort=True):
        boot = boots(g)
        success = boot.estimate(lambda h, n, w: (w @ h) / (w @ n), g.held.to_numpy(float), g.trials.to_numpy(float))
        row = dict(zip(CONDITION, key)) | {"condition": condition_label(key), "objects": g.object.nunique(),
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
    counts = d.groupby(CONDITION + ["bin"], observed=True).outcome.value_counts().unstack(fill_value=0)
    total = counts.sum(axis=1)
    out = counts.div(total, axis=0).reset_index()
    out["trials"] = total.to_numpy()
    return out


def engine_agreement(trials: pd.DataFrame) -> pd.DataFrame:
    """PyBullet against MuJoCo on the same (object, grasp, noise, draw) per variant and protocol:
    on all draws, and on the draws that started clear of the object in both engines."""
    index = ["noise", "variant", "protocol", "object", "grasp_id", "draw"]
    held = trials.pivot_table(index=index, columns="engine", values="held", aggfunc="first")
    clear = trials.assign(clear=trials.outcome != "start_in_collision").pivot_table(
        index=index, columns="engine", values="clear", aggfunc="first")
    engines = sorted(trials.engine.unique())
    rows = []
    for i, a in enumerate(engines):
        for b in engines[i + 1:]:
            pair = held[[a, b]].dropna()
            both_clear = clear[[a, b]].reindex(pair.index).fillna(False).all(axis=1)
            for (noise, variant, protocol), sub in pair.groupby(level=["noise", "variant", "protocol"]):
                for subset, mask in (("all draws", np.ones(len(sub), bool)),
                                     ("clear start in both", both_clear.loc[sub.index].to_numpy(bool))):
                    x, y = sub[a].to_numpy(bool)[mask], sub[b].to_numpy(bool)[mask]
                    rows.append({"noise": noise, "variant": variant, "protocol": protocol, "draws": subset,
                                 "n": int(mask.sum()), "agreement": float((x == y).mean()) if len(x) else np.nan,
                                 "kappa": cohen_kappa(x, y), f"held in {a} only": int((x & ~y).sum()),
                                 f"held in {b} only": int((~x & y).sum()), "held in both": int((x & y).sum()),
                                 "held in neither": int((~x & ~y).sum())})
    return pd.DataFrame(rows)


def variant_spread(per_grasp: pd.DataFrame) -> pd.DataFrame:
    """Per engine, protocol and noise: success per variant, and how far each grasp's success rate
    moves across variants (mean over grasps of the per-grasp standard deviation)."""
    rows = []
    for (noise, engine, protocol), d in per_grasp.groupby(["noise", "engine", "protocol"], sort=True):
        if d.variant.nunique() < 2:
            continue
        per = d.pivot_table(index=["object", "grasp_id"], columns="variant", values="success")
        spread = float(per.std(axis=1, ddof=0).mean())
        base = per["default"] if "default" in per else per.iloc[:, 0]
        for variant in per.columns:
            rows.append({"noise": noise, "engine": engine, "protocol": protocol, "variant": variant,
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
            rows.append({"policy": policy, "budget": int(budget), "engine": key[1], "objects": len(per_object),
                         "trials": int(sub.trial.nunique()), "success": e.value, "success_low": e.low,
                         "success_high": e.high, "npf": float(per_object.npf.mean())})
    return pd.DataFrame(rows)


def surprising_draws(trials: pd.DataFrame, n: int) -> pd.DataFrame:
    """Up to n trials where P_F was most wrong, at most one per grasp (distinct grasps): held with
    the lowest P_F, dropped with the highest, in the main conditions. Only held and dropped
    outcomes qualify (a miss or a blow-up is not a surprise about P_F)."""
    main = {k[1]: k for k in main_conditions(trials)}
    keep = np.array([main.get(e) == (nz, e, v, p) for nz, e, v, p in
                     zip(trials.noise, trials.engine, trials.variant, trials.protocol)], dtype=bool)
    d = trials[keep & trials.outcome.isin(["held", "dropped"]).to_numpy()].copy()
    d["surprise"] = np.where(d.held, 1.0 - d.pf, d.pf)
    d = d.sort_values(["surprise", "object", "grasp_id", "draw", "engine"], ascending=[False, True, True, True, True])
    d = d.drop_duplicates(["object", "grasp_id"])
    high = d[~d.held].head((n + 1) // 2)
    low = d[d.held].head(n - len(high))
    return pd.concat([high, low]).head(n)


# -- the conclusion, in words computed from the numbers ---------------------------------------------------

def _fmt(e_row: pd.Series, metric: str = "auc") -> str:
    v, lo, hi = e_row[metric], e_row[f"{metric}_low"], e_row[f"{metric}_high"]
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.2f} [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) else f"{v:.2f}"


def conclusion(decomp: pd.DataFrame, agreement: pd.DataFrame, summary: pd.DataFrame,
               effects: pd.DataFrame | None = None, condition_deltas: pd.DataFrame | None = None) -> list[str]:
    """Paragraphs stating what the numbers say: the best predictor per engine, what each modelling
    element adds over the model it extends (and how much of the gap to a perfect predictor it
    closes), how the noise conditions and variants move the baseline, and engine agreement.
    Every number comes from the tables; nothing here is written by hand."""
    if decomp.empty:
        return ["No predictor could be scored: no simulated trial has an analytic label."]
    labels = dict(zip(decomp.predictor, decomp.predictor_label))
    mains = main_conditions(decomp)
    paras = []
    first = []
    for key in mains:
        sub = decomp.set_index(CONDITION).loc[[key]].reset_index()
        sub = sub[np.isfinite(sub.auc)]
        if sub.empty:
            continue
        best = sub.loc[sub.auc.idxmax()]
        base = sub[sub.predictor == BASELINE]
        s = summary.set_index(CONDITION).loc[key]
        text = (f"In {key[1]} ({int(s.trials)} trials on {int(s.objects)} objects, simulated success "
                f"{s.success_rate:.2f}), the best predictor of a hold is {best.predictor_label} "
                f"(ROC-AUC {_fmt(best)}, per-grasp Spearman {_fmt(best, 'spearman')}, kappa {_fmt(best, 'kappa')})")
        if len(base) and best.predictor != BASELINE:
            b = base.iloc[0]
            text += f"; {labels[BASELINE]} alone reaches {_fmt(b)}"
            if np.isfinite(best.auc_low) and np.isfinite(b.auc_high):
                text += (" (the intervals do not overlap)" if best.auc_low > b.auc_high else
                         " (the intervals overlap: the difference is not resolved by these objects)")
        first.append(text + ".")
    if first:
        paras.append(" ".join(first))
    paras += _effects_paragraphs(effects, condition_deltas, decomp, mains)
    if not agreement.empty:
        main = agreement[(agreement.noise == mains[0][0]) & (agreement.variant == mains[0][2])
                         & (agreement.protocol == mains[0][3])].set_index("draws")
        if {"all draws", "clear start in both"} <= set(main.index):
            a, c = main.loc["all draws"], main.loc["clear start in both"]
            paras.append(f"The engines agree on {a.agreement:.1%} of all draws (kappa {a.kappa:.2f}) and on "
                         f"{c.agreement:.1%} of the {int(c.n)} draws that started clear of the object in both "
                         f"(kappa {c.kappa:.2f}); the second number is the one that measures physics, the first "
                         "also counts the shared geometry check.")
    return paras


def _delta(r, column: str = "delta_auc") -> str:
    lo, hi = getattr(r, f"{column}_low"), getattr(r, f"{column}_high")
    value = getattr(r, column)
    return f"{value:+.2f} [{lo:+.2f}, {hi:+.2f}]" if np.isfinite(lo) else f"{value:+.2f}"


def _resolved(r) -> bool:
    """The paired interval excludes zero."""
    return bool(np.isfinite(r.delta_auc_low) and (r.delta_auc_low > 0 or r.delta_auc_high < 0))


def _effects_paragraphs(effects: pd.DataFrame | None, condition_deltas: pd.DataFrame | None,
                        decomp: pd.DataFrame, mains: list[tuple]) -> list[str]:
    """What each modelling element changes (largest first; those no interval resolves named together), and
    how the noise conditions and variants move the baseline, all with paired intervals over objects."""
    paras = []
    if effects is not None and not effects.empty:
        main = effects.set_index(CONDITION).loc[[k for k in mains if k in set(effects.set_index(CONDITION).index)]]
        main = main.reset_index()
        resolved, unresolved = [], []
        for (element, base), rows in main.groupby(["element", "base_label"], sort=False):
            parts = ", ".join(f"{_delta(r)} in {r.engine} ({r.gap_share:.0%} of the gap)" for r in rows.itertuples())
            entry = (rows.delta_auc.mean(), f"{element} over {base}", f"{element} over {base}: {parts}")
            (resolved if any(_resolved(r) for r in rows.itertuples()) else unresolved).append(entry)
        if resolved:
            resolved.sort(key=lambda x: -x[0])
            paras.append("What each modelling element changes in the ROC-AUC (paired intervals over objects; "
                         "the share of the gap to a perfect predictor it closes): "
                         + "; ".join(t for _, _, t in resolved) + ".")
        if unresolved:
            names = [name for _, name, _ in sorted(unresolved, key=lambda x: -x[0])]
            paras.append("No measurable change (every interval holds zero): " + "; ".join(names) + ".")
    if condition_deltas is not None and not condition_deltas.empty:
        labels = dict(zip(decomp.predictor, decomp.predictor_label))
        parts = [f"{r.condition} {_delta(r)}" for r in condition_deltas.itertuples()]
        paras.append(f"The AUC of {labels.get(BASELINE, BASELINE)} in the other simulated conditions, against the "
                     "main condition of the same engine on the same grasps: " + "; ".join(parts) + ".")
    return paras


def budget_conclusion(budgets: pd.DataFrame) -> list[str]:
    """A sentence per engine: each policy's simulated success at its smallest and largest budget."""
    if budgets.empty:
        return []
    paras = []
    for engine, b in budgets.groupby("engine", sort=True):
        parts = []
        for policy, p in b.groupby("policy", sort=False):
            p = p.sort_values("budget")
            first, last = p.iloc[0], p.iloc[-1]
            parts.append(f"{policy} {first.success:.2f} after {first.budget} and {last.success:.2f} "
                         f"[{last.success_low:.2f}, {last.success_high:.2f}] after {last.budget} iterations")
        paras.append(f"The grasp each planner returns, held in {engine}: " + "; ".join(parts) + ".")
    return paras


# -- the page -------------------------------------------------------------------------------------------

LABELS = {"success_rate": "simulated success", "success_rate_low": "low", "success_rate_high": "high",
          "mean_pf": "mean P_F", "pf": "P_F", "grasps": "grasps", "trials": "trials", "objects": "objects",
          "spearman": "Spearman (P_F, success)", "agreement": "agreement", "kappa": "kappa",
          "n": "draws", "draws": "which draws", "condition": "condition", "engine": "engine", "variant": "variant",
          "protocol": "protocol", "noise": "noise", "object": "object", "grasp_id": "grasp", "draw": "draw",
          "outcome": "outcome", "slip": "slip (m)", "end_phase": "ended in", "spearman_vs_default":
          "Spearman vs default", "mean_grasp_spread": "mean per-grasp spread", "reason": "reason",
          "source": "file", "notes": "notes", "top1_precision": "top-1", "top5_precision": "top-5",
          "top10_precision": "top-10", "stage": "stage", "task": "task", "attempts": "attempts", "error": "error"}


def _table_html(df: pd.DataFrame, labels: dict | None = None) -> str:
    if df.empty:
        return "<p>none</p>"
    shown = df.rename(columns={c: (labels or LABELS).get(c, c.replace("_", " ")) for c in df.columns})
    return shown.to_html(index=False, float_format=lambda v: f"{v:.3f}", na_rep="n/a", border=0, classes="t",
                         escape=True)


def _cell(row, metric: str) -> str:
    v, lo, hi = row[metric], row[f"{metric}_low"], row[f"{metric}_high"]
    if not np.isfinite(v):
        return "n/a"
    ci = f"<br><small>{lo:.2f} to {hi:.2f}</small>" if np.isfinite(lo) else ""
    return f"{v:.2f}{ci}"


def effects_html(effects: pd.DataFrame, mains: list[tuple]) -> str:
    """The main conditions' element effects: rows = element (over its base), columns = engine."""
    if effects.empty:
        return "<p>none</p>"
    main = effects.set_index(CONDITION).loc[[k for k in mains if k in set(effects.set_index(CONDITION).index)]]
    main = main.reset_index()
    engines = list(dict.fromkeys(main.engine))
    body = []
    order = main.groupby(["element", "base_label"], sort=False).delta_auc.mean().sort_values(ascending=False)
    for element, base in order.index:
        cells = []
        for e in engines:
            r = main[(main.element == element) & (main.base_label == base) & (main.engine == e)]
            cells.append("<td></td>" if r.empty else
                         f"<td>{r.iloc[0].delta_auc:+.2f}<br><small>{r.iloc[0].delta_auc_low:+.2f} to "
                         f"{r.iloc[0].delta_auc_high:+.2f}; {r.iloc[0].gap_share:.0%} of the gap</small></td>")
        body.append(f"<tr><th class='row'>{html.escape(element)}<br><small>over {html.escape(base)}"
                    f"</small></th>{''.join(cells)}</tr>")
    head = "".join(f"<th>{html.escape(e)}</th>" for e in engines)
    return f'<table class="t d"><tr><th>element</th>{head}</tr>{"".join(body)}</table>'


def decomposition_html(decomp: pd.DataFrame, metric: str) -> str:
    """One table per metric: rows = (noise condition, predictor), columns = engine x variant x protocol."""
    if decomp.empty:
        return "<p>none</p>"
    cols = list(dict.fromkeys(zip(decomp.engine, decomp.variant, decomp.protocol)))
    head = "".join(f"<th>{html.escape(' / '.join(x for x in (e, v if v != 'default' else '', p if p != 'lift' else '') if x))}</th>"
                   for e, v, p in cols)
    body = []
    for noise, n_rows in decomp.groupby("noise", sort=False):
        body.append(f'<tr class="group"><td colspan="{len(cols) + 1}">{html.escape(condition_label((noise, "", "default", "lift")) or "full noise")}'
                    f"</td></tr>")
        for label, p_rows in n_rows.groupby("predictor_label", sort=False):
            cells = []
            for e, v, p in cols:
                m = p_rows[(p_rows.engine == e) & (p_rows.variant == v) & (p_rows.protocol == p)]
                cells.append(f"<td>{_cell(m.iloc[0], metric) if len(m) else ''}</td>")
            body.append(f"<tr><th class='row'>{html.escape(label)}</th>{''.join(cells)}</tr>")
    return f'<table class="t d"><tr><th></th>{head}</tr>{"".join(body)}</table>'


CSS = """body{font-family:system-ui,sans-serif;max-width:1180px;margin:1.5em auto;padding:0 1em;color:#222;
line-height:1.45}h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.8em;border-bottom:1px solid #ddd}
p.lead{font-size:1.05em;background:#f4f7fb;border-left:4px solid #1d3557;padding:.6em 1em}
table.t{border-collapse:collapse;font-size:12px;margin:.5em 0 1.2em;max-width:100%}
table.t td,table.t th{padding:3px 8px;border-bottom:1px solid #e5e5e5;text-align:right;vertical-align:top}
table.t th{background:#fafafa}table.t th.row{text-align:left;font-weight:normal}
table.d td small{color:#777}tr.group td{text-align:left;font-weight:bold;background:#eef2f7}
img{max-width:100%;height:auto;display:block;margin:.5em 0}figure{margin:0}
.videos{display:flex;flex-wrap:wrap;gap:12px}.videos figure{width:380px}video{width:380px}
.videos figure.wide{width:100%;max-width:1280px}.videos figure.wide video{width:100%}
figcaption{font-size:12px;color:#444}"""


def build_report(run: str | Path, reps: int = 1000, videos: list[tuple[str, Path]] | None = None,
                 slip_bound: float | None = None, rotation_bound: float | None = None,
                 object_videos: list[tuple[str, Path]] | None = None) -> Path:
    """Write ``<run>/report/`` (index.html, PNGs, CSVs) and return the page's path.

    videos: replay videos to show, as (caption, mp4 path) pairs; object_videos: per-object replays
    (experiments.videos.object_replays: best and worst grasp, both engines side by side), shown full
    width in their own section. slip_bound (m), rotation_bound
    (rad): the simulated success criterion, drawn on the slip plot.
    """
    run = Path(run)
    t = load_tables(run)
    out = run / "report"
    out.mkdir(exist_ok=True)
    predictors = available_predictors(t)
    per_grasp = grasp_outcomes(t, predictors)
    decomp = decomposition(per_grasp, predictors, reps)
    summary = condition_summary(per_grasp, reps)
    agreement = engine_agreement(t.trials)
    spread = variant_spread(per_grasp)
    objects = per_object(per_grasp)
    mains = main_conditions(t.trials)
    main_grasps = per_grasp.set_index(CONDITION).loc[mains].reset_index()
    calib = calibration_table(main_grasps, reps=reps)
    bins = outcome_bins(t.trials.set_index(CONDITION).loc[mains].reset_index())
    surprising = surprising_draws(t.trials, 12)
    budgets = budget_table(t, per_grasp, reps)
    effects = element_effects(per_grasp, predictors, reps)
    condition_deltas = condition_effects(per_grasp, reps)
    paragraphs = conclusion(decomp, agreement, summary, effects, condition_deltas) + budget_conclusion(budgets)

    for name, df in (("decomposition", decomp), ("summary", summary), ("engine_agreement", agreement),
                     ("contact_variants", spread), ("per_object", objects), ("calibration", calib),
                     ("outcomes_by_pf", bins), ("surprising", surprising), ("per_grasp", per_grasp),
                     ("budgets", budgets), ("element_effects", effects), ("condition_effects", condition_deltas)):
        atomic_write_text(out / f"{name}.csv", df.to_csv(index=False))
    atomic_write_text(out / "conclusion.txt", "\n\n".join(paragraphs) + "\n")

    figures = [("Calibration of P_F in the main conditions", plots.calibration_plot(calib, out / "calibration.png")),
               ("Outcomes by P_F bin", plots.outcome_bins_plot(bins, out / "outcomes_by_pf.png"))]
    if not decomp.empty:
        figures.insert(0, ("ROC-AUC of every predictor in every simulated condition",
                           plots.predictor_auc_plot(decomp, out / "predictors.png")))
    wide = main_grasps.pivot_table(index=["object", "grasp_id"], columns="engine", values="success")
    if {"mujoco", "pybullet"} <= set(wide.columns):
        wide = wide.join(main_grasps.groupby(["object", "grasp_id"]).pf.first())
        engine_png = plots.engine_scatter(wide.dropna().reset_index(), out / "engines.png")
    else:
        engine_png = None
    object_png = plots.per_object_plot(main_grasps, out / "per_object.png")
    slip_png = plots.slip_plot(t.trials.set_index(CONDITION).loc[mains].reset_index(), out / "slip.png",
                               slip_bound, rotation_bound)
    variants_png = plots.variants_plot(spread, out / "contact_variants.png") if not spread.empty else None
    budget_png = plots.budget_plot(budgets, out / "budgets.png") if len(budgets) else None

    headline = decomp.set_index(CONDITION).loc[[k for k in mains if k in set(decomp.set_index(CONDITION).index)]] \
        .reset_index() if not decomp.empty else decomp
    headline_rows = "".join(
        f"<tr><th class='row'>{html.escape(r.predictor_label)}</th>"
        + "".join(f"<td>{_cell(h.iloc[0], m) if len(h) else ''}</td>" for m in ("auc", "spearman", "kappa")
                  for h in [headline[(headline.predictor == r.predictor) & (headline.engine == e)]
                            for e in [k[1] for k in mains]])
        + "</tr>" for r in headline.drop_duplicates("predictor").itertuples())
    engines = [k[1] for k in mains]
    headline_html = ("<table class='t d'><tr><th></th>" + "".join(f"<th colspan='{len(engines)}'>{m}</th>" for m in
                     ("ROC-AUC", "Spearman", "kappa")) + "</tr><tr><th></th>"
                     + "".join(f"<th>{e}</th>" for _ in range(3) for e in engines) + f"</tr>{headline_rows}</table>")
    shown_summary = summary[["condition", "objects", "grasps", "trials", "success_rate", "success_rate_low",
                             "success_rate_high", "mean_pf", "top1_precision", "top5_precision"]]
    video_items = "".join(
        f'<figure><video controls preload="none" src="{html.escape(_rel(p, out))}"></video>'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>" for caption, p in (videos or []))
    object_items = "".join(
        f'<figure class="wide"><video controls preload="none" src="{html.escape(_rel(p, out))}"></video>'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>" for caption, p in (object_videos or []))
    bad_objects = t.objects[t.objects.status != "ok"][["object", "source", "reason"]] if len(t.objects) else t.objects
    noted = t.objects[(t.objects.status == "ok") & (t.objects.notes.fillna("") != "")][["object", "notes"]] \
        if len(t.objects) else t.objects
    n_objects, n_trials = t.trials.object.nunique(), len(t.trials)

    def img(title, path):
        return f"<figure><img src='{html.escape(path.name)}' alt='{html.escape(title)}'></figure>" if path else ""

    page = f"""<!doctype html><html><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>dexsim report: {html.escape(run.name)}</title><style>{CSS}</style></head><body>
<h1>Does analytic P_F predict a simulated hold? Run <code>{html.escape(run.name)}</code></h1>
{''.join(f'<p class="lead">{html.escape(p)}</p>' for p in paragraphs)}
<p>{n_objects} objects, {per_grasp.groupby(['object', 'grasp_id']).ngroups} grasps, {n_trials} simulated trials in
{len(summary)} conditions. A trial succeeds only when the object is held (docs/sim.md gives the criterion).
Intervals are 95 % bootstraps over objects (and grasps inside them). Every number is also in the CSV files beside
this page.</p>
<h2>Main conditions: every predictor</h2>{headline_html}
<h2>The gap, decomposed: what each modelling element changes in the ROC-AUC</h2>{effects_html(effects, mains)}
<h2>ROC-AUC of each predictor for a per-trial hold, every condition</h2>{decomposition_html(decomp, "auc")}
{img("predictors", figures[0][1]) if not decomp.empty else ""}
<h2>Per-grasp Spearman of each predictor with the simulated success rate</h2>{decomposition_html(decomp, "spearman")}
<h2>Cohen's kappa of each predictor's per-draw verdict against held</h2>{decomposition_html(decomp, "kappa")}
<h2>Simulated conditions</h2>{_table_html(shown_summary)}
<h2>Calibration and outcomes by P_F</h2>{img("calibration", out / "calibration.png")}
{img("outcomes", out / "outcomes_by_pf.png")}
{"<h2>Fig. 9 in physics: does the planner's choice hold, and how soon?</h2>" + img("budgets", budget_png) + _table_html(budgets) if budget_png else ""}
<h2>Per object</h2>{img("per object", object_png)}{_table_html(_objects_wide(objects, mains))}
<h2>PyBullet against MuJoCo on the same draws</h2>{img("engines", engine_png)}{_table_html(agreement)}
<h2>Slip and rotation in the grip</h2>{img("slip", slip_png)}
<h2>Contact settings</h2>{img("variants", variants_png) if variants_png else ""}{_table_html(spread)}
<h2>Most surprising trials (distinct grasps)</h2>{_table_html(surprising[["object", "grasp_id", "draw", "engine", "pf", "outcome", "slip", "end_phase"]])}
<div class="videos">{video_items or "<p>no videos rendered</p>"}</div>
{"<h2>Per object: the best and the worst grasp by P_F (PyBullet left, MuJoCo right, the same draw)</h2>"
 + '<div class="videos">' + object_items + "</div>" if object_items else ""}
<h2>Objects that could not be used</h2>{_table_html(bad_objects)}
<h2>Objects with preprocessing notes</h2>{_table_html(noted)}
<h2>Failed tasks</h2>{_table_html(t.failures)}
</body></html>"""
    atomic_write_text(out / "index.html", page)
    return out / "index.html"


def _objects_wide(objects: pd.DataFrame, mains: list[tuple]) -> pd.DataFrame:
    """The per-object table of the main conditions, one row per object, a column group per engine."""
    rows = objects.set_index(CONDITION).loc[[k for k in mains if k in set(objects.set_index(CONDITION).index)]]
    rows = rows.reset_index()
    wide = rows.pivot_table(index=["object", "grasps", "mean_pf"], columns="engine",
                            values=["success_rate", "spearman"], sort=True)
    wide.columns = [f"{'success' if m == 'success_rate' else 'Spearman'} ({e})" for m, e in wide.columns]
    return wide.reset_index().rename(columns={"mean_pf": "mean P_F"})


def _rel(path: Path, base: Path) -> str:
    path = Path(path)
    return str(path.relative_to(base)) if path.is_relative_to(base) else str(path)

"""`dexsim report RUN`: how well does analytic P_F predict simulated success? An HTML page,
PNG plots, and the same numbers as CSV.

A condition is one (engine, contact-settings variant, protocol). For each:
per grasp, P_F against the simulated success rate (Spearman and Kendall with
cluster-bootstrap 95 % intervals, a calibration table, precision of the
top-k grasps by P_F); per draw, ROC-AUC of P_F for predicting success, and,
thanks to the shared noise draws, the confusion matrix of analytic force
closure against held / not held with Cohen's kappa. Across engines, the
agreement of PyBullet and MuJoCo on the same draws; across variants, the
spread of the simulated label. A draw counts as a success only when its
outcome is "held": dropped, missed, start_in_collision and unstable all fail.
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from experiments import schema
from experiments.metrics import (Estimate, calibration, cluster_bootstrap, cohen_kappa, confusion, kendall,
                                 roc_auc, spearman, top_k_success)
from experiments.store import RunFolderError, atomic_write_text

CONDITION = ["engine", "variant", "protocol"]
TOP_K = (1, 5, 10)


@dataclass
class RunTables:
    objects: pd.DataFrame
    grasps: pd.DataFrame
    draws: pd.DataFrame
    failures: pd.DataFrame


def load_tables(run: Path) -> RunTables:
    """The tables the report reads. Raises RunFolderError when the run has no simulated trials."""
    draws = schema.read(run, schema.TRIALS, required=False)
    if draws.empty:
        raise RunFolderError(f"{run}: no simulated trials to report on (run `dexsim simulate {run}` first)")
    return RunTables(schema.read(run, schema.OBJECTS, required=False), schema.read(run, schema.GRASPS, required=False),
                     draws, schema.read(run, schema.FAILURES, required=False))


def grasp_outcomes(draws: pd.DataFrame) -> pd.DataFrame:
    """Per (condition, object, grasp): trials, success rate, P_F, epsilon."""
    g = draws.groupby(CONDITION + ["object", "grasp_id"], sort=True)
    return g.agg(trials=("held", "size"), success=("held", "mean"), pf=("pf", "first"),
                 pf_clear=("pf_clear", "first"), epsilon=("epsilon", "first"),
                 analytic=("closure", "mean")).reset_index()


def condition_summary(draws: pd.DataFrame, reps: int, seed: int = 0) -> pd.DataFrame:
    """One row of metrics per condition."""
    rows = []
    per_grasp = grasp_outcomes(draws)
    for key, d in draws.groupby(CONDITION, sort=True):
        g = per_grasp.set_index(CONDITION).loc[key].reset_index() if len(per_grasp) else per_grasp
        gkey = (g.object + "/" + g.grasp_id.astype(str)).to_numpy()
        dkey = (d.object + "/" + d.grasp_id.astype(str)).to_numpy()
        held = d.held.to_numpy(bool)
        closure = d.closure.to_numpy(bool)
        pf_draw = d.pf.to_numpy(float)
        est: dict[str, Estimate] = {
            "spearman": cluster_bootstrap(spearman, gkey, (g.pf.to_numpy(), g.success.to_numpy()), reps, seed),
            "kendall": cluster_bootstrap(kendall, gkey, (g.pf.to_numpy(), g.success.to_numpy()), reps, seed),
            "auc_pf": cluster_bootstrap(roc_auc, dkey, (pf_draw, held), reps, seed),
            "auc_epsilon": cluster_bootstrap(roc_auc, dkey, (d.epsilon.to_numpy(float), held), reps, seed),
            "kappa_closure": cluster_bootstrap(cohen_kappa, dkey, (closure, held), reps, seed),
        }
        if d.pf_clear.notna().all():
            # The same predictors with the gripper's body checked analytically (planning.approach).
            clear = d.gripper_clear.to_numpy(bool)
            est["spearman_clear"] = cluster_bootstrap(spearman, gkey, (g.pf_clear.to_numpy(), g.success.to_numpy()),
                                                      reps, seed)
            est["auc_pf_clear"] = cluster_bootstrap(roc_auc, dkey, (d.pf_clear.to_numpy(float), held), reps, seed)
            est["kappa_closure_clear"] = cluster_bootstrap(cohen_kappa, dkey, (closure & clear, held), reps, seed)
        clean = d.outcome.to_numpy() != "start_in_collision"
        est["auc_pf_clean_start"] = cluster_bootstrap(roc_auc, dkey[clean], (pf_draw[clean], held[clean]), reps, seed)
        row = dict(zip(CONDITION, key)) | {"grasps": len(g), "draws": len(d), "success_rate": held.mean(),
                                           "success_rate_clean_start": held[clean].mean() if clean.any() else np.nan,
                                           "mean_pf": g.pf.mean(), "brier": float(np.mean((pf_draw - held) ** 2)),
                                           "closure_accuracy": float((closure == held).mean())}
        for name, e in est.items():
            row |= {name: e.value, f"{name}_low": e.low, f"{name}_high": e.high}
        cm = confusion(closure, held)
        row |= {"tn": cm[0, 0], "fp": cm[0, 1], "fn": cm[1, 0], "tp": cm[1, 1]}
        for k in TOP_K:
            mean, precision = top_k_success(g.object.to_numpy(), g.pf.to_numpy(), g.success.to_numpy(), k)
            row |= {f"top{k}_success": mean, f"top{k}_precision": precision}
        rows.append(row)
    return pd.DataFrame(rows)


def engine_agreement(draws: pd.DataFrame) -> pd.DataFrame:
    """PyBullet against MuJoCo on the same (object, grasp, draw) per variant and protocol."""
    wide = draws.pivot_table(index=["variant", "protocol", "object", "grasp_id", "draw"], columns="engine",
                             values="held", aggfunc="first")
    engines = sorted(draws.engine.unique())
    rows = []
    for i, a in enumerate(engines):
        for b in engines[i + 1:]:
            pair = wide[[a, b]].dropna()
            for (variant, protocol), sub in pair.groupby(level=["variant", "protocol"]):
                x, y = sub[a].to_numpy(bool), sub[b].to_numpy(bool)
                rows.append({"engine_a": a, "engine_b": b, "variant": variant, "protocol": protocol,
                             "draws": len(sub), "agreement": float((x == y).mean()), "kappa": cohen_kappa(x, y),
                             "both_held": int((x & y).sum()), "only_a": int((x & ~y).sum()),
                             "only_b": int((~x & y).sum()), "neither": int((~x & ~y).sum())})
    return pd.DataFrame(rows)


def variant_spread(draws: pd.DataFrame) -> pd.DataFrame:
    """Per engine and protocol: success per variant, and how far each grasp's success rate
    moves across variants (mean over grasps of the per-grasp standard deviation)."""
    rows = []
    for (engine, protocol), d in draws.groupby(["engine", "protocol"], sort=True):
        if d.variant.nunique() < 2:
            continue
        per = d.groupby(["variant", "object", "grasp_id"]).held.mean().unstack("variant")
        spread = float(per.std(axis=1, ddof=0).mean())
        base = per["default"] if "default" in per else per.iloc[:, 0]
        for variant in per.columns:
            rows.append({"engine": engine, "protocol": protocol, "variant": variant,
                         "success_rate": float(per[variant].mean()),
                         "spearman_vs_default": spearman(base.to_numpy(), per[variant].to_numpy()),
                         "mean_grasp_spread": spread})
    return pd.DataFrame(rows)


def per_object(draws: pd.DataFrame) -> pd.DataFrame:
    g = grasp_outcomes(draws)
    rows = []
    for (engine, variant, protocol, obj), sub in g.groupby(CONDITION + ["object"], sort=True):
        rows.append({"engine": engine, "variant": variant, "protocol": protocol, "object": obj,
                     "grasps": len(sub), "mean_pf": sub.pf.mean(), "success_rate": sub.success.mean(),
                     "spearman": spearman(sub.pf.to_numpy(), sub.success.to_numpy())})
    return pd.DataFrame(rows)


def surprising_draws(draws: pd.DataFrame, n: int) -> pd.DataFrame:
    """The n draws where P_F was most wrong: held with the lowest P_F, dropped with the highest.
    Only held and dropped outcomes qualify (a miss or a blow-up is not a surprise about P_F)."""
    d = draws[draws.outcome.isin(["held", "dropped"])].copy()
    d["surprise"] = np.where(d.held, 1.0 - d.pf, d.pf)
    d = d.sort_values(["surprise", "object", "grasp_id", "draw", "engine"], ascending=[False, True, True, True, True])
    high = d[~d.held].head((n + 1) // 2)
    low = d[d.held].head(n // 2)
    return pd.concat([high, low]).head(n)


# -- plots ------------------------------------------------------------------------------------------

def _subplots(nrows: int = 1, ncols: int = 1, figsize=(5, 4), squeeze: bool = True):
    """A figure and its axes without pyplot (no global state, no backend to choose)."""
    fig = Figure(figsize=figsize)
    axes = fig.subplots(nrows, ncols, squeeze=squeeze)
    return fig, axes


def _scatter(per_grasp: pd.DataFrame, path: Path) -> None:
    keys = list(per_grasp.groupby(CONDITION).groups)
    fig, axes = _subplots(1, len(keys), figsize=(4.2 * len(keys), 4), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, key in zip(axes[0], keys):
        g = per_grasp.set_index(CONDITION).loc[key]
        ax.scatter(g.pf + rng.uniform(-0.01, 0.01, len(g)), g.success + rng.uniform(-0.01, 0.01, len(g)),
                   s=10, alpha=0.5)
        order = np.argsort(g.pf.to_numpy())
        window = max(5, len(g) // 10)
        running = pd.Series(g.success.to_numpy()[order]).rolling(window, center=True, min_periods=1).mean()
        ax.plot(g.pf.to_numpy()[order], running, color="C3", label=f"running mean ({window})")
        ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="y = x")
        ax.set(xlim=(-0.03, 1.03), ylim=(-0.03, 1.03), xlabel="analytic P_F", ylabel="simulated success rate",
               title=" / ".join(map(str, key)))
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _calibration_plot(tables: dict, path: Path) -> None:
    fig, ax = _subplots(figsize=(5, 4.5))
    for label, t in tables.items():
        ok = t["count"] > 0
        ax.plot(t["mean_pf"][ok], t["mean_success"][ok], "o-", label=label)
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set(xlabel="mean analytic P_F in bin", ylabel="mean simulated success", xlim=(0, 1), ylim=(0, 1),
           title="calibration")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _roc_plot(draws: pd.DataFrame, path: Path) -> None:
    fig, ax = _subplots(figsize=(5, 4.5))
    for key, d in draws.groupby(CONDITION, sort=True):
        held = d.held.to_numpy(bool)
        if held.all() or not held.any():
            continue
        order = np.argsort(-d.pf.to_numpy(), kind="stable")
        tpr = np.concatenate([[0], np.cumsum(held[order]) / held.sum()])
        fpr = np.concatenate([[0], np.cumsum(~held[order]) / (~held).sum()])
        ax.plot(fpr, tpr, label=f"{' / '.join(map(str, key))} (AUC {roc_auc(d.pf.to_numpy(), held):.2f})")
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set(xlabel="false positive rate", ylabel="true positive rate", title="P_F as a predictor of held, per draw")
    if len(ax.lines) > 1:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.2, "every draw had the same outcome: no ROC curve", ha="center", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _outcome_plot(counts: pd.DataFrame, path: Path) -> None:
    fig, ax = _subplots(figsize=(6, 3.5))
    (counts.div(counts.sum(axis=1), axis=0)).plot.barh(stacked=True, ax=ax, width=0.7)
    ax.set(xlabel="fraction of draws", ylabel="")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _epsilon_plot(grasps: pd.DataFrame, path: Path) -> None:
    fig, ax = _subplots(figsize=(5, 4))
    ax.scatter(grasps.pf, grasps.epsilon, s=6, alpha=0.4)
    ax.set(xlabel="P_F", ylabel="Ferrari-Canny epsilon (nominal)",
           title=f"epsilon vs P_F (Spearman {spearman(grasps.pf.to_numpy(), grasps.epsilon.to_numpy()):.2f})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# -- page -------------------------------------------------------------------------------------------

def _table_html(df: pd.DataFrame) -> str:
    return df.to_html(index=False, float_format=lambda v: f"{v:.3f}", na_rep="n/a", border=0, classes="t")


def build_report(run: str | Path, reps: int = 1000, videos: list[tuple[str, Path]] | None = None) -> Path:
    """Write ``<run>/report/`` (index.html, PNGs, CSVs) and return the page's path.

    videos: replay videos to link, as (caption, mp4 path) pairs (the sweep renders the
    most surprising draws; see experiments.videos).
    """
    run = Path(run)
    t = load_tables(run)
    out = run / "report"
    out.mkdir(exist_ok=True)
    summary = condition_summary(t.draws, reps)
    agreement = engine_agreement(t.draws)
    spread = variant_spread(t.draws)
    objects = per_object(t.draws)
    outcomes = pd.crosstab([t.draws[c] for c in CONDITION], t.draws.outcome)
    per_grasp = grasp_outcomes(t.draws)
    calib = {" / ".join(map(str, key)): calibration(g.pf.to_numpy(), g.success.to_numpy())
             for key, g in per_grasp.groupby(CONDITION, sort=True)}
    calib_df = pd.concat([pd.DataFrame(v).assign(condition=k) for k, v in calib.items()], ignore_index=True)
    surprising = surprising_draws(t.draws, 12)

    summary.to_csv(out / "summary.csv", index=False)
    agreement.to_csv(out / "engine_agreement.csv", index=False)
    spread.to_csv(out / "contact_variants.csv", index=False)
    objects.to_csv(out / "per_object.csv", index=False)
    outcomes.to_csv(out / "outcomes.csv")
    calib_df.to_csv(out / "calibration.csv", index=False)
    surprising.to_csv(out / "surprising.csv", index=False)

    _scatter(per_grasp, out / "pf_vs_success.png")
    _calibration_plot(calib, out / "calibration.png")
    _roc_plot(t.draws, out / "roc.png")
    _outcome_plot(outcomes, out / "outcomes.png")
    if not t.grasps.empty:
        _epsilon_plot(t.grasps, out / "epsilon_vs_pf.png")

    key_cols = CONDITION + ["grasps", "draws", "success_rate", "mean_pf", "spearman", "spearman_low",
                            "spearman_high", "kendall", "auc_pf", "auc_pf_low", "auc_pf_high", "auc_epsilon",
                            "kappa_closure", "kappa_closure_low", "kappa_closure_high", "brier"]
    clear_cols = CONDITION + [c for c in ("spearman_clear", "spearman_clear_low", "spearman_clear_high",
                                          "auc_pf_clear", "auc_pf_clear_low", "auc_pf_clear_high",
                                          "kappa_closure_clear", "success_rate_clean_start", "auc_pf_clean_start")
                              if c in summary]
    confusion_cols = CONDITION + ["tn", "fp", "fn", "tp", "closure_accuracy"]
    topk_cols = CONDITION + [f"top{k}_{m}" for k in TOP_K for m in ("success", "precision")]
    failures = t.failures if not t.failures.empty else pd.DataFrame({"note": ["no failed tasks"]})
    bad_objects = (t.objects[t.objects.status != "ok"][["object", "source", "reason"]]
                   if not t.objects.empty else pd.DataFrame())
    noted = (t.objects[(t.objects.status == "ok") & (t.objects.notes.fillna("") != "")][["object", "notes"]]
             if not t.objects.empty and "notes" in t.objects else pd.DataFrame())
    video_items = "".join(
        f'<li><a href="{html.escape(str(Path(p).relative_to(out)) if Path(p).is_relative_to(out) else str(p))}">'
        f"{html.escape(caption)}</a></li>" for caption, p in (videos or []))
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>dexsim report: {html.escape(run.name)}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}}
table.t{{border-collapse:collapse;font-size:12px;margin:0.5em 0 1.5em}}table.t td,table.t th{{padding:2px 8px;
border-bottom:1px solid #ddd;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>Does analytic P_F predict simulated success? Run <code>{html.escape(run.name)}</code></h1>
<p>{len(per_grasp)} grasp-conditions, {len(t.draws)} simulated draws, {t.draws.object.nunique()} objects.
A draw succeeds only when held. Intervals are 95 % bootstraps over grasps. All numbers are also in the CSV
files beside this page.</p>
<h2>Per condition</h2>{_table_html(summary[key_cols])}
<img src="pf_vs_success.png"><img src="calibration.png"><img src="roc.png">
<h2>With the gripper's body: P_F counting draws where the open gripper starts in the object as failures,
and P_F among the draws that started clear</h2>{_table_html(summary[clear_cols])}
<h2>Analytic force closure against held, draw by draw</h2>{_table_html(summary[confusion_cols])}
<h2>Precision of the top-k grasps by P_F (per object)</h2>{_table_html(summary[topk_cols])}
<h2>PyBullet against MuJoCo on the same draws</h2>{_table_html(agreement) if not agreement.empty else "<p>one engine only</p>"}
<h2>Contact settings</h2>{_table_html(spread) if not spread.empty else "<p>no contact-settings variants in this run</p>"}
<h2>Outcomes</h2>{outcomes.to_html(border=0, classes="t")}<img src="outcomes.png">
<h2>Per object</h2>{_table_html(objects)}
<h2>Epsilon beside P_F</h2><img src="epsilon_vs_pf.png">
<h2>Most surprising draws</h2>{_table_html(surprising[["object", "grasp_id", "draw", "engine", "variant", "protocol", "pf", "outcome", "slip"]])}
<ul>{video_items or "<li>no videos rendered</li>"}</ul>
<h2>Objects that could not be used</h2>{_table_html(bad_objects) if not bad_objects.empty else "<p>none</p>"}
<h2>Objects with preprocessing notes</h2>{_table_html(noted) if not noted.empty else "<p>none</p>"}
<h2>Failed tasks</h2>{_table_html(failures)}
</body></html>"""
    atomic_write_text(out / "index.html", page)
    return out / "index.html"

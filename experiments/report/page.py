"""`dexsim report RUN`: the HTML page (conclusion first), its PNG plots and every table as CSV,
from the analysis of the run (experiments.report.analysis) and its prose (experiments.report.prose)."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.report import plots
from experiments.report.analysis import (BASELINE, CONDITION, NOISE_LABELS, Analysis, analyse, load_tables, part)
from experiments.report.prose import (budget_conclusion, conclusion, disagreement_paragraph, event_counts, headline,
                                      robustness_paragraphs)
from experiments.run.store import atomic_write_text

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


ROW_GROUP = ["noise", "grip", "support", "criterion"]


def _group_label(values: tuple) -> str:
    """A row group of the condition tables in words: its noise, grip, support and criterion."""
    c = dict(zip(ROW_GROUP, values))
    parts = [NOISE_LABELS.get(c["noise"], c["noise"]) or "full noise", f"grip {c['grip']}",
             "on a table" if c["support"] == "table" else "", f"{c['criterion']} criterion"]
    return ", ".join(p for p in parts if p)


def decomposition_html(decomp: pd.DataFrame, metric: str) -> str:
    """One table per metric: rows = (noise, grip, support, criterion; predictor), columns = engine x
    variant x protocol."""
    if decomp.empty:
        return "<p>none</p>"
    cols = list(dict.fromkeys(zip(decomp.engine, decomp.variant, decomp.protocol)))
    head = "".join(f"<th>{html.escape(' / '.join(x for x in (e, v if v != 'default' else '', p if p != 'lift' else '') if x))}</th>"
                   for e, v, p in cols)
    body = []
    for group, n_rows in decomp.groupby(ROW_GROUP, sort=False):
        body.append(f'<tr class="group"><td colspan="{len(cols) + 1}">{html.escape(_group_label(group))}</td></tr>')
        for label, p_rows in n_rows.groupby("predictor_label", sort=False):
            cells = []
            for e, v, p in cols:
                m = p_rows[(p_rows.engine == e) & (p_rows.variant == v) & (p_rows.protocol == p)]
                cells.append(f"<td>{_cell(m.iloc[0], metric) if len(m) else ''}</td>")
            body.append(f"<tr><th class='row'>{html.escape(label)}</th>{''.join(cells)}</tr>")
    return f'<table class="t d"><tr><th></th>{head}</tr>{"".join(body)}</table>'


def robustness_html(robust: pd.DataFrame) -> str:
    """The headline against P_F under each value of each protocol axis: rows = axis value, columns = engine."""
    if robust.empty:
        return "<p>one protocol only: nothing to vary</p>"
    engines = sorted(robust.engine.unique())
    head = "".join(f"<th>{html.escape(e)}</th>" for e in engines)
    body = []
    for axis, rows in robust.groupby("axis", sort=False):
        body.append(f'<tr class="group"><td colspan="{len(engines) + 1}">{html.escape(axis)}</td></tr>')
        for value, r in rows.groupby("value", sort=False):
            cells = []
            for e in engines:
                m = r[r.engine == e]
                if m.empty:
                    cells.append("<td></td>")
                    continue
                x = m.iloc[0]
                mark = "" if x.resolved else " (not resolved)"
                cells.append(f"<td>{x.delta_auc:+.2f}{html.escape(mark)}<br><small>{x.delta_auc_low:+.2f} to "
                             f"{x.delta_auc_high:+.2f}; {html.escape(x.predictor_label)} {x.auc:.2f}, P_F "
                             f"{x.baseline_auc:.2f}; held {x.held:.2f}</small></td>")
            body.append(f"<tr><th class='row'>{html.escape(str(value))}</th>{''.join(cells)}</tr>")
    return f'<table class="t d"><tr><th></th>{head}</tr>{"".join(body)}</table>'


CSS = """body{font-family:system-ui,sans-serif;max-width:1180px;margin:1.5em auto;padding:0 1em;color:#222;
line-height:1.45}h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.8em;border-bottom:1px solid #ddd}
h1 small{font-weight:normal;color:#555;font-size:.7em}
p.headline{font-size:1.25em;line-height:1.4;margin:.4em 0 .3em;color:#1d3557}
p.context{font-size:.95em;color:#444;margin:0 0 .6em}
p.lead{font-size:1em;background:#f4f7fb;border-left:4px solid #1d3557;padding:.6em 1em}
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
    (experiments.report.videos.object_replays: best and worst grasp, both engines side by side), shown full
    width in their own section. slip_bound (m), rotation_bound
    (rad): the simulated success criterion, drawn on the slip plot.
    """
    run = Path(run)
    out = run / "report"
    out.mkdir(exist_ok=True)
    a = analyse(load_tables(run), reps)
    counts = event_counts(a.main_grasps)
    first = headline(a.decomposition, counts)
    paragraphs = (conclusion(a.decomposition, a.agreement, a.summary, a.effects, a.condition_deltas, counts)
                  + robustness_paragraphs(a.robustness) + disagreement_paragraph(a.disagreements)
                  + budget_conclusion(a.budgets))
    for name, df in a.csv_tables().items():
        atomic_write_text(out / f"{name}.csv", df.to_csv(index=False))
    atomic_write_text(out / "conclusion.txt", "\n\n".join([" ".join(first), *paragraphs]) + "\n")
    figures = draw_figures(a, out, slip_bound, rotation_bound)
    atomic_write_text(out / "index.html", page_html(run.name, a, first, counts, paragraphs, figures, out,
                                                    videos or [], object_videos or []))
    return out / "index.html"


def draw_figures(a: Analysis, out: Path, slip_bound: float | None, rotation_bound: float | None) -> dict[str, Path | None]:
    """Every plot of the page as a PNG in ``out``, by name (None: nothing to draw)."""
    main = a.in_main_conditions(a.decomposition) if len(a.decomposition) else a.decomposition
    labels = dict(zip(a.decomposition.predictor, a.decomposition.predictor_label)) if len(a.decomposition) else {}
    figures: dict[str, Path | None] = {
        "headline": plots.headline_plot(main, out / "headline.png", labels.get(BASELINE, "")) if len(main) else None,
        "predictors": plots.predictor_auc_plot(a.decomposition, out / "predictors.png") if len(a.decomposition) else None,
        "calibration": plots.calibration_plot(a.calibration, out / "calibration.png"),
        "outcomes": plots.outcome_bins_plot(a.bins, out / "outcomes_by_pf.png")}
    wide = a.main_grasps.pivot_table(index=["object", "grasp_id"], columns="engine", values="success")
    figures["engines"] = None
    if {"mujoco", "pybullet"} <= set(wide.columns):
        wide = wide.join(a.main_grasps.groupby(["object", "grasp_id"]).pf.first())
        figures["engines"] = plots.engine_scatter(wide.dropna().reset_index(), out / "engines.png")
    figures["per object"] = plots.per_object_plot(a.main_grasps, out / "per_object.png")
    figures["slip"] = plots.slip_plot(a.in_main_conditions(a.tables.trials), out / "slip.png", slip_bound,
                                      rotation_bound)
    figures["variants"] = plots.variants_plot(a.spread, out / "contact_variants.png") if len(a.spread) else None
    figures["budgets"] = plots.budget_plot(a.budgets, out / "budgets.png") if len(a.budgets) else None
    return figures


def headline_html(a: Analysis, counts: pd.DataFrame) -> str:
    """The main conditions' table: a row per predictor, ROC-AUC, Spearman and kappa per engine, under the
    counts they come from."""
    headline = a.in_main_conditions(a.decomposition) if len(a.decomposition) else a.decomposition
    engines = [part(k, "engine") for k in a.mains]
    rows = "".join(
        f"<tr><th class='row'>{html.escape(r.predictor_label)}</th>"
        + "".join(f"<td>{_cell(h.iloc[0], m) if len(h) else ''}</td>" for m in ("auc", "spearman", "kappa")
                  for h in [headline[(headline.predictor == r.predictor) & (headline.engine == e)] for e in engines])
        + "</tr>" for r in headline.drop_duplicates("predictor").itertuples())
    held = counts.set_index("engine")
    count_cells = "".join(f"<td><small>{int(held.held.get(e, 0))} held / {int(held.trials.get(e, 0))}</small></td>"
                          for _ in range(3) for e in engines)
    return ("<table class='t d'><tr><th></th>" + "".join(f"<th colspan='{len(engines)}'>{m}</th>" for m in
            ("ROC-AUC", "Spearman", "kappa")) + "</tr><tr><th></th>"
            + "".join(f"<th>{e}</th>" for _ in range(3) for e in engines)
            + f"</tr><tr><th class='row'><small>from trials</small></th>{count_cells}</tr>{rows}</table>")


def _real_html(real: pd.DataFrame) -> str:
    """One row per judge: ROC-AUC and accuracy with intervals, then the confusion counts."""
    counts = ["says held, held", "says held, dropped", "says dropped, held", "says dropped, dropped"]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in ["ROC-AUC", "accuracy", *counts])
    body = "".join(f"<tr><th class='row'>{html.escape(r.judge)}</th><td>{_cell(r, 'auc')}</td>"
                   f"<td>{_cell(r, 'accuracy')}</td>" + "".join(f"<td>{r[c]:.0f}</td>" for c in counts) + "</tr>"
                   for _, r in real.iterrows())
    return f'<table class="t d"><tr><th>judge</th>{head}</tr>{body}</table>'


def _videos_html(videos: list[tuple[str, Path]], out: Path, wide: bool = False) -> str:
    figure = '<figure class="wide">' if wide else "<figure>"
    return "".join(f'{figure}<video controls preload="none" src="{html.escape(_rel(p, out))}"></video>'
                   f"<figcaption>{html.escape(caption)}</figcaption></figure>" for caption, p in videos)


def _context(a: Analysis, counts: pd.DataFrame) -> str:
    """The line under the headline: what was simulated, what counts as held, what the intervals are."""
    grasps = a.main_grasps.groupby(["object", "grasp_id"]).ngroups
    per_engine = "; ".join(f"{r.engine}: {int(r.held):,} of {int(r.trials):,} trials held"
                           for r in counts.itertuples())
    others = len(a.summary) - len(a.mains)
    return (f"{a.main_grasps.object.nunique()} objects, {grasps} grasps, each simulated under the same noise draws "
            f"as its analytic label ({per_engine}"
            + (f"; {others} more simulated condition{'s' if others > 1 else ''} below" if others > 0 else "")
            + "). Held: the object stays in the gripper (within the slip and rotation bounds of docs/sim.md) "
              "through the lift. Intervals: 95 % bootstrap over objects, then grasps.")


def page_html(name: str, a: Analysis, first: list[str], counts: pd.DataFrame, paragraphs: list[str],
              figures: dict[str, Path | None], out: Path, videos: list[tuple[str, Path]],
              object_videos: list[tuple[str, Path]]) -> str:
    """The report page of run ``name``: one headline sentence, the one figure that carries it (every
    predictor's ROC-AUC in both engines), then the details: the conclusion's paragraphs, every table
    and figure."""
    t = a.tables
    shown_summary = a.summary[["condition", "objects", "grasps", "trials", "success_rate", "success_rate_low",
                               "success_rate_high", "mean_pf", "top1_precision", "top5_precision"]]
    bad_objects = t.objects[t.objects.status != "ok"][["object", "source", "reason"]] if len(t.objects) else t.objects
    noted = t.objects[(t.objects.status == "ok") & (t.objects.notes.fillna("") != "")][["object", "notes"]] \
        if len(t.objects) else t.objects
    video_items = _videos_html(videos, out)
    object_items = _videos_html(object_videos, out, wide=True)
    grasps = a.per_grasp.groupby(["object", "grasp_id"]).ngroups

    def img(key):
        path = figures.get(key)
        return f"<figure><img src='{html.escape(path.name)}' alt='{html.escape(key)}'></figure>" if path else ""

    budgets = ("<h2>Fig. 9 in physics: does the planner's choice hold, and how soon?</h2>" + img("budgets")
               + _table_html(a.budgets)) if figures.get("budgets") else ""
    per_object = ("<h2>Per object: the best and the worst grasp by P_F (PyBullet left, MuJoCo right, the same draw)"
                  f'</h2><div class="videos">{object_items}</div>') if object_items else ""
    surprising = a.surprising[["object", "grasp_id", "draw", "engine", "pf", "outcome", "slip", "end_phase"]]
    real = ""
    if len(a.real):
        real = ("<h2>Real robot trials: each engine and each predictor against the real outcomes</h2>"
                f"<p>{int(a.real.real_trials.iloc[0])} real trials of {int(a.real.grasps.iloc[0])} grasps (the grasps "
                "file's success columns), real success rate "
                f"{a.real.real_success.iloc[0]:.2f}. A judge says held when its value is at least 0.5; intervals are "
                "95 % bootstraps over the real grasps.</p>" + _real_html(a.real) + _table_html(a.real_grasps))
    return f"""<!doctype html><html><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">
<title>dexsim report: {html.escape(name)}</title><style>{CSS}</style></head><body>
<h1>Does analytic P_F predict a simulated hold? <small>run <code>{html.escape(name)}</code></small></h1>
<p class="headline"><strong>{html.escape(first[0])}</strong> {html.escape(" ".join(first[1:]))}</p>
<p class="context">{html.escape(_context(a, counts))}</p>
{img("headline")}
<h2>What the numbers say</h2>
{''.join(f'<p class="lead">{html.escape(p)}</p>' for p in paragraphs)}
<p>{t.trials.object.nunique()} objects, {grasps} grasps, {len(t.trials)} simulated trials in
{len(a.summary)} conditions. Every number is also in the CSV files beside this page.</p>
{real}
<h2>Main conditions: every predictor</h2>{headline_html(a, counts)}
<h2>Does the headline survive the protocol? The best predictor against P_F under each grip force, success
criterion, support and noise condition</h2>{robustness_html(a.robustness)}
<h2>The gap, decomposed: what each modelling element changes in the ROC-AUC</h2>{effects_html(a.effects, a.mains)}
<h2>ROC-AUC of each predictor for a per-trial hold, every condition</h2>{decomposition_html(a.decomposition, "auc")}
{img("predictors")}
<h2>Per-grasp Spearman of each predictor with the simulated success rate</h2>{decomposition_html(a.decomposition, "spearman")}
<h2>Cohen's kappa of each predictor's per-draw verdict against held</h2>{decomposition_html(a.decomposition, "kappa")}
<h2>Simulated conditions</h2>{_table_html(shown_summary)}
<h2>Calibration and outcomes by P_F</h2>{img("calibration")}
{img("outcomes")}
{budgets}
<h2>Per object</h2>{img("per object")}{_table_html(_objects_wide(a.objects, a.mains))}
<h2>PyBullet against MuJoCo on the same draws</h2>{img("engines")}{_table_html(a.agreement)}
<h3>Where they disagree (main conditions, clear starts, no deep penetration)</h3>{_table_html(a.disagreements)}
<h2>Slip and rotation in the grip</h2>{img("slip")}
<h2>Contact settings</h2>{img("variants")}{_table_html(a.spread)}
<h2>Most surprising trials (distinct grasps)</h2>{_table_html(surprising)}
<div class="videos">{video_items or "<p>none filmed (<code>dexsim report RUN --videos N</code> films the N most "
                                     "surprising)</p>"}</div>
{per_object}
<h2>Objects that could not be used</h2>{_table_html(bad_objects)}
<h2>Objects with preprocessing notes</h2>{_table_html(noted)}
<h2>Failed tasks</h2>{_table_html(t.failures)}
</body></html>"""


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

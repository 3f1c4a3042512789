"""The report's conclusion in words: every number comes from the analysis tables
(experiments.report.analysis), nothing is written by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd

from experiments.report.analysis import BASELINE, CONDITION, DEEP_PENETRATION, SUBSETS, main_conditions, part

# A ROC-AUC needs this many held and this many not-held trials in a condition before it is a headline:
# from one held trial it is a ranking of one grasp.
MIN_EVENTS = 10
# An object bootstrap gives intervals from this many objects on (experiments.report.metrics.ObjectBootstrap).
MIN_OBJECTS = 3
# How a ROC-AUC reads in words, by its lower edges (0.5: chance, 1: a perfect ranking).
_STRENGTH = ((0.85, "very well"), (0.75, "well"), (0.65, "moderately"), (0.55, "weakly"), (0.0, "barely better "
                                                                                                "than chance"))


def event_counts(main_grasps: pd.DataFrame) -> pd.DataFrame:
    """Per engine of the main conditions: objects, trials, held and not-held trials, and whether the
    counts suffice for a headline (MIN_EVENTS of each)."""
    g = main_grasps.groupby("engine", sort=True).agg(objects=("object", "nunique"), trials=("trials", "sum"),
                                                     held=("held", "sum")).reset_index()
    g["not_held"] = g.trials - g.held
    g["enough"] = (g.held >= MIN_EVENTS) & (g.not_held >= MIN_EVENTS)
    return g


def _counts_text(c: pd.DataFrame) -> str:
    return "; ".join(f"{r.engine} {int(r.held)} held of {int(r.trials)} trials on {int(r.objects)} "
                     f"object{'s' if r.objects != 1 else ''}" for r in c.itertuples())


def headline(decomp: pd.DataFrame, counts: pd.DataFrame) -> list[str]:
    """The page's first sentences, for someone who has not read the rest: how well P_F ranks simulated
    holds in the main conditions (each engine's ROC-AUC), then the best predictor; or, when the trials
    are too few to rank anything, that, with the counts."""
    if decomp.empty or counts.empty:
        return ["No predictor could be scored: no simulated trial has an analytic label."]
    if not counts.enough.all():
        return [f"Too few outcomes to say how well P_F predicts a hold: {_counts_text(counts)}.",
                f"A ROC-AUC needs at least {MIN_EVENTS} held and {MIN_EVENTS} not held trials; the numbers below "
                "are shown with their counts and are not a conclusion."]
    mains = main_conditions(decomp)
    main = decomp.set_index(CONDITION).loc[[k for k in mains if k in set(decomp.set_index(CONDITION).index)]]
    main = main.reset_index()
    main = main[np.isfinite(main.auc)]
    base = main[main.predictor == BASELINE]
    if base.empty:
        return ["P_F could not be scored in the main conditions."]
    word = next(w for edge, w in _STRENGTH if base.auc.mean() >= edge)
    per_engine = " and ".join(f"{_fmt(r)} in {r.engine}" for _, r in base.iterrows())
    out = [f"P_F ranks simulated holds {word} here: ROC-AUC {per_engine} (0.5 is chance, 1 a perfect ranking)."]
    ranked = main.groupby("predictor").auc.mean()
    complete = main.groupby("predictor").engine.nunique() == base.engine.nunique()
    best = ranked[complete].idxmax()
    if best == BASELINE:
        out.append(f"No other of the {len(ranked) - 1} predictors does better.")
    else:
        rows = main[main.predictor == best]
        out.append(f"The best predictor is {rows.predictor_label.iloc[0]}: "
                   + " and ".join(f"{_fmt(r)} in {r.engine}" for _, r in rows.iterrows()) + ".")
    if (counts.objects < MIN_OBJECTS).any():
        out.append(f"Only {int(counts.objects.min())} object(s): no interval over objects, and nothing here says "
                   "how other objects would fare.")
    return out


def _fmt(e_row: pd.Series, metric: str = "auc") -> str:
    v, lo, hi = e_row[metric], e_row[f"{metric}_low"], e_row[f"{metric}_high"]
    if not np.isfinite(v):
        return "n/a"
    return f"{v:.2f} [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) else f"{v:.2f}"


def conclusion(decomp: pd.DataFrame, agreement: pd.DataFrame, summary: pd.DataFrame,
               effects: pd.DataFrame | None = None, condition_deltas: pd.DataFrame | None = None,
               counts: pd.DataFrame | None = None) -> list[str]:
    """Paragraphs stating what the numbers say: the best predictor per engine, what each modelling
    element adds over the model it extends (and how much of the gap to a perfect predictor it
    closes), how the noise conditions and variants move the baseline, and engine agreement.
    Every number comes from the tables; nothing here is written by hand. counts (event_counts):
    an engine with too few held or not-held trials gets its counts instead of a best predictor."""
    if decomp.empty:
        return ["No predictor could be scored: no simulated trial has an analytic label."]
    labels = dict(zip(decomp.predictor, decomp.predictor_label))
    mains = main_conditions(decomp)
    few = set() if counts is None else set(counts[~counts.enough].engine)
    paras = []
    first = []
    for key in mains:
        sub = decomp.set_index(CONDITION).loc[[key]].reset_index()
        sub = sub[np.isfinite(sub.auc)]
        if sub.empty:
            continue
        engine = part(key, "engine")
        if engine in few:
            c = counts.set_index("engine").loc[engine]
            first.append(f"In {engine}, {int(c.held)} of {int(c.trials)} trials held: too few held or not held "
                         f"(at least {MIN_EVENTS} of each) to say which predictor is best.")
            continue
        best = sub.loc[sub.auc.idxmax()]
        base = sub[sub.predictor == BASELINE]
        s = summary.set_index(CONDITION).loc[key]
        text = (f"In {engine} ({int(s.trials)} trials on {int(s.objects)} objects, simulated success "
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
        shared = ("noise", "grip", "support", "variant", "protocol")
        main = agreement[np.logical_and.reduce([agreement[c] == part(mains[0], c) for c in shared])].set_index("draws")
        if set(SUBSETS) <= set(main.index):
            a, c, s = (main.loc[x] for x in SUBSETS)
            paras.append(f"The engines agree on {_pct(a, 'agreement')} of all draws (kappa {_fmt(a, 'kappa')}) and on "
                         f"{_pct(c, 'agreement')} of the {int(c.n)} draws that started clear of the object in both "
                         f"(kappa {_fmt(c, 'kappa')}); the second measures physics, the first also counts the shared "
                         f"geometry check. Leaving out the {int(s.deep_excluded)} of those where a gripper sank over "
                         f"{DEEP_PENETRATION * 1e3:.0f} mm into the object: {_pct(s, 'agreement')}, kappa "
                         f"{_fmt(s, 'kappa')}.")
    return paras


def disagreement_paragraph(disagreements: pd.DataFrame, count: int = 3) -> list[str]:
    """The objects the engines see most differently, with the phases the losing engine lost them in."""
    if disagreements.empty:
        return []
    top = disagreements.head(count)
    parts = [f"{r.object} ({r.disagree:.0%} of {r.draws} draws; lost in {r['lost in'] or 'no phase'})"
             for _, r in top.iterrows()]
    return ["Where the engines disagree most (main conditions, clear starts): " + "; ".join(parts) + "."]


def _pct(row, metric: str) -> str:
    v, lo, hi = row[metric], row[f"{metric}_low"], row[f"{metric}_high"]
    return f"{v:.1%} [{lo:.1%}, {hi:.1%}]" if np.isfinite(lo) else f"{v:.1%}"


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


AXIS_NAMES = {"grip": "grip force", "criterion": "success criterion", "support": "support", "noise": "noise condition"}


def robustness_paragraphs(robust: pd.DataFrame) -> list[str]:
    """Per protocol axis, whether the headline (each engine's best predictor beating P_F) survives each of
    its values: the paired difference at each, and where its interval holds zero."""
    if robust.empty:
        return []
    paras = []
    for axis, rows in robust.groupby("axis", sort=False):
        parts = []
        for engine, r in rows.groupby("engine", sort=True):
            held = [f"{x.value} {_delta(x)} (held {x.held:.2f}; P_F {x.baseline_auc:.2f}, {x.predictor_label} "
                    f"{x.auc:.2f})" for x in r.itertuples()]
            fails = [x.value for x in r.itertuples() if not x.resolved]
            verdict = ("it holds at every one" if not fails else
                       f"it is not resolved at {', '.join(map(str, fails))}" if len(fails) < len(r) else
                       "it is resolved at none")
            parts.append(f"in {engine}, {r.predictor_label.iloc[0]} against P_F: " + "; ".join(held) + f": {verdict}")
        paras.append(f"The headline under each {AXIS_NAMES.get(axis, axis)} (ROC-AUC difference with a paired 95 % "
                     "interval over objects): " + ". ".join(parts) + ".")
    return paras

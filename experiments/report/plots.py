"""The report's figures, each a PNG written atomically. Built on matplotlib's object API
(``Figure``), so no global pyplot state and no backend to choose."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from experiments.run.store import atomic_write_bytes

OUTCOME_COLOURS = {"held": "#2a9d8f", "dropped": "#e76f51", "missed": "#f4a261", "start_in_collision": "#8d99ae",
                   "unstable": "#6d597a"}
ENGINE_COLOURS = {"mujoco": "#1d3557", "pybullet": "#e63946"}
DPI = 100


def _save(fig: Figure, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    return path


def _engine_colour(engine: str, k: int = 0) -> str:
    return ENGINE_COLOURS.get(engine, f"C{k}")


def calibration_plot(calib: pd.DataFrame, path: Path, label: str = "P_F") -> Path:
    """Mean simulated success against mean predicted probability per bin, one line per engine,
    with the bins' 95 % intervals (bootstrap over objects) and their grasp counts."""
    fig = Figure(figsize=(5.6, 4.6))
    ax = fig.subplots()
    for k, (engine, t) in enumerate(calib.groupby("engine", sort=True)):
        t = t[t["grasps"] > 0]
        colour = _engine_colour(engine, k)
        err = np.vstack([t["success"] - t["success_low"], t["success_high"] - t["success"]])
        ax.errorbar(t["mean_predicted"], t["success"], yerr=np.nan_to_num(np.clip(err, 0, None)), fmt="o-",
                    color=colour, capsize=3, label=engine)
        for x, y, n in zip(t["mean_predicted"], t["success"], t["grasps"]):
            ax.annotate(str(int(n)), (x, y), textcoords="offset points", xytext=(4, -10 if k else 6), fontsize=7,
                        color=colour)
    ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="perfect calibration")
    ax.set(xlim=(-0.02, 1.02), ylim=(-0.02, 1.05), xlabel=f"mean {label} in bin",
           ylabel="simulated success rate", title=f"Calibration ({label}; numbers: grasps per bin)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def outcome_bins_plot(bins: pd.DataFrame, path: Path) -> Path:
    """Stacked fractions of each outcome per P_F bin, one panel per engine; legend below."""
    engines = sorted(bins.engine.unique())
    fig = Figure(figsize=(5.2 * len(engines), 3.8))
    axes = np.atleast_1d(fig.subplots(1, len(engines), sharey=True))
    outcomes = [o for o in OUTCOME_COLOURS if o in bins.columns]
    for ax, engine in zip(axes, engines):
        t = bins[bins.engine == engine]
        left = np.zeros(len(t))
        labels = [_bin_label(b) for b in t["bin"]]
        for o in outcomes:
            ax.bar(labels, t[o], bottom=left, color=OUTCOME_COLOURS[o], label=o.replace("_", " "), width=0.8)
            left += t[o].to_numpy()
        for x, n in zip(labels, t["trials"]):
            ax.text(x, 1.01, str(int(n)), ha="center", fontsize=7)
        ax.set(title=f"{engine}: outcomes per P_F bin (numbers: trials)", xlabel="P_F bin", ylim=(0, 1.08))
        ax.tick_params(axis="x", labelsize=8)
    axes[0].set_ylabel("fraction of trials")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="upper center", ncol=len(outcomes), fontsize=8, bbox_to_anchor=(0.5, 0.0))
    return _save(fig, path)


def _bin_label(interval: str) -> str:
    """"(0.2, 0.4]" as "0.2-0.4" (pandas writes the first bin's edge as -0.001)."""
    low, high = (float(x) for x in interval.strip("([]").split(","))
    return f"{max(low, 0.0):.1f}-{high:.1f}"


def per_object_plot(per_grasp: pd.DataFrame, path: Path, columns: int = 5) -> Path:
    """Small multiples: per object, each grasp's P_F against its simulated success, per engine."""
    objects = sorted(per_grasp.object.unique())
    rows = -(-len(objects) // columns)
    fig = Figure(figsize=(2.4 * columns, 2.3 * rows))
    axes = np.atleast_2d(fig.subplots(rows, columns, squeeze=False))
    rng = np.random.default_rng(0)
    for ax, name in zip(axes.flat, objects):
        for k, (engine, g) in enumerate(per_grasp[per_grasp.object == name].groupby("engine", sort=True)):
            ax.scatter(g.pf, g.success + rng.uniform(-0.015, 0.015, len(g)), s=8, alpha=0.6,
                       color=_engine_colour(engine, k), label=engine)
        ax.plot([0, 1], [0, 1], "k:", lw=0.6)
        ax.set(xlim=(-0.05, 1.05), ylim=(-0.05, 1.05), title=name)
        ax.title.set_fontsize(9)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(objects):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="upper left")
    fig.supxlabel("analytic P_F", fontsize=9)
    fig.supylabel("simulated success rate", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def engine_scatter(wide: pd.DataFrame, path: Path) -> Path:
    """Per grasp: success rate in MuJoCo against PyBullet (same draws), coloured by P_F."""
    fig = Figure(figsize=(5.2, 4.6))
    ax = fig.subplots()
    rng = np.random.default_rng(0)
    sc = ax.scatter(wide["mujoco"] + rng.uniform(-0.01, 0.01, len(wide)),
                    wide["pybullet"] + rng.uniform(-0.01, 0.01, len(wide)), c=wide["pf"], cmap="viridis", s=12,
                    vmin=0, vmax=1, alpha=0.8)
    fig.colorbar(sc, ax=ax, label="P_F")
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set(xlim=(-0.03, 1.03), ylim=(-0.03, 1.03), xlabel="MuJoCo success rate", ylabel="PyBullet success rate",
           title="Per grasp, the same draws in both engines")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def slip_plot(trials: pd.DataFrame, path: Path, slip_bound: float | None = None,
              rotation_bound: float | None = None) -> Path:
    """Distributions of the object's slip (mm) and rotation (deg) in the palm frame over the load
    phase, per engine, for trials that closed on the object (held or dropped)."""
    closed = trials[trials.outcome.isin(["held", "dropped"])]
    fig = Figure(figsize=(10, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    for k, (engine, t) in enumerate(closed.groupby("engine", sort=True)):
        colour = _engine_colour(engine, k)
        slip = np.clip(t.slip.to_numpy() * 1e3, 0, 60)
        angle = np.clip(np.degrees(t.slip_angle.to_numpy()), 0, 60)
        ax1.hist(slip[np.isfinite(slip)], bins=np.linspace(0, 60, 41), histtype="step", lw=1.5, color=colour,
                 label=f"{engine} ({len(t)} trials)")
        ax2.hist(angle[np.isfinite(angle)], bins=np.linspace(0, 60, 41), histtype="step", lw=1.5, color=colour,
                 label=engine)
    for ax, bound, scale in ((ax1, slip_bound, 1e3), (ax2, rotation_bound, 180 / np.pi)):
        if bound is not None:
            ax.axvline(bound * scale, color="0.3", ls="--", lw=1, label="success bound")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax1.set(xlabel="slip in the palm frame (mm; clipped at 60)", ylabel="trials", title="Slip over the load phase")
    ax2.set(xlabel="rotation in the palm frame (deg; clipped at 60)", title="Rotation over the load phase")
    return _save(fig, path)


def variants_plot(spread: pd.DataFrame, path: Path) -> Path:
    """Per contact-settings variant: simulated success rate and rank correlation with the default."""
    fig = Figure(figsize=(10, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    for k, (engine, t) in enumerate(spread.groupby("engine", sort=True)):
        x = np.arange(len(t)) + 0.38 * k
        ax1.barh(x, t.success_rate, height=0.36, color=_engine_colour(engine, k), label=engine)
        ax2.barh(x, t.spearman_vs_default, height=0.36, color=_engine_colour(engine, k), label=engine)
        for ax in (ax1, ax2):
            for xi, name in zip(x, t.variant):
                ax.text(0.01, xi, name, va="center", fontsize=7, color="white")
    ax1.set(xlabel="simulated success rate", xlim=(0, 1), title="Success rate per contact setting", yticks=[])
    ax2.set(xlabel="Spearman of per-grasp success with the default", xlim=(-0.2, 1), yticks=[],
            title="Does the ranking of grasps survive the change?")
    ax1.legend(fontsize=8, loc="lower right")
    return _save(fig, path)


def predictor_auc_plot(decomp: pd.DataFrame, path: Path) -> Path:
    """ROC-AUC (with 95 % intervals) of every predictor, one panel per simulated condition."""
    conditions = list(dict.fromkeys(decomp.condition))
    cols = min(4, len(conditions))
    rows = -(-len(conditions) // cols)
    predictors = list(dict.fromkeys(decomp.predictor_label))
    fig = Figure(figsize=(3.1 * cols + 2.6, 0.28 * len(predictors) * rows + 1.2 * rows))
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False, sharex=True))
    y = np.arange(len(predictors))[::-1]
    for i, (ax, cond) in enumerate(zip(axes.flat, conditions)):
        t = decomp[decomp.condition == cond].set_index("predictor_label").reindex(predictors)
        err = np.vstack([t.auc - t.auc_low, t.auc_high - t.auc])
        ax.errorbar(t.auc, y, xerr=np.nan_to_num(np.clip(err, 0, None)), fmt="o", color="#1d3557", capsize=2, ms=4)
        ax.axvline(0.5, color="0.5", lw=0.8, ls=":")
        ax.set_title(cond, fontsize=8)
        ax.set_yticks(y, predictors if i % cols == 0 else [""] * len(predictors), fontsize=7)
        ax.set_xlim(0.3, 1.0)
        ax.grid(alpha=0.3)
        ax.tick_params(axis="x", labelsize=7)
    for ax in list(axes.flat)[len(conditions):]:
        ax.axis("off")
    fig.supxlabel("ROC-AUC for a simulated hold (dotted: chance)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def budget_plot(budgets: pd.DataFrame, path: Path) -> Path:
    """Simulated success of the grasp each policy returns against its budget of iterations, per
    engine, with 95 % intervals, beside the analytic normalised P_F of the same grasps."""
    engines = sorted(budgets.engine.unique())
    fig = Figure(figsize=(4.4 * (len(engines) + 1), 3.8))
    axes = np.atleast_1d(fig.subplots(1, len(engines) + 1, sharex=True))
    for k, policy in enumerate(sorted(budgets.policy.unique())):
        for ax, engine in zip(axes, engines):
            t = budgets[(budgets.policy == policy) & (budgets.engine == engine)].sort_values("budget")
            err = np.vstack([t.success - t.success_low, t.success_high - t.success])
            ax.errorbar(t.budget, t.success, yerr=np.nan_to_num(np.clip(err, 0, None)), fmt="o-", capsize=3,
                        color=f"C{k}", label=policy)
            ax.set_title(f"{engine}: simulated success of the returned grasp", fontsize=9)
        t = budgets[(budgets.policy == policy) & (budgets.engine == engines[0])].sort_values("budget")
        axes[-1].plot(t.budget, t.npf, "o-", color=f"C{k}", label=policy)
    axes[-1].set_title("analytic: normalised P_F of the returned grasp", fontsize=9)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("iterations (budget)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    return _save(fig, path)


def headline_plot(main: pd.DataFrame, path: Path, highlight: str = "") -> Path:
    """The report's one figure: every predictor's ROC-AUC for a simulated hold in the main conditions,
    with its 95 % interval, one marker per engine on the same row, best predictor at the top;
    ``highlight`` (a predictor label, P_F) in bold. main: decomposition rows of the main conditions."""
    order = main.groupby("predictor_label", sort=False).auc.mean().sort_values()
    engines = sorted(main.engine.unique())
    fig = Figure(figsize=(11.0, 0.32 * len(order) + 1.1))
    ax = fig.subplots()
    y = np.arange(len(order))
    step = 0.22 if len(engines) > 1 else 0.0
    for k, engine in enumerate(engines):
        t = main[main.engine == engine].set_index("predictor_label").reindex(order.index)
        err = np.vstack([t.auc - t.auc_low, t.auc_high - t.auc])
        ax.errorbar(t.auc, y + step * (k - (len(engines) - 1) / 2), xerr=np.nan_to_num(np.clip(err, 0, None)),
                    fmt="o", ms=5, capsize=2, color=_engine_colour(engine, k), label=engine)
    ax.axvline(0.5, color="0.4", lw=0.9, ls=":", label="chance")
    ax.set_yticks(y, order.index, fontsize=9)
    for tick in ax.get_yticklabels():
        if tick.get_text() == highlight:
            tick.set_fontweight("bold")
    ax.set_xlim(min(0.3, float(np.nanmin(main.auc_low.fillna(main.auc))) - 0.02), 1.0)
    ax.set_ylim(-0.6, len(order) - 0.2)
    ax.set_xlabel("ROC-AUC for a simulated hold, 95 % interval over objects (1 = a perfect ranking)", fontsize=9)
    ax.grid(alpha=0.3, axis="x")
    ax.legend(loc="lower right", fontsize=9, ncols=len(engines) + 1)
    fig.tight_layout()
    return _save(fig, path)

"""The correlation report on synthetic sweep tables with known structure."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from experiments.report import build_report, engine_agreement, surprising_draws, variant_spread


def _tables(tmp_path, informative: bool, identical_engines: bool):
    rng = np.random.default_rng(0)
    rows, grasps = [], []
    for obj in ("a", "b"):
        for g in range(15):
            pf = (g + 0.5) / 15
            grasps.append({"object": obj, "grasp_id": g, "pf": pf, "epsilon": 0.1 * pf, "selected": True})
            for i in range(8):
                closure = bool(rng.random() < pf)
                base = rng.random()
                for engine in ("mujoco", "pybullet"):
                    u = base if identical_engines else rng.random()
                    held = bool(u < pf) if informative else bool(u < 0.5)
                    rows.append({"object": obj, "grasp_id": g, "draw": i, "engine": engine, "variant": "default",
                                 "protocol": "lift", "outcome": "held" if held else "dropped", "held": held,
                                 "slip": 0.0, "time_of_loss": np.nan, "friction": 0.5, "closure": closure,
                                 "contact": "ok", "pf": pf, "epsilon": 0.1 * pf, "pf_clear": pf,
                                 "gripper_clear": True})
    run = tmp_path / "run"
    run.mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(run / "trials.parquet")
    pd.DataFrame(grasps).to_parquet(run / "grasps.parquet")
    pd.DataFrame([{"object": "a", "source": "a.obj", "status": "ok", "reason": "", "notes": ""},
                  {"object": "bad", "source": "bad.obj", "status": "error", "reason": "empty file",
                   "notes": ""}]).to_parquet(run / "objects.parquet")
    return run


def test_an_informative_pf_scores_high_and_a_useless_one_near_chance(tmp_path):
    good = build_report(_tables(tmp_path / "g", informative=True, identical_engines=False), reps=100)
    bad = build_report(_tables(tmp_path / "b", informative=False, identical_engines=False), reps=100)
    g = pd.read_csv(good.parent / "summary.csv")
    b = pd.read_csv(bad.parent / "summary.csv")
    assert (g.spearman > 0.6).all() and (g.auc_pf > 0.75).all()
    assert (g.spearman_low < g.spearman).all() and (g.spearman < g.spearman_high).all()
    assert (b.auc_pf.between(0.35, 0.65)).all() and (b.spearman.abs() < 0.5).all()
    assert (g.tn + g.fp + g.fn + g.tp == g.draws).all()
    page = good.read_text()
    assert "empty file" in page and "pf_vs_success.png" in page
    for name in ("summary.csv", "calibration.csv", "engine_agreement.csv", "per_object.csv", "outcomes.csv",
                 "pf_vs_success.png", "calibration.png", "roc.png", "outcomes.png"):
        assert (good.parent / name).stat().st_size > 0


def test_engine_agreement_is_one_for_identical_engines(tmp_path):
    run = _tables(tmp_path, informative=True, identical_engines=True)
    agree = engine_agreement(pd.read_parquet(run / "trials.parquet"))
    assert agree.agreement.tolist() == [1.0] and agree.kappa.iloc[0] == pytest.approx(1.0)


def test_variant_spread_measures_how_far_the_label_moves():
    rows = []
    for g in range(10):
        for i in range(4):
            for variant, held in (("default", i < 2), ("soft", i < 2), ("stiff", True)):
                rows.append({"engine": "mujoco", "protocol": "lift", "variant": variant, "object": "a",
                             "grasp_id": g, "held": held})
    spread = variant_spread(pd.DataFrame(rows)).set_index("variant")
    assert spread.loc["default", "success_rate"] == 0.5 and spread.loc["stiff", "success_rate"] == 1.0
    # per grasp: rates 0.5, 0.5, 1.0 -> population std 0.2357
    assert spread.mean_grasp_spread.iloc[0] == pytest.approx(np.std([0.5, 0.5, 1.0]))


def test_surprising_draws_are_the_most_wrong_ones():
    d = pd.DataFrame({"object": ["a"] * 4, "grasp_id": [0, 1, 2, 3], "draw": 0, "engine": "mujoco",
                      "pf": [0.95, 0.1, 0.5, 0.9], "outcome": ["dropped", "held", "held", "missed"],
                      "held": [False, True, True, False]})
    s = surprising_draws(d, 2)
    assert s.grasp_id.tolist() == [0, 1]           # the miss is not a surprise about P_F

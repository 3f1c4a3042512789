"""The report on synthetic run tables with known structure: predictors scored right, intervals
over objects, a conclusion computed from the numbers, distinct surprising grasps, and a page
that fits a 1280 px window in a real browser."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from experiments.report.analysis import (available_predictors, condition_effects, condition_summary, decomposition,
                                         element_effects, engine_agreement, grasp_outcomes, load_tables,
                                         surprising_draws)
from experiments.report.page import build_report
from experiments.report.prose import conclusion
from experiments.run import schema


def _write_run(run, informative: bool, identical_engines: bool, clearance_matters: bool = False, seed: int = 0,
               objects: tuple[str, ...] = ("a", "b", "c", "d")):
    """A run folder whose P_F predicts the simulated hold (informative) or does not, and whose
    clearance check decides it (clearance_matters: held iff the gripper started clear)."""
    rng = np.random.default_rng(seed)
    trials, predictions, grasps = [], [], []
    for obj in objects:
        for g in range(12):
            pf = (g + 0.5) / 12
            p_clear = 1.0 - 0.5 * (g % 2)
            grasps.append({"object": obj, "grasp_id": g, "pf": pf, "epsilon": 0.1 * pf, "selected": True})
            predictions.append({"object": obj, "grasp_id": g, "noise": "full", "grip": "1.5x", "support": "none",
                                "n_draws": 8, "pf": pf,
                                "pf_ci_low": pf, "pf_ci_high": pf, "p_clear": p_clear, "pf_clear": pf * p_clear})
            for i in range(8):
                closure = bool(rng.random() < pf)
                clear = bool(rng.random() < p_clear)
                base = rng.random()
                for engine in ("mujoco", "pybullet"):
                    u = base if identical_engines else rng.random()
                    held = clear if clearance_matters else (bool(u < pf) if informative else bool(u < 0.5))
                    trials.append({"object": obj, "grasp_id": g, "noise": "full", "grip": "1.5x", "support": "none",
                                   "draw": i, "engine": engine,
                                   "variant": "default", "protocol": "lift",
                                   "outcome": "held" if held else ("dropped" if clear else "start_in_collision"),
                                   "held": held, "slip": 0.001 * i, "slip_angle": 0.01, "time_of_loss": np.nan,
                                   "closed_gap": 0.03, "end_phase": "hold", "sim_time": 1.0, "friction": 0.5,
                                   "analytic_contact": "ok", "closure": closure, "gripper_clear": clear, "pf": pf,
                                   "pf_clear": pf * p_clear, "grasp_epsilon": 0.1 * pf,
                                   **{f"{p}_t{c}": 0.0 for p in ("object_twist", "gripper_twist") for c in "xyz"},
                                   **{f"{p}_r{c}": 0.0 for p in ("object_twist", "gripper_twist") for c in "xyz"}})
    run.mkdir(parents=True)
    # Written through the schema; the columns this fixture does not model are left null.
    frame = pd.DataFrame(trials)
    for name in schema.TRIALS.names:
        if name not in frame:
            frame[name] = None
    schema.TRIALS.from_frame(frame).to_pandas().to_parquet(run / "trials.parquet")
    pd.DataFrame(predictions).to_parquet(run / "predictions.parquet")
    pd.DataFrame(grasps).to_parquet(run / "grasps.parquet")
    pd.DataFrame([{"object": "a", "source": "a.obj", "status": "ok", "reason": "", "notes": ""},
                  {"object": "bad", "source": "bad.obj", "status": "error", "reason": "empty file",
                   "notes": ""}]).to_parquet(run / "objects.parquet")
    return run


def _decomp(run, reps=200):
    t = load_tables(run)
    predictors = available_predictors(t)
    return decomposition(grasp_outcomes(t, predictors), predictors, reps)


def test_an_informative_pf_scores_high_and_a_useless_one_near_chance(tmp_path):
    good = _decomp(_write_run(tmp_path / "g", informative=True, identical_engines=False)).set_index(
        ["engine", "predictor"])
    bad = _decomp(_write_run(tmp_path / "b", informative=False, identical_engines=False)).set_index(
        ["engine", "predictor"])
    for engine in ("mujoco", "pybullet"):
        g, b = good.loc[(engine, "fc_paper")], bad.loc[(engine, "fc_paper")]
        assert g.auc > 0.7 and g.spearman > 0.6 and g.kappa > 0.2
        assert abs(b.auc - 0.5) < 0.1 and abs(b.spearman) < 0.4
        assert g.auc_low < g.auc < g.auc_high and g.objects == 4 and g.trials == 4 * 12 * 8


def test_the_clearance_predictor_wins_when_clearance_decides_the_outcome(tmp_path):
    d = _decomp(_write_run(tmp_path / "c", informative=False, identical_engines=True, clearance_matters=True))
    main = d[d.engine == "mujoco"].set_index("predictor")
    assert main.loc["clearance", "kappa"] == pytest.approx(1.0)         # its verdict is the outcome
    assert main.auc.idxmax() == "clearance" and main.loc["clearance", "auc"] > main.loc["fc_paper", "auc"] + 0.2


def test_the_conclusion_is_computed_from_the_numbers(tmp_path):
    runs = {name: _write_run(tmp_path / name, informative=name == "good", identical_engines=False,
                             clearance_matters=name == "clear") for name in ("good", "clear")}
    texts = {}
    for name, run in runs.items():
        t = load_tables(run)
        predictors = available_predictors(t)
        per = grasp_outcomes(t, predictors)
        texts[name] = conclusion(decomposition(per, predictors, 100), engine_agreement(t.trials),
                                 condition_summary(per, 100), element_effects(per, predictors, 100),
                                 condition_effects(per, 100))
    assert texts["good"] != texts["clear"]
    assert "best predictor of a hold is force closure" in texts["good"][0]
    assert "best predictor of a hold is gripper clear" in texts["clear"][0]
    d = _decomp(runs["clear"], 100).set_index(["engine", "predictor"])
    auc = d.loc[("mujoco", "clearance"), "auc"]
    assert f"ROC-AUC {auc:.2f}" in texts["clear"][0]                    # the number in the text is the table's
    changes = [p for p in texts["clear"] if p.startswith("What each modelling element changes")]
    assert changes and "the gripper-body clearance check over force closure (paper soft finger): +" in changes[0]
    assert any("agree on" in p and "started clear" in p for p in texts["clear"])


def test_the_first_screen_is_one_headline_sentence_then_one_figure(tmp_path):
    run = _write_run(tmp_path / "r", informative=True, identical_engines=False)
    page = build_report(run, reps=100)
    body = page.read_text().split("<body>", 1)[1]
    order = [body.index(s) for s in ('class="headline"', "headline.png", "What the numbers say", "<table")]
    assert order == sorted(order)                     # the headline, its figure, then the details and tables
    first = (page.parent / "conclusion.txt").read_text().split("\n\n")[0]
    auc = _decomp(run, 100).set_index(["engine", "predictor"]).auc
    assert first.startswith("P_F ranks simulated holds ")
    for engine in ("mujoco", "pybullet"):             # each engine's number is the table's
        assert f"ROC-AUC {auc[(engine, 'fc_paper')]:.2f} [" in first or f"and {auc[(engine, 'fc_paper')]:.2f} [" in first
    assert (page.parent / "headline.png").stat().st_size > 10_000


def test_too_few_holds_give_their_counts_and_no_headline(tmp_path):
    run = _write_run(tmp_path / "one", informative=True, identical_engines=False, objects=("a",))
    trials = pd.read_parquet(run / "trials.parquet")
    held = np.zeros(len(trials), dtype=bool)
    held[trials.groupby("engine").head(1).index] = True           # one held trial per engine
    trials = trials.assign(held=held, outcome=np.where(held, "held", "dropped"))
    trials.to_parquet(run / "trials.parquet")
    page = build_report(run, reps=50)
    text = (page.parent / "conclusion.txt").read_text()
    assert text.startswith("Too few outcomes to say how well P_F predicts a hold: mujoco 1 held of 96 trials on 1 "
                           "object; pybullet 1 held of 96 trials on 1 object.")
    assert "best predictor" not in text and "In mujoco, 1 of 96 trials held: too few" in text
    assert "1 held / 96" in page.read_text()                       # the table says what its numbers come from


def test_element_effects_are_the_paired_differences_of_the_tables_aucs(tmp_path):
    run = _write_run(tmp_path / "c", informative=True, identical_engines=False, clearance_matters=True)
    t = load_tables(run)
    predictors = available_predictors(t)
    per = grasp_outcomes(t, predictors)
    decomp = decomposition(per, predictors, 200).set_index(["engine", "predictor"])
    effects = element_effects(per, predictors, 200)
    assert len(effects) and set(effects.predictor) <= {p.key for p in predictors if p.base}
    for r in effects.itertuples():
        expected = decomp.loc[(r.engine, r.predictor), "auc"] - decomp.loc[(r.engine, r.base), "auc"]
        assert r.delta_auc == pytest.approx(expected, abs=1e-12)
        assert r.delta_auc_low <= r.delta_auc <= r.delta_auc_high
    # a predictor against itself: zero, with a zero-width paired interval
    same = per.assign(score_fc_two_sided=per.score_fc_paper)
    two_sided = element_effects(same, predictors, 200).query("predictor == 'fc_two_sided'")
    assert (two_sided.delta_auc == 0).all() and (two_sided.delta_auc_low == 0).all() and (two_sided.delta_auc_high == 0).all()


def test_condition_effects_compare_each_condition_with_the_main_one_on_the_same_grasps(tmp_path):
    run = _write_run(tmp_path / "v", informative=True, identical_engines=False)
    t = load_tables(run)
    per = grasp_outcomes(t, available_predictors(t))
    copy = per.assign(variant="copy")
    uninformed = per.assign(variant="uninformed", held=per.trials - per.held)     # outcomes inverted
    deltas = condition_effects(pd.concat([per, copy, uninformed]), 200).set_index(["engine", "variant"])
    assert set(deltas.index.get_level_values("variant")) == {"copy", "uninformed"}
    for engine in per.engine.unique():
        assert deltas.loc[(engine, "copy"), "delta_auc"] == 0
        main = decomposition(per, available_predictors(t), 50).set_index(["engine", "predictor"]).loc[(engine, "fc_paper"), "auc"]
        assert deltas.loc[(engine, "uninformed"), "delta_auc"] == pytest.approx((1 - main) - main, abs=1e-9)


def test_engine_agreement_on_all_draws_and_on_clear_starts(tmp_path):
    run = _write_run(tmp_path / "s", informative=True, identical_engines=True)
    trials = pd.read_parquet(run / "trials.parquet")
    agree = engine_agreement(trials, 200).set_index("draws")
    assert agree.loc["all draws", "agreement"] == 1.0 and agree.loc["all draws", "kappa"] == 1.0
    assert agree.loc["clear start in both", "n"] < agree.loc["all draws", "n"]
    # A pad sunk 3 mm into object "a" in one engine: those draws leave the third subset, and are counted.
    sunk = (trials.object == "a") & (trials.engine == "pybullet") & (trials.outcome != "start_in_collision")
    trials["max_penetration"] = np.where(sunk, 0.003, 0.0002)
    agree = engine_agreement(trials, 200).set_index("draws")
    deep = agree.loc["clear start, no deep penetration"]
    assert deep.deep_excluded == int(sunk.sum()) and deep.n == agree.loc["clear start in both", "n"] - sunk.sum()
    # Engines that disagree on a random half of the draws: agreement near 0.5, with an interval over objects.
    rng = np.random.default_rng(0)
    flipped = trials.copy()
    pick = (flipped.engine == "pybullet") & (rng.random(len(flipped)) < 0.5)
    flipped.loc[pick, "held"] = ~flipped.loc[pick, "held"]
    row = engine_agreement(flipped, 200).set_index("draws").loc["all draws"]
    assert 0.35 < row.agreement < 0.65 and row.agreement_low < row.agreement < row.agreement_high


def test_surprising_draws_are_distinct_grasps_and_real_surprises(tmp_path):
    run = _write_run(tmp_path / "s", informative=False, identical_engines=False)
    picks = surprising_draws(pd.read_parquet(run / "trials.parquet"), 8)
    assert len(picks) == 8 and not picks.duplicated(["object", "grasp_id"]).any()
    assert (picks[picks.held].pf < 0.5).all() and (picks[~picks.held].pf > 0.5).all()


def test_report_writes_page_plots_and_csvs(tmp_path):
    run = _write_run(tmp_path / "r", informative=True, identical_engines=False)
    page = build_report(run, reps=100)
    text = page.read_text()
    assert "best predictor of a hold" in text and "empty file" in text
    for name in ("decomposition.csv", "summary.csv", "calibration.csv", "engines.png", "per_object.png",
                 "slip.png", "predictors.png", "outcomes_by_pf.png", "conclusion.txt"):
        assert (page.parent / name).stat().st_size > 0, name
    calib = pd.read_csv(page.parent / "calibration.csv")
    assert calib.grasps.sum() == 2 * 4 * 12                               # every grasp in one bin per engine
    filled = calib[calib.grasps > 0]
    assert (filled.success_low <= filled.success).all() and (filled.success <= filled.success_high).all()


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs Debian's chromium (make report-screenshot)")
def test_the_page_fits_a_1280_px_window_in_chromium(tmp_path):
    from experiments.report.browser import layout_width, measure, screenshot
    run = _write_run(tmp_path / "r", informative=True, identical_engines=False)
    page = build_report(run, reps=50)
    width, bottom = measure(page, 1280)
    assert width <= 1280 and 0 < bottom <= 800             # the headline and its figure fill the first screen
    png = screenshot(page, tmp_path / "shot.png", 1280, 3000)
    assert png.stat().st_size > 50_000
    # The measurement can fail: a page with a table wider than the window is caught.
    wide = page.with_name("wide.html")
    wide.write_text(page.read_text().replace("<body>", "<body><table><tr>" + "<td>wide-cell</td>" * 300 + "</tr></table>"))
    assert layout_width(wide, 1280) > 1280


def test_per_object_replays_have_their_own_full_width_section(tmp_path):
    import json

    from experiments.report.videos import object_replays
    run = _write_run(tmp_path / "r", informative=True, identical_engines=False)
    folder = run / "report" / "videos"
    folder.mkdir(parents=True)
    for name in ("a", "b"):                      # already filmed: kept with their captions, not filmed again
        (folder / f"{name}_best_worst.mp4").write_bytes(b"mp4")
        (folder / f"{name}_best_worst.json").write_text(json.dumps({"caption": f"{name}: best grasp 11 held"}))
    made = object_replays(run, ["a", "b"])
    assert made == [("a: best grasp 11 held", folder / "a_best_worst.mp4"),
                    ("b: best grasp 11 held", folder / "b_best_worst.mp4")]
    text = build_report(run, reps=50, object_videos=made).read_text()
    section = text.split("Per object: the best and the worst grasp by P_F")[1].split("<h2>")[0]
    assert section.count('<figure class="wide">') == 2 and 'src="videos/b_best_worst.mp4"' in section
    assert "a: best grasp 11 held" in section
    assert "Per object: the best and the worst" not in build_report(run, reps=50).read_text()


def test_videos_filmed_before_are_shown_and_none_is_not_called_rendered(tmp_path):
    from experiments.report.analysis import surprising_draws
    from experiments.report.videos import surprising_videos, video_name
    run = _write_run(tmp_path / "r", informative=True, identical_engines=False)
    assert "none filmed" in build_report(run, reps=50).read_text()
    picks = surprising_draws(pd.read_parquet(run / "trials.parquet"), 12)
    folder = run / "report" / "videos"
    folder.mkdir(parents=True)
    for row in list(picks.itertuples(index=False))[:2]:           # as `dexsim simulate --videos 2` left them
        (folder / video_name(row)).write_bytes(b"mp4")
    films = surprising_videos(run, 0)                               # nothing filmed now, the two found
    assert [p.name for _, p in films] == [video_name(r) for r in list(picks.itertuples(index=False))[:2]]
    text = build_report(run, reps=50, videos=films).read_text()
    assert text.count("<video") == 2 and "none filmed" not in text

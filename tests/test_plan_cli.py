"""Dex-Net's planner in the pipeline: `dexsim plan` on a mesh the database has never seen, its
ranked grasps simulated by `dexsim simulate`, and the budget selection executing exactly the grasp
each policy returned (Fig. 9 in physics), for any objective; a bad objective name refused in one line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import trimesh
from scipy.stats import spearmanr

from experiments.cli import main
from experiments.pipeline.label import grasps_from_table
from experiments.pipeline.plan import PlannerConfig, database, plan_config
from experiments.run.config import build
from experiments.studies.database import BuildConfig, build_database
from planning.mesh import load_prepared
from planning.bandits import TableOracle
from planning.objectives import objective
from planning.planner import plan_grasps

TINY_DB = {
    "database": {"n_draws": 40, "sampler": {"n_grasps": 40}, "prepare": {"sdf": {"resolution": 32}},
                 "views": {"n_azimuth": 3, "elevations": [0.0], "radius_factors": [1.0], "image_size": 16},
                 "train": {"epochs": 2, "threads": 1}, "net": {"channels": [4, 8], "hidden": 16}},
    "objects": {"per_category": 3, "categories": ["box", "can", "bottle"], "n_random": 0},
    "executor": {"kind": "serial"},
}


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory):
    folder = tmp_path_factory.mktemp("db")
    assert build_database(build(BuildConfig, TINY_DB), folder).n_objects == 9
    return folder


@pytest.fixture(scope="module")
def planned(tiny_db, tmp_path_factory):
    """A mug-like cylinder with a handle the box/can/bottle database has never seen, planned."""
    tmp = tmp_path_factory.mktemp("plan")
    body = trimesh.creation.cylinder(radius=0.035, height=0.09, sections=32)
    handle = trimesh.creation.box((0.02, 0.012, 0.05))
    handle.apply_translation((0.045, 0.0, 0.0))
    trimesh.util.concatenate([body, handle]).export(tmp / "mug.stl")
    run = tmp / "run"
    code = main(["plan", str(tmp / "mug.stl"), "--db", str(tiny_db), "--out", str(run), "--iterations", "300",
                 "--budgets", "1", "30", "300", "--top", "4", "--neighbours", "3", "--executor", "serial", "--quiet"])
    assert code == 0
    return run, tmp


def test_plan_writes_ranked_grasps_in_the_label_tables_format(planned, capsys):
    run, _ = planned
    plan = pd.read_parquet(run / "plan.parquet")
    grasps = pd.read_parquet(run / "grasps.parquet")
    assert len(plan) == len(grasps) > 10 and set(plan.policy) == {"dexnet"}
    best = plan.sort_values("rank").iloc[0]
    assert best.lcb == plan.lcb.max()                                     # the returned grasp maximises the LCB
    assert plan.pulls.sum() == 300
    neighbours = pd.read_parquet(run / "neighbours.parquet")
    assert len(neighbours) == 3 and set(neighbours.category) <= {"box", "can", "bottle"}
    selection = pd.read_parquet(run / "selection.parquet").sort_values("rank")
    assert list(selection.grasp_id) == list(plan.sort_values("rank").grasp_id[:4])
    assert grasps.set_index("grasp_id").loc[selection.grasp_id, "selected"].all()


def test_the_posterior_means_track_the_label_draws_p_f(planned):
    run, _ = planned
    plan = pd.read_parquet(run / "plan.parquet").merge(pd.read_parquet(run / "grasps.parquet")[["grasp_id", "pf"]])
    # The planner's pulls are the label's draws: its successes on a grasp are the label's closures.
    pulled = plan[plan.pulls >= 5]
    assert len(pulled) >= 5
    assert spearmanr(pulled["mean"], pulled.pf).statistic > 0.5
    draws = pd.read_parquet(run / "draws.parquet")
    for r in pulled.itertuples():
        closures = draws[(draws.grasp_id == r.grasp_id) & (draws.draw < min(r.pulls, 40))].sort_values("draw")
        if r.pulls <= 40:
            assert closures.closure.sum() == r.successes


def test_simulate_executes_the_plans_top_grasps(planned):
    run, tmp = planned
    assert main(["simulate", str(run), "--draws", "2", "--engine", "mujoco", "--executor", "serial", "--quiet",
                 "--cache", str(tmp / "cache")]) == 0
    trials = pd.read_parquet(run / "trials.parquet")
    selection = pd.read_parquet(run / "selection.parquet")
    assert set(trials.grasp_id) == set(selection.grasp_id) and len(trials) == 4 * 2


def test_budget_selection_executes_exactly_what_each_policy_returned(tiny_db, tmp_path):
    mesh = tmp_path / "box.stl"
    trimesh.creation.box((0.04, 0.05, 0.07)).export(mesh)
    config = tmp_path / "sweep.toml"
    config.write_text(f"""
[objects]
paths = ["{mesh}"]
[objects.corpus]
categories = ["mug"]
per_category = 1
seeds = [3]
[label]
n_draws = 40
grips = [{{mode = "relative", multiple = 1.5}}, {{mode = "absolute"}}]
[label.sampler]
n_grasps = 12
[label.prepare]
rescale = true
[label.prepare.sdf]
resolution = 32
[selection]
mode = "all"
policies = ["thompson", "dexnet_no_prior", "dexnet"]
objectives = ["fc_paper", "pads_clear"]
budgets = [1, 20]
trials = 2
[plan]
database = "{tiny_db}"
[simulation]
engines = ["mujoco"]
draws = 4
[executor]
kind = "serial"
[report]
videos = 0
bootstrap = 20
""")
    run = tmp_path / "run"
    assert main(["sweep", str(config), "--out", str(run), "--quiet"]) == 0
    objects = pd.read_parquet(run / "objects.parquet")
    assert list(objects.object) == ["box", "mug_1000_s3"] and objects.source.iloc[1] == "corpus:mug/1000?seed=3"
    selection = pd.read_parquet(run / "selection.parquet")
    picks = selection[selection.budget >= 0]
    # Per object: 3 policies x 2 trials x 2 budgets for force closure (any grip), and for the
    # grip-dependent pads objective the same at each of the two grips.
    assert len(picks) == 2 * 3 * 2 * 2 * (1 + 2)
    assert set(zip(picks.objective, picks.grip)) == {("fc_paper", ""), ("pads_clear", "1.5x"), ("pads_clear", "rated")}
    draws = pd.read_parquet(run / "draws.parquet")
    grasps = pd.read_parquet(run / "grasps.parquet")
    base = plan_config(PlannerConfig(database=str(tiny_db)), n_iterations=20, budgets=(1, 20))
    for (name, goal, grip), rows in picks.groupby(["object", "objective", "grip"]):
        # The policies' pulls are the run's own label draws: a bandit on a table of the label's
        # verdicts of the objective (20 pulls never reach past the 40 labelled draws) returns the same.
        d = draws[(draws.object == name) & (draws.noise == "full") & (draws.support == "none")
                  & (draws.grip == (grip or "1.5x"))].sort_values(["grasp_id", "draw"])
        verdict = objective(goal).outcomes({c: d[c].to_numpy(bool).reshape(-1, 40) for c in objective(goal).columns})
        g = grasps[grasps.object == name].sort_values("grasp_id")
        obj = load_prepared(run / "objects" / name / "prepared")
        for (policy, trial), r in rows.groupby(["selector", "trial"]):
            cfg = dataclasses.replace(plan_config(PlannerConfig(database=str(tiny_db)), n_iterations=20,
                                                  budgets=(1, 20), goal=goal), policy=policy, trial=int(trial))
            planned = plan_grasps(obj, grasps_from_table(g), database(str(tiny_db)), cfg,
                                  oracle=TableOracle(verdict))
            assert list(r.sort_values("budget").grasp_id) == [int(g.grasp_id.iloc[i]) for i in planned.returned]
    assert base.objective == "fc_paper"
    trials = pd.read_parquet(run / "trials.parquet")
    assert set(picks.grasp_id) <= set(trials.grasp_id) and set(trials.grip) == {"1.5x", "rated"}
    budgets = pd.read_csv(run / "report" / "budgets.csv", keep_default_na=False)
    lines = {"thompson", "dexnet_no_prior", "dexnet", "oracle", "oracle, held-out draws", "random candidate"}
    assert set(budgets.policy) == lines and set(budgets.budget) == {1, 20} and set(budgets.grip) == {"1.5x", "rated"}
    assert budgets.success.astype(float).between(0, 1).all()
    # Every candidate was simulated: the oracle is the best candidate's success, the random line their mean.
    per = trials[(trials.engine == "mujoco") & (trials.grip == "1.5x")].groupby(["object", "grasp_id"]).held.mean()
    row = budgets[(budgets.policy == "oracle") & (budgets.grip == "1.5x")].iloc[0]
    assert float(row.success) == pytest.approx(per.groupby(level="object").max().mean())
    row = budgets[(budgets.policy == "random candidate") & (budgets.grip == "1.5x")].iloc[0]
    assert float(row.success) == pytest.approx(per.groupby(level="object").mean().mean())
    dexnet = budgets[(budgets.policy == "dexnet")]
    policies = budgets[budgets.policy.isin(["thompson", "dexnet_no_prior", "dexnet"])]
    assert dexnet.prior_gain.astype(float).notna().all() and (policies.share.astype(float) <= 1 + 1e-9).all()
    assert "closest to the oracle" in (run / "report" / "conclusion.txt").read_text()


def test_plan_maximises_the_objective_it_is_given(planned, tiny_db, capsys):
    _, tmp = planned
    run = tmp / "pads"
    code = main(["plan", str(tmp / "mug.stl"), "--db", str(tiny_db), "--out", str(run), "--objective", "pads_clear",
                 "--iterations", "60", "--budgets", "60", "--top", "3", "--neighbours", "3", "--executor", "serial"])
    assert code == 0
    out = capsys.readouterr().out
    assert "dexnet maximising pads_clear" in out and "label pads_clear" in out
    plan = pd.read_parquet(run / "plan.parquet").merge(pd.read_parquet(run / "grasps.parquet")[["grasp_id", "pf"]])
    draws = pd.read_parquet(run / "draws.parquet")
    assert set(plan.objective) == {"pads_clear"} and set(plan.grip) == set(draws.grip) and plan.pulls.sum() == 60
    # Its pulls and label rate are the label draws' pads-held-and-gripper-clear verdicts, not force closure.
    d = draws[draws.noise == "full"]
    d = d.assign(verdict=d.pads_held.astype(bool) & d.gripper_clear.astype(bool))
    rate = d.groupby("grasp_id").verdict.mean()
    np.testing.assert_allclose(plan.set_index("grasp_id").label_rate.sort_index(), rate.sort_index())
    assert (plan.label_rate != plan.pf).any()
    for r in plan[(plan.pulls > 0) & (plan.pulls <= 40)].itertuples():
        assert d[(d.grasp_id == r.grasp_id) & (d.draw < r.pulls)].verdict.sum() == r.successes
    selection = pd.read_parquet(run / "selection.parquet")
    assert set(selection.objective) == {"pads_clear"}


def test_a_bad_objective_is_refused_in_one_line(planned, tiny_db, tmp_path, capsys):
    _, tmp = planned
    assert main(["plan", str(tmp / "mug.stl"), "--db", str(tiny_db), "--out", str(tmp_path / "run"),
                 "--objective", "pf"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--objective" in err[0] and "'pf'" in err[0] and "pads_clear" in err[0]
    assert not (tmp_path / "run").exists()
    config = tmp_path / "sweep.toml"
    config.write_text(f'[objects]\npaths = ["{tmp / "mug.stl"}"]\n[selection]\npolicies = ["thompson"]\n'
                      'objectives = ["fc_paper", "pf"]\n')
    assert main(["sweep", str(config), "--out", str(tmp_path / "sweep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "selection.objectives" in err[0] and "'pf'" in err[0]

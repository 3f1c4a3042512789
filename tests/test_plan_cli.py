"""Dex-Net's planner in the pipeline: `dexsim plan` on a mesh the database has never seen, its
ranked grasps simulated by `dexsim simulate`, and the budget selection executing exactly the grasp
each policy returned (Fig. 9 in physics)."""

from __future__ import annotations

import dataclasses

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
[label]
n_draws = 40
[label.sampler]
n_grasps = 20
[label.prepare.sdf]
resolution = 32
[selection]
mode = "stratified"
grasps_per_object = 2
policies = ["thompson", "dexnet"]
budgets = [1, 20]
trials = 2
[plan]
database = "{tiny_db}"
[simulation]
engines = ["mujoco"]
draws = 2
[executor]
kind = "serial"
[report]
videos = 0
bootstrap = 20
""")
    run = tmp_path / "run"
    assert main(["sweep", str(config), "--out", str(run), "--quiet"]) == 0
    selection = pd.read_parquet(run / "selection.parquet")
    picks = selection[selection.budget >= 0]
    assert len(picks) == 2 * 2 * 2                                       # policies x budgets x trials
    grasps = pd.read_parquet(run / "grasps.parquet").sort_values("grasp_id")
    obj = load_prepared(run / "objects" / "box" / "prepared")
    base = plan_config(PlannerConfig(database=str(tiny_db)), n_iterations=20, budgets=(1, 20))
    for (policy, trial), rows in picks.groupby(["selector", "trial"]):
        r = plan_grasps(obj, grasps_from_table(grasps), database(str(tiny_db)),
                        dataclasses.replace(base, policy=policy, trial=int(trial)))
        assert list(rows.sort_values("budget").grasp_id) == [int(grasps.grasp_id.iloc[i]) for i in r.returned]
    trials = pd.read_parquet(run / "trials.parquet")
    assert set(picks.grasp_id) <= set(trials.grasp_id)
    budgets = pd.read_csv(run / "report" / "budgets.csv")
    assert set(budgets.policy) == {"thompson", "dexnet"} and set(budgets.budget) == {1, 20}
    assert budgets.success.between(0, 1).all()

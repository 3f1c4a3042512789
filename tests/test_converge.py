"""`dexsim converge` end to end on a tiny database, resume, bad inputs, and the curve arithmetic."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from experiments.cli import main
from experiments.run.config import ConfigError, build
from experiments.studies.converge import ConvergeConfig, iterations_to, select_test_objects, summarise_curves
from experiments.studies.database import BuildConfig, build_database
from planning.database import GraspDatabase

TINY_DB = {
    "database": {"n_draws": 20, "sampler": {"n_grasps": 30}, "prepare": {"sdf": {"resolution": 32}},
                 "views": {"n_azimuth": 3, "elevations": [0.0], "radius_factors": [1.0], "image_size": 16},
                 "train": {"epochs": 2, "threads": 1}, "net": {"channels": [4, 8], "hidden": 16}},
    "objects": {"categories": ["box", "can", "bottle"], "per_category": 3, "n_random": 0},
}

CONFIG = """
database = "{db}"
n_trials = 3
n_iterations = 60
truth_draws = 60
methods = ["uniform", "thompson", "dexnet_0", "dexnet_5", "dexnet_5_fitted", "dexnet_5_capped"]
n_neighbours = 3
validation_objects = 3
search_grasps = 10
figure_categories = ["box"]
margin_from = 20
# Every rule's prior on every object (the default gate turns this tiny database's test objects away;
# test_objects_beyond_the_gate_follow_the_fallback_policy sets one).
gate_multiple = inf

[test]
categories = ["box", "can"]

[grid]
center = [0.0, 50.0]
axis = [0.0, 4.0]
moment_arms = [0.0]
heightmaps = [0.0, 20.0]
shape = [0.0, 1.0]

[executor]
kind = "{kind}"
workers = 2
"""


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory):
    """Nine corpus objects (3 boxes, cans, bottles) with 30 grasps and 20 draws each; no drills."""
    folder = tmp_path_factory.mktemp("db")
    build_database(build(BuildConfig, TINY_DB | {"executor": {"kind": "serial"}}), folder)
    return folder


def _config(tmp_path, db, kind="serial", name="c.toml"):
    path = tmp_path / name
    path.write_text(CONFIG.format(db=db, kind=kind))
    return path


def test_end_to_end_writes_curves_and_iterations(tiny_db, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["converge", str(_config(tmp_path, tiny_db)), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "Dex-Net 1.0, 5 prior objects" in printed and "target, " in printed
    for name in ("curves.csv", "iterations.csv", "curves.png", "summary.json", "weights.json"):
        assert (out / name).stat().st_size > 0
    curves = pd.read_csv(out / "curves.csv")
    groups = set(curves["group"])
    assert {"known categories", "novel categories", "box_1000", "can_1000", "drill_1000"} <= groups
    known = curves[(curves.group == "known categories") & (curves.rule == "lcb")]
    assert set(known["method"]) == {"uniform", "thompson", "dexnet_0", "dexnet_5", "dexnet_5_fitted",
                                    "dexnet_5_capped"}
    assert (known.groupby("method")["iteration"].max() == 60).all()
    assert curves["mean"].between(0.0, 1.0).all()
    # Bootstrap intervals hold the mean (a percentile interval of means of resamples).
    assert (curves["low"] <= curves["mean"] + 1e-9).all() and (curves["mean"] <= curves["high"] + 1e-9).all()
    # Every independent method starts from the same flat prior: the same returned grasp.
    start = known[known.iteration == 0].set_index("method")["mean"]
    assert start["uniform"] == start["thompson"] == start["dexnet_0"]
    iters = pd.read_csv(out / "iterations.csv")
    assert {"iterations_to_90", "iterations_to_95", "speedup_vs_thompson", "speedup_to_90", "first_low",
            "first_high", "margin_vs_thompson_low"} <= set(iters.columns)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_test_objects"] == 3 and summary["failures"] == []
    # The drill's category is not in the database, so its neighbours are other categories.
    assert {c for _, c, _ in summary["neighbours"]["drill_1000"]["5"]} <= {"box", "can", "bottle"}
    assert len(summary["neighbours"]["box_1000"]["5"]) == 3
    weights = json.loads((out / "weights.json").read_text())
    assert weights["searched"] and len(weights["top"]) == 10
    # The fitted prior scale and cap are candidates of their fits, and what the priors use.
    fitted, cap = weights["prior_scale_fitted"], weights["prior_cap_fitted"]
    assert fitted in [t["scale"] for t in weights["scale_fit"]["tried"]]
    assert cap in [t["cap"] for t in weights["cap_fit"]["tried"]]
    setup = np.load(out / "objects" / "box_1000" / "setup.npz")
    succ, fail = setup["succ_5"], setup["fail_5"]
    priors = summary["objects"]["box_1000"]["priors"]
    assert priors["dexnet_5"]["pseudo_observations"] == pytest.approx(np.mean(succ + fail))
    assert priors["dexnet_5_fitted"]["pseudo_observations"] == pytest.approx(fitted * np.mean(succ + fail))
    assert priors["dexnet_5_capped"]["pseudo_observations"] == pytest.approx(np.mean(np.minimum(succ + fail, cap)))
    assert "target, Dex-Net 1.0, 5 prior objects (capped strength)" in printed


@pytest.mark.parametrize("beyond_gate, fallback", [("thompson", "thompson"), ("correlated", "dexnet_0")])
def test_objects_beyond_the_gate_follow_the_fallback_policy(tiny_db, tmp_path, beyond_gate, fallback):
    """A gate below every distance turns every test object away: the gated methods ("_capped", "_fitted")
    plan it as beyond_gate says, trial for trial, and gates.csv substitutes the same curve."""
    out = tmp_path / beyond_gate
    assert main(["converge", str(_config(tmp_path, tiny_db)), "--out", str(out), "--quiet",
                 "--set", "gate_multiple=1e-9", "--set", "gate_multiples=[1e-9]",
                 "--set", f"beyond_gate='{beyond_gate}'"]) == 0
    curves = pd.read_csv(out / "curves.csv")
    curves = curves[curves.rule == "lcb"].set_index(["group", "method", "iteration"])["mean"].unstack("method")
    for gated in ("dexnet_5_capped", "dexnet_5_fitted"):
        np.testing.assert_array_equal(curves[gated].to_numpy(), curves[fallback].to_numpy())
    assert not np.array_equal(curves["dexnet_5"].to_numpy(), curves[fallback].to_numpy())
    gates = pd.read_csv(out / "gates.csv")
    assert set(gates["method"]) == {"dexnet_5"}                      # the one ungated Dex-Net method
    row = gates.iloc[0]
    assert (row.known_gated, row.novel_gated) == (2, 1)
    first = curves.loc[("known categories", 1), fallback]
    assert row.known_first == pytest.approx(first)


def test_rerun_resumes_and_is_deterministic(tiny_db, tmp_path):
    cfg = _config(tmp_path, tiny_db)
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["converge", str(cfg), "--out", str(a), "--quiet"]) == 0
    first = (a / "curves.csv").read_text()
    # Kill mid-run: one object's setup and one run chunk lost. The rerun redoes just those.
    (a / "objects" / "can_1000" / "setup.npz").unlink()
    chunk = sorted((a / "chunks" / "runs").glob("box_1000__thompson*"))[0]
    chunk.unlink()
    stamp = {p.name: p.stat().st_mtime_ns for p in (a / "chunks" / "runs").glob("*.parquet")}
    assert main(["converge", str(cfg), "--out", str(a), "--quiet"]) == 0
    assert (a / "curves.csv").read_text() == first
    after = {p.name: p.stat().st_mtime_ns for p in (a / "chunks" / "runs").glob("*.parquet")}
    assert chunk.name in after and all(after[n] == t for n, t in stamp.items())
    # A fresh folder gives the same numbers.
    assert main(["converge", str(cfg), "--out", str(b), "--quiet"]) == 0
    assert (b / "curves.csv").read_text() == first


@pytest.mark.slow
def test_process_pool_gives_the_serial_numbers(tiny_db, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["converge", str(_config(tmp_path, tiny_db)), "--out", str(a), "--quiet"]) == 0
    assert main(["converge", str(_config(tmp_path, tiny_db, kind="pool", name="p.toml")), "--out", str(b),
                 "--quiet"]) == 0
    assert (b / "curves.csv").read_text() == (a / "curves.csv").read_text()
    assert (b / "iterations.csv").read_text() == (a / "iterations.csv").read_text()


def test_a_different_config_is_refused_in_the_same_folder(tiny_db, tmp_path, capsys):
    cfg = _config(tmp_path, tiny_db)
    out = tmp_path / "run"
    assert main(["converge", str(cfg), "--out", str(out), "--quiet", "--set", "n_trials=1"]) == 0
    assert main(["converge", str(cfg), "--out", str(out), "--quiet", "--set", "n_trials=2"]) == 2
    assert "different config (converge.n_trials: 1 -> 2)" in capsys.readouterr().err


def test_missing_database_is_one_clear_line(tmp_path, capsys):
    cfg = _config(tmp_path, tmp_path / "nowhere")
    assert main(["converge", str(cfg), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0] and "dexsim db build" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("override, message", [
    ("methods=['thompson', 'greedy']", "unknown method 'greedy'"),
    ("truth_draws=10", "truth_draws (10) must be at least n_iterations (60)"),
    ("test.novel_categories=['box']", "the database holds 'box' objects"),
    ("test.first_index=0", "are in the database"),
    ("colour=1", "unknown config key 'colour'"),
    ("beyond_gate='prior'", "'beyond_gate' must be one of ('thompson', 'correlated')"),
])
def test_bad_configs_are_rejected(tiny_db, tmp_path, capsys, override, message):
    cfg = _config(tmp_path, tiny_db)
    assert main(["converge", str(cfg), "--out", str(tmp_path / "o"), "--quiet", "--set", override]) == 2
    assert message in capsys.readouterr().err


def test_test_objects_cover_the_database_categories(tiny_db):
    with GraspDatabase.open(tiny_db) as db:
        objs = select_test_objects(db, ConvergeConfig().test)
    assert [(o.name, o.novel) for o in objs] == [("box_1000", False), ("can_1000", False),
                                                 ("bottle_1000", False), ("drill_1000", True)]
    with pytest.raises(ConfigError, match="not corpus categories"):
        with GraspDatabase.open(tiny_db) as db:
            select_test_objects(db, build(ConvergeConfig, {"test": {"categories": ["teapot"]}}).test)


def test_iterations_to_and_speedup_known_answers():
    assert iterations_to(np.array([0.5, 0.8, 0.92, 0.89, 0.96]), 0.9) == 2
    assert iterations_to(np.array([0.5, 0.8]), 0.9) == -1
    t = np.arange(101)
    # Thompson sampling reaches its final 0.9 at t = 100; a method at 0.9 by t = 25 is 4x faster.
    ts = np.minimum(0.5 + 0.004 * t, 0.9)[None]
    fast = np.minimum(0.5 + 0.016 * t, 0.95)[None]
    npf = {("o", "thompson"): np.repeat(ts, 2, axis=0), ("o", "dexnet_5"): np.repeat(fast, 2, axis=0)}
    curves, iters = summarise_curves(npf, {"g": ["o"]}, ("thompson", "dexnet_5"))
    row = {r["method"]: r for r in iters}
    assert row["thompson"]["iterations_to_thompson_final"] == 100
    assert row["dexnet_5"]["iterations_to_thompson_final"] == 25
    assert row["dexnet_5"]["speedup_vs_thompson"] == pytest.approx(4.0)
    assert row["dexnet_5"]["iterations_to_95"] == 29
    assert row["thompson"]["iterations_to_90"] == 100
    assert len(curves) == 2 * 101


@pytest.mark.parametrize("name", ["paper_fig8", "paper_fig9", "converge_small", "converge_bundled"])
def test_bundled_configs_parse(name):
    from experiments.run.config import load_toml
    from experiments.run.objects import PROJECT_ROOT
    from experiments.studies.database import DEFAULT_CATEGORIES
    config = build(ConvergeConfig, load_toml(PROJECT_ROOT / "experiments" / "configs" / f"{name}.toml"))
    assert config.test.novel_categories == ("drill",) and "drill" not in DEFAULT_CATEGORIES
    if name.startswith("paper"):
        # The issue's floor: >= 25 trials, >= 20 test objects across categories plus the drill.
        assert config.n_trials >= 25 and not config.test.categories
        assert len(DEFAULT_CATEGORIES) * config.test.per_category >= 20
    if name == "paper_fig9":
        assert config.prior_sizes == [0, 15, 150, 1500]
        # The issue's targets are measured over at least three seeds of the test objects.
        assert len(config.test.corpus_seeds) >= 3 and "dexnet_1500_capped" in config.methods
    if name == "converge_bundled":
        assert config.test.paths == ("assets/objects.toml",)


def test_mesh_files_and_corpus_seeds_are_test_objects(tiny_db, tmp_path, capsys):
    """test.paths (here through --objects) adds mesh files, prepared at their true size unless
    test.rescale; test.corpus_seeds repeats the corpus split with other seeds."""
    import trimesh
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box((0.20, 0.15, 0.12)).export(meshes / "crate.stl")
    trimesh.creation.icosphere(radius=0.03).export(meshes / "ball.obj")
    # A manifest gives its own scale (file units to metres) and category.
    manifest = tmp_path / "objects.toml"
    manifest.write_text('[[object]]\nname = "small_ball"\npath = "meshes/ball.obj"\nscale = 0.5\ncategory = "sphere"\n')
    cfg = _config(tmp_path, tiny_db)
    out = tmp_path / "files"
    args = ["converge", str(cfg), "--out", str(out), "--quiet", "--set", "test.categories=['box']",
            "--set", "test.corpus_seeds=[0, 3]", "--set", "methods=['thompson', 'dexnet_5_capped']",
            "--objects", str(meshes), str(manifest)]
    # At its true size the 120 mm crate does not fit the 100 mm gripper: a failure row, the rest runs.
    assert main(args) == 1
    captured = capsys.readouterr()
    assert "crate" in captured.err and "no antipodal grasp" in captured.err
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["objects"]) == {"box_1000", "drill_1000", "box_1000_s3", "drill_1000_s3", "ball", "small_ball"}
    small = summary["objects"]["small_ball"]
    assert small["category"] == "sphere" and small["kind"] == "file"
    np.testing.assert_allclose(small["extents_m"], 0.03, rtol=0.01)
    assert [f["object"] for f in summary["failures"]] == ["crate"]
    ball = summary["objects"]["ball"]
    assert ball["kind"] == "file" and not ball["notes"]
    np.testing.assert_allclose(ball["extents_m"], 0.06, rtol=0.01)
    assert summary["objects"]["box_1000_s3"]["corpus_seed"] == 3
    groups = set(pd.read_csv(out / "curves.csv")["group"])
    assert {"mesh files", "known categories, seed 0", "novel categories, seed 3", "ball"} <= groups
    assert "mesh files" in captured.out
    # With test.rescale the crate shrinks as a database object does (smallest side to 80 mm).
    again = tmp_path / "rescaled"
    assert main(args[:3] + [str(again)] + args[4:] + ["--set", "test.rescale=true"]) == 0
    crate = json.loads((again / "summary.json").read_text())["objects"]["crate"]
    assert min(crate["extents_m"]) == pytest.approx(0.08, rel=1e-6) and "rescaled" in crate["notes"][0]
    # A path that does not exist is one clear line.
    capsys.readouterr()
    assert main(["converge", str(cfg), "--out", str(tmp_path / "x"), "--quiet", "--objects",
                 str(tmp_path / "nowhere.stl")]) == 2
    assert "test.paths" in capsys.readouterr().err


def test_intervals_and_targets_known_answers():
    t = np.arange(201)
    # Three objects with identical curves: every bootstrap resample gives the same mean.
    ts = np.minimum(0.5 + 0.002 * t, 0.95)
    slow = ts - 0.1
    npf = {(o, "thompson"): np.repeat(ts[None], 2, axis=0) for o in "abc"}
    npf |= {(o, "dexnet_5"): np.repeat(slow[None], 2, axis=0) for o in "abc"}
    curves, iters = summarise_curves(npf, {"g": ["a", "b", "c"]}, ("thompson", "dexnet_5"), margin_from=100)
    row = {r["method"]: r for r in iters}
    assert row["thompson"]["first_low"] == row["thompson"]["first_high"] == pytest.approx(ts[1])
    # 0.1 below Thompson sampling everywhere, and its interval has no width: margin -0.1.
    assert row["dexnet_5"]["margin_vs_thompson_low"] == pytest.approx(-0.1)
    assert row["thompson"]["margin_vs_thompson_low"] == pytest.approx(0.0, abs=1e-12)
    # Thompson sampling reaches 0.9 at t = 200; the slow method never does (counted as T + 1 = 201).
    assert row["thompson"]["iterations_to_90"] == 200 and row["dexnet_5"]["iterations_to_90"] == -1
    assert row["dexnet_5"]["speedup_to_90"] == pytest.approx(200 / 201)
    # Spread between objects widens the interval: one object far below the others.
    npf[("c", "thompson")] = np.repeat((ts * 0.5)[None], 2, axis=0)
    _, iters = summarise_curves(npf, {"g": ["a", "b", "c"]}, ("thompson", "dexnet_5"))
    ts_row = next(r for r in iters if r["method"] == "thompson")
    assert ts_row["final_low"] < ts_row["final"] < ts_row["final_high"] + 1e-12
    # All three resampled as the low object happens with probability 1/27 > 2.5 %.
    assert ts_row["final_low"] == pytest.approx(0.9 * 0.5, abs=1e-9)

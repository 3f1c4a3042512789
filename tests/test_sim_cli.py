"""End to end: `dexsim label` on a box, then `dexsim simulate` (resumable) and `dexsim replay` (a video)."""

from __future__ import annotations

import json

import imageio.v3 as iio
import pandas as pd
import pytest
import trimesh

from experiments.cli import main
from experiments.label import LabelConfig, label_run
from experiments.objects import ObjectSource
from planning.grasp import AntipodalConfig
from planning.mesh import PrepareConfig
from planning.sdf import SdfConfig
from sim.video import expected_frames

N_GRASPS, N_DRAWS = 3, 2


@pytest.fixture(scope="module")
def label_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("labels")
    mesh_path = root / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.07)).export(mesh_path)
    config = LabelConfig(n_draws=4, prepare=PrepareConfig(sdf=SdfConfig(resolution=24)),
                         sampler=AntipodalConfig(n_grasps=N_GRASPS))
    label_run([ObjectSource("block", mesh_path)], config, root / "label", progress=False)
    return root / "label"


def _simulate(label_dir, out, cache, *extra):
    return main(["simulate", str(label_dir), "--engine", "both", "--draws", str(N_DRAWS), "--out", str(out),
                 "--cache", str(cache), "--quiet", *extra])


def test_simulate_writes_one_row_per_draw_and_resumes(label_dir, tmp_path, capsys):
    out, cache = tmp_path / "sim", tmp_path / "cache"
    assert _simulate(label_dir, out, cache) == 0
    trials = pd.read_parquet(out / "trials.parquet")
    assert len(trials) == N_GRASPS * N_DRAWS * 2
    assert set(trials["engine"]) == {"mujoco", "pybullet"}
    assert set(trials["outcome"]) <= {"held", "dropped", "missed", "start_in_collision", "unstable"}
    assert not trials.duplicated(["object", "grasp_id", "draw", "engine"]).any()
    # The analytic label of the same draw rides along, and the draw's friction matches it.
    labels = pd.read_parquet(label_dir / "draws.parquet").set_index(["grasp_id", "draw"])
    for _, row in trials.iterrows():
        ref = labels.loc[(row.grasp_id, row.draw)]
        assert row.closure == ref.closure and row.friction == pytest.approx(ref.friction)
    for col in ("slip", "time_of_loss", "object_tx", "gripper_rz", "protocol", "phase"):
        assert col in trials
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["kind"] == "simulate" and manifest["config"]["draws"] == N_DRAWS
    # Interrupted after one block: delete the merged table and one part, rerun, same rows.
    parts = sorted((out / "parts").glob("*/*/*.parquet"))
    parts[0].unlink()
    (out / "trials.parquet").unlink()
    assert _simulate(label_dir, out, cache) == 0
    again = pd.read_parquet(out / "trials.parquet")
    pd.testing.assert_frame_equal(again, trials)
    assert "agreement" in capsys.readouterr().out


def test_simulate_refuses_labels_for_another_gripper(label_dir, tmp_path, capsys):
    code = _simulate(label_dir, tmp_path / "sim", tmp_path / "cache", "--set", "gripper=franka")
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "100.0 mm opening but gripper 'franka'" in err[0]


def test_simulate_refuses_a_folder_without_labels(tmp_path, capsys):
    assert _simulate(tmp_path, tmp_path / "sim", tmp_path / "cache") == 2
    assert "not a label folder" in capsys.readouterr().err


def test_replay_writes_a_video_with_the_expected_frames(label_dir, tmp_path, capsys):
    video = tmp_path / "replay.mp4"
    code = main(["replay", str(label_dir), "--object", "block", "--grasp", "0", "--draw", "1", "--engine",
                 "pybullet", "--out", str(video), "--cache", str(tmp_path / "cache")])
    assert code == 0 and video.stat().st_size > 0
    frames = iio.imread(video)
    said = capsys.readouterr().out
    n = int(said.split(";")[1].split()[0])
    assert frames.shape[0] == n and frames.shape[1:] == (480, 640, 3)
    assert frames.std() > 5                      # not a blank image


def test_replay_names_a_missing_grasp(label_dir, tmp_path, capsys):
    code = main(["replay", str(label_dir), "--object", "block", "--grasp", "99", "--out", str(tmp_path / "x.mp4")])
    assert code == 2 and "no grasp 99" in capsys.readouterr().err


def test_frame_count_formula():
    assert expected_frames(2.0, 30) == 61 and expected_frames(0.0, 30) == 1 and expected_frames(0.99, 10) == 10


def test_simulate_demo_films_best_and_worst_in_both_engines(label_dir, tmp_path):
    from experiments.simulate import simulate_demo
    paths = simulate_demo(label_dir, tmp_path / "demo", n_objects=1, cache_dir=tmp_path / "cache")
    assert len(paths) == 4 and all(p.stat().st_size > 0 for p in paths)
    summary = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert {s["engine"] for s in summary} == {"mujoco", "pybullet"}
    assert {s["which"] for s in summary} == {"best", "worst"}
    best = [s for s in summary if s["which"] == "best"][0]
    assert best["pf"] >= max(s["pf"] for s in summary)


def test_simulate_films_disagreements_on_request(label_dir, tmp_path):
    import pandas as pd
    from experiments.simulate import film_disagreements
    from sim.config import SimConfig
    trials = pd.DataFrame({"object": ["block"] * 2, "grasp_id": [0, 1], "draw": [0, 0],
                           "engine": ["pybullet", "mujoco"], "outcome": ["held", "held"], "closure": [False, True]})
    paths = film_disagreements(label_dir, tmp_path, trials, 5, SimConfig(), tmp_path / "cache")
    assert [p.name for p in paths] == ["block_g0_d0_pybullet.mp4"] and paths[0].stat().st_size > 0

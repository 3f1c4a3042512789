"""End to end: `dexsim label` on a box, then `dexsim simulate` extending the same run folder
(resumable, or into a new folder), and `dexsim replay` (a video)."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pandas as pd
import pytest
import trimesh

from experiments.cli import main
from sim.video import expected_frames

N_GRASPS, N_DRAWS = 3, 2


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.07)).export(path)
    return path


def _label(mesh, out):
    return main(["label", str(mesh), "--out", str(out), "--grasps", str(N_GRASPS), "--draws", "4",
                 "--set", "prepare.sdf.resolution=24", "--executor", "serial", "--quiet"])


@pytest.fixture(scope="module")
def label_dir(tmp_path_factory, mesh):
    out = tmp_path_factory.mktemp("labels") / "run"
    assert _label(mesh, out) == 0
    return out


def _simulate(run, cache, *extra):
    return main(["simulate", str(run), "--engine", "both", "--draws", str(N_DRAWS), "--cache", str(cache),
                 "--executor", "serial", "--quiet", *extra])


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, mesh):
    """A labelled run that `dexsim simulate` then extended in place."""
    tmp = tmp_path_factory.mktemp("simulated")
    assert _label(mesh, tmp / "run") == 0
    assert _simulate(tmp / "run", tmp / "cache") == 0
    return tmp / "run", tmp / "cache"


def test_simulate_extends_the_run_with_one_row_per_trial(simulated, capsys):
    run, _ = simulated
    trials = pd.read_parquet(run / "trials.parquet")
    assert len(trials) == N_GRASPS * N_DRAWS * 2
    assert set(trials["engine"]) == {"mujoco", "pybullet"}
    assert set(trials["outcome"]) <= {"held", "dropped", "missed", "start_in_collision", "unstable"}
    assert not trials.duplicated(["object", "grasp_id", "draw", "engine"]).any()
    # The analytic label of the same draw rides along, and the draw's friction matches it.
    labels = pd.read_parquet(run / "draws.parquet").set_index(["grasp_id", "draw"])
    for _, row in trials.iterrows():
        ref = labels.loc[(row.grasp_id, row.draw)]
        assert row.closure == ref.closure and row.friction == pytest.approx(ref.friction)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["kind"] == "run" and set(manifest["pinned"]) == {"label", "selection", "simulation"}
    assert manifest["pinned"]["simulation"]["draws"] == N_DRAWS
    assert manifest["extended"][0]["sections"] == ["selection", "simulation"]
    assert pd.read_parquet(run / "grasps.parquet").selected.all()          # simulate's default: every grasp


def test_an_interrupted_simulation_resumes_to_the_same_rows(simulated, tmp_path, capsys):
    run, cache = simulated
    trials = pd.read_parquet(run / "trials.parquet")
    chunks = sorted((run / "chunks" / "sim").glob("*.parquet"))
    chunks[0].unlink()
    (run / "trials.parquet").unlink()
    assert _simulate(run, cache, "--quiet") == 0
    assert "resuming simulate" in capsys.readouterr().err
    pd.testing.assert_frame_equal(pd.read_parquet(run / "trials.parquet"), trials)


def test_simulate_into_a_new_folder_takes_the_labels_over(simulated, tmp_path):
    run, cache = simulated
    assert _simulate(run, cache, "--out", str(tmp_path / "other")) == 0
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "other" / "trials.parquet"),
                                  pd.read_parquet(run / "trials.parquet"))
    assert json.loads((tmp_path / "other" / "manifest.json").read_text())["pinned"]["label"] == \
        json.loads((run / "manifest.json").read_text())["pinned"]["label"]


def test_a_changed_simulation_config_is_refused_with_the_key(simulated, capsys):
    run, cache = simulated
    assert _simulate(run, cache, "--set", "protocol=shake") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "protocol" in err[0] and "--out" in err[0]


def test_simulate_refuses_labels_for_another_gripper(label_dir, tmp_path, capsys):
    code = _simulate(label_dir, tmp_path / "cache", "--set", "gripper=franka", "--out", str(tmp_path / "sim"))
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'pr2'" in err[0] and "'franka'" in err[0]


def test_simulate_refuses_a_folder_without_labels(tmp_path, capsys):
    assert _simulate(tmp_path, tmp_path / "cache") == 2
    assert "not a dexsim run folder" in capsys.readouterr().err


def test_simulate_names_an_unknown_object(label_dir, tmp_path, capsys):
    assert _simulate(label_dir, tmp_path / "cache", "--objects", "banana", "--out", str(tmp_path / "s")) == 2
    err = capsys.readouterr().err
    assert "no labelled object 'banana'" in err and "block" in err
    assert not (tmp_path / "s").exists()


def test_replay_writes_a_video_with_the_expected_frames(label_dir, tmp_path, capsys):
    video = tmp_path / "replay.mp4"
    code = main(["replay", str(label_dir), "--object", "block", "--grasp", "0", "--draw", "1", "--engine",
                 "pybullet", "--out", str(video), "--cache", str(tmp_path / "cache")])
    assert code == 0 and video.stat().st_size > 0
    frames = iio.imread(video)
    said = capsys.readouterr().out
    assert "draw 1" in said
    n = int(said.split(";")[1].split()[0])
    assert frames.shape[0] == n and frames.shape[1:] == (480, 640, 3)
    assert frames.std() > 5                      # not a blank image


def test_replay_names_a_missing_grasp(label_dir, tmp_path, capsys):
    code = main(["replay", str(label_dir), "--object", "block", "--grasp", "99", "--out", str(tmp_path / "x.mp4")])
    assert code == 2 and "no grasp 99" in capsys.readouterr().err


def test_replay_without_a_draw_says_it_used_the_nominal_pose(label_dir, tmp_path, capsys):
    code = main(["replay", str(label_dir), "--object", "block", "--grasp", "0", "--engine", "mujoco",
                 "--out", str(tmp_path / "n.mp4"), "--cache", str(tmp_path / "cache")])
    out = capsys.readouterr().out
    assert code == 0 and "nominal pose" in out and "None" not in out


def test_frame_count_formula():
    assert expected_frames(2.0, 30) == 61 and expected_frames(0.0, 30) == 1 and expected_frames(0.99, 10) == 10


def test_calibrate_prints_the_threshold_ratio_within_the_band(capsys):
    assert main(["calibrate", "--engines", "mujoco", "--directions", "top", "--multiples", "3"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("mujoco"))
    ratio = float(row.split()[4])
    assert 0.9 <= ratio <= 1.15 and row.rstrip().endswith("yes")


@pytest.mark.slow                     # about 30 s: four trials filmed at 640 x 480
def test_replay_of_an_object_films_its_best_and_worst_grasp_in_both_engines(simulated, tmp_path, capsys):
    from experiments.report.videos import VIDEO, title_frames
    run, cache = simulated
    video = tmp_path / "block.mp4"
    code = main(["replay", str(run), "--object", "block", "--out", str(video), "--cache", str(cache)])
    said = capsys.readouterr().out
    assert code == 0, said
    grasps = pd.read_parquet(run / "grasps.parquet")
    trials = pd.read_parquet(run / "trials.parquet")
    trials = trials[(trials.draw == 0) & (trials.noise == "full")]
    simulated_ids = sorted(set(trials.grasp_id))
    ranked = grasps[grasps.grasp_id.isin(simulated_ids)].sort_values(["pf", "grasp_id"], ascending=[False, True])
    best, worst = int(ranked.grasp_id.iloc[0]), int(ranked.sort_values(["pf", "grasp_id"]).grasp_id.iloc[0])
    assert f"best grasp {best} " in said and (best == worst or f"worst grasp {worst} " in said)
    # On camera each engine decides what the run's trials table says for the same grasp and draw.
    for gid in {best, worst}:
        for engine in ("pybullet", "mujoco"):
            row = trials[(trials.grasp_id == gid) & (trials.engine == engine)].iloc[0]
            assert f"{engine} {row.outcome}" in said.split(f"grasp {gid} (P_F")[1].split(";")[0]
    frames = iio.imread(video)
    n = int(said.rsplit(";", 1)[1].split()[0])
    # Side by side (PyBullet | MuJoCo), 2 x 640 by 480; a title card per grasp; a held clip runs the schedule.
    assert frames.shape == (n, 480, 1280, 3)
    held = trials[trials.grasp_id.isin({best, worst}) & (trials.outcome == "held")]
    assert n >= len({best, worst}) * (title_frames() + VIDEO.min_frames)
    for gid in set(held.grasp_id):
        longest = max(expected_frames(t, VIDEO.fps) for t in held[held.grasp_id == gid].sim_time)
        assert n >= title_frames() + longest
    # The title cards (a dark card, 24 28 36) open each grasp's clip; the clip is not one frozen frame.
    card = np.median(frames.reshape(n, -1, 3), axis=1)
    is_card = np.abs(card - [24, 28, 36]).max(axis=1) < 8
    starts = [i for i in range(n) if is_card[i] and (i == 0 or not is_card[i - 1])]
    assert len(starts) == len({best, worst}) and starts[0] == 0
    assert all(is_card[s:s + title_frames()].all() for s in starts)
    ends = starts[1:] + [n]
    for s, e in zip(starts, ends):
        clip = frames[s + title_frames():e].astype(int)
        assert len(clip) >= VIDEO.min_frames and clip.std() > 5
        assert np.abs(clip[0] - clip[-1]).mean() > 1.0

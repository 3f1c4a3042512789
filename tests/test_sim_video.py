"""Replay videos: written, decodable, one frame per 1/fps simulated seconds, in both engines."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
import trimesh

from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.session import open_session
from sim.video import VideoConfig, expected_frames, film_trial, write_mp4

GRASP = GraspSet(np.array([[0.0, 0.0, 0.03]]), np.array([[1.0, 0, 0]]), np.array([[0, 0, -1.0]]), 0.10)[0]


@pytest.mark.parametrize("engine", ["mujoco", "pybullet"])
def test_video_has_one_frame_per_period(engine, tmp_path):
    obj = prepare_mesh(trimesh.creation.box((0.05, 0.04, 0.08)), "box", PrepareConfig(density=8000.0,
                                                                                   sdf=SdfConfig(resolution=24)))
    assets = collision_assets(obj, tmp_path / "cache")
    config = VideoConfig(width=160, height=128, fps=10)
    with open_session(engine, obj, assets, SimConfig(), visual=True, friction_mean=0.5) as s:
        plain = s.run(GRASP, np.eye(4), np.eye(4), 0.05)
        film = film_trial(s, GRASP, np.eye(4), np.eye(4), 0.05, config)
    write_mp4(film.frames, tmp_path / "v.mp4", config.fps)
    outcome, n = film.outcome, len(film.frames)
    # Filming runs the whole schedule (the fall is shown) but decides the same outcome.
    assert outcome.outcome == plain.outcome == "dropped"
    assert outcome.time_of_loss == pytest.approx(plain.time_of_loss)
    assert outcome.sim_time >= plain.sim_time
    frames = iio.imread(tmp_path / "v.mp4")
    assert frames.shape == (n, 128, 160, 3)
    # One frame per 1/fps s from the start until tail_seconds after the loss (the object is out of frame).
    assert 0.0 < film.load_start < outcome.sim_time
    end = film.load_start + outcome.time_of_loss + config.tail_seconds
    assert end < outcome.sim_time
    assert n == film.simulated_frames == expected_frames(end, 10) < expected_frames(outcome.sim_time, 10)
    # The object moves between the first and the last frame (it falls or is lifted).
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1.0


def test_video_size_must_suit_the_codec():
    with pytest.raises(ValueError, match="multiples of 16"):
        VideoConfig(width=100)

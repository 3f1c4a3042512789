"""Off-screen replay videos of a trial: frames from the engine's renderer, written to mp4 with imageio-ffmpeg.

MuJoCo renders with MUJOCO_GL=egl (set by the sim package, sim/__init__.py,
before mujoco is imported), PyBullet with its TinyRenderer in DIRECT mode, so no display is
needed. Frames are taken every 1 / fps seconds of simulated time, so the
video plays in real time: a trial of T seconds has floor(T fps) + 1 frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from planning.grasp import Grasp
from sim.engine import Engine
from sim.session import Session
from sim.trial import TrialOutcome


@dataclass(frozen=True)
class VideoConfig:
    """Frame size (pixels, multiples of 16 for the codec), frames per simulated second, and the orbit
    camera: azimuth and elevation (degrees), distance as a multiple of the object's largest side."""

    width: int = 640
    height: int = 480
    fps: int = 30
    azimuth: float = 135.0
    elevation: float = -20.0
    distance_factor: float = 4.0

    def __post_init__(self) -> None:
        if self.width % 16 or self.height % 16 or self.width <= 0 or self.height <= 0:
            raise ValueError(f"video size must be positive multiples of 16, got {self.width}x{self.height}")
        if self.fps < 1:
            raise ValueError(f"fps must be at least 1, got {self.fps}")


def expected_frames(sim_time: float, fps: int) -> int:
    """Frames a recording of a trial that simulated ``sim_time`` s holds."""
    return int(math.floor(sim_time * fps + 1e-6)) + 1


class FrameRecorder:
    """An on_tick hook for run_trial that renders a frame every 1 / fps simulated seconds."""

    def __init__(self, config: VideoConfig, look_at: np.ndarray, distance: float):
        self.config = config
        self.look_at = np.asarray(look_at, dtype=float)
        self.distance = float(distance)
        self.frames: list[np.ndarray] = []

    def __call__(self, engine: Engine, sim_time: float) -> None:
        while len(self.frames) <= sim_time * self.config.fps + 1e-6:
            c = self.config
            self.frames.append(engine.render(c.width, c.height, self.look_at, self.distance, c.azimuth,
                                             c.elevation))


def write_mp4(frames: list[np.ndarray], path: str | Path, fps: int) -> Path:
    """Encode RGB frames (H, W, 3) uint8 as H.264 mp4 at ``fps``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=16, ffmpeg_log_level="error") as w:
        for frame in frames:
            w.append_data(frame)
    tmp.replace(path)
    return path


def record_trial(session: Session, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray,
                 friction: float, path: str | Path,
                 config: VideoConfig = VideoConfig()) -> tuple[TrialOutcome, int]:
    """Run one trial with the camera on and write its video. The trial runs its whole schedule
    (a drop is shown falling); the outcome is the same as without the camera. Returns (outcome, frames)."""
    size = float(np.max(session.obj.extents))
    look_at = np.asarray(object_pose)[:3, 3] + np.array([0.0, 0.0, 0.5 * session.config.timing.lift_height])
    recorder = FrameRecorder(config, look_at, config.distance_factor * max(size, 0.05))
    outcome = session.run(grasp, object_pose, gripper_offset, friction, on_tick=recorder, stop_early=False)
    write_mp4(recorder.frames, path, config.fps)
    return outcome, len(recorder.frames)

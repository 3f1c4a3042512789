"""Off-screen replays a researcher can read: the trial's approach, closing and load, framed on the object, with
a floor, one look in both engines, and what happened written on every frame; mp4 through imageio-ffmpeg.

MuJoCo renders with MUJOCO_GL=egl (set by the sim package, sim/__init__.py,
before mujoco is imported), PyBullet with its TinyRenderer in DIRECT mode, so no
display is needed. Both draw the same scenery (sim.engine: background, a
checkered floor nothing collides with, the light) from the same camera:

* it looks at the point halfway between the object's centre and the grasp centre
  at the start, from the side of the grasp (square to the closing axis, so both
  fingers and the approach are in the image), from a distance at which the
  object's largest side spans ``object_fraction`` of the frame's height, and rises
  with the palm during the load (it follows the lift; an object that drops falls
  out of the frame, and the clip ends ``tail_seconds`` after the loss);
* the floor lies just under the lowest point of the object and of the open
  gripper at the start (visual only: the trial has no table).

Frames are taken every 1 / fps seconds of simulated time, so a replay plays in
real time: a trial of T s has floor(T fps) + 1 frames, and a trial that ends at
the start (start_in_collision) or soon after is held on its last frame for
``min_seconds``, with the reason written on it. Text (drawn with PIL): the
caller's title and values (object, grasp, draw, P_F, ...) and the engine at the
top; time, phase and the outcome (with its detail) at the bottom.

A filmed trial runs its whole schedule (a drop is shown falling); its outcome is
checked against the same trial run without the camera (:func:`film_trial`).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from planning.approach import gripper_boxes
from planning.grasp import Grasp
from sim.engine import FOVY, Engine, EngineState, View
from sim.session import Session
from sim.trial import HELD, TrialOutcome, pregrasp_pose

log = logging.getLogger(__name__)

# Phases before the load: the camera stays put during them.
_SETUP_PHASES = ("start", "approach", "close")
_OUTCOME_COLOURS = {"held": (110, 220, 120), "dropped": (255, 110, 100), "missed": (255, 190, 90),
                    "start_in_collision": (255, 190, 90), "unstable": (220, 140, 255)}
_TEXT = (245, 245, 245)
_BAND_ALPHA = 0.6


@dataclass(frozen=True)
class VideoConfig:
    """Frame size (pixels, multiples of 16 for the codec), frames per simulated second, the camera's
    elevation (degrees, < 0 looks down) and how much of the frame's height the object's largest side
    spans (object_fraction), the shortest clip (min_seconds: a trial that ends sooner is held on its last
    frame), how long a clip goes on after the object was lost (tail_seconds: it has fallen out of the
    frame by then; the trial has no table), and the text size (pixels)."""

    width: int = 640
    height: int = 480
    fps: int = 30
    elevation: float = -25.0
    object_fraction: float = 0.45
    min_seconds: float = 1.5
    tail_seconds: float = 0.6
    text_size: int = 15

    def __post_init__(self) -> None:
        if self.width % 16 or self.height % 16 or self.width <= 0 or self.height <= 0:
            raise ValueError(f"video size must be positive multiples of 16, got {self.width}x{self.height}")
        if self.fps < 1:
            raise ValueError(f"fps must be at least 1, got {self.fps}")
        if not -89.0 <= self.elevation <= 0.0:
            raise ValueError(f"elevation must be in [-89, 0] degrees, got {self.elevation}")
        if not 0.05 <= self.object_fraction <= 1.0:
            raise ValueError(f"object_fraction must be in [0.05, 1], got {self.object_fraction}")
        if self.min_seconds < 0 or self.tail_seconds < 0 or self.text_size < 6:
            raise ValueError("min_seconds and tail_seconds must be non-negative and text_size at least 6 pixels")

    @property
    def min_frames(self) -> int:
        return int(math.ceil(self.min_seconds * self.fps))


def expected_frames(sim_time: float, fps: int, min_frames: int = 0) -> int:
    """Frames a recording of a trial that simulated ``sim_time`` s holds (at least ``min_frames``)."""
    return max(int(math.floor(sim_time * fps + 1e-6)) + 1, min_frames)


def trial_view(session: Session, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray,
               config: VideoConfig = VideoConfig()) -> View:
    """The camera and floor of one trial (see the module docstring): object_pose, gripper_offset (4, 4) as in
    Session.run."""
    obj = session.obj
    object_pose = np.asarray(object_pose, dtype=float)
    gripper = grasp.pose() @ np.asarray(gripper_offset, dtype=float)
    # Between the object's centre and the grasp centre: the object and the closing fingers both in frame.
    look_at = 0.5 * (object_pose[:3, 3] + gripper[:3, 3])
    # Square to the closing axis: along the gripper's y where it lies in the floor's plane, else the
    # horizontal direction square to the closing axis (or, for a vertical closing axis, to the approach).
    x, y, z = gripper[:3, 0], gripper[:3, 1], gripper[:3, 2]
    if np.linalg.norm(y[:2]) > 0.3:
        forward = y[:2]
    elif np.linalg.norm(x[:2]) > 0.3:
        forward = np.array([-x[1], x[0]])
    else:
        forward = np.array([-z[1], z[0]]) if np.linalg.norm(z[:2]) > 1e-6 else np.array([1.0, 0.0])
    azimuth = math.degrees(math.atan2(forward[1], forward[0])) % 360.0
    if azimuth >= 180.0:                 # the same line of sight from the other side, for one convention
        azimuth -= 180.0
    size = float(np.max(obj.extents))
    distance = size / (config.object_fraction * 2.0 * math.tan(math.radians(0.5 * FOVY)))
    # The floor: under the object and the open gripper at the grasp pose and where it starts.
    lowest = float((np.asarray(obj.mesh.vertices) @ object_pose[:3, :3].T + object_pose[:3, 3])[:, 2].min())
    centres, halves = gripper_boxes(session.spec.max_opening, session.spec.jaw_geometry().at_pose())
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = (centres[:, None, :] + signs[None] * halves[:, None, :]).reshape(-1, 3)
    for pose in (gripper, pregrasp_pose(gripper, session.config.timing)):
        lowest = min(lowest, float((corners @ pose[:3, :3].T + pose[:3, 3])[:, 2].min()))
    return View(tuple(map(float, look_at)), distance, azimuth, config.elevation, lowest - 0.002)


@dataclass
class _Tick:
    time: float
    phase: str


@dataclass
class FrameRecorder:
    """An on_tick hook for run_trial: renders a frame every 1 / fps simulated seconds from ``view``, raising
    the camera with the palm once the load begins; keeps each frame's time and phase, and when the load
    began (s; NaN if it never did). With ``lost_after`` (s into the load; the object's time of loss),
    frames stop tail_seconds after it."""

    config: VideoConfig
    view: View
    lost_after: float = math.inf
    frames: list[np.ndarray] = field(default_factory=list)
    ticks: list[_Tick] = field(default_factory=list)
    load_start: float = math.nan
    _setup_end: float = 0.0
    _palm_z: float = math.nan

    def __call__(self, engine: Engine, sim_time: float, phase: str, state: EngineState) -> None:
        palm_z = float(state.palm_pose[2, 3])
        if phase in _SETUP_PHASES:
            self._palm_z, self._setup_end, rise = palm_z, sim_time, 0.0
        else:
            if math.isnan(self.load_start):
                self.load_start = self._setup_end
            rise = max(0.0, palm_z - self._palm_z)
        c, v = self.config, self.view
        # Frames at every k / fps up to the clip's end: the sim time now, or tail_seconds after the loss.
        end = sim_time if math.isnan(self.load_start) else min(sim_time, self.load_start + self.lost_after
                                                                   + c.tail_seconds)
        while len(self.frames) <= end * c.fps + 1e-6:
            view = View((v.look_at[0], v.look_at[1], v.look_at[2] + rise), v.distance, v.azimuth, v.elevation,
                        v.floor_height)
            self.frames.append(engine.render(c.width, c.height, view))
            self.ticks.append(_Tick((len(self.frames) - 1) / c.fps, phase))


@functools.lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.FreeTypeFont:
    # Pillow's own scalable font: the same text on every machine, no system fonts needed.
    return ImageFont.load_default(size=size)


def _wrap(text: str, font, width: float) -> list[str]:
    """Lines of ``text`` no wider than ``width`` pixels in ``font``."""
    out = []
    for paragraph in text.split("\n"):
        words = paragraph.split()
        line = ""
        for word in words:
            candidate = f"{line} {word}".strip()
            if font.getlength(candidate) <= width or not line:
                line = candidate
            else:
                out.append(line)
                line = word
        out.append(line)
    return out or [""]


def annotate(frame: np.ndarray, top: list[tuple[str, tuple[int, int, int]]],
             bottom: list[tuple[str, tuple[int, int, int]]], size: int = 15) -> np.ndarray:
    """The frame (H, W, 3) uint8 with text bands: ``top`` and ``bottom`` are (text, RGB colour) lines, wrapped to
    the frame's width, on translucent dark bands at the top and the bottom edges."""
    image = Image.fromarray(frame)
    font = _font(size)
    pad, step = max(4, size // 3), int(round(size * 1.25))
    width = image.width - 2 * pad

    def lines(block):
        return [(line, colour) for text, colour in block for line in _wrap(text, font, width)]

    top_lines, bottom_lines = lines(top), lines(bottom)
    overlay = Image.new("RGBA", image.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    alpha = int(255 * _BAND_ALPHA)
    if top_lines:
        draw.rectangle([0, 0, image.width, 2 * pad + step * len(top_lines)], fill=(15, 18, 24, alpha))
    if bottom_lines:
        draw.rectangle([0, image.height - 2 * pad - step * len(bottom_lines), image.width, image.height],
                       fill=(15, 18, 24, alpha))
    image = Image.alpha_composite(image.convert("RGBA"), overlay)
    draw = ImageDraw.Draw(image)
    for i, (line, colour) in enumerate(top_lines):
        draw.text((pad, pad + i * step), line, font=font, fill=colour)
    y0 = image.height - pad - step * len(bottom_lines)
    for i, (line, colour) in enumerate(bottom_lines):
        draw.text((pad, y0 + i * step), line, font=font, fill=colour)
    return np.asarray(image.convert("RGB"))


def outcome_text(outcome: TrialOutcome) -> str:
    """One line: the outcome and why ("dropped: slipped 25 mm (bound 20 mm) in lift, 0.42 s into the load")."""
    if outcome.outcome == HELD:
        return (f"held: slip {outcome.slip_max * 1e3:.1f} mm, rotation {math.degrees(outcome.rotation_max):.1f} deg "
                f"at most")
    where = f" in {outcome.phase}" if outcome.phase and outcome.phase != "start" else ""
    when = f", {outcome.time_of_loss:.2f} s into the load" if np.isfinite(outcome.time_of_loss) else ""
    return f"{outcome.outcome}: {outcome.detail or 'no detail'}{where}{when}"


@dataclass(frozen=True)
class Film:
    """A filmed trial: annotated frames (H, W, 3) uint8, the outcome on camera and the same trial's outcome
    without the camera (they agree; a disagreement is logged), how many frames the simulation gave (the
    rest hold the last one), and when the load began (s of sim time; NaN if it never did)."""

    frames: list[np.ndarray]
    outcome: TrialOutcome
    unfilmed: TrialOutcome
    simulated_frames: int
    load_start: float = math.nan


ENGINE_NAMES = {"mujoco": "MuJoCo", "pybullet": "PyBullet"}


def film_trial(session: Session, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray,
               friction: float, config: VideoConfig = VideoConfig(),
               header: tuple[str, ...] | list[str] = (), world: np.ndarray | None = None,
               support: str = "none") -> Film:
    """Run one trial with the camera on (its whole schedule, filmed until tail_seconds after a loss) and
    annotate its frames; ``header``: the caller's top lines (object, grasp, draw; P_F and other predictors),
    the engine's name is added to the first; world, support: as Session.run. The same trial runs once
    without the camera first, as the tables ran it."""
    unfilmed = session.run(grasp, object_pose, gripper_offset, friction, world=world, support=support)
    lost = unfilmed.time_of_loss if np.isfinite(unfilmed.time_of_loss) else math.inf
    placed, offset, _ = session.placed(grasp, object_pose, gripper_offset, world, support)
    recorder = FrameRecorder(config, trial_view(session, grasp, placed, offset, config), lost)
    outcome = session.run(grasp, object_pose, gripper_offset, friction, on_tick=recorder, stop_early=False,
                          world=world, support=support)
    if outcome.outcome != unfilmed.outcome:
        log.warning("%s: the filmed trial ended %s, the same trial without the camera %s", session.obj.name,
                    outcome.outcome, unfilmed.outcome)
    simulated = len(recorder.frames)
    frames, ticks = recorder.frames, recorder.ticks
    held_on = [] if simulated >= config.min_frames else [frames[-1]] * (config.min_frames - simulated)
    engine = ENGINE_NAMES.get(session.engine.name, session.engine.name)
    lines = list(header) or [""]
    top = [(f"{lines[0]}  |  {engine}" if lines[0] else engine, _TEXT), *[(line, _TEXT) for line in lines[1:]]]
    colour = _OUTCOME_COLOURS.get(outcome.outcome, _TEXT)
    lost_at = recorder.load_start + outcome.time_of_loss if np.isfinite(outcome.time_of_loss) else math.inf
    annotated = []
    for i, frame in enumerate(frames + held_on):
        tick = ticks[min(i, simulated - 1)]
        status = f"t = {tick.time:.2f} s  |  phase: {tick.phase}"
        if i >= simulated:
            status += "  |  the trial ended here (still frame)"
        elif tick.time >= lost_at - 1e-9:
            status += "  |  LOST"
        annotated.append(annotate(frame, top, [(status, _TEXT), (outcome_text(outcome), colour)], config.text_size))
    return Film(annotated, outcome, unfilmed, simulated, recorder.load_start)


def write_mp4(frames: list[np.ndarray], path: str | Path, fps: int) -> Path:
    """Encode RGB frames (H, W, 3) uint8 as H.264 mp4 at ``fps``; returns the path (written atomically)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=16, ffmpeg_log_level="error") as w:
        for frame in frames:
            w.append_data(frame)
    tmp.replace(path)
    return path


def record_trial(session: Session, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray,
                 friction: float, path: str | Path, config: VideoConfig = VideoConfig(),
                 header: tuple[str, ...] | list[str] = ()) -> tuple[TrialOutcome, int]:
    """Film one trial (:func:`film_trial`) and write its mp4. Returns (outcome on camera, frames written)."""
    film = film_trial(session, grasp, object_pose, gripper_offset, friction, config, header)
    write_mp4(film.frames, path, config.fps)
    return film.outcome, len(film.frames)


def side_by_side(left: list[np.ndarray], right: list[np.ndarray]) -> list[np.ndarray]:
    """Frames (H, 2W, 3): left's and right's frames (H, W, 3) next to each other, one per time step; the shorter
    clip is held on its last frame."""
    n = max(len(left), len(right))
    return [np.concatenate([left[min(i, len(left) - 1)], right[min(i, len(right) - 1)]], axis=1) for i in range(n)]


def title_card(lines: list[str], width: int, height: int, frames: int, size: int = 28) -> list[np.ndarray]:
    """``frames`` identical frames (height, width, 3) uint8: the lines centred in large text on a dark card."""
    image = Image.new("RGB", (width, height), (24, 28, 36))
    draw = ImageDraw.Draw(image)
    font = _font(size)
    wrapped = [w for line in lines for w in _wrap(line, font, width - 2 * size)]
    step = int(round(size * 1.4))
    y = (height - step * len(wrapped)) // 2
    for i, line in enumerate(wrapped):
        draw.text(((width - font.getlength(line)) / 2, y + i * step), line, font=font,
                  fill=_TEXT if i else (255, 225, 140))
    card = np.asarray(image)
    return [card] * frames

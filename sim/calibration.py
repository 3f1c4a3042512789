"""Friction and grip-force calibration of the engines against physics the project can predict.

Two checks, both through the very code a trial uses (Engine.reset sets the
friction and the grip force; sim.trial runs the protocol):

* **Tilted pad** (``slide_distance``, ``critical_tilt``): the gripper is held
  open with pad 0's inner face turned up and tilted by theta; a small cube rests
  on it. It stays when tan(theta) < mu and slides when tan(theta) > mu: each
  engine's friction-combination rule gives the draw's mu.
* **Holding threshold** (``calibrate``): a box of known mass is grasped through
  its centre of mass from above ("top": gravity along the pads' length) or from
  the side ("side": gravity across the pads' width), and lifted by the lift
  protocol. Two pads squeezing with F each carry it while 2 mu F >= m (g + a),
  a = the lift's peak acceleration (planning.grip.holding_force). The grip
  force is bisected for the smallest force that is held (sim.trial's success
  criterion), and the slip and rotation are measured at stated multiples of the
  prediction. The ratio threshold / prediction is the engine's calibration.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from planning.grasp import Grasp, GraspSet
from planning.mesh import PrepareConfig, PreparedObject, prepare_mesh
from planning.grip import holding_force
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.engine import Engine, invert
from sim.gripper import GripperSpec
from sim.gripper_profiles import load_gripper
from sim.session import open_session
from sim.trial import HELD, TrialOutcome, lift_peak_acceleration

# Start the cube this far into the pad (m) so that it is in contact from the first step.
_PRESS = 2e-4
# The grasp directions holding_thresholds() knows: approach from above, or horizontally.
DIRECTIONS = ("top", "side")
# The calibration box (m): 50 mm across the pads (x), 54 mm wide, 60 mm tall. Through its centre the open
# pr2 palm clears it by 5 mm from above and 8 mm from the side; distinct sides fix its principal frame.
BOX_SIZE = (0.050, 0.054, 0.060)


def calibration_cube(spec: GripperSpec, side: float | None = None) -> PreparedObject:
    """A cube (default: 70 % of the pad width) prepared for the spec's opening."""
    side = side or 0.7 * min(spec.pad_size[1], spec.pad_size[2])
    config = PrepareConfig(gripper_width=spec.max_opening, sdf=SdfConfig(resolution=24))
    return prepare_mesh(trimesh.creation.box((side, side, side)), "calibration_cube", config)


def tilted_pad_poses(spec: GripperSpec, side: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """(gripper pose, cube pose) (4, 4) for a pad tilted by ``tilt`` rad: pad 0's face normal (gripper +x)
    is tilted from world up, downhill is gripper -z (towards the palm), the cube sits face-down on the pad
    with room to slide."""
    s, c = math.sin(tilt), math.cos(tilt)
    x = np.array([-s, 0.0, c])
    z = np.array([c, 0.0, s])
    y = np.cross(z, x)
    gripper = np.eye(4)
    gripper[:3, :3] = np.column_stack([x, y, z])
    gripper[:3, 3] = [0.0, 0.0, 0.5]
    face = -0.5 * spec.max_opening
    local = np.eye(4)
    tip = spec.pad_size[2] - spec.palm_clearance
    local[:3, 3] = [face + 0.5 * side - _PRESS, 0.0, tip - 0.5 * side]
    return gripper, gripper @ local


def slide_distance(engine: Engine, spec: GripperSpec, cube: PreparedObject, friction: float, tilt: float,
                   duration: float = 1.0) -> float:
    """How far (m) the cube moves along the pad in ``duration`` s on a pad tilted by ``tilt`` rad."""
    side = float(cube.extents[0])
    gripper, start = tilted_pad_poses(spec, side, tilt)
    engine.reset(start, gripper, friction, spec.grip_force)
    engine.set_fingers(False)
    engine.set_gravity(True)
    steps = max(1, int(round(duration / engine.timestep)))
    engine.step(steps)
    s = engine.state()
    before = invert(gripper) @ start
    after = invert(s.palm_pose) @ s.object_pose
    return float(abs(after[2, 3] - before[2, 3]))


def critical_tilt(engine: Engine, spec: GripperSpec, cube: PreparedObject, friction: float,
                  angles: np.ndarray, slip: float = 0.002, duration: float = 1.0) -> float:
    """The smallest tilt (rad) among ``angles`` at which the cube slides more than ``slip`` m (NaN if none)."""
    for a in np.sort(np.asarray(angles, dtype=float)):
        if slide_distance(engine, spec, cube, friction, a, duration) > slip:
            return float(a)
    return float("nan")


def calibration_box(mass: float, opening: float, size: tuple[float, float, float] = BOX_SIZE) -> PreparedObject:
    """The calibration box of ``mass`` kg (uniform density) prepared for a gripper opening (m), in a principal
    frame with its sides along x, y, z as given (raises ValueError if the sides do not fix that frame)."""
    volume = float(np.prod(size))
    obj = prepare_mesh(trimesh.creation.box(size), f"calibration_box_{mass:g}kg",
                       PrepareConfig(gripper_width=opening, density=mass / volume, sdf=SdfConfig(resolution=32)))
    if not np.allclose(obj.extents, size, atol=1e-6):
        raise ValueError(f"box sides {size} do not fix its principal frame (got extents {obj.extents})")
    return obj


def box_grasp(direction: str, opening: float) -> Grasp:
    """The grasp through the calibration box's centre of mass (the origin), closing along x: "top" approaches
    along world -z (fingers down), "side" along world +y (fingers horizontal)."""
    approach = {"top": [0.0, 0.0, -1.0], "side": [0.0, 1.0, 0.0]}
    if direction not in approach:
        raise ValueError(f"unknown grasp direction {direction!r} (expected one of {', '.join(DIRECTIONS)})")
    return GraspSet(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.array([approach[direction]]), opening)[0]


@dataclass(frozen=True)
class CalibrationRow:
    """One engine and grasp direction of the holding-threshold calibration (SI units).

    engine, direction ("top" / "side"), friction (the object-finger mu), mass (kg);
    predicted_force: m (g + a) / (2 mu), N per finger, a (m/s^2) = the lift's peak acceleration;
    static_force: m g / (2 mu), N per finger (the prediction without the lift's acceleration);
    threshold_force: the smallest grip force (N per finger) found held, to within ``resolution``
        of the prediction (NaN if even the search's upper end was not held, or its lower end was);
    threshold_ratio: threshold_force / predicted_force;
    multiples: grip forces as multiples of predicted_force, with at each: held (bool),
        slip (m) and rotation (rad), the largest over the load phase, and the outcome name;
    trials: trials run for this row.
    """

    engine: str
    direction: str
    friction: float
    mass: float
    predicted_force: float
    static_force: float
    acceleration: float
    threshold_force: float
    threshold_ratio: float
    multiples: tuple[float, ...]
    held: tuple[bool, ...]
    slip: tuple[float, ...]
    rotation: tuple[float, ...]
    outcomes: tuple[str, ...]
    trials: int
    detail: str = ""


@dataclass(frozen=True)
class ThresholdSearch:
    """Bisection bounds (multiples of the prediction) and the resolution (a multiple too)."""

    low: float = 0.5
    high: float = 2.0
    resolution: float = 0.01

    def __post_init__(self) -> None:
        if not 0 < self.low < self.high or not self.resolution > 0:
            raise ValueError(f"threshold search needs 0 < low < high and resolution > 0, got {self}")


def holding_threshold(trial, predicted: float, search: ThresholdSearch) -> tuple[float, int, str]:
    """The smallest grip force (N) that ``trial(force) -> TrialOutcome`` holds, by bisection over
    [low, high] x ``predicted``; (force or NaN, trials run, why NaN)."""
    lo, hi = search.low, search.high
    runs = 2
    if trial(hi * predicted).outcome != HELD:
        return math.nan, runs - 1, f"not held even at {hi:g}x the prediction"
    if trial(lo * predicted).outcome == HELD:
        return math.nan, runs, f"held already at {lo:g}x the prediction"
    while hi - lo > search.resolution:
        mid = 0.5 * (lo + hi)
        runs += 1
        if trial(mid * predicted).outcome == HELD:
            hi = mid
        else:
            lo = mid
    return hi * predicted, runs, ""


def holding_thresholds(engines: tuple[str, ...] | list[str] = ("mujoco", "pybullet"),
              directions: tuple[str, ...] | list[str] = DIRECTIONS,
              multiples: tuple[float, ...] | list[float] = (1.5, 3.0), friction: float = 0.5, mass: float = 1.0,
              config: SimConfig = SimConfig(protocol="lift"), cache_dir: str | Path | None = None,
              search: ThresholdSearch = ThresholdSearch()) -> list[CalibrationRow]:
    """The holding-threshold calibration, one row per (engine, direction), in that order.

    A box (BOX_SIZE, ``mass`` kg) is grasped through its centre of mass by ``config``'s gripper and
    lifted by the lift protocol of ``config.timing`` at object-finger friction ``friction``, the grip
    force set directly. cache_dir: where the box's
    collision assets go (default: a temporary folder). Typed rows; nothing is printed.
    """
    lift = dataclasses.replace(config, protocol="lift")
    spec = load_gripper(lift.gripper)
    box = calibration_box(mass, spec.max_opening)
    acceleration = lift_peak_acceleration(lift.timing)
    predicted = holding_force(mass, friction, acceleration)
    static = holding_force(mass, friction)
    rows = []
    with tempfile.TemporaryDirectory(prefix="dexsim-calibration-") as tmp:
        assets = collision_assets(box, cache_dir or tmp, lift.decomposition)
        for engine in engines:
            with open_session(engine, box, assets, lift, friction_mean=friction) as session:
                for direction in directions:
                    grasp = box_grasp(direction, spec.max_opening)

                    def trial(force: float) -> TrialOutcome:
                        return session.run(grasp, np.eye(4), np.eye(4), friction, grip_force=force)

                    threshold, runs, why = holding_threshold(trial, predicted, search)
                    at = [trial(k * predicted) for k in multiples]
                    rows.append(CalibrationRow(
                        engine=engine, direction=direction, friction=float(friction), mass=float(mass),
                        predicted_force=predicted, static_force=static, acceleration=acceleration,
                        threshold_force=threshold, threshold_ratio=threshold / predicted,
                        multiples=tuple(float(k) for k in multiples),
                        held=tuple(o.outcome == HELD for o in at), slip=tuple(o.slip_max for o in at),
                        rotation=tuple(o.rotation_max for o in at), outcomes=tuple(o.outcome for o in at),
                        trials=runs + len(at), detail=why))
    return rows


def close_trial(engine: str, grip_force: float, config: SimConfig = SimConfig(protocol="lift"),
                direction: str = "top", mass: float = 0.2, cache_dir: str | Path | None = None) -> TrialOutcome:
    """One trial on the calibration box (``mass`` kg, friction 0.5) at ``grip_force`` N per finger: whether
    the fingers close and stall cleanly at that force (stage "closed" or beyond, closed_gap = the box's 50 mm)."""
    spec = load_gripper(config.gripper)
    box = calibration_box(mass, spec.max_opening)
    with tempfile.TemporaryDirectory(prefix="dexsim-calibration-") as tmp:
        assets = collision_assets(box, cache_dir or tmp, config.decomposition)
        with open_session(engine, box, assets, config, friction_mean=0.5) as session:
            return session.run(box_grasp(direction, spec.max_opening), np.eye(4), np.eye(4), 0.5,
                               grip_force=grip_force)

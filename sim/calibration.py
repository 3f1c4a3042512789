"""Friction and grip-force calibration of the engines against physics the project can predict.

Two checks, both through the very code a trial uses (Engine.reset sets the
friction and the grip force; sim.trial runs the protocol):

* **Tilted pad** (``slide_distance``, ``critical_tilt``): the gripper is held
  open with pad 0's inner face turned up and tilted by theta; a small flat block
  rests on it. It stays when tan(theta) < mu and slides when tan(theta) > mu: each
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
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from planning.grasp import Grasp, GraspSet
from planning.mesh import PrepareConfig, PreparedObject, prepare_mesh
from planning.grip import holding_force
from planning.quality import GRAVITY
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.engine import Engine, invert
from sim.gripper import GripperSpec
from sim.gripper_profiles import load_gripper
from sim.session import open_session
from sim.trial import HELD, TrialOutcome, lift_peak_acceleration

# Start the block this far into the pad (m): in contact from the first step, and no deeper (a grid pad's contact
# springs launched a 0.8 g block pressed 0.2 mm into them, and it slid 7 mm in the air).
_PRESS = 1e-5
# The grasp directions holding_thresholds() knows: approach from above, or horizontally.
DIRECTIONS = ("top", "side")
# The calibration box (m): 50 mm across the pads (x), 54 mm wide, 60 mm tall. Through its centre the open
# pr2 palm clears it by 5 mm from above and 8 mm from the side; distinct sides fix its principal frame.
BOX_SIZE = (0.050, 0.054, 0.060)


def calibration_block(spec: GripperSpec) -> PreparedObject:
    """The tilted-pad test's block: 70 % and 60 % of the pad width across, a quarter of that thick (distinct
    sides fix its principal frame). Low and flat, so that it slides before it tips over the lowest row of a
    grid pad (a lattice supports a face only at its rows: a 15 mm cube on the pr2's 5.5 mm rows tipped over
    them on a pad tilted 36 degrees)."""
    width = spec.pad_size[1]
    config = PrepareConfig(gripper_width=spec.max_opening, sdf=SdfConfig(resolution=24))
    return prepare_mesh(trimesh.creation.box((0.7 * width, 0.6 * width, 0.175 * width)), "calibration_block", config)


def tilted_pad_poses(spec: GripperSpec, block: PreparedObject, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """(gripper pose, block pose) (4, 4) for a pad tilted by ``tilt`` rad: pad 0's face normal (gripper +x)
    is tilted from world up, downhill is gripper -z (towards the palm), the block lies flat on the pad, its
    longest side downhill, at the pad's tip with room to slide."""
    s, c = math.sin(tilt), math.cos(tilt)
    x = np.array([-s, 0.0, c])
    z = np.array([c, 0.0, s])
    y = np.cross(z, x)
    gripper = np.eye(4)
    gripper[:3, :3] = np.column_stack([x, y, z])
    gripper[:3, 3] = [0.0, 0.0, 0.5]
    thick, across, along = np.sort(block.extents)
    face = -0.5 * spec.max_opening
    tip = spec.pad_span[1]
    local = _axes_pose(block, (thick, across, along), (face + 0.5 * thick - _PRESS, 0.0, tip - 0.5 * along))
    return gripper, gripper @ local


def slide_distance(engine: Engine, spec: GripperSpec, block: PreparedObject, friction: float, tilt: float,
                   duration: float = 1.0) -> float:
    """How far (m) the block moves along the pad in ``duration`` s on a pad tilted by ``tilt`` rad."""
    gripper, start = tilted_pad_poses(spec, block, tilt)
    engine.reset(start, gripper, friction, spec.grip_force)
    engine.set_fingers(False)
    engine.set_gravity(True)
    steps = max(1, int(round(duration / engine.timestep)))
    engine.step(steps)
    s = engine.state()
    before = invert(gripper) @ start
    after = invert(s.palm_pose) @ s.object_pose
    return float(abs(after[2, 3] - before[2, 3]))


def critical_tilt(engine: Engine, spec: GripperSpec, block: PreparedObject, friction: float,
                  angles: np.ndarray, slip: float = 0.002, duration: float = 1.0) -> float:
    """The smallest tilt (rad) among ``angles`` at which the block slides more than ``slip`` m (NaN if none)."""
    for a in np.sort(np.asarray(angles, dtype=float)):
        if slide_distance(engine, spec, block, friction, a, duration) > slip:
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


# -- The torque test: off-centre loads against the pads' pressure model (planning.limit_surface) ---------------
#
# Two pads squeeze a box whose centre of mass sits at lever arm d from the jaw line; with N = k m g / (2 mu)
# per pad, each pad must carry m g / 2 along gravity and m g d / 2 about its normal. The largest d held is
# bisected in each engine (the object's geometry is fixed; its centre of mass moves) and compared with the
# closed form for uniform pressure over the seated patch (planning.limit_surface.largest_offset). The load is
# static: the lift protocol with no lift (gravity on, the palm still for the hold), so no transient of the
# lift's acceleration enters the comparison.

# The off-centre box (m): across the pads (x), along its length (the lever arm: world y), its height (world z).
TORQUE_BOX = (0.050, 0.200, 0.040)
TORQUE_MASS = 0.4
# The rated-force rows use a box whose holding force m g / (2 mu) is the gripper's rated force over this.
RATED_MULTIPLE = 4.0
# The rolled cylinder: radius, length (m) and sections (a regular polygon whose hull is itself, a vertex on
# each jaw line), mass (kg).
CYLINDER = (0.020, 0.060, 24)
CYLINDER_MASS = 0.3
# The twisted cylinder: radius, length and sections as CYLINDER, long enough for the lever arms; mass (kg).
TWIST_CYLINDER = (0.020, 0.200, 24)
TWIST_MASS = 0.4
# Light cubes squeezed at the rated force (kg), their side 70 % of the pad width.
LIGHT_MASSES = (0.003, 0.010, 0.030)
# Bisection resolution of the offset (m).
OFFSET_RESOLUTION = 2e-4
TORQUE_CASES = ("box top", "box side", "twist top", "twist side", "cylinder roll", "light")


@dataclass(frozen=True)
class TorqueRow:
    """One engine and case of the torque test (SI units).

    case: "box top" (gravity along the pads' length, the lever across their width), "box side" (gravity
        across their width, the lever along their length), "twist top" and "twist side" (a cylinder lying
        across the jaws, its axis along the pads' width or length and its centre of mass along its axis: the
        weight twists it about the closing axis against two line contacts, the seated patch of a curved
        face), "cylinder roll" (a cylinder across the jaws, its
        centre of mass towards one pad: the weight rolls it about its axis), "light" (a light cube at the
        gripper's rated force, through its centre of mass).
    multiple: the grip force over the holding force m g / (2 mu) (NaN for "light"); grip_force N per pad;
    mass: kg; patch: the seated patch (s_y, s_z) m the closed form uses (NaN for the cylinder and "light");
    reference: the closed form's largest offset (m; planning.limit_surface for the box and the twisted
        cylinder's line, the line contacts' radius (k - 1) for the rolled cylinder; NaN for "light"); offset: the largest held, bisected to
        OFFSET_RESOLUTION (NaN if not held through the centre of mass); ratio: offset / reference;
    max_penetration: the deepest gripper-object penetration of the row's held trials (m; "light": its one trial);
    outcome, closed_gap (m), width (m): "light" only, the trial's outcome, pad gap and the cube's side;
    pass_through: "light" only, the pads closed past half the cube;
    trials: run for this row; rated: the grip force is the gripper's rated force; detail: why a value is
        missing or at the search's end.
    """

    engine: str
    case: str
    multiple: float
    grip_force: float
    mass: float
    patch: tuple[float, float]
    reference: float
    offset: float
    ratio: float
    max_penetration: float
    trials: int
    rated: bool = False
    outcome: str = ""
    closed_gap: float = math.nan
    width: float = math.nan
    pass_through: bool = False
    detail: str = ""


def static_hold(config: SimConfig) -> SimConfig:
    """``config`` with the lift protocol and no lift: gravity comes on and the palm stays put for the hold."""
    return dataclasses.replace(config, protocol="lift", timing=dataclasses.replace(config.timing, lift_height=0.0))


def _axes_pose(obj: PreparedObject, world_extents: tuple[float, float, float],
               centre: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """The object pose (4, 4) that lays its principal axes along world x, y, z with the given (distinct) extents
    there, its frame's origin at ``centre``."""
    rot = np.zeros((3, 3))
    for row, extent in enumerate(world_extents):
        i = int(np.argmin(np.abs(obj.extents - extent)))
        if abs(obj.extents[i] - extent) > 1e-6:
            raise ValueError(f"object extents {obj.extents} have no side of {extent} m")
        rot[row, i] = 1.0
    if np.linalg.det(rot) < 0:
        rot[0] = -rot[0]
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, centre
    return pose


def _cylinder_pose(obj: PreparedObject, sections: int) -> np.ndarray:
    """The pose (4, 4) that lays the cylinder's axis (its distinct extent) along world y with a vertex of its
    polygon on world +x (and so, with an even number of sections, on -x: both jaw lines)."""
    axis = int(np.argmax(np.abs(obj.extents - np.median(obj.extents))))
    a, b = [i for i in range(3) if i != axis]
    v = np.asarray(obj.mesh.vertices)
    phase = float(np.arctan2(v[:, b], v[:, a])[np.argmax(np.hypot(v[:, a], v[:, b]))])
    ca, cb = np.cos(phase), np.sin(phase)
    u = np.zeros(3)
    u[a], u[b] = ca, cb                                    # the vertex direction -> world x
    w = np.zeros(3)
    w[axis] = 1.0                                          # the axis -> world y
    rot = np.stack([u, w, np.cross(u, w)])                 # rows: object vectors that go to world x, y, z
    pose = np.eye(4)
    pose[:3, :3] = rot
    return pose


class _Shifted:
    """Copies of one object with its centre of mass moved (its geometry, pieces and inertia unchanged), each
    with a URDF of its own in ``folder`` beside links to the pieces (the MJCF body takes the mass properties
    from the object)."""

    def __init__(self, obj: PreparedObject, assets, folder: Path):
        self.obj, self.assets, self.folder = obj, assets, Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        for path in assets.piece_paths:
            link = self.folder / path.name
            if not link.exists():
                try:
                    link.symlink_to(path.resolve())
                except OSError:
                    shutil.copyfile(path, link)
        self._count = 0

    def at(self, com: np.ndarray, mass: float):
        """(object, assets) of ``mass`` kg with the centre of mass at ``com`` (3,) in the object frame (m)."""
        from sim.assets import object_urdf
        mass_props = dataclasses.replace(self.obj.mass, com=np.asarray(com, dtype=float), mass=float(mass),
                                         inertia=np.asarray(self.obj.mass.inertia) * (mass / self.obj.mass.mass))
        obj = dataclasses.replace(self.obj, mass=mass_props)
        self._count += 1
        urdf = self.folder / f"object_com{self._count:04d}.urdf"
        urdf.write_text(object_urdf(obj, [p.name for p in self.assets.piece_paths], None))
        return obj, dataclasses.replace(self.assets, urdf_path=urdf)


def _largest_held(held, hi: float, resolution: float) -> tuple[float, int, str]:
    """The largest offset in [0, hi] (m) that ``held(offset) -> bool`` holds, by bisection; (offset or NaN,
    trials, why)."""
    if not held(0.0):
        return math.nan, 1, "not held through the centre of mass"
    if held(hi):
        return hi, 2, f"held at the search's end ({hi * 1e3:.3g} mm)"
    lo, runs = 0.0, 2
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        runs += 1
        if held(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi), runs, ""


def _pad_reach(spec: GripperSpec) -> tuple[float, float]:
    """How far (m) a pad of ``spec`` reaches from the jaw line towards its tip and back towards the palm, 5 mm
    clear of the palm (or to the pad's near end, if that is nearer the jaw line)."""
    near, front = spec.pad_span
    return front, min(-near, spec.palm_clearance - 0.005)


def box_patch(spec: GripperSpec, direction: str, size: tuple[float, float, float] = TORQUE_BOX) -> tuple[float, float]:
    """The seated patch (s_y, s_z) m of the torque test's box on a pad of ``spec``, centred on the jaw line: the
    pad's width (the box is wider) by the overlap of the pad's length with the box's height ("top") or with the
    span either side of the jaw line the pad reaches on both sides, at most half the height ("side"), 5 mm
    clear of the palm (or the pad's near end, if that is nearer the jaw line)."""
    width = spec.pad_size[1]
    front, back = _pad_reach(spec)
    if direction == "top":
        return min(width, size[1]), min(front, 0.5 * size[2]) + min(back, 0.5 * size[2])
    half = min(front, back, 0.5 * size[2])
    return min(width, size[2]), 2.0 * half


def line_patch(spec: GripperSpec, direction: str, length: float = TWIST_CYLINDER[1]) -> tuple[float, float]:
    """The seated patch (s_y, s_z) m of the twisted cylinder on a pad of ``spec``: a line (one side zero) along
    the pad's width ("top": the axis across the pad) or along its length ("side": the axis along the approach,
    the span either side of the jaw line the pad reaches on both sides, as box_patch)."""
    if direction == "top":
        return min(spec.pad_size[1], length), 0.0
    front, back = _pad_reach(spec)
    return 0.0, 2.0 * min(front, back, 0.5 * length)


def held_offsets(engines: tuple[str, ...] | list[str] = ("mujoco", "pybullet"),
                     multiples: tuple[float, ...] | list[float] = (1.5, 3.0), rated: bool = True,
                     friction: float = 0.5, config: SimConfig = SimConfig(),
                     cache_dir: str | Path | None = None, cases: tuple[str, ...] = TORQUE_CASES,
                     cylinder_multiples: tuple[float, ...] = (1.5, 2.0),
                     resolution: float = OFFSET_RESOLUTION) -> list[TorqueRow]:
    """The torque test, one row per (engine, case, multiple), engines outermost (see TorqueRow).

    Boxes from the top and the side at ``multiples`` of the holding force (a TORQUE_MASS box) and, with
    ``rated``, at the gripper's rated force (a box whose holding force is the rated force / RATED_MULTIPLE);
    the cylinder rolled at ``cylinder_multiples``; the LIGHT_MASSES cubes at the rated force. Static hold
    (static_hold) of ``config``, each trial at its own grip force. Nothing is printed.
    """
    from planning.limit_surface import largest_offset, line_contact_offset

    hold = static_hold(config)
    spec = load_gripper(hold.gripper)
    rows: list[TorqueRow] = []
    with tempfile.TemporaryDirectory(prefix="dexsim-torque-") as tmp:
        cache = Path(cache_dir) if cache_dir else Path(tmp) / "collision"

        def prepared(mesh, name, mass):
            density = mass / float(mesh.volume)
            return prepare_mesh(mesh, name, PrepareConfig(gripper_width=spec.max_opening, density=density,
                                                          sdf=SdfConfig(resolution=32)))

        box = prepared(trimesh.creation.box(TORQUE_BOX), "torque_box", TORQUE_MASS)
        box_assets = collision_assets(box, cache, hold.decomposition)
        radius, length, sections = CYLINDER
        cyl = prepared(trimesh.creation.cylinder(radius=radius, height=length, sections=sections), "torque_cylinder",
                       CYLINDER_MASS)
        cyl_assets = collision_assets(cyl, cache, hold.decomposition)
        twist_radius, twist_length, twist_sections = TWIST_CYLINDER
        twist = None
        if any(c.startswith("twist") for c in cases):
            twist = prepared(trimesh.creation.cylinder(radius=twist_radius, height=twist_length,
                                                       sections=twist_sections), "torque_twist", TWIST_MASS)
            twist_assets = collision_assets(twist, cache, hold.decomposition)
        loads = [(float(k), TORQUE_MASS) for k in multiples]
        if rated:
            loads.append((RATED_MULTIPLE, 2.0 * friction * spec.grip_force / (RATED_MULTIPLE * GRAVITY)))
        for engine in engines:
            shifted = {"box": _Shifted(box, box_assets, Path(tmp) / engine / "box"),
                       "cyl": _Shifted(cyl, cyl_assets, Path(tmp) / engine / "cyl")}
            if twist is not None:
                shifted["twist"] = _Shifted(twist, twist_assets, Path(tmp) / engine / "twist")

            def trial(kind, pose, com_world, mass, force, grasp):
                """One static-hold trial of ``kind``'s object with its centre of mass at ``com_world`` (3,) m."""
                obj, assets = shifted[kind].at(pose[:3, :3].T @ (np.asarray(com_world) - pose[:3, 3]), mass)
                with open_session(engine, obj, assets, hold, friction_mean=friction) as session:
                    return session.run(grasp, pose, np.eye(4), friction, grip_force=force)

            for case in [c for c in cases if c.split()[0] in ("box", "twist")]:
                shape, direction = case.split()
                # "top": the object centred on the grasp, fingers down; "side": fingers along world +y, the
                # object's near end as far from the jaw line as the patch reaches, so the patch is centred on it.
                size = TORQUE_BOX[1] if shape == "box" else twist_length
                patch = box_patch(spec, direction) if shape == "box" else line_patch(spec, direction)
                span = patch[1]
                centre = (0.0, 0.0, 0.0) if direction == "top" else (0.0, 0.5 * size - 0.5 * span, 0.0)
                if shape == "box":
                    kind, pose = "box", _axes_pose(box, TORQUE_BOX, centre)
                else:
                    kind, pose = "twist", _cylinder_pose(twist, twist_sections)
                    pose[:3, 3] = centre
                if direction == "top":
                    approach, reach = [0.0, 0.0, -1.0], 0.5 * size - 0.001
                else:
                    approach, reach = [0.0, 1.0, 0.0], size - span - 0.001
                grasp = GraspSet(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.array([approach]),
                                 spec.max_opening)[0]
                axis = 1 if direction == "top" else 0
                for k, mass in loads if shape == "box" else [(float(k), TWIST_MASS) for k in multiples]:
                    force = k * holding_force(mass, friction)
                    ref = largest_offset(k, patch, axis)
                    pens: list[float] = []

                    def held(d):
                        out = trial(kind, pose, (0.0, d, 0.0), mass, force, grasp)
                        if out.outcome == HELD:
                            pens.append(out.max_penetration)
                        return out.outcome == HELD

                    d, runs, why = _largest_held(held, min(reach, 3.0 * ref), resolution)
                    rows.append(TorqueRow(engine, case, k, force, mass, patch, ref, d, d / ref,
                                          max(pens, default=math.nan), runs,
                                          rated=bool(abs(force - spec.grip_force) < 1e-9), detail=why))
            if "cylinder roll" in cases:
                pose = _cylinder_pose(cyl, sections)
                grasp = box_grasp("top", spec.max_opening)
                for k in cylinder_multiples:
                    force = k * holding_force(CYLINDER_MASS, friction)
                    ref = line_contact_offset(k, radius)
                    pens = []

                    def held(e):
                        out = trial("cyl", pose, (e, 0.0, 0.0), CYLINDER_MASS, force, grasp)
                        if out.outcome == HELD:
                            pens.append(out.max_penetration)
                        return out.outcome == HELD

                    d, runs, why = _largest_held(held, 2.0 * ref, resolution)
                    rows.append(TorqueRow(engine, "cylinder roll", float(k), force, CYLINDER_MASS,
                                          (math.nan, math.nan), ref, d, d / ref, max(pens, default=math.nan), runs,
                                          detail=why))
            if "light" in cases:
                side = 0.7 * spec.pad_size[1]
                for mass in LIGHT_MASSES:
                    mesh = trimesh.creation.box((side, side, 1.02 * side))
                    cube = prepared(mesh, f"light_cube_{mass * 1e3:g}g", mass)
                    assets = collision_assets(cube, cache, hold.decomposition)
                    with open_session(engine, cube, assets, hold, friction_mean=friction) as session:
                        out = session.run(box_grasp("top", spec.max_opening), np.eye(4), np.eye(4), friction,
                                          grip_force=spec.grip_force)
                    gap = out.closed_gap
                    through = bool(out.detail == "the pads closed on each other" or (gap == gap and gap < 0.5 * side))
                    rows.append(TorqueRow(engine, "light", math.nan, spec.grip_force, mass, (math.nan, math.nan),
                                          math.nan, math.nan, math.nan, out.max_penetration, 1, True, out.outcome,
                                          gap, side, through, out.detail))
    return rows

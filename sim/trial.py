"""The engine-neutral trial protocol, its stages and its outcome codes.

A trial of grasp k under draw i:

1. **start**: the object at the draw's perturbed pose, the open gripper at
   its pregrasp pose: ``approach_standoff`` behind G_k exp(nu) (the draw's
   gripper pose) along its approach axis (z); friction = the draw's. The
   pregrasp gripper overlapping the object by more than ``start_penetration``
   (decided on the object's true geometry by ``start_clear``, the planner's
   own check, planning.approach.clear_of), or, with the object on a table,
   the gripper's approach going into the table: start_in_collision.
2. **approach** (gravity off, object free; on a table, gravity on and the
   object resting on it, settled for ``table_settle_time`` first): the palm
   moves in along the approach axis at ``approach_speed`` to the grasp pose. Contacts push the
   object; the trial records whether the gripper touched it and how far (m)
   and how much (rad) the object moved. Stage "reached" when the palm arrives.
   With ``approach = False`` the gripper starts at the grasp pose (the old,
   teleporting protocol) and the trial starts here. Free travel, here and in
   the close, is made without stepping once its first ``free_warm_up`` is
   simulated (``skip_free_travel``): a translation of the steady motion, kept
   ``free_margin`` clear of the object.
3. **close** (gravity off, as force closure has no gravity; on, on a table):
   the coupled fingers close at the spec's speed, force-limited at the trial's grip force,
   until they stall on the object. Pads closing to ``min_gap``, no stall, or
   not both touching the object: missed. Otherwise stage "closed".
4. **load**, by protocol:
   - lift: gravity on; the palm rises ``lift_height`` (minimum-jerk profile,
     peak speed ``lift_speed``) and holds ``hold_time``.
   - shake: lift, then shake along world x, then world y, then twist about
     the closing axis, then hold.
   - pull: gravity stays off; six forces of ``pull_multiple`` times the
     object's weight, +x, -x, +y, -y, +z, -z (gripper or world frame), each
     ramped up, held and released in turn.
   **Success criterion.** Measured in the palm frame from the end of closing:
   slip is the distance the object point that sat at the grasp centre (the
   palm frame's origin) has moved, rotation the angle of the object's
   relative rotation. The trial is held (stage "held") only if, at every
   control period of the whole load phase, slip <= ``max_slip``, rotation <=
   ``max_rotation`` and the object has not been out of contact with the
   gripper for ``loss_time``. The first violation is the loss: dropped, with
   the time of loss from the start of the load phase and the phase it
   happened in. In the final hold (nothing moves the palm any more) an
   object that touches the gripper and has crept slower than
   ``settle_speed`` for ``settle_time + loss_time`` is held, and the trial
   stops there (``stop_early``).
   **Nested criteria**, judged on the same trial: *loose* allows a rotation
   up to ``loose_rotation`` (45 degrees) with the same slip bound; *in the
   gripper* asks only that the object never leaves the gripper for
   ``loss_time`` (any slip, any rotation). Strict implies loose implies in
   the gripper; after a strict loss the trial goes on until the looser
   criteria are decided (the object leaves the gripper, or settles in the
   final hold with room under the loose bound, or the schedule ends).
5. Throughout 2-4, non-finite state, speeds past the bounds, penetration
   past ``max_penetration``, fingers outside their travel, the palm off its
   target by ``max_palm_error``, or an engine warning: unstable (never held).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from planning.quality import GRAVITY
from sim.config import ProtocolConfig, SimConfig
from sim.engine import Engine, EngineState, invert
from sim.gripper import GripperSpec

HELD = "held"
DROPPED = "dropped"
MISSED = "missed"
START_IN_COLLISION = "start_in_collision"
UNSTABLE = "unstable"
OUTCOMES = (HELD, DROPPED, MISSED, START_IN_COLLISION, UNSTABLE)
# Integer codes for arrays and tables: OUTCOME_CODES[name] and OUTCOMES[code].
OUTCOME_CODES = {name: code for code, name in enumerate(OUTCOMES)}

# The furthest stage a trial got to: nothing (start_in_collision, or unstable before
# arriving), reached the grasp pose, closed on both pads, held under the load.
STAGES = ("none", "reached", "closed", "held")
STAGE_CODES = {name: code for code, name in enumerate(STAGES)}

# An approach that moved the object by more than this (m, rad) touched it (nothing else acts on it then).
PUSH_TOUCH = 1e-5
PUSH_TOUCH_ANGLE = 1e-4

# Free travel (ProtocolConfig.skip_free_travel): how far (m) each clearance query looks (its cost grows with
# the object's pieces within it), the most queries per skip, and the shortest advance (m) worth another one.
FREE_REACH = 0.025
FREE_PROBES = 8
FREE_ADVANCE = 0.001
# An object slower than this (m/s, rad/s) is at rest: the closing fingers' free travel may be skipped.
REST_SPEED = 1e-4
REST_SPIN = 2e-3

PULL_DIRECTIONS = (("+x", 0, 1.0), ("-x", 0, -1.0), ("+y", 1, 1.0), ("-y", 1, -1.0), ("+z", 2, 1.0), ("-z", 2, -1.0))


@dataclass(frozen=True)
class TrialOutcome:
    """What one trial did (SI units; "palm frame" = the gripper frame, origin at the grasp centre).

    outcome: one of OUTCOMES; stage: the furthest of STAGES reached.
    slip (m), slip_angle (rad): the object's slip and rotation in the palm frame
        (see the module docstring) at the end of the trial or at the loss;
        slip_max, rotation_max: their largest values over the load phase
        (NaN for trials that never reached it).
    time_of_loss: s after the load phase began, NaN unless dropped.
    phase: where the trial ended or the object was lost ("start", "approach",
        "close", "lift", "hold", "shake-x", "shake-y", "twist", "pull+x", ...).
    closed_gap: pad gap after closing (m, NaN if closing never finished).
    sim_time: simulated seconds.
    grip_force: the force each finger squeezed with (N).
    approach_contact: the gripper touched the object before closing began
        (during the approach: a contact at a control period, or the object moved
        by more than PUSH_TOUCH / PUSH_TOUCH_ANGLE; with approach off, at the start);
        push_distance (m), push_rotation (rad): how far the object's centre of
        mass moved and how much it turned from the start to the end of the
        approach (0 without an approach; NaN if it never ended).
    start_overlap: the engine's deepest gripper-object overlap at the start (m),
        on its own collision geometry (the convex pieces); start_in_collision
        is decided on the true geometry, so this shows what the decomposition adds.
    max_penetration: the deepest gripper-object penetration (m) at any control
        period after the start (approach, close and load), as the engine
        reports it (EngineState.penetration); 0 for trials that end at the start.
    detail: why, for unstable, missed, start_in_collision and dropped.
    held_loose: the loose criterion held (rotation up to loose_rotation, the same slip bound).
    held_in_gripper: the object never left the gripper during the load (any slip or rotation).
    """

    outcome: str
    stage: str
    slip: float
    slip_angle: float
    slip_max: float
    rotation_max: float
    time_of_loss: float
    phase: str
    closed_gap: float
    sim_time: float
    grip_force: float
    approach_contact: bool
    push_distance: float
    push_rotation: float
    start_overlap: float
    max_penetration: float = 0.0
    detail: str = ""
    held_loose: bool = False
    held_in_gripper: bool = False

    @property
    def code(self) -> int:
        return OUTCOME_CODES[self.outcome]

    @property
    def stage_code(self) -> int:
        return STAGE_CODES[self.stage]


@dataclass(frozen=True)
class Command:
    """One control period of the load phase: the palm target (4, 4), gravity, object force (3,) N, phase name."""

    palm: np.ndarray
    gravity: bool
    force: np.ndarray
    phase: str


def min_jerk(tau: float) -> float:
    """Minimum-jerk position profile on [0, 1] (peak speed 1.875 at tau = 0.5)."""
    t = min(max(tau, 0.0), 1.0)
    return t ** 3 * (10.0 - 15.0 * t + 6.0 * t * t)


def _translated(pose: np.ndarray, offset) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] += offset
    return out


def _rotated_about_x(pose: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[1.0, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])
    return pose @ rot


def _ticks(duration: float, period: float) -> int:
    return max(0, int(round(duration / period)))


def lift_schedule(start: np.ndarray, t: ProtocolConfig) -> Iterator[Command]:
    """Gravity on, rise lift_height along world z with a minimum-jerk profile, then hold."""
    zero = np.zeros(3)
    lift_time = 1.875 * t.lift_height / t.lift_speed
    n = _ticks(lift_time, t.control_period)
    for k in range(1, n + 1):
        yield Command(_translated(start, [0.0, 0.0, t.lift_height * min_jerk(k / n)]), True, zero, "lift")
    top = _translated(start, [0.0, 0.0, t.lift_height])
    for _ in range(_ticks(t.hold_time, t.control_period)):
        yield Command(top, True, zero, "hold")


def shake_schedule(start: np.ndarray, t: ProtocolConfig) -> Iterator[Command]:
    """Lift, then shake_cycles of sinusoidal motion along world x, world y and a twist about the closing axis."""
    zero = np.zeros(3)
    for cmd in lift_schedule(start, dataclasses.replace(t, hold_time=min(t.hold_time, 0.1))):
        yield cmd if cmd.phase != "hold" else Command(cmd.palm, cmd.gravity, cmd.force, "pause")
    top = _translated(start, [0.0, 0.0, t.lift_height])
    n = _ticks(t.shake_cycles / t.shake_frequency, t.control_period)
    for phase in ("shake-x", "shake-y", "twist"):
        for k in range(1, n + 1):
            s = math.sin(2.0 * math.pi * t.shake_frequency * k * t.control_period)
            if phase == "twist":
                pose = _rotated_about_x(top, t.shake_rotation * s)
            else:
                pose = _translated(top, t.shake_amplitude * s * (np.eye(3)[0 if phase == "shake-x" else 1]))
            yield Command(pose, True, zero, phase)
    for _ in range(_ticks(t.hold_time, t.control_period)):
        yield Command(top, True, zero, "hold")


def pull_schedule(start: np.ndarray, t: ProtocolConfig, weight: float) -> Iterator[Command]:
    """Gravity off, the palm still; six ramped pulls of pull_multiple * weight (N), one after the other."""
    axes = start[:3, :3] if t.pull_frame == "gripper" else np.eye(3)
    magnitude = t.pull_multiple * weight
    ramp, hold = _ticks(t.pull_ramp, t.control_period), _ticks(t.pull_time, t.control_period)
    for name, axis, sign in PULL_DIRECTIONS:
        direction = sign * axes[:, axis]
        profile = [k / ramp for k in range(1, ramp + 1)] + [1.0] * hold + [0.0] * max(ramp, 1)
        for level in profile:
            yield Command(start, False, magnitude * level * direction, f"pull{name}")


def schedule(protocol: str, start: np.ndarray, t: ProtocolConfig, weight: float) -> Iterator[Command]:
    """The load phase's commands for a protocol, one per control period."""
    if protocol == "lift":
        return lift_schedule(start, t)
    if protocol == "shake":
        return shake_schedule(start, t)
    if protocol == "pull":
        return pull_schedule(start, t, weight)
    raise ValueError(f"unknown protocol {protocol!r}")


def _instability(s: EngineState, t: ProtocolConfig, spec: GripperSpec, palm_target: np.ndarray) -> str:
    if not s.finite:
        return "non-finite state"
    if s.warning:
        return s.warning
    if not -t.max_penetration <= s.opening <= spec.max_opening + t.max_penetration:
        return f"pad gap {s.opening * 1e3:.4g} mm outside the fingers' travel"
    off = s.palm_pose[:3, 3] - palm_target[:3, 3]
    drift = math.sqrt(off @ off)
    if drift > t.max_palm_error:
        return f"palm {drift * 1e3:.3g} mm from its target"
    v, w = s.object_velocity[:3], s.object_velocity[3:]
    speed = math.sqrt(v @ v)
    if speed > t.max_speed:
        return f"object speed {speed:.3g} m/s"
    spin = math.sqrt(w @ w)
    if spin > t.max_angular_speed:
        return f"object spin {spin:.3g} rad/s"
    if s.penetration > t.max_penetration:
        return f"penetration {s.penetration * 1e3:.3g} mm"
    return ""


def _at_rest(s: EngineState) -> bool:
    """Whether the object is still enough for the time skipped to be nothing (drifting under 0.1 mm and
    0.1 degree in a second)."""
    v, w = s.object_velocity[:3], s.object_velocity[3:]
    return math.sqrt(v @ v) < REST_SPEED and math.sqrt(w @ w) < REST_SPIN


def lift_peak_acceleration(t: ProtocolConfig) -> float:
    """The largest upward acceleration (m/s^2) of the lift: the minimum-jerk profile's peak, 10 / sqrt(3) h / T^2
    over a lift of height h and duration T = 1.875 h / v (v = the peak speed)."""
    if t.lift_height <= 0:
        return 0.0
    duration = 1.875 * t.lift_height / t.lift_speed
    return 10.0 / math.sqrt(3.0) * t.lift_height / duration ** 2


def _rotation_angle(r0: np.ndarray, r1: np.ndarray) -> float:
    """Angle (rad) of the rotation r0^T r1 between two rotation matrices (3, 3)."""
    cos = (np.trace(r0.T @ r1) - 1.0) / 2.0
    return float(math.acos(min(1.0, max(-1.0, cos))))


def _slip(rel0: np.ndarray, anchor: np.ndarray, rel: np.ndarray) -> tuple[float, float]:
    """Slip (m) of the object point ``anchor`` (3,) (object frame; at the palm origin when rel0 was taken)
    and rotation (rad), between two object-in-palm poses (4, 4)."""
    point = rel[:3, :3] @ anchor + rel[:3, 3]
    return math.sqrt(point @ point), _rotation_angle(rel0[:3, :3], rel[:3, :3])


# Called at the start and after every control period: (engine, sim time s, phase name, the state then).
FrameHook = Callable[[Engine, float, str, EngineState], None]
# Whether the open gripper at a pose (4, 4, in the object's frame) is clear of the object's true geometry.
StartCheck = Callable[[np.ndarray], bool]
# Whether the open gripper at a world pose (4, 4; the grasp pose, its approach swept behind it) stays above a
# table whose top is at a world height (m).
TableCheck = Callable[[np.ndarray, float], bool]


@dataclass
class _Trial:
    """The running record of one trial (filled in as it goes; frozen into a TrialOutcome at the end)."""

    grip_force: float
    start_overlap: float = 0.0
    clock: float = 0.0
    stage: str = "none"
    approach_contact: bool = False
    push_distance: float = 0.0
    push_rotation: float = 0.0
    slip: float = math.nan
    slip_angle: float = math.nan
    slip_max: float = math.nan
    rotation_max: float = math.nan
    closed_gap: float = math.nan
    max_penetration: float = 0.0
    held_loose: bool = False
    held_in_gripper: bool = False

    def done(self, outcome: str, phase: str, detail: str = "", time_of_loss: float = math.nan) -> TrialOutcome:
        return TrialOutcome(outcome, self.stage, self.slip, self.slip_angle, self.slip_max, self.rotation_max,
                            time_of_loss, phase, self.closed_gap, self.clock, self.grip_force,
                            self.approach_contact, self.push_distance, self.push_rotation, self.start_overlap,
                            self.max_penetration, detail, self.held_loose, self.held_in_gripper)


def pregrasp_pose(gripper_pose: np.ndarray, t: ProtocolConfig) -> np.ndarray:
    """Where the open gripper starts (4, 4): approach_standoff behind ``gripper_pose`` along its approach
    axis (its z), or the grasp pose itself when the approach is off."""
    if not t.approach or t.approach_standoff == 0:
        return gripper_pose.copy()
    return _translated(gripper_pose, -t.approach_standoff * gripper_pose[:3, 2])


@dataclass(frozen=True)
class Rig:
    """What every trial of a session shares: the engine's scene, the gripper, the settings, the
    object's mass (kg, for the pull forces) and centre of mass (3,) in its frame (m, where the
    push is measured), the true-geometry check of a pregrasp pose (object frame), and the check that
    the gripper's approach clears a table (for trials on one)."""

    engine: Engine
    spec: GripperSpec
    config: SimConfig
    mass: float
    com: np.ndarray
    start_clear: StartCheck
    table_clear: TableCheck | None = None


class _Run:
    """One trial in progress: the rig, its record, the engine's latest state, and the control loop's step."""

    def __init__(self, rig: Rig, grip_force: float, on_tick: FrameHook | None, table: float | None = None):
        self.rig, self.t, self.on_tick, self.table = rig, rig.config.timing, on_tick, table
        self.n = max(1, int(round(self.t.control_period / rig.engine.timestep)))
        self.dt = self.n * rig.engine.timestep
        self.rec = _Trial(grip_force=float(grip_force))
        self.s: EngineState | None = None

    def observe(self, phase: str) -> None:
        self.s = self.rig.engine.state()
        if self.on_tick:
            self.on_tick(self.rig.engine, self.rec.clock, phase, self.s)

    def skip_free(self, per_period: float, limit: float, shift: Callable[[float], None], gap: Callable[[], float],
                  phase: str) -> int:
        """Skip the free travel ahead (see ProtocolConfig.skip_free_travel) in whole control periods of
        ``per_period`` m, at most ``limit`` m; the periods skipped. ``shift(s)`` moves the gripper s m along
        its travel, ``gap()`` is its gap to the object now (capped at FREE_REACH). The free travel is found
        by conservative advancement: a move shorter than the gap cannot touch. The gripper then goes back
        and through the skipped periods one by one, with or without a frame hook to see them, so a replay
        moves exactly as its trial did."""
        t = self.t
        if not t.skip_free_travel or per_period <= 0 or limit < per_period or not _at_rest(self.s):
            return 0
        free = gap() - t.free_margin
        if free < per_period:
            return 0
        moved = 0.0
        for _ in range(FREE_PROBES):
            advance = min(free, limit - moved)
            if advance < FREE_ADVANCE:
                break
            shift(advance)
            moved += advance
            if limit - moved < FREE_ADVANCE:
                break
            free = gap() - t.free_margin
        periods = int(moved / per_period + 1e-9)
        shift(-moved)
        clock = self.rec.clock
        for k in range(1, periods + 1):
            shift(per_period)
            self.rec.clock = clock + k * self.dt
            if self.on_tick or k == periods:
                self.observe(phase)
        return periods

    def tick(self, target: np.ndarray, phase: str) -> str:
        """Step one control period of ``phase`` with the palm driven to ``target``; the instability found
        ("" if none)."""
        self.rig.engine.step(self.n)
        self.rec.clock += self.dt
        self.observe(phase)
        self.rec.max_penetration = max(self.rec.max_penetration, float(self.s.penetration))
        return _instability(self.s, self.t, self.rig.spec, target)


def _start(run: _Run, object_pose: np.ndarray, start: np.ndarray, grasp_pose: np.ndarray,
           friction: float) -> TrialOutcome | None:
    """Reset the scene to the pregrasp pose ``start``; the outcome if the trial ends there."""
    run.rig.engine.reset(object_pose, start, friction, run.rec.grip_force, run.table)
    run.observe("start")
    run.rec.start_overlap = float(run.s.penetration)
    if not run.rig.start_clear(invert(object_pose) @ start):
        return run.rec.done(START_IN_COLLISION, "start", f"the open gripper overlaps the object by more than "
                                                         f"{run.t.start_penetration * 1e3:.2g} mm at the start")
    if run.table is not None and not run.rig.table_clear(grasp_pose, run.table):
        return run.rec.done(START_IN_COLLISION, "start", "the gripper's approach goes into the table")
    if not run.s.finite:
        return run.rec.done(UNSTABLE, "start", "non-finite state")
    return None


def _approach(run: _Run, start: np.ndarray) -> TrialOutcome | None:
    """Gravity off (on when the object rests on a table), fingers open, the palm moves in from ``start`` to
    the grasp pose (stage "reached"); the outcome if the trial ends here."""
    engine, t, rec = run.rig.engine, run.t, run.rec
    engine.set_gravity(run.table is not None)
    engine.set_fingers(False)
    if run.table is not None:
        for _ in range(_ticks(t.table_settle_time, run.dt)):
            problem = run.tick(start, "settle")
            if problem:
                return rec.done(UNSTABLE, "settle", problem)
    rec.approach_contact = bool(run.s.gripper_contact)
    if t.approach and t.approach_standoff > 0:
        anchor = np.asarray(run.rig.com, dtype=float)
        begin = run.s.object_pose.copy()
        travel = t.approach_standoff
        steps = max(1, int(math.ceil(travel / (t.approach_speed * run.dt))))
        axis, per_period = start[:3, 2], travel / steps
        warm_up = _ticks(t.free_warm_up, run.dt)
        k = 0
        while k < steps:
            if k == warm_up:
                k += run.skip_free(per_period, (steps - k - 1) * per_period,
                                   lambda s: engine.shift_gripper(s * axis, 0.0),
                                   lambda: float(engine.clearances(FREE_REACH).min()), "approach")
            k += 1
            target = _translated(start, (k / steps) * travel * start[:3, 2])
            engine.set_palm_target(target)
            problem = run.tick(target, "approach")
            if problem:
                rec.push_distance = rec.push_rotation = math.nan
                return rec.done(UNSTABLE, "approach", problem)
            rec.approach_contact |= bool(run.s.gripper_contact)
        before = begin[:3, :3] @ anchor + begin[:3, 3]
        after = run.s.object_pose[:3, :3] @ anchor + run.s.object_pose[:3, 3]
        rec.push_distance = float(np.linalg.norm(after - before))
        rec.push_rotation = _rotation_angle(begin[:3, :3], run.s.object_pose[:3, :3])
        # Contact is sampled once per control period, and a brief knock between two samples leaves the
        # object drifting; with gravity off only the gripper can have moved it.
        rec.approach_contact |= rec.push_distance > PUSH_TOUCH or rec.push_rotation > PUSH_TOUCH_ANGLE
    rec.stage = "reached"
    return None


def _close(run: _Run, gripper_pose: np.ndarray) -> TrialOutcome | None:
    """The fingers close until they stall on the object (stage "closed"); the outcome if they miss it."""
    t, rec, engine = run.t, run.rec, run.rig.engine
    engine.set_fingers(True)
    stalled, last_gap = 0.0, run.s.opening
    closed = False
    elapsed, ticks, warm_up = 0.0, 0, _ticks(t.free_warm_up, run.dt)
    per_period = run.rig.spec.closing_speed * run.dt
    while elapsed < t.close_timeout:
        if ticks == warm_up:
            skipped = run.skip_free(per_period, 0.5 * (run.s.opening - t.min_gap) - per_period,
                                    lambda s: engine.shift_gripper(np.zeros(3), s),
                                    lambda: float(engine.clearances(FREE_REACH)[:2].min()), "close")
            elapsed += skipped * run.dt
            last_gap = run.s.opening
        problem = run.tick(gripper_pose, "close")
        elapsed += run.dt
        ticks += 1
        if problem:
            return rec.done(UNSTABLE, "close", problem)
        if run.s.opening < t.min_gap:
            break
        stalled = stalled + run.dt if abs(run.s.opening - last_gap) < t.stall_speed * run.dt else 0.0
        last_gap = run.s.opening
        if stalled >= t.settle_time:
            closed = True
            break
    rec.closed_gap = float(run.s.opening)
    if not closed or run.s.opening < t.min_gap or not run.s.pad_contact.all():
        why = ("the pads closed on each other" if run.s.opening < t.min_gap else
               "the fingers were still moving" if not closed else
               f"pad contact {run.s.pad_contact.astype(int).tolist()} after closing")
        return rec.done(MISSED, "close", why)
    rec.stage = "closed"
    return None


@dataclass
class _Criteria:
    """The load phase's running verdicts: when (s from the load's start) and why the strict criterion
    was first broken (NaN: not yet), whether the loose one and staying in the gripper still hold."""

    loss_time: float = math.nan
    loss_phase: str = ""
    loss_why: str = ""
    loose: bool = True
    in_gripper: bool = True

    @property
    def strict(self) -> bool:
        return math.isnan(self.loss_time)


def _load(run: _Run, stop_early: bool) -> TrialOutcome:
    """The protocol's load, judged by the nested success criteria (see the module docstring)."""
    engine, t, rec = run.rig.engine, run.t, run.rec
    rel0 = invert(run.s.palm_pose) @ run.s.object_pose
    anchor = invert(rel0)[:3, 3]              # the object point at the grasp centre, in the object frame
    load_start = rec.clock
    rec.slip = rec.slip_angle = rec.slip_max = rec.rotation_max = 0.0
    verdict = _Criteria()
    lost_for = 0.0
    phase = "close"
    still_for, last_slip, last_angle = 0.0, 0.0, 0.0
    for cmd in schedule(run.rig.config.protocol, run.s.palm_pose.copy(), t, run.rig.mass * GRAVITY):
        engine.set_gravity(cmd.gravity)
        engine.set_palm_target(cmd.palm)
        engine.set_object_force(cmd.force)
        problem = run.tick(cmd.palm, cmd.phase)
        phase = cmd.phase
        s = run.s
        if not verdict.in_gripper:
            continue                      # all decided; a replay keeps showing the fall
        if problem:
            if verdict.strict:
                return rec.done(UNSTABLE, phase, problem)
            verdict.loose = verdict.in_gripper = False        # a blow-up after the loss decides nothing more
            continue
        slip, angle = _slip(rel0, anchor, invert(s.palm_pose) @ s.object_pose)
        lost_for = 0.0 if s.gripper_contact else lost_for + run.dt
        lost = lost_for >= t.loss_time
        if verdict.strict:
            rec.slip, rec.slip_angle = slip, angle
            rec.slip_max, rec.rotation_max = max(rec.slip_max, slip), max(rec.rotation_max, angle)
            if lost or slip > t.max_slip or angle > t.max_rotation:
                verdict.loss_time = rec.clock - load_start - (lost_for if lost else 0.0)
                verdict.loss_phase = phase
                verdict.loss_why = (f"out of contact for {t.loss_time * 1e3:.3g} ms" if lost else
                                    f"slipped {slip * 1e3:.3g} mm (bound {t.max_slip * 1e3:.3g} mm)"
                                    if slip > t.max_slip else
                                    f"turned {math.degrees(angle):.3g} deg (bound {math.degrees(t.max_rotation):.3g} deg)")
        verdict.loose &= not (lost or slip > t.max_slip or angle > t.loose_rotation)
        verdict.in_gripper &= not lost
        if not verdict.in_gripper and stop_early:
            break
        # In the final hold nothing moves the palm any more: an object that has stopped creeping
        # (and touches the gripper) stays where it is, so the rest of the hold decides nothing.
        # Rotation creeps when it would use up its bound as fast as slip at settle_speed would.
        spin_limit = t.settle_speed * t.max_rotation / t.max_slip
        creeping = (abs(slip - last_slip) > t.settle_speed * run.dt or abs(angle - last_angle) > spin_limit * run.dt)
        still_for = still_for + run.dt if phase == "hold" and s.gripper_contact and not creeping else 0.0
        last_slip, last_angle = slip, angle
        # Stopping is safe only where creeping at those rates for a whole hold cannot cross a bound that
        # is still open: the strict one while it holds, else the loose one while it holds.
        bound = t.max_rotation if verdict.strict else t.loose_rotation
        room = (not verdict.strict and not verdict.loose) or (
            slip + t.settle_speed * t.hold_time < t.max_slip and angle + spin_limit * t.hold_time < bound)
        if stop_early and room and still_for >= t.settle_time + t.loss_time:
            break
    rec.held_loose, rec.held_in_gripper = verdict.loose, verdict.in_gripper
    if not verdict.strict:
        return rec.done(DROPPED, verdict.loss_phase, verdict.loss_why, verdict.loss_time)
    rec.stage = "held"
    return rec.done(HELD, phase)


def run_trial(rig: Rig, object_pose: np.ndarray, gripper_pose: np.ndarray, friction: float, grip_force: float,
              on_tick: FrameHook | None = None, stop_early: bool = True, table: float | None = None) -> TrialOutcome:
    """Run one trial (see the module docstring) on ``rig`` and classify it: start, approach, close, load.

    object_pose, gripper_pose: (4, 4) world poses (gripper_pose: at the grasp; the trial starts at
    its pregrasp pose); friction: object-finger coefficient; grip_force: N per finger. on_tick is
    called with (engine, sim time, phase, state) at the start and after every control period (for
    video). stop_early=False simulates the whole schedule even after the outcome is decided
    (replays show the fall). table: the top of a table the object rests on (world z, m): gravity is then
    on throughout, and a gripper whose approach goes into the table starts in collision.
    """
    run = _Run(rig, grip_force, on_tick, table)
    gripper_pose = np.asarray(gripper_pose, dtype=float)
    start = pregrasp_pose(gripper_pose, run.t)
    return (_start(run, object_pose, start, gripper_pose, friction) or _approach(run, start)
            or _close(run, gripper_pose) or _load(run, stop_early))

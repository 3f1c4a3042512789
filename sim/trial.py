"""The engine-neutral trial protocol and its outcome codes.

A trial of grasp k under draw i:

1. **start**: the object at the draw's perturbed pose, the gripper open at
   G_k exp(nu) (the draw's gripper perturbation), friction = the draw's. A
   gripper part deeper than ``start_penetration`` in the object: start_in_collision.
2. **close** (gravity off, as force closure has no gravity): the coupled
   fingers close at the spec's speed until they stall on the object. Pads
   closing to ``min_gap``, or not both touching the object: missed.
3. **load**, by protocol:
   - lift: gravity on; the palm rises ``lift_height`` (minimum-jerk profile,
     peak speed ``lift_speed``) and holds ``hold_time``.
   - shake: lift, then shake along world x, then world y, then twist about
     the closing axis, then hold.
   - pull: gravity stays off; six forces of ``pull_multiple`` times the
     object's weight, +x, -x, +y, -y, +z, -z (gripper or world frame), each
     ramped up, held and released in turn.
   The object is lost when it touches no part of the gripper for ``loss_time``
   or its centre has moved ``max_slip`` in the palm frame: dropped, with the
   time of loss measured from the start of the load phase. In the final hold
   (nothing moves the palm any more) an object that touches the gripper and
   has crept slower than ``settle_speed`` for ``settle_time + loss_time`` is
   held, and the trial stops there (``stop_early``).
4. Throughout, non-finite state, speeds past the bounds, penetration past
   ``max_penetration``, fingers outside their travel, the palm off its target
   by ``max_palm_error``, or an engine warning: unstable (never held).

Slip is the distance the object's centre moved in the palm frame from the
end of closing to the end of the trial (or to the loss).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from sim.config import ProtocolConfig, SimConfig
from planning.quality import GRAVITY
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

PULL_DIRECTIONS = (("+x", 0, 1.0), ("-x", 0, -1.0), ("+y", 1, 1.0), ("-y", 1, -1.0), ("+z", 2, 1.0), ("-z", 2, -1.0))


@dataclass(frozen=True)
class TrialOutcome:
    """What one trial did.

    outcome: one of OUTCOMES. slip: m; slip_angle: rad (object rotation in
    the palm frame over the same span). time_of_loss: s after the load phase
    began, NaN unless dropped. phase: where the trial ended or the object was
    lost ("start", "close", "lift", "hold", "shake-x", "shake-y", "twist",
    "pull+x", ...). closed_gap: pad gap after closing (m, NaN if closing never
    finished). sim_time: simulated seconds. detail: why, for unstable and missed.
    """

    outcome: str
    slip: float
    slip_angle: float
    time_of_loss: float
    phase: str
    closed_gap: float
    sim_time: float
    detail: str = ""

    @property
    def code(self) -> int:
        return OUTCOME_CODES[self.outcome]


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
    drift = float(np.linalg.norm(s.palm_pose[:3, 3] - palm_target[:3, 3]))
    if drift > t.max_palm_error:
        return f"palm {drift * 1e3:.3g} mm from its target"
    speed = float(np.linalg.norm(s.object_velocity[:3]))
    if speed > t.max_speed:
        return f"object speed {speed:.3g} m/s"
    spin = float(np.linalg.norm(s.object_velocity[3:]))
    if spin > t.max_angular_speed:
        return f"object spin {spin:.3g} rad/s"
    if s.penetration > t.max_penetration:
        return f"penetration {s.penetration * 1e3:.3g} mm"
    return ""


def _relative_motion(rel0: np.ndarray, rel: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) between two object-in-palm poses."""
    slip = float(np.linalg.norm(rel[:3, 3] - rel0[:3, 3]))
    cos = (np.trace(rel0[:3, :3].T @ rel[:3, :3]) - 1.0) / 2.0
    return slip, float(math.acos(min(1.0, max(-1.0, cos))))


FrameHook = Callable[[Engine, float], None]


def run_trial(engine: Engine, object_pose: np.ndarray, gripper_pose: np.ndarray, friction: float,
              spec: GripperSpec, config: SimConfig, mass: float, on_tick: FrameHook | None = None,
              stop_early: bool = True) -> TrialOutcome:
    """Run one trial (see the module docstring) and classify it.

    object_pose, gripper_pose: (4, 4) world poses; friction: object-finger
    coefficient; mass: the object's mass (kg), for the pull forces. on_tick
    is called with (engine, sim time) at the start and after every control
    period (for video). stop_early=False simulates the whole schedule even
    after the outcome is decided (replays show the fall).
    """
    t = config.timing
    n = max(1, int(round(t.control_period / engine.timestep)))
    dt = n * engine.timestep
    engine.reset(object_pose, gripper_pose, friction)
    clock = 0.0
    s = engine.state()
    if on_tick:
        on_tick(engine, clock)
    nan = float("nan")

    def done(outcome, phase, slip=nan, angle=nan, loss=nan, gap=nan, detail=""):
        return TrialOutcome(outcome, slip, angle, loss, phase, gap, clock, detail)

    if s.penetration > t.start_penetration:
        return done(START_IN_COLLISION, "start", detail=f"{s.penetration * 1e3:.2f} mm deep at the start")
    if not s.finite:
        return done(UNSTABLE, "start", detail="non-finite state")

    engine.set_gravity(False)
    engine.set_fingers(True)
    stalled, last_gap = 0.0, s.opening
    closed = False
    while clock < t.close_timeout:
        engine.step(n)
        clock += dt
        s = engine.state()
        if on_tick:
            on_tick(engine, clock)
        problem = _instability(s, t, spec, gripper_pose)
        if problem:
            return done(UNSTABLE, "close", detail=problem)
        if s.opening < t.min_gap:
            break
        stalled = stalled + dt if abs(s.opening - last_gap) < t.stall_speed * dt else 0.0
        last_gap = s.opening
        if stalled >= t.settle_time:
            closed = True
            break
    gap = s.opening
    if not closed or s.opening < t.min_gap or not s.pad_contact.all():
        why = ("the pads closed on each other" if s.opening < t.min_gap else
               "the fingers were still moving" if not closed else
               f"pad contact {s.pad_contact.astype(int).tolist()} after closing")
        return done(MISSED, "close", gap=gap, detail=why)

    rel0 = invert(s.palm_pose) @ s.object_pose
    load_start = clock
    lost_for, slip, angle = 0.0, 0.0, 0.0
    loss_time, loss_phase, phase = nan, "", "close"
    still_for, last_slip, last_angle = 0.0, 0.0, 0.0
    for cmd in schedule(config.protocol, s.palm_pose.copy(), t, mass * GRAVITY):
        engine.set_gravity(cmd.gravity)
        engine.set_palm_target(cmd.palm)
        engine.set_object_force(cmd.force)
        engine.step(n)
        clock += dt
        phase = cmd.phase
        s = engine.state()
        if on_tick:
            on_tick(engine, clock)
        if not math.isnan(loss_time):
            continue                      # decided; a replay keeps showing the fall
        problem = _instability(s, t, spec, cmd.palm)
        if problem:
            return done(UNSTABLE, phase, detail=problem, gap=gap)
        slip, angle = _relative_motion(rel0, invert(s.palm_pose) @ s.object_pose)
        lost_for = 0.0 if s.gripper_contact else lost_for + dt
        if lost_for >= t.loss_time or slip > t.max_slip:
            loss_time = clock - load_start - (lost_for if lost_for >= t.loss_time else 0.0)
            loss_phase = phase
            if stop_early:
                break
            continue
        # In the final hold nothing moves the palm any more: an object that has stopped creeping
        # (and touches the gripper) stays held, so the rest of the hold decides nothing.
        creeping = (abs(slip - last_slip) > t.settle_speed * dt or
                    abs(angle - last_angle) > t.settle_speed / t.max_slip * dt)
        still_for = still_for + dt if phase == "hold" and s.gripper_contact and not creeping else 0.0
        last_slip, last_angle = slip, angle
        if stop_early and still_for >= t.settle_time + t.loss_time:
            break
    if not math.isnan(loss_time):
        return TrialOutcome(DROPPED, slip, angle, loss_time, loss_phase, gap, clock)
    return TrialOutcome(HELD, slip, angle, nan, phase, gap, clock)

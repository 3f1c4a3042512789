"""Simulation settings: the trial protocol, the gripper profile, each engine's contact model, decomposition.

Every dataclass here is frozen, picklable and buildable from a TOML table
with ``experiments.config.build(SimConfig, table)``; the simulated label
moves with these numbers, so they are all recorded in a run's manifest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from planning.approach import DEFAULT_APPROACH_STANDOFF

Protocol = Literal["lift", "shake", "pull"]
GripForceMode = Literal["relative", "absolute"]
Fingertips = Literal["pads", "spheres"]
PadModel = Literal["box", "grid"]


def _positive(owner: str, **values: float) -> None:
    for key, value in values.items():
        if not value > 0:
            raise ValueError(f"{owner}.{key} must be positive, got {value}")


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing and thresholds of a trial (s, m, rad, m/s).

    control_period: the engine-neutral loop's period; targets are updated and
        outcomes checked once per period (20 ms: the same outcomes as 10 ms on
        the bundled bunny, a quarter less wall time; time_of_loss resolves to it).
    approach: True: the open gripper starts approach_standoff (m) behind the
        grasp pose along its approach axis and moves in at approach_speed (m/s),
        object free and gravity off, so contacts push the object; False: the
        old protocol, the gripper is placed at the grasp pose (teleported).
    close_timeout: closing gives up this long after it starts (fingers still moving).
    settle_time: the fingers count as stalled after moving less than
        stall_speed for this long; in the final hold, an object creeping
        slower than settle_speed (m/s) for settle_time + loss_time is held.
    lift_height, lift_speed: the palm rises this far at this speed (world +z).
    hold_time: kept still after the lift (and after the shake).
    shake_amplitude (m), shake_rotation (rad, about the closing axis),
        shake_frequency (Hz), shake_cycles: the shake protocol's oscillation,
        first along world x, then world y, then a twist.
    pull_multiple: pull force as a multiple of the object's weight; pull_ramp,
        pull_time: ramp-up and hold of each of the six pulls; pull_frame:
        "gripper" (+-x closing axis, +-y, +-z approach) or "world".
    loss_time: the object counts as lost after touching no part of the gripper this long.
    max_slip (m), max_rotation (rad): the success bounds. Held requires that,
        for the whole load phase, the object point that was at the grasp centre
        when closing ended stays within max_slip of it in the palm frame, and the
        object's rotation in the palm frame stays within max_rotation.
    start_penetration: a gripper part deeper than this in the object at the
        start (the pregrasp pose) is start_in_collision.
    min_gap: a pad gap narrower than this after closing means the jaws closed on nothing.
    max_speed, max_angular_speed, max_penetration, max_palm_error (palm
        position off its target): past these the simulation is unstable.
    """

    control_period: float = 0.02
    approach: bool = True
    approach_standoff: float = DEFAULT_APPROACH_STANDOFF
    approach_speed: float = 0.10
    close_timeout: float = 1.5
    settle_time: float = 0.05
    stall_speed: float = 0.005
    settle_speed: float = 0.001
    lift_height: float = 0.10
    lift_speed: float = 0.25
    hold_time: float = 0.8
    shake_amplitude: float = 0.02
    shake_rotation: float = 0.2
    shake_frequency: float = 2.0
    shake_cycles: int = 2
    pull_multiple: float = 1.0
    pull_ramp: float = 0.05
    pull_time: float = 0.2
    pull_frame: Literal["gripper", "world"] = "gripper"
    loss_time: float = 0.05
    max_slip: float = 0.02
    max_rotation: float = math.radians(15.0)
    start_penetration: float = 0.001
    min_gap: float = 0.001
    max_speed: float = 10.0
    max_angular_speed: float = 200.0
    max_penetration: float = 0.01
    max_palm_error: float = 0.05

    def __post_init__(self) -> None:
        _positive("protocol", control_period=self.control_period, close_timeout=self.close_timeout,
                  settle_time=self.settle_time, stall_speed=self.stall_speed,
                  settle_speed=self.settle_speed, lift_speed=self.lift_speed,
                  loss_time=self.loss_time, max_slip=self.max_slip, max_rotation=self.max_rotation,
                  approach_speed=self.approach_speed, max_speed=self.max_speed,
                  max_angular_speed=self.max_angular_speed, max_penetration=self.max_penetration,
                  max_palm_error=self.max_palm_error,
                  shake_frequency=self.shake_frequency, pull_time=self.pull_time)
        if self.lift_height < 0 or self.hold_time < 0 or self.pull_ramp < 0 or self.shake_cycles < 0:
            raise ValueError("protocol lift_height, hold_time, pull_ramp and shake_cycles must be non-negative")
        if self.approach_standoff < 0:
            raise ValueError(f"protocol.approach_standoff must be non-negative, got {self.approach_standoff}")
        if not self.pull_multiple > 0:
            raise ValueError(f"protocol.pull_multiple must be positive, got {self.pull_multiple}")
        if self.pull_frame not in ("gripper", "world"):
            raise ValueError(f"protocol.pull_frame must be 'gripper' or 'world', got {self.pull_frame!r}")


@dataclass(frozen=True)
class MujocoSettings:
    """MuJoCo's contact model and solver.

    cone: "elliptic" (exact friction cone) or "pyramidal"; condim 3 (sliding),
    4 (+ torsional) or 6 (+ rolling); impratio > 1 makes friction stiffer than
    the normal direction (less creep); noslip_iterations > 0 adds the
    no-slip post-solver. solref/solimp: MuJoCo's contact softness for the
    object's contacts (timeconst s, damping ratio; impedance).
    weld_solref: the palm's weld to its mocap target. iterations and
    ls_iterations: Newton stops early when converged; capping them lower (30/10)
    left the solver unconverged on flat pad-face contacts, and the object
    jumped out of a secure grasp.
    finger_kp: stiffness (N/m) of the finger servo that follows the closing setpoint; the
        force saturates at the grip force within grip_force / finger_kp of travel.
    grid_solimp: the object's solimp with grid pads (sim.config.PadSettings): a low impedance at small
        depth (dmin 0.3) makes each sphere's normal force follow its own depth, as an elastic foundation's
        does; with dmin 0.95 MuJoCo's solver moves normal force onto the faster-sliding contacts of a pad
        that slips (its convex relaxation's normal push), and a pad loaded past its torsion limit creeps
        instead of breaking away. dmax 0.99 over width 0.5 mm keeps the pads from sinking into light
        objects at full force.
    """

    timestep: float = 0.002
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    condim: int = 4
    impratio: float = 10.0
    noslip_iterations: int = 0
    solver: Literal["Newton", "CG", "PGS"] = "Newton"
    iterations: int = 100
    ls_iterations: int = 50
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    weld_solref: tuple[float, float] = (0.01, 1.0)
    finger_kp: float = 20000.0
    grid_solimp: tuple[float, float, float] = (0.3, 0.99, 0.0005)

    def __post_init__(self) -> None:
        _positive("mujoco", timestep=self.timestep, impratio=self.impratio, finger_kp=self.finger_kp)
        if self.condim not in (3, 4, 6):
            raise ValueError(f"mujoco.condim must be 3, 4 or 6, got {self.condim}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"mujoco.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if self.solver not in ("Newton", "CG", "PGS"):
            raise ValueError(f"mujoco.solver must be Newton, CG or PGS, got {self.solver!r}")
        if self.iterations < 1 or self.ls_iterations < 1 or self.noslip_iterations < 0:
            raise ValueError("mujoco iterations and ls_iterations must be >= 1, noslip_iterations >= 0")


@dataclass(frozen=True)
class BulletSettings:
    """PyBullet's contact model and solver.

    timestep (s), solver_iterations; spinning friction gives torsional
    resistance (set from the torsion patch, see SimConfig); erp and
    contact_erp: Baumgarte error reduction; contact_stiffness/damping:
    0 keeps Bullet's rigid contacts, > 0 makes them compliant.
    palm_max_force: the most the palm constraint pushes with (N).
    grid_timestep, grid_solver_iterations: the step (s) and solver iterations with grid pads: their many
        coplanar compliant contacts share the load as their depths say only when the solver converges, and a
        light object squeezed at full force between them is pushed through at 1/240 s.
    """

    timestep: float = 1.0 / 240.0
    solver_iterations: int = 50
    erp: float = 0.2
    contact_erp: float = 0.2
    contact_stiffness: float = 0.0
    contact_damping: float = 0.0
    palm_max_force: float = 2000.0
    grid_timestep: float = 1.0 / 480.0
    grid_solver_iterations: int = 150

    def __post_init__(self) -> None:
        _positive("bullet", timestep=self.timestep, palm_max_force=self.palm_max_force,
                  grid_timestep=self.grid_timestep)
        if self.grid_solver_iterations < 1:
            raise ValueError(f"bullet.grid_solver_iterations must be at least 1, got {self.grid_solver_iterations}")
        if self.solver_iterations < 1:
            raise ValueError(f"bullet.solver_iterations must be at least 1, got {self.solver_iterations}")
        if (self.contact_stiffness > 0) != (self.contact_damping > 0):
            raise ValueError("bullet.contact_stiffness and contact_damping are set together (both > 0) or not at all")


@dataclass(frozen=True)
class PadSettings:
    """How a flat pad touches the object (fingertips = "pads", box profiles). planning.limit_surface states the
    pressure model the pads are calibrated against: uniform pressure over the seated patch.

    model: "box" (default, the model as it always was): the profile's pad box, touched wherever each
        engine's box-face collider puts its points (MuJoCo: the four corners of the overlap, which resist
        about twice the uniform patch's torque; Bullet: one to four points where its manifold collected
        them). "grid": each pad's face is a lattice of small rigid spheres (below), their innermost points
        on the face (the opening is unchanged), so each engine makes one contact per sphere the object
        presses on, at a place the model chooses, every contact as stiff as the next: a discretised
        elastic foundation, uniform pressure on a flat face (`dexsim calibrate --torque`).
    columns: spheres across the pad's width, at the centres of equal strips (odd: one on the jaw line).
    pitch: m, the rows' spacing along the pad's length, anchored on the jaw line (a row at z = 0 of the
        gripper frame, where the planner puts the contact); every row whose spheres lie inside the pad box.
    radius: the spheres' radius (m); None: half the smallest of the strip width, the pitch and the pad's
        thickness.
    torsion: the torsional friction arm of each sphere's contact, per unit mu: "none" (default: the lattice
        resists torsion by its spread, as the uniform patch does) or "cell" (a pitch-sized uniform cell's own
        torsion, mu times its mean distance from its centre, on top).
    stiffness, damping: PyBullet's contact stiffness (N/m) and damping (N s/m) of each sphere's contact, the
        foundation's spring per sphere (1.1e4 N/m: a 50 N squeeze sinks a 9-sphere patch 0.5 mm, the full
        pad's 21 spheres on the torque test's box 0.2 mm). 0, 0: rigid contacts, whose force split over
        coplanar points Bullet's solver leaves undetermined (one point ends up carrying the pad). MuJoCo uses
        mujoco.grid_solimp.
    """

    model: PadModel = "box"
    columns: int = 3
    pitch: float = 0.0055
    radius: float | None = None
    torsion: Literal["none", "cell"] = "none"
    stiffness: float = 1.1e4
    damping: float = 5.0

    def __post_init__(self) -> None:
        if self.model not in ("box", "grid"):
            raise ValueError(f"pads.model must be 'box' or 'grid', got {self.model!r}")
        if int(self.columns) != self.columns or self.columns < 1:
            raise ValueError(f"pads.columns must be a positive integer, got {self.columns}")
        if not self.pitch > 0:
            raise ValueError(f"pads.pitch must be positive (m), got {self.pitch}")
        if self.radius is not None and not self.radius > 0:
            raise ValueError(f"pads.radius must be positive (m) or None, got {self.radius}")

        if self.torsion not in ("none", "cell"):
            raise ValueError(f"pads.torsion must be 'none' or 'cell', got {self.torsion!r}")
        if self.stiffness < 0 or self.damping < 0 or (self.stiffness > 0) != (self.damping > 0):
            raise ValueError("pads.stiffness and pads.damping are set together (both > 0) or not at all")


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD settings and the caps applied to its output.

    threshold: CoACD's concavity threshold (0.01-1; larger is coarser).
    max_hulls: at most this many pieces; max_hull_vertices: at most this many
    vertices per piece (enforced after CoACD too). preprocess_resolution: the
    manifold pre-pass grid, used only for meshes that are not watertight
    (watertight meshes skip it: 10-15x faster, details kept).
    mcts_iterations, mcts_depth, mcts_nodes, resolution: CoACD's search budget.
    time_limit: seconds before giving up on CoACD and using the convex hull.
    seed: CoACD's random seed (fixed: the same mesh gives the same pieces).
    max_outside_fraction, max_outside_distance (m): the bounds on how far the pieces
        may stray outside the true object (their volume outside its surface as a
        fraction of its volume; their vertices' largest distance outside it). The
        distance bound is twice the trial's start_penetration: an added layer thinner
        than that cannot turn a clear start into a collision by itself; 5 % of the
        volume is an added layer of under 1 mm on a household object.
    refinements: while the fit exceeds a bound, CoACD runs again at half the
        threshold and twice the pieces, this many times at most (the best fit is
        kept; one still outside the bounds is flagged in assets.json).
    """

    threshold: float = 0.08
    max_hulls: int = 16
    max_hull_vertices: int = 48
    preprocess_resolution: int = 30
    mcts_iterations: int = 60
    mcts_depth: int = 2
    mcts_nodes: int = 15
    resolution: int = 1000
    time_limit: float = 120.0
    seed: int = 0
    max_outside_fraction: float = 0.05
    max_outside_distance: float = 0.002
    refinements: int = 2

    def __post_init__(self) -> None:
        if not 0.01 <= self.threshold <= 1.0:
            raise ValueError(f"decomposition.threshold must be in [0.01, 1], got {self.threshold}")
        if not 5 <= self.preprocess_resolution <= 1000:
            raise ValueError(f"decomposition.preprocess_resolution must be in [5, 1000], got {self.preprocess_resolution}")
        if self.max_hulls < 1 or self.max_hull_vertices < 4:
            raise ValueError("decomposition.max_hulls must be >= 1 and max_hull_vertices >= 4")
        if min(self.mcts_iterations, self.mcts_depth, self.mcts_nodes, self.resolution) < 1:
            raise ValueError("decomposition MCTS settings and resolution must be >= 1")
        _positive("decomposition", time_limit=self.time_limit, max_outside_fraction=self.max_outside_fraction,
                  max_outside_distance=self.max_outside_distance)
        if self.refinements < 0:
            raise ValueError(f"decomposition.refinements must be non-negative, got {self.refinements}")


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a simulated label.

    protocol: "lift" (close with gravity off, then lift and hold), "shake"
    (lift, then shake) or "pull" (close, then six pulls with gravity off).
    gripper: a profile name in assets/grippers or a path to a TOML profile.
    torsion_patch_radius: radius a (m) of the pressed disc behind torsional
    friction; each engine's torsional coefficient is (2/3) mu a, the
    "coupled" soft-finger model of planning.quality at the same radius;
    with MuJoCo's condim 6, rolling friction is a / 4 (m, see rolling_coefficient).
    grip_force_mode: "relative" (default): each finger squeezes with
    grip_force_multiple times m g / (2 mu_mean), the force at which two pads
    through the centre of mass just carry the weight at the noise model's mean
    friction (planning.quality.grip_force_for), capped at the gripper's
    grip_force; "absolute": grip_force N per finger (None: the gripper's maximum).
    fingertips: "pads" (the profile's flat pads) or "spheres": each finger touches
    the object only with a rigid sphere of fingertip_radius (m) on the jaw line,
    its innermost point at the pad's face (the opening is the same), so each
    finger makes one point contact, as the analytic jaw-line model assumes
    (with the same torsional friction); the pads are drawn, never touched.
    pads: how flat pads touch (PadSettings: a grid of contacts by default, or the pad box).
    """

    protocol: Protocol = "lift"
    gripper: str = "pr2"
    torsion_patch_radius: float = 0.005
    grip_force_mode: GripForceMode = "relative"
    grip_force_multiple: float = 1.5
    grip_force: float | None = None
    fingertips: Fingertips = "pads"
    fingertip_radius: float = 0.004
    pads: PadSettings = field(default_factory=PadSettings)
    timing: ProtocolConfig = field(default_factory=ProtocolConfig)
    mujoco: MujocoSettings = field(default_factory=MujocoSettings)
    bullet: BulletSettings = field(default_factory=BulletSettings)
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)

    def __post_init__(self) -> None:
        if self.protocol not in ("lift", "shake", "pull"):
            raise ValueError(f"protocol must be 'lift', 'shake' or 'pull', got {self.protocol!r}")
        if self.torsion_patch_radius < 0:
            raise ValueError(f"torsion_patch_radius must be non-negative, got {self.torsion_patch_radius}")
        if self.grip_force_mode not in ("relative", "absolute"):
            raise ValueError(f"grip_force_mode must be 'relative' or 'absolute', got {self.grip_force_mode!r}")
        if not self.grip_force_multiple > 0:
            raise ValueError(f"grip_force_multiple must be positive, got {self.grip_force_multiple}")
        if self.grip_force is not None and not self.grip_force > 0:
            raise ValueError(f"grip_force must be positive (N per finger), got {self.grip_force}")
        if self.fingertips not in ("pads", "spheres"):
            raise ValueError(f"fingertips must be 'pads' or 'spheres', got {self.fingertips!r}")
        if not self.fingertip_radius > 0:
            raise ValueError(f"fingertip_radius must be positive (m), got {self.fingertip_radius}")

    def torsional_coefficient(self, friction: float) -> float:
        """Torsional friction (m): torque limit per newton of normal force at sliding friction ``friction``."""
        return 2.0 / 3.0 * friction * self.torsion_patch_radius

    def rolling_coefficient(self) -> float:
        """Rolling friction (m) for MuJoCo's condim 6: the largest tilting moment per newton a pressed disc of
        radius a carries before its (linear) pressure falls to zero at one edge, a / 4."""
        return 0.25 * self.torsion_patch_radius

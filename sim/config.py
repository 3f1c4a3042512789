"""Simulation settings: the trial protocol, the gripper profile, each engine's contact model, decomposition.

Every dataclass here is frozen, picklable and buildable from a TOML table
with ``experiments.run.config.build(SimConfig, table)``; the simulated label
moves with these numbers, so they are all recorded in a run's manifest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from planning.approach import DEFAULT_APPROACH_STANDOFF
from planning.choices import check_choices

Protocol = Literal["lift", "shake", "pull"]
Fingertips = Literal["pads", "spheres"]
PadModel = Literal["box", "grid"]


def _positive(owner: str, **values: float) -> None:
    for key, value in values.items():
        if not value > 0:
            raise ValueError(f"{owner}.{key} must be positive, got {value}")


@dataclass(frozen=True)
class ProtocolConfig:
    """Timing and thresholds of a trial (s, m, rad, m/s)."""

    control_period: float = 0.02
    """The engine-neutral loop's period: targets are updated and outcomes checked once per period (20 ms:
    the same outcomes as 10 ms on the bundled bunny, a quarter less wall time; time_of_loss resolves to it)."""
    approach: bool = True
    """True: the open gripper starts approach_standoff behind the grasp pose along its approach axis and
    moves in at approach_speed, object free and gravity off, so contacts push the object; False: the old
    protocol, the gripper is placed at the grasp pose (teleported)."""
    approach_standoff: float = DEFAULT_APPROACH_STANDOFF
    """m behind the grasp pose the approach starts."""
    approach_speed: float = 0.10
    """m/s."""
    table_settle_time: float = 0.2
    """On a table, the object settles this long (gravity on, the gripper still) before the approach, so
    that what the approach moves it by is the gripper's doing."""
    skip_free_travel: bool = True
    """Free travel of the approach and of the closing fingers is not stepped through: once the first
    free_warm_up of it is simulated (the gripper then moves steadily), the travel that stays free_margin clear
    of the object (on the engine's own shapes, the object at rest) is made as a translation of that steady
    motion, so nothing can touch on the way and the gripper arrives as it would have (replays still show
    every period). False: every step simulated."""
    free_margin: float = 0.005
    """m the skipped travel keeps clear of the object."""
    free_warm_up: float = 0.1
    """s of each travel simulated before any of it is skipped (10 of the palm weld's time constants: the
    palm and the finger servos have reached their steady lag)."""
    close_timeout: float = 1.5
    """Closing gives up this long after it starts (fingers still moving)."""
    settle_time: float = 0.05
    """The fingers count as stalled after moving less than stall_speed for this long; in the final hold, an
    object creeping slower than settle_speed for settle_time + loss_time is held."""
    stall_speed: float = 0.005
    """m/s."""
    settle_speed: float = 0.001
    """m/s."""
    lift_height: float = 0.10
    """The palm rises this far (world +z), minimum-jerk ..."""
    lift_speed: float = 0.25
    """... at this peak speed (m/s)."""
    hold_time: float = 0.8
    """Kept still after the lift (and after the shake)."""
    shake_amplitude: float = 0.02
    """The shake protocol's oscillation (m), first along world x, then world y, then a twist ..."""
    shake_rotation: float = 0.2
    """... of this amplitude (rad, about the closing axis) ..."""
    shake_frequency: float = 2.0
    """... at this frequency (Hz) ..."""
    shake_cycles: int = 2
    """... for this many cycles each."""
    pull_multiple: float = 1.0
    """The pull protocol's force as a multiple of the object's weight ..."""
    pull_ramp: float = 0.05
    """... ramped up over this long ..."""
    pull_time: float = 0.2
    """... and held this long, for each of the six pulls ..."""
    pull_frame: Literal["gripper", "world"] = "gripper"
    """... along the gripper's axes (+-x the closing axis, +-y, +-z the approach) or the world's."""
    loss_time: float = 0.05
    """The object counts as lost after touching no part of the gripper this long."""
    max_slip: float = 0.02
    """The success bound on slip (m): held requires that, for the whole load phase, the object point that
    was at the grasp centre when closing ended stays within max_slip of it in the palm frame ..."""
    max_rotation: float = math.radians(15.0)
    """... and the object's rotation in the palm frame within this (rad)."""
    loose_rotation: float = math.radians(45.0)
    """The loose criterion's rotation bound (rad), with the same slip bound: an object that swings in the
    pads but stays put (trials record it beside the strict one, and whether the object stayed in the
    gripper at all)."""
    start_penetration: float = 0.001
    """A gripper part deeper than this (m) in the object at the start (the pregrasp pose) is start_in_collision."""
    min_gap: float = 0.001
    """A pad gap narrower than this (m) after closing means the jaws closed on nothing."""
    max_speed: float = 10.0
    """Past this object speed (m/s) the simulation is unstable; likewise ..."""
    max_angular_speed: float = 200.0
    """... the object's spin (rad/s) ..."""
    max_penetration: float = 0.01
    """... a gripper-object overlap (m) ..."""
    max_palm_error: float = 0.05
    """... and the palm off its target (m)."""

    def __post_init__(self) -> None:
        _positive("protocol", control_period=self.control_period, close_timeout=self.close_timeout,
                  settle_time=self.settle_time, stall_speed=self.stall_speed,
                  settle_speed=self.settle_speed, lift_speed=self.lift_speed,
                  loss_time=self.loss_time, max_slip=self.max_slip, max_rotation=self.max_rotation,
                  loose_rotation=self.loose_rotation,
                  approach_speed=self.approach_speed, max_speed=self.max_speed, free_warm_up=self.free_warm_up,
                  max_angular_speed=self.max_angular_speed, max_penetration=self.max_penetration,
                  max_palm_error=self.max_palm_error,
                  shake_frequency=self.shake_frequency, pull_time=self.pull_time)
        if self.lift_height < 0 or self.hold_time < 0 or self.pull_ramp < 0 or self.shake_cycles < 0:
            raise ValueError("protocol lift_height, hold_time, pull_ramp and shake_cycles must be non-negative")
        if self.free_margin < 0:
            raise ValueError(f"protocol.free_margin must be non-negative, got {self.free_margin}")
        if self.approach_standoff < 0:
            raise ValueError(f"protocol.approach_standoff must be non-negative, got {self.approach_standoff}")
        if not self.pull_multiple > 0:
            raise ValueError(f"protocol.pull_multiple must be positive, got {self.pull_multiple}")
        if self.loose_rotation < self.max_rotation:
            raise ValueError(f"protocol.loose_rotation ({self.loose_rotation}) must not be tighter than "
                             f"max_rotation ({self.max_rotation}): the criteria are nested")
        check_choices(self, "protocol")


@dataclass(frozen=True)
class MujocoSettings:
    """MuJoCo's contact model and solver."""

    timestep: float = 0.002
    """s."""
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    """"elliptic" (the exact friction cone) or "pyramidal"."""
    condim: int = 4
    """3 (sliding), 4 (+ torsional) or 6 (+ rolling); grid pads take theirs from pads.torsion and pads.rolling."""
    impratio: float = 10.0
    """> 1 makes friction stiffer than the normal direction (less creep)."""
    noslip_iterations: int = 0
    """> 0 adds the no-slip post-solver."""
    solver: Literal["Newton", "CG", "PGS"] = "Newton"
    iterations: int = 100
    """Newton stops early when converged; capping iterations and ls_iterations lower (30/10) left the
    solver unconverged on flat pad-face contacts, and the object jumped out of a secure grasp."""
    ls_iterations: int = 50
    solref: tuple[float, float] = (0.004, 1.0)
    """MuJoCo's contact softness for the object's contacts: time constant (s), damping ratio."""
    solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    """MuJoCo's contact impedance (dmin, dmax, width) for the object's contacts."""
    weld_solref: tuple[float, float] = (0.01, 1.0)
    """The palm's weld to its mocap target."""
    finger_kp: float = 20000.0
    """Stiffness (N/m) of the finger servo that follows the closing setpoint; the force saturates at the
    grip force within grip_force / finger_kp of travel."""
    grid_solimp: tuple[float, float, float] = (0.3, 0.99, 0.0005)
    """The solimp of the contacts between the object and grid pads (PadSettings): a low impedance at small depth
    (dmin 0.3) makes each sphere's normal force follow its own depth, as an elastic foundation's does; with dmin
    0.95 MuJoCo's solver moves normal force onto the faster-sliding contacts of a pad that slips (its convex
    relaxation's normal push), and a pad loaded past its torsion limit creeps instead of breaking away. dmax 0.99
    over width 0.5 mm keeps the pads from sinking into light objects at full force. Their normal direction takes
    solref."""
    grid_solreffriction: tuple[float, float] = (0.008, 1.0)
    """The solref of those contacts' friction directions (time constant s, damping ratio): twice solref's time
    constant halves the damping b = 2 / (dmax timeconst) of the friction's reference acceleration. A sliding
    soft contact's normal force grows with mu b times its slip speed (the elliptic cone's middle zone), so a pad
    turning past its torsion limit moves normal force onto its outer, faster-sliding spheres and creeps at a
    steady rate instead of breaking away; at solref's b it held a box 19 % past its lattice's limit from the
    side at 1.5x the holding force (`dexsim calibrate --torque`), at half of it 11 %. Less damping lets the
    friction itself creep below the limit: a 1 kg box held through its centre from the side at 1.5x creeps
    1.4 mm and 1.5 degrees over the lift and hold (0.4 mm and 0.4 degrees at solref's b), and at b = 100 a
    1.27 kg box at the rated force held 0.72 of the closed form. MuJoCo sets it only on explicit contact
    pairs, so grid pads collide through pairs."""

    def __post_init__(self) -> None:
        _positive("mujoco", timestep=self.timestep, impratio=self.impratio, finger_kp=self.finger_kp)
        if self.condim not in (3, 4, 6):
            raise ValueError(f"mujoco.condim must be 3, 4 or 6, got {self.condim}")
        check_choices(self, "mujoco")
        if self.iterations < 1 or self.ls_iterations < 1 or self.noslip_iterations < 0:
            raise ValueError("mujoco iterations and ls_iterations must be >= 1, noslip_iterations >= 0")


@dataclass(frozen=True)
class BulletSettings:
    """PyBullet's contact model and solver; spinning friction gives torsional resistance (set from the
    torsion patch, see SimConfig)."""

    timestep: float = 1.0 / 240.0
    """s."""
    solver_iterations: int = 50
    erp: float = 0.2
    """Baumgarte error reduction of the joints ..."""
    contact_erp: float = 0.2
    """... and of the contacts."""
    contact_stiffness: float = 0.0
    """0 keeps Bullet's rigid contacts; > 0 (with contact_damping) makes them compliant."""
    contact_damping: float = 0.0
    palm_max_force: float = 2000.0
    """The most the palm constraint pushes with (N)."""
    grid_timestep: float = 1.0 / 480.0
    """The step (s) with grid pads: a light object squeezed at full force between their many coplanar
    compliant contacts is pushed through at 1/240 s ..."""
    grid_solver_iterations: int = 150
    """... and their contacts share the load as their depths say only when the solver converges."""
    grid_light_mass: float = 0.010
    """kg: with grid pads, an object lighter than this is stepped ceil(sqrt(grid_light_mass / mass)) times per
    grid_timestep. The implicit contact springs resolve a squeeze only while the step is short against the
    object's natural period on them, which scales as sqrt(mass / stiffness): a 10 g cube squeezed at 50 N sinks
    0.68 mm at 1/480 s, a 3 g one 1.0 mm at 1/480 s (or turns 15 degrees, depending on the springs' damping),
    0.63-0.75 mm at 1/960 s over pads.stiffness 1.0-1.2e4 N/m and pads.damping 3-8 N s/m."""

    def __post_init__(self) -> None:
        _positive("bullet", timestep=self.timestep, palm_max_force=self.palm_max_force,
                  grid_timestep=self.grid_timestep, grid_light_mass=self.grid_light_mass)
        if self.grid_solver_iterations < 1:
            raise ValueError(f"bullet.grid_solver_iterations must be at least 1, got {self.grid_solver_iterations}")
        if self.solver_iterations < 1:
            raise ValueError(f"bullet.solver_iterations must be at least 1, got {self.solver_iterations}")
        if (self.contact_stiffness > 0) != (self.contact_damping > 0):
            raise ValueError("bullet.contact_stiffness and contact_damping are set together (both > 0) or not at all")


@dataclass(frozen=True)
class PadSettings:
    """How a flat pad touches the object (fingertips = "pads", box profiles). planning.limit_surface states the
    pressure model the pads are calibrated against: uniform pressure over the seated patch."""

    model: PadModel = "box"
    """"box" (the model before issue 16): the profile's pad box, touched wherever each engine's box-face
    collider puts its points (MuJoCo: the four corners of the overlap, which resist about twice the uniform
    patch's torque; Bullet: one to four points where its manifold collected them). "grid": each pad's face
    is a lattice of small rigid spheres, their innermost points on the face (the opening is unchanged), so
    each engine makes one contact per sphere the object presses on, at a place the model chooses, every
    contact as stiff as the next: a discretised elastic foundation, uniform pressure on a flat face
    (`dexsim calibrate --torque`)."""
    columns: int = 3
    """Spheres across the pad's width, at the centres of equal strips (odd: one on the jaw line)."""
    pitch: float = 0.0055
    """m, the rows' spacing along the pad's length, anchored on the jaw line (a row at z = 0 of the gripper
    frame, where the planner puts the contact); every row whose spheres lie inside the pad box."""
    radius: float | None = None
    """The spheres' radius (m); None: half the smallest of the strip width, the pitch and the pad's thickness."""
    torsion: Literal["none", "cell"] = "none"
    """The torsional friction arm of each sphere's contact, per unit mu: "none" (the lattice resists torsion
    by its spread, as the uniform patch does) or "cell" (a pitch-sized uniform cell's own torsion, mu times
    its mean distance from its centre, on top)."""
    rolling: Literal["none", "cell"] = "none"
    """The rolling friction arm of each sphere's contact: "none" (the lattice resists tilting by its spread of
    normal forces) or "cell" (on top, a uniformly pressed cell's own tilting moment per newton before its
    pressure falls to zero at one edge, its shorter side / 6; MuJoCo's contacts then have condim 6)."""
    stiffness: float = 1.1e4
    """PyBullet's contact stiffness (N/m) of each sphere's contact, the foundation's spring per sphere (a
    50 N squeeze sinks a 9-sphere patch 0.5 mm, the full pad's 21 spheres on the torque test's box 0.2 mm) ..."""
    damping: float = 5.0
    """... and its damping (N s/m). 0, 0: rigid contacts, whose force split over coplanar points Bullet's
    solver leaves undetermined (one point ends up carrying the pad). MuJoCo uses mujoco.grid_solimp."""

    def __post_init__(self) -> None:
        check_choices(self, "pads")
        if int(self.columns) != self.columns or self.columns < 1:
            raise ValueError(f"pads.columns must be a positive integer, got {self.columns}")
        if not self.pitch > 0:
            raise ValueError(f"pads.pitch must be positive (m), got {self.pitch}")
        if self.radius is not None and not self.radius > 0:
            raise ValueError(f"pads.radius must be positive (m) or None, got {self.radius}")
        if self.stiffness < 0 or self.damping < 0 or (self.stiffness > 0) != (self.damping > 0):
            raise ValueError("pads.stiffness and pads.damping are set together (both > 0) or not at all")


@dataclass(frozen=True)
class DecompositionConfig:
    """CoACD settings and the caps applied to its output."""

    threshold: float = 0.08
    """CoACD's concavity threshold (0.01-1; larger is coarser)."""
    max_hulls: int = 16
    """At most this many pieces."""
    max_hull_vertices: int = 48
    """At most this many vertices per piece (enforced after CoACD too)."""
    preprocess_resolution: int = 30
    """The manifold pre-pass grid, used only for meshes that are not watertight (watertight meshes skip
    it: 10-15x faster, details kept)."""
    mcts_iterations: int = 60
    """CoACD's search budget: MCTS iterations, depth and nodes, and its sampling resolution."""
    mcts_depth: int = 2
    mcts_nodes: int = 15
    resolution: int = 1000
    time_limit: float = 120.0
    """Seconds before giving up on CoACD and using the convex hull."""
    convex_tolerance: float = 0.02
    """A closed component of the mesh whose volume is within this fraction of its convex hull's, with at
    most max_hull_vertices vertices, is one piece as it is, without CoACD (meshes that are unions of
    hulls, such as pybullet's random objects, are exactly convex parts)."""
    level_set_tolerance: float = 0.5
    """A mesh that is not watertight is decomposed as the zero level set of its SDF, simplified to within
    this many grid cells (the planner's SDF is already that coarse; CoACD's time grows with triangles)."""
    seed: int = 0
    """CoACD's random seed (fixed: the same mesh gives the same pieces)."""
    max_outside_fraction: float = 0.05
    """The bound on the pieces' volume outside the true surface, as a fraction of the object's volume
    (5 % is an added layer of under 1 mm on a household object) ..."""
    max_outside_distance: float = 0.002
    """... and on their vertices' largest distance outside it (m): twice the trial's start_penetration,
    so an added layer thinner than that cannot turn a clear start into a collision by itself."""
    refinements: int = 1
    """While the fit exceeds a bound, CoACD runs again at a quarter of the threshold and four times the
    pieces (sim.decompose.refined), this many times at most (the best fit is kept; one still outside the
    bounds is flagged in assets.json)."""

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
        if not 0.0 <= self.convex_tolerance < 1.0:
            raise ValueError(f"decomposition.convex_tolerance must be in [0, 1), got {self.convex_tolerance}")
        if not 0.0 <= self.level_set_tolerance <= 2.0:
            raise ValueError(f"decomposition.level_set_tolerance must be in [0, 2] grid cells, got "
                             f"{self.level_set_tolerance}")


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a simulated label."""

    protocol: Protocol = "lift"
    """"lift" (close with gravity off, then lift and hold), "shake" (lift, then shake) or "pull" (close,
    then six pulls with gravity off)."""
    gripper: str = "pr2"
    """A profile name in assets/grippers, or a path to a TOML profile or a URDF (sim.gripper_profiles)."""
    torsion_patch_radius: float = 0.005
    """Radius a (m) of the pressed disc behind torsional friction: each engine's torsional coefficient
    is (2/3) mu a, the "coupled" soft-finger model of planning.quality at the same radius; with MuJoCo's
    condim 6, rolling friction is a / 4 (m, see rolling_coefficient)."""
    fingertips: Fingertips = "pads"
    """"pads" (the profile's flat pads) or "spheres": each finger touches the object only with a rigid
    sphere of fingertip_radius on the jaw line, its innermost point at the pad's face (the opening is the
    same), so each finger makes one point contact, as the analytic jaw-line model assumes (with the same
    torsional friction); the pads are drawn, never touched."""
    fingertip_radius: float = 0.004
    """m."""
    pads: PadSettings = field(default_factory=PadSettings)
    """How flat pads touch the object (PadSettings: the pad box, or a grid of contacts)."""
    table_friction: float = 0.5
    """The object-table friction coefficient when the object rests on a table (label.supports "table")."""
    timing: ProtocolConfig = field(default_factory=ProtocolConfig)
    mujoco: MujocoSettings = field(default_factory=MujocoSettings)
    bullet: BulletSettings = field(default_factory=BulletSettings)
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)

    def __post_init__(self) -> None:
        check_choices(self)
        if self.torsion_patch_radius < 0:
            raise ValueError(f"torsion_patch_radius must be non-negative, got {self.torsion_patch_radius}")
        if not self.fingertip_radius > 0:
            raise ValueError(f"fingertip_radius must be positive (m), got {self.fingertip_radius}")
        if not self.table_friction >= 0:
            raise ValueError(f"table_friction must be non-negative, got {self.table_friction}")

    def torsional_coefficient(self, friction: float) -> float:
        """Torsional friction (m): torque limit per newton of normal force at sliding friction ``friction``."""
        return 2.0 / 3.0 * friction * self.torsion_patch_radius

    def rolling_coefficient(self) -> float:
        """Rolling friction (m) for MuJoCo's condim 6: the largest tilting moment per newton a pressed disc of
        radius a carries before its (linear) pressure falls to zero at one edge, a / 4."""
        return 0.25 * self.torsion_patch_radius

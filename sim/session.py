"""Sessions: one engine's scene of one object, built once, running many trials; and picklable tasks for pools.

    with open_session("mujoco", obj, assets, config) as s:
        outcome = s.run(grasps[k], draws.object_pose[k, i], draws.gripper_offset[k, i], draws.friction[k, i])
        batch = s.run_draws(grasps, draws)          # (K, M) arrays

For a process pool or Ray, send a SimTask (small, picklable) to run_task:
each worker process keeps its prepared objects, collision assets and
sessions in a per-process cache, so a task costs only its trials.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planning.approach import clear_of
from planning.grasp import Grasp, GraspSet
from planning.mesh import PreparedObject, load_prepared
from planning.noise import Draws, NoiseModel, draws_for_grasps
from planning.support import StablePose, hull_vertices, stable_pose, table_clear, table_heights
from planning.grip import GripForce
from sim.assets import CollisionAssets, collision_assets
from sim.config import SimConfig
from sim.engine import Engine
from sim.gripper import GripperSpec, check_width
from sim.gripper_profiles import load_gripper
from sim.trial import FrameHook, Rig, TrialOutcome, run_trial

ENGINES = ("mujoco", "pybullet")


def make_engine(name: str, obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec,
                config: SimConfig, visual: bool = False) -> Engine:
    """Build one engine's scene ("mujoco" or "pybullet")."""
    if name == "mujoco":
        from sim.mujoco_engine import MujocoEngine
        return MujocoEngine(obj, assets, spec, config, visual)
    if name == "pybullet":
        from sim.pybullet_engine import PybulletEngine
        return PybulletEngine(obj, assets, spec, config, visual)
    raise ValueError(f"unknown engine {name!r} (expected one of {', '.join(ENGINES)})")


@dataclass(frozen=True)
class TrialBatch:
    """Outcomes of K grasps x M draws, every field of TrialOutcome as a (K, M) array (SI units, palm frame):

    outcome int8 codes (sim.trial.OUTCOMES[code]); stage int8 codes (sim.trial.STAGES[code]);
    slip, slip_max (m) and slip_angle, rotation_max (rad); time_of_loss (s, NaN unless dropped);
    closed_gap (m); sim_time (s); grip_force (N per finger); approach_contact bool;
    push_distance (m) and push_rotation (rad); start_overlap (m); max_penetration (m); phase str (object
    array); held_loose and held_in_gripper bool (the nested criteria).
    """

    outcome: np.ndarray
    stage: np.ndarray
    slip: np.ndarray
    slip_angle: np.ndarray
    slip_max: np.ndarray
    rotation_max: np.ndarray
    time_of_loss: np.ndarray
    closed_gap: np.ndarray
    sim_time: np.ndarray
    grip_force: np.ndarray
    approach_contact: np.ndarray
    push_distance: np.ndarray
    push_rotation: np.ndarray
    start_overlap: np.ndarray
    max_penetration: np.ndarray
    phase: np.ndarray
    held_loose: np.ndarray
    held_in_gripper: np.ndarray

    @classmethod
    def from_outcomes(cls, outcomes: list[list[TrialOutcome]]) -> "TrialBatch":
        def grid(fn, dtype):
            return np.array([[fn(o) for o in row] for row in outcomes], dtype=dtype).reshape(len(outcomes), -1)
        return cls(outcome=grid(lambda o: o.code, np.int8), stage=grid(lambda o: o.stage_code, np.int8),
                   slip=grid(lambda o: o.slip, float), slip_angle=grid(lambda o: o.slip_angle, float),
                   slip_max=grid(lambda o: o.slip_max, float), rotation_max=grid(lambda o: o.rotation_max, float),
                   time_of_loss=grid(lambda o: o.time_of_loss, float), closed_gap=grid(lambda o: o.closed_gap, float),
                   sim_time=grid(lambda o: o.sim_time, float), grip_force=grid(lambda o: o.grip_force, float),
                   approach_contact=grid(lambda o: o.approach_contact, bool),
                   push_distance=grid(lambda o: o.push_distance, float),
                   push_rotation=grid(lambda o: o.push_rotation, float),
                   start_overlap=grid(lambda o: o.start_overlap, float),
                   max_penetration=grid(lambda o: o.max_penetration, float), phase=grid(lambda o: o.phase, object),
                   held_loose=grid(lambda o: o.held_loose, bool),
                   held_in_gripper=grid(lambda o: o.held_in_gripper, bool))


def session_grip_force(grip: GripForce, spec: GripperSpec, mass: float, friction_mean: float | None) -> float:
    """The grip force (N per finger) trials of an object of ``mass`` (kg) squeeze with under ``grip``
    with this gripper; the relative rule needs the noise model's mean friction."""
    if grip.mode == "relative" and friction_mean is None:
        raise ValueError("a relative grip force is set from the noise model's mean friction: pass friction_mean "
                         "(or use an absolute grip force)")
    return grip.newtons(mass, friction_mean or 0.0, spec.grip_force)


def in_world(grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray,
             world: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """A trial's object pose and gripper offset (4, 4) with the whole scene turned by ``world`` (3, 3, the
    object's nominal orientation in the world; None: unchanged): the object at W object_pose and the gripper
    at W G offset, written as G offset' so that Session.run and the camera take them as they are."""
    object_pose, gripper_offset = np.asarray(object_pose, dtype=float), np.asarray(gripper_offset, dtype=float)
    if world is None:
        return object_pose, gripper_offset
    turn = np.eye(4)
    turn[:3, :3] = world
    pose = grasp.pose()
    return turn @ object_pose, np.linalg.inv(pose) @ turn @ pose @ gripper_offset


class Session:
    """One engine, one object, many trials. The gripper comes from config.gripper and must open to the
    width the grasps were planned for (GripperError otherwise). grip: the grip-force rule (the label's);
    friction_mean: the noise model's mean friction, which a relative grip force (the default) is set
    from; ``grip_force`` is then the force
    every trial of this session squeezes with (N per finger)."""

    def __init__(self, engine: str, obj: PreparedObject, assets: CollisionAssets, config: SimConfig,
                 visual: bool = False, grip: GripForce = GripForce(), friction_mean: float | None = None):
        self.spec = load_gripper(config.gripper)
        check_width(self.spec, obj.gripper_width, f"object {obj.name!r}")
        self.obj = obj
        self.config = config
        self.grip_force = session_grip_force(grip, self.spec, obj.mass.mass, friction_mean)
        # The start check uses the planner's geometry and function (planning.approach), on the boxes at
        # one pose: the label's per-draw clearance sweeps the same boxes over the whole approach.
        self._jaws = self.spec.jaw_geometry().at_pose()
        self.engine = make_engine(engine, obj, assets, self.spec, config, visual)
        timing = config.timing
        self._swept = self.spec.jaw_geometry(timing.approach_standoff if timing.approach else 0.0)
        self.rig = Rig(self.engine, self.spec, config, obj.mass.mass, obj.mass.com, self.start_clear, self.table_clear)

    @functools.cached_property
    def stable(self) -> StablePose:
        """The object's stable pose on a table (planning.support; worked out on a session's first table trial)."""
        return stable_pose(self.obj)

    @functools.cached_property
    def _hull(self) -> np.ndarray:
        return hull_vertices(self.obj)

    def start_clear(self, pose_in_object: np.ndarray) -> bool:
        """Whether the open gripper at a pose (4, 4) in the object's frame is no deeper than
        timing.start_penetration in the object's true geometry (its SDF)."""
        return bool(clear_of(self.obj, pose_in_object[:3, 3], pose_in_object[:3, 0], pose_in_object[:3, 2],
                             self.spec.max_opening, self._jaws, -self.config.timing.start_penetration))

    def table_clear(self, gripper_pose: np.ndarray, height: float) -> bool:
        """Whether the open gripper at a world pose (4, 4), its approach swept behind it, stays above a table
        whose top is at ``height`` (world z, m): planning.support's check, the label's too."""
        return bool(table_clear(self.spec.max_opening, self._swept, gripper_pose[None], np.array([height]))[0])

    def placed(self, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray, world: np.ndarray | None,
               support: str) -> tuple[np.ndarray, np.ndarray, float | None]:
        """A trial's object pose and gripper offset with the scene turned into the world (see in_world; on a
        table, by the stable pose unless ``world`` is given), and the table's top under the object (None
        without a table)."""
        if support == "table" and world is None:
            world = self.stable.rotation
        object_pose, gripper_offset = in_world(grasp, object_pose, gripper_offset, world)
        table = float(table_heights(self._hull, object_pose[None])[0]) if support == "table" else None
        return object_pose, gripper_offset, table

    def run(self, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray, friction: float,
            on_tick: FrameHook | None = None, stop_early: bool = True,
            grip_force: float | None = None, world: np.ndarray | None = None, support: str = "none") -> TrialOutcome:
        """One trial: object at object_pose (4, 4), gripper at grasp.pose() @ gripper_offset (4, 4) (it starts
        at the pregrasp pose behind it), object-finger friction ``friction``; grip_force (N) overrides the
        session's (the holding-threshold search sweeps it); world (3, 3): the object's nominal orientation in
        the world, which turns the whole scene (object and gripper alike) against gravity (None: z up);
        support: "none" (floating) or "table" (planning.support: the object rests on a table, in its stable
        pose unless ``world`` says otherwise)."""
        check_width(self.spec, grasp.width, f"a grasp on {self.obj.name!r}")
        object_pose, gripper_offset, table = self.placed(grasp, object_pose, gripper_offset, world, support)
        gripper_pose = grasp.pose() @ gripper_offset
        force = self.grip_force if grip_force is None else float(grip_force)
        return run_trial(self.rig, object_pose, gripper_pose, float(friction), force, on_tick=on_tick,
                         stop_early=stop_early, table=table)

    def run_draws(self, grasps: GraspSet, draws: Draws, progress: Callable[[int], None] | None = None,
                  grip_force: float | None = None, object_world: np.ndarray | None = None,
                  support: str = "none") -> TrialBatch:
        """Every grasp k (K) under each of its draws i (draws shape (K, M)); progress(1) after each trial;
        grip_force (N) overrides the session's; object_world (K, 3, 3): each grasp's nominal object
        orientation in the world, and support what holds the object (see run)."""
        k, m = draws.shape
        if k != len(grasps):
            raise ValueError(f"{len(grasps)} grasps but draws for {k}")
        rows = []
        for a in range(k):
            row = []
            for b in range(m):
                row.append(self.run(grasps[a], draws.object_pose[a, b], draws.gripper_offset[a, b],
                                    draws.friction[a, b], grip_force=grip_force,
                                    world=None if object_world is None else object_world[a], support=support))
                if progress:
                    progress(1)
            rows.append(row)
        return TrialBatch.from_outcomes(rows)

    def close(self) -> None:
        self.engine.close()


@contextmanager
def open_session(engine: str, obj: PreparedObject, assets: CollisionAssets, config: SimConfig,
                 visual: bool = False, grip: GripForce = GripForce(),
                 friction_mean: float | None = None) -> Iterator[Session]:
    """A Session (see Session) that is closed on exit."""
    session = Session(engine, obj, assets, config, visual, grip, friction_mean)
    try:
        yield session
    finally:
        session.close()


@dataclass(frozen=True)
class SimTask:
    """A picklable unit of work: some grasps of one prepared object, some draws each, one engine.

    prepared: the folder written by planning.mesh.save_prepared; centers, axes,
    approaches (K, 3) and width (m): the grasps; grasp_ids (K,) and draw_ids
    (M,): which draws (with noise and seed, and object_id the name the label
    run keyed the draws by); grip: the grip-force rule the trials squeeze by; object_world (K, 3, 3):
    each grasp's nominal object orientation in the world (None: z up); support: what holds the object
    before the grasp (planning.support.SUPPORTS).
    """

    engine: str
    prepared: Path
    cache_dir: Path
    config: SimConfig
    object_id: str
    centers: np.ndarray
    axes: np.ndarray
    approaches: np.ndarray
    width: float
    grasp_ids: np.ndarray
    draw_ids: np.ndarray
    noise: NoiseModel
    seed: int
    grip: GripForce = GripForce()
    object_world: np.ndarray | None = None
    support: str = "none"

    def grasps(self) -> GraspSet:
        return GraspSet(np.asarray(self.centers), np.asarray(self.axes), np.asarray(self.approaches), self.width)

    def draws(self) -> Draws:
        """The task's draws (K, M): the same as the label run's, by index."""
        return draws_for_grasps(self.noise, self.seed, self.object_id, self.grasp_ids, self.draw_ids)


_SESSIONS: "OrderedDict[tuple, Session]" = OrderedDict()
# Sessions a worker keeps (each holds one compiled scene; a few MB to tens of MB).
_MAX_SESSIONS = 4


def cached_session(engine: str, prepared: Path, cache_dir: Path, config: SimConfig) -> Session:
    """This process's session for (engine, prepared folder, config), built on first use (LRU of a few);
    its trials squeeze with the force run_task gives them."""
    key = (engine, str(Path(prepared).resolve()), str(Path(cache_dir).resolve()), config)
    if key in _SESSIONS:
        _SESSIONS.move_to_end(key)
        return _SESSIONS[key]
    obj = load_prepared(prepared)
    assets = collision_assets(obj, cache_dir, config.decomposition)
    session = Session(engine, obj, assets, config, grip=GripForce(mode="absolute"))
    _SESSIONS[key] = session
    while len(_SESSIONS) > _MAX_SESSIONS:
        _SESSIONS.popitem(last=False)[1].close()
    return session


def run_task(task: SimTask) -> TrialBatch:
    """Run a SimTask in this process (reusing its cached session): a TrialBatch (K, M)."""
    session = cached_session(task.engine, task.prepared, task.cache_dir, task.config)
    force = session_grip_force(task.grip, session.spec, session.obj.mass.mass, task.noise.friction_mean)
    return session.run_draws(task.grasps(), task.draws(), grip_force=force, object_world=task.object_world,
                             support=task.support)

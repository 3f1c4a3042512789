"""Sessions: one engine's scene of one object, built once, running many trials; and picklable tasks for pools.

    with open_session("mujoco", obj, assets, config) as s:
        outcome = s.run(grasps[k], draws.object_pose[k, i], draws.gripper_offset[k, i], draws.friction[k, i])
        batch = s.run_draws(grasps, draws)          # (K, M) arrays

For a process pool or Ray, send a SimTask (small, picklable) to run_task:
each worker process keeps its prepared objects, collision assets and
sessions in a per-process cache, so a task costs only its trials.
"""

from __future__ import annotations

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
from planning.quality import grip_force_for
from sim.assets import CollisionAssets, collision_assets
from sim.config import SimConfig
from sim.engine import Engine
from sim.gripper import GripperSpec, check_width, load_gripper
from sim.trial import FrameHook, TrialOutcome, run_trial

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
    push_distance (m) and push_rotation (rad); start_overlap (m); max_penetration (m); phase str (object array).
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
                   max_penetration=grid(lambda o: o.max_penetration, float), phase=grid(lambda o: o.phase, object))


def session_grip_force(config: SimConfig, spec: GripperSpec, mass: float, friction_mean: float | None) -> float:
    """The grip force (N per finger) trials of an object of ``mass`` (kg) squeeze with under ``config``:
    relative, grip_force_multiple m g / (2 friction_mean) capped at the gripper's maximum; or absolute."""
    if config.grip_force_mode == "absolute":
        return float(spec.grip_force if config.grip_force is None else config.grip_force)
    if friction_mean is None:
        raise ValueError("grip_force_mode 'relative' sets the grip force from the noise model's mean friction: "
                         "pass friction_mean (or use grip_force_mode = 'absolute')")
    return grip_force_for(mass, friction_mean, config.grip_force_multiple, spec.grip_force)


class Session:
    """One engine, one object, many trials. The gripper comes from config.gripper and must open to the
    width the grasps were planned for (GripperError otherwise). friction_mean: the noise model's mean
    friction, which a relative grip force (the default) is set from; ``grip_force`` is then the force
    every trial of this session squeezes with (N per finger)."""

    def __init__(self, engine: str, obj: PreparedObject, assets: CollisionAssets, config: SimConfig,
                 visual: bool = False, friction_mean: float | None = None):
        self.spec = load_gripper(config.gripper)
        check_width(self.spec, obj.gripper_width, f"object {obj.name!r}")
        self.obj = obj
        self.config = config
        self.grip_force = session_grip_force(config, self.spec, obj.mass.mass, friction_mean)
        # The start check uses the planner's geometry and function (planning.approach), on the boxes at
        # one pose: the label's per-draw clearance sweeps the same boxes over the whole approach.
        self._jaws = self.spec.jaw_geometry().at_pose()
        self.engine = make_engine(engine, obj, assets, self.spec, config, visual)

    def start_clear(self, pose_in_object: np.ndarray) -> bool:
        """Whether the open gripper at a pose (4, 4) in the object's frame is no deeper than
        timing.start_penetration in the object's true geometry (its SDF)."""
        return bool(clear_of(self.obj, pose_in_object[:3, 3], pose_in_object[:3, 0], pose_in_object[:3, 2],
                             self.spec.max_opening, self._jaws, -self.config.timing.start_penetration))

    def run(self, grasp: Grasp, object_pose: np.ndarray, gripper_offset: np.ndarray, friction: float,
            on_tick: FrameHook | None = None, stop_early: bool = True,
            grip_force: float | None = None) -> TrialOutcome:
        """One trial: object at object_pose (4, 4), gripper at grasp.pose() @ gripper_offset (4, 4) (it starts
        at the pregrasp pose behind it), object-finger friction ``friction``; grip_force (N) overrides the
        session's (calibration sweeps it)."""
        check_width(self.spec, grasp.width, f"a grasp on {self.obj.name!r}")
        gripper_pose = grasp.pose() @ np.asarray(gripper_offset)
        force = self.grip_force if grip_force is None else float(grip_force)
        return run_trial(self.engine, np.asarray(object_pose), gripper_pose, float(friction), self.spec,
                         self.config, self.obj.mass.mass, force, self.start_clear, com=self.obj.mass.com,
                         on_tick=on_tick, stop_early=stop_early)

    def run_draws(self, grasps: GraspSet, draws: Draws,
                  progress: Callable[[int], None] | None = None) -> TrialBatch:
        """Every grasp k (K) under each of its draws i (draws shape (K, M)); progress(1) after each trial."""
        k, m = draws.shape
        if k != len(grasps):
            raise ValueError(f"{len(grasps)} grasps but draws for {k}")
        rows = []
        for a in range(k):
            row = []
            for b in range(m):
                row.append(self.run(grasps[a], draws.object_pose[a, b], draws.gripper_offset[a, b],
                                    draws.friction[a, b]))
                if progress:
                    progress(1)
            rows.append(row)
        return TrialBatch.from_outcomes(rows)

    def close(self) -> None:
        self.engine.close()


@contextmanager
def open_session(engine: str, obj: PreparedObject, assets: CollisionAssets, config: SimConfig,
                 visual: bool = False, friction_mean: float | None = None) -> Iterator[Session]:
    """A Session (see Session) that is closed on exit."""
    session = Session(engine, obj, assets, config, visual, friction_mean)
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
    run keyed the draws by).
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

    def grasps(self) -> GraspSet:
        return GraspSet(np.asarray(self.centers), np.asarray(self.axes), np.asarray(self.approaches), self.width)

    def draws(self) -> Draws:
        """The task's draws (K, M): the same as the label run's, by index."""
        return draws_for_grasps(self.noise, self.seed, self.object_id, self.grasp_ids, self.draw_ids)


_SESSIONS: "OrderedDict[tuple, Session]" = OrderedDict()
# Sessions a worker keeps (each holds one compiled scene; a few MB to tens of MB).
_MAX_SESSIONS = 4


def cached_session(engine: str, prepared: Path, cache_dir: Path, config: SimConfig,
                   friction_mean: float | None = None) -> Session:
    """This process's session for (engine, prepared folder, config, friction_mean), built on first use
    (LRU of a few)."""
    key = (engine, str(Path(prepared).resolve()), str(Path(cache_dir).resolve()), config, friction_mean)
    if key in _SESSIONS:
        _SESSIONS.move_to_end(key)
        return _SESSIONS[key]
    obj = load_prepared(prepared)
    assets = collision_assets(obj, cache_dir, config.decomposition)
    session = Session(engine, obj, assets, config, friction_mean=friction_mean)
    _SESSIONS[key] = session
    while len(_SESSIONS) > _MAX_SESSIONS:
        _SESSIONS.popitem(last=False)[1].close()
    return session


def run_task(task: SimTask) -> TrialBatch:
    """Run a SimTask in this process (reusing its cached session): a TrialBatch (K, M)."""
    session = cached_session(task.engine, task.prepared, task.cache_dir, task.config, task.noise.friction_mean)
    return session.run_draws(task.grasps(), task.draws())

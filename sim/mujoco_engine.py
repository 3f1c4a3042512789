"""The MuJoCo engine: the object (convex pieces, planning's inertia) and the gripper in one model, built once.

Scene: the palm is a free body welded to a mocap target (the trial moves
the target; a gripper made of children of a mocap body would drag nothing
along); the two fingers slide along the palm's x axis, coupled by a joint
equality, each driven by a velocity servo whose force saturates at the grip
force. The gripper is gravity-compensated; gravity acts on the object only
when the protocol turns it on.

Contacts: only gripper-object pairs collide. The object's geoms have the
higher priority, so MuJoCo takes their friction for every object contact:
the object-finger coefficient is exactly the draw's (tested on a tilted
pad). Torsional friction is (2/3) mu a (condim 4 or 6), rolling friction
a / 4 with condim 6 (off otherwise). Elliptic cones and impratio > 1 by default.
The palm's target ramps over each control period's steps (sim.engine.TargetRamp).

The model is built through mujoco.MjSpec element handles (scene_spec), and
compiled once per engine. MUJOCO_GL is chosen by the sim package (sim/__init__.py),
which Python imports before this module.
"""

from __future__ import annotations

import hashlib
import os

import mujoco
import numpy as np

from planning.mesh import PreparedObject
from planning.quality import GRAVITY
from sim.assets import OBJECT_RGBA, CollisionAssets, add_object_body
from sim.config import MujocoSettings, SimConfig
from sim.engine import Engine, EngineState, TargetRamp, quat_xyzw
from sim.gripper import GripperSpec

# Shadow maps larger than this fail in software EGL.
_SHADOW_SIZE = 1024
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
_SOLVERS = {"Newton": mujoco.mjtSolver.mjSOL_NEWTON, "CG": mujoco.mjtSolver.mjSOL_CG, "PGS": mujoco.mjtSolver.mjSOL_PGS}


def _quat_wxyz(rot: np.ndarray) -> np.ndarray:
    x, y, z, w = quat_xyzw(rot)
    return np.array([w, x, y, z])


def _pose(pos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = xmat.reshape(3, 3)
    out[:3, 3] = pos
    return out


def scene_spec(obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec, settings: MujocoSettings,
               visual: bool) -> mujoco.MjSpec:
    """The MjSpec of one object and the gripper (mesh paths absolute), built from element handles."""
    s = mujoco.MjSpec()
    s.modelname = f"dexsim-{obj.name}"
    s.compiler.degree = False
    s.compiler.autolimits = True
    opt = s.option
    opt.timestep = settings.timestep
    opt.gravity = [0.0, 0.0, 0.0]
    opt.cone = _CONES[settings.cone]
    opt.impratio = settings.impratio
    opt.solver = _SOLVERS[settings.solver]
    opt.iterations = settings.iterations
    opt.ls_iterations = settings.ls_iterations
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.noslip_iterations = settings.noslip_iterations
    s.visual.quality.shadowsize = _SHADOW_SIZE
    s.visual.global_.offwidth, s.visual.global_.offheight = 1280, 960

    object_class = s.add_default("object", s.default)
    g = object_class.geom
    g.contype, g.conaffinity, g.condim, g.priority = 0, 1, settings.condim, 1
    g.friction = [0.5, 0.0, 0.0]
    g.solref, g.rgba = list(settings.solref), list(OBJECT_RGBA)
    g.solimp[:3] = settings.solimp            # dmin, dmax, width; midpoint and power keep MuJoCo's defaults
    gripper_class = s.add_default("gripper", s.default)
    g = gripper_class.geom
    g.contype, g.conaffinity, g.condim = 1, 0, settings.condim
    g.friction = [0.0, 0.0, 0.0]

    s.worldbody.add_light(pos=[0.0, 0.0, 1.5], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    s.worldbody.add_body(name="target", mocap=True)
    palm = s.worldbody.add_body(name="palm", gravcomp=1.0)
    palm.add_freejoint(name="palm_free")
    box = mujoco.mjtGeom.mjGEOM_BOX
    palm.add_geom(gripper_class, name="palm", type=box, pos=spec.palm_center, size=np.asarray(spec.palm_size) / 2.0,
                  mass=spec.palm_mass, rgba=[0.2, 0.2, 0.25, 1.0])
    travel = spec.half_travel
    # The servo's critical damping sits inside the actuator, so that it is clipped with the force: a
    # finger pressing on the object squeezes with exactly the grip force, and a weak servo still closes
    # at the set speed. (As passive joint damping it dragged the fingers: at 5 N they closed at
    # 5 / 63 m/s, and the stiff drag against the soft contact made them oscillate by 0.2-0.5 mm.)
    servo_damping = 2.0 * np.sqrt(settings.finger_kp * spec.finger_mass)
    for k, axis in ((0, [1.0, 0.0, 0.0]), (1, [-1.0, 0.0, 0.0])):
        finger = palm.add_body(name=f"finger{k}", pos=spec.pad_center(k), gravcomp=1.0)
        finger.add_joint(name=f"finger{k}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, range=[0.0, travel])
        finger.add_geom(gripper_class, name=f"pad{k}", type=box, size=np.asarray(spec.pad_size) / 2.0,
                        mass=spec.finger_mass, rgba=[0.3, 0.3, 0.35, 1.0])
    add_object_body(s, obj, [str(p) for p in assets.piece_paths], str(assets.visual_path) if visual else None,
                    object_class)

    weld = s.add_equality(type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY, name1="palm",
                          name2="target", solref=list(settings.weld_solref))
    # anchor 0, relpose (0 0 0, 1 0 0 0): the palm sits at the target; torquescale 1.
    weld.data[:11] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    coupling = s.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1="finger0", name2="finger1")
    coupling.data[:5] = [0.0, 1.0, 0.0, 0.0, 0.0]                  # polycoef: finger1 = finger0
    f = spec.grip_force
    for k in (0, 1):
        act = s.add_actuator(name=f"finger{k}", target=f"finger{k}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_intvelocity(kp=settings.finger_kp, kv=servo_damping)
        act.actrange = [0.0, travel]
        act.forcerange = [-f, f]
    return s


class MujocoEngine(Engine):
    """One object and the gripper in MuJoCo (see the module docstring)."""

    name = "mujoco"

    def __init__(self, obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec, config: SimConfig,
                 visual: bool = False):
        self.spec = spec
        self.config = config
        self.mjspec = scene_spec(obj, assets, spec, config.mujoco, visual)
        self.model = self.mjspec.compile()
        self.data = mujoco.MjData(self.model)
        self.timestep = float(self.model.opt.timestep)
        m = self.model
        self._object_body = m.body("object").id
        self._palm_body = m.body("palm").id
        self._object_geoms = np.array([m.geom(f"object_piece_{k}").id for k in range(len(assets.piece_paths))])
        self._pad_geoms = np.array([m.geom("pad0").id, m.geom("pad1").id])
        self._gripper_geoms = np.array([m.geom("palm").id, *self._pad_geoms])
        self._obj_qpos = m.jnt_qposadr[m.joint("object_free").id]
        self._obj_qvel = m.jnt_dofadr[m.joint("object_free").id]
        self._palm_qpos = m.jnt_qposadr[m.joint("palm_free").id]
        self._finger_qpos = np.array([m.jnt_qposadr[m.joint(f"finger{k}").id] for k in (0, 1)])
        self._rolling = config.rolling_coefficient() if config.mujoco.condim == 6 else 0.0
        self._target = TargetRamp()
        self._renderer = None

    def reset(self, object_pose, gripper_pose, friction, grip_force):
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        mu = float(friction)
        m.geom_friction[self._object_geoms] = [mu, self.config.torsional_coefficient(mu), self._rolling]
        m.actuator_forcerange[:] = [-float(grip_force), float(grip_force)]
        m.opt.gravity[:] = 0.0
        d.qpos[self._obj_qpos:self._obj_qpos + 3] = object_pose[:3, 3]
        d.qpos[self._obj_qpos + 3:self._obj_qpos + 7] = _quat_wxyz(object_pose[:3, :3])
        d.qpos[self._palm_qpos:self._palm_qpos + 3] = gripper_pose[:3, 3]
        d.qpos[self._palm_qpos + 3:self._palm_qpos + 7] = _quat_wxyz(gripper_pose[:3, :3])
        self._target.jump(gripper_pose[:3, 3], _quat_wxyz(gripper_pose[:3, :3]))
        d.mocap_pos[0], d.mocap_quat[0] = self._target.pos, self._target.quat
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)

    def set_gravity(self, on):
        self.model.opt.gravity[:] = (0.0, 0.0, -GRAVITY if on else 0.0)

    def set_palm_target(self, pose):
        self._target.set(pose[:3, 3], _quat_wxyz(pose[:3, :3]))

    def set_fingers(self, closing):
        self.data.ctrl[:] = self.spec.closing_speed if closing else 0.0

    def set_object_force(self, force):
        self.data.xfrc_applied[self._object_body, :3] = force

    def step(self, n):
        ramp = self._target.substeps(n)
        if ramp is None:
            mujoco.mj_step(self.model, self.data, nstep=n)
            return
        m, d = self.model, self.data
        for pos, quat in zip(*ramp):
            d.mocap_pos[0], d.mocap_quat[0] = pos, quat
            mujoco.mj_step(m, d)

    def state(self) -> EngineState:
        d = self.data
        q = d.qpos
        # Body poses from the last step's kinematics: the same instant as its contacts.
        obj_pose = _pose(d.xpos[self._object_body], d.xmat[self._object_body])
        palm_pose = _pose(d.xpos[self._palm_body], d.xmat[self._palm_body])
        vel = d.qvel[self._obj_qvel:self._obj_qvel + 6]
        # The free joint's angular velocity is in the body frame; the trial wants world.
        velocity = np.concatenate([vel[:3], obj_pose[:3, :3] @ vel[3:]])
        opening = self.spec.max_opening - float(q[self._finger_qpos].sum())
        ncon = d.ncon
        pads = np.zeros(2, dtype=bool)
        penetration = 0.0
        touching = False
        if ncon:
            geoms = d.contact.geom[:ncon]
            dist = d.contact.dist[:ncon]
            touching = True
            pads[0] = bool((geoms == self._pad_geoms[0]).any())
            pads[1] = bool((geoms == self._pad_geoms[1]).any())
            penetration = float(max(0.0, -dist.min()))
        warning = ""
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
            warning = "MuJoCo: bad acceleration (simulation diverged)"
        return EngineState(obj_pose, velocity, palm_pose, opening, pads, touching, penetration, warning)

    def fingerprint(self):
        # mj_saveModel writes the whole compiled model (options, geoms, friction, solver settings) as bytes.
        buffer = np.zeros(mujoco.mj_sizeModel(self.model), dtype=np.uint8)
        mujoco.mj_saveModel(self.model, None, buffer)
        return hashlib.sha256(buffer.tobytes()).hexdigest()

    def render(self, width, height, look_at, distance, azimuth, elevation):
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            if self._renderer is not None:
                self._renderer.close()
            try:
                self._renderer = mujoco.Renderer(self.model, height=height, width=width)
            except mujoco.FatalError as exc:
                raise RuntimeError(f"MuJoCo cannot render off-screen ({exc}); it was imported with "
                                   f"MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: set MUJOCO_GL=egl before "
                                   "anything imports mujoco") from None
        cam = mujoco.MjvCamera()
        cam.lookat[:] = look_at
        cam.distance = distance
        cam.azimuth = azimuth
        cam.elevation = elevation
        self._renderer.update_scene(self.data, camera=cam)
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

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
is off. Elliptic cones and impratio > 1 by default.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402  (MUJOCO_GL must be set before the import)
import numpy as np  # noqa: E402

from planning.mesh import PreparedObject  # noqa: E402
from sim.assets import CollisionAssets, mjcf_object_parts  # noqa: E402
from sim.config import MujocoSettings, SimConfig  # noqa: E402
from planning.quality import GRAVITY  # noqa: E402
from sim.engine import Engine, EngineState, quat_xyzw  # noqa: E402
from sim.gripper import GripperSpec  # noqa: E402

# Shadow maps larger than this fail in software EGL.
_SHADOW_SIZE = 1024


def _quat_wxyz(rot: np.ndarray) -> np.ndarray:
    x, y, z, w = quat_xyzw(rot)
    return np.array([w, x, y, z])


def _pose(pos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = xmat.reshape(3, 3)
    out[:3, 3] = pos
    return out


def _v(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def scene_xml(obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec, settings: MujocoSettings,
              visual: bool) -> str:
    """The MJCF of one object and the gripper (mesh paths absolute)."""
    obj_assets, obj_body = mjcf_object_parts(obj, [str(p) for p in assets.piece_paths],
                                             str(assets.visual_path) if visual else None)
    pad = np.asarray(spec.pad_size) / 2.0
    palm_half = np.asarray(spec.palm_size) / 2.0
    travel = spec.half_travel
    f = spec.grip_force
    condim = settings.condim
    # Critical damping of the finger servo (implicit in implicitfast, so it never destabilises).
    damping = 2.0 * np.sqrt(settings.finger_kp * spec.finger_mass)
    fingers = []
    for k, axis in ((0, "1 0 0"), (1, "-1 0 0")):
        fingers.append(
            f'<body name="finger{k}" pos="{_v(spec.pad_center(k))}" gravcomp="1">'
            f'<joint name="finger{k}" type="slide" axis="{axis}" range="0 {travel:.9g}" damping="{damping:.9g}"/>'
            f'<geom name="pad{k}" type="box" size="{_v(pad)}" mass="{spec.finger_mass:.9g}" class="gripper" '
            f'rgba="0.3 0.3 0.35 1"/></body>')
    iso = "" if settings.noslip_iterations == 0 else f' noslip_iterations="{settings.noslip_iterations}"'
    return f"""<mujoco model="dexsim-{obj.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{settings.timestep:.9g}" gravity="0 0 0" cone="{settings.cone}" impratio="{settings.impratio:.9g}"
          solver="{settings.solver}" iterations="{settings.iterations}" ls_iterations="{settings.ls_iterations}"
          integrator="implicitfast"{iso}/>
  <visual><quality shadowsize="{_SHADOW_SIZE}"/><global offwidth="1280" offheight="960"/></visual>
  <default>
    <default class="object">
      <geom contype="0" conaffinity="1" condim="{condim}" priority="1" friction="0.5 0 0"
            solref="{_v(settings.solref)}" solimp="{_v(settings.solimp)}" rgba="0.85 0.55 0.3 1"/>
    </default>
    <default class="gripper">
      <geom contype="1" conaffinity="0" condim="{condim}" friction="0 0 0"/>
    </default>
  </default>
  <asset>
{obj_assets}
  </asset>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <body name="target" mocap="true"/>
    <body name="palm" gravcomp="1">
      <freejoint name="palm_free"/>
      <geom name="palm" type="box" pos="{_v(spec.palm_center)}" size="{_v(palm_half)}" mass="{spec.palm_mass:.9g}"
            class="gripper" rgba="0.2 0.2 0.25 1"/>
      {fingers[0]}
      {fingers[1]}
    </body>
{obj_body}
  </worldbody>
  <equality>
    <weld body1="palm" body2="target" relpose="0 0 0 1 0 0 0" solref="{_v(settings.weld_solref)}"/>
    <joint joint1="finger0" joint2="finger1" polycoef="0 1 0 0 0"/>
  </equality>
  <actuator>
    <intvelocity name="finger0" joint="finger0" kp="{settings.finger_kp:.9g}" actrange="0 {travel:.9g}"
                 forcerange="{-f:.9g} {f:.9g}"/>
    <intvelocity name="finger1" joint="finger1" kp="{settings.finger_kp:.9g}" actrange="0 {travel:.9g}"
                 forcerange="{-f:.9g} {f:.9g}"/>
  </actuator>
</mujoco>
"""


class MujocoEngine(Engine):
    """One object and the gripper in MuJoCo (see the module docstring)."""

    name = "mujoco"

    def __init__(self, obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec, config: SimConfig,
                 visual: bool = False):
        self.spec = spec
        self.config = config
        self.model = mujoco.MjModel.from_xml_string(scene_xml(obj, assets, spec, config.mujoco, visual))
        self.data = mujoco.MjData(self.model)
        self.timestep = float(self.model.opt.timestep)
        m = self.model
        self._object_body = m.body("object").id
        self._palm_body = m.body("palm").id
        piece_names = [f"object_piece_{k}" for k in range(len(assets.piece_paths))]
        self._object_geoms = np.array([m.geom(n).id for n in piece_names])
        self._pad_geoms = np.array([m.geom("pad0").id, m.geom("pad1").id])
        self._gripper_geoms = np.array([m.geom("palm").id, *self._pad_geoms])
        self._obj_qpos = m.jnt_qposadr[m.joint("object_free").id]
        self._obj_qvel = m.jnt_dofadr[m.joint("object_free").id]
        self._palm_qpos = m.jnt_qposadr[m.joint("palm_free").id]
        self._finger_qpos = np.array([m.jnt_qposadr[m.joint(f"finger{k}").id] for k in (0, 1)])
        self._renderer = None

    def reset(self, object_pose, gripper_pose, friction):
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        mu = float(friction)
        m.geom_friction[self._object_geoms] = [mu, self.config.torsional_coefficient(mu), 0.0]
        m.opt.gravity[:] = 0.0
        d.qpos[self._obj_qpos:self._obj_qpos + 3] = object_pose[:3, 3]
        d.qpos[self._obj_qpos + 3:self._obj_qpos + 7] = _quat_wxyz(object_pose[:3, :3])
        d.qpos[self._palm_qpos:self._palm_qpos + 3] = gripper_pose[:3, 3]
        d.qpos[self._palm_qpos + 3:self._palm_qpos + 7] = _quat_wxyz(gripper_pose[:3, :3])
        self.set_palm_target(gripper_pose)
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)

    def set_gravity(self, on):
        self.model.opt.gravity[:] = (0.0, 0.0, -GRAVITY if on else 0.0)

    def set_palm_target(self, pose):
        self.data.mocap_pos[0] = pose[:3, 3]
        self.data.mocap_quat[0] = _quat_wxyz(pose[:3, :3])

    def set_fingers(self, closing):
        self.data.ctrl[:] = self.spec.closing_speed if closing else 0.0

    def set_object_force(self, force):
        self.data.xfrc_applied[self._object_body, :3] = force

    def step(self, n):
        mujoco.mj_step(self.model, self.data, nstep=n)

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

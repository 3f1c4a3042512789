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
Grid pads (sim.config.PadSettings, model "grid"): each finger is a lattice of
spheres, the object's contacts take mujoco.grid_solimp, no torsional (unless
pads.torsion = "cell") or rolling friction.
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
import trimesh

from planning.mesh import PreparedObject
from planning.quality import GRAVITY
from sim.assets import OBJECT_RGBA, CollisionAssets, add_object_body
from sim.config import MujocoSettings, PadSettings, SimConfig
from sim.engine import (BACKGROUND, PARKED, TABLE_HALF_THICKNESS, FLOOR_SIZE, FOVY, LIGHT_AMBIENT, LIGHT_DIFFUSE,
                        LIGHT_SPECULAR, Engine, EngineState, QuatCache, TargetRamp, View, floor_texture, quat_xyzw)
from sim.gripper import GripperSpec, Inertial, Part, contact_torsion, uses_grid

# Shadow maps larger than this fail in software EGL.
_SHADOW_SIZE = 1024
# Off-screen multisampling costs 3-8x per frame in software EGL (llvmpipe); frames are drawn without it.
_OFF_SAMPLES = 0
# The geom group the object's convex pieces are moved to in visual scenes (hidden in frames), and how far
# (m) from the light's position the shadow map reaches.
_PIECE_GROUP = 3
_SHADOW_REACH = 0.6
_PALM_RGBA = [0.2, 0.2, 0.25, 1.0]
_FINGER_RGBA = [0.3, 0.3, 0.35, 1.0]
_TIP_RGBA = [0.75, 0.15, 0.15, 1.0]
TABLE_RGBA = (0.62, 0.52, 0.40, 1.0)
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
_SOLVERS = {"Newton": mujoco.mjtSolver.mjSOL_NEWTON, "CG": mujoco.mjtSolver.mjSOL_CG, "PGS": mujoco.mjtSolver.mjSOL_PGS}


def _quat_wxyz(rot: np.ndarray, convert=quat_xyzw) -> np.ndarray:
    x, y, z, w = convert(rot)
    return np.array([w, x, y, z])


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def _pose(pos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    out = np.empty((4, 4))
    out[:3, :3] = xmat.reshape(3, 3)
    out[:3, 3] = pos
    out[3] = _LAST_ROW
    return out


def _add_part(s: mujoco.MjSpec, body, default, part: Part, rgba) -> None:
    """One gripper shape as a geom of ``body`` (class ``default``; a part that never collides is drawn only)."""
    kind = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
            "mesh": mujoco.mjtGeom.mjGEOM_MESH}[part.kind]
    extra = {}
    if part.kind == "mesh":
        s.add_mesh(name=f"{part.name}_mesh", uservert=np.asarray(part.vertices, dtype=float).ravel().tolist(),
                   inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX)
        extra["meshname"] = f"{part.name}_mesh"
    else:
        size = np.zeros(3)
        size[:len(part.size)] = part.size
        extra["size"] = size
    if not part.collides:
        extra.update(contype=0, conaffinity=0, group=1)
    body.add_geom(default, name=part.name, type=kind, pos=np.asarray(part.pos, dtype=float), rgba=rgba, **extra)


def _set_inertial(body, inertial: Inertial) -> None:
    i = np.asarray(inertial.inertia)
    body.explicitinertial = True
    body.mass = inertial.mass
    body.ipos = np.asarray(inertial.com, dtype=float)
    body.fullinertia = [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]


def _add_scenery(s: mujoco.MjSpec) -> None:
    """The replays' look (sim.engine): a flat background (a skybox of one colour), a checkered floor that
    nothing collides with (moved under the object per frame), the key light; none of it is simulated."""
    sky = s.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
                        rgb1=list(BACKGROUND), rgb2=list(BACKGROUND), width=16, height=16)
    sky.nchannel = 3
    pixels = floor_texture()
    tex = s.add_texture(name="floor", type=mujoco.mjtTexture.mjTEXTURE_2D, width=pixels.shape[1],
                        height=pixels.shape[0], nchannel=3)
    tex.data = pixels.tobytes()
    material = s.add_material(name="floor", specular=0.0, shininess=0.0, reflectance=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor"
    s.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.5 * FLOOR_SIZE, 0.5 * FLOOR_SIZE, 0.01],
                         material="floor", contype=0, conaffinity=0, group=2)
    h = s.visual.headlight
    h.ambient, h.diffuse, h.specular = [LIGHT_AMBIENT] * 3, [0.0] * 3, [0.0] * 3
    s.visual.quality.offsamples = _OFF_SAMPLES
    s.visual.global_.fovy = FOVY


def scene_spec(obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec, settings: MujocoSettings,
               visual: bool, fingertips: str = "pads", fingertip_radius: float = 0.004,
               pads: PadSettings = PadSettings(model="box"), table_friction: float = 0.5) -> mujoco.MjSpec:
    """The MjSpec of one object and the gripper (mesh paths absolute), built from element handles; with
    ``visual``, the visual mesh and the replays' scenery too (nothing of it collides). ``pads``: how flat
    pads touch (a grid of spheres, or the pad box)."""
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
    grid = uses_grid(spec, fingertips, pads)
    # dmin, dmax, width; midpoint and power keep MuJoCo's defaults
    g.solimp[:3] = settings.grid_solimp if grid else settings.solimp
    gripper_class = s.add_default("gripper", s.default)
    g = gripper_class.geom
    g.contype, g.conaffinity, g.condim = 1, 0, settings.condim
    g.friction = [0.0, 0.0, 0.0]

    light = s.worldbody.add_light(pos=[0.0, 0.0, 1.5], dir=[0.0, 0.0, -1.0],
                                  type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    if visual:
        light.ambient, light.diffuse, light.specular = [0.0] * 3, [LIGHT_DIFFUSE] * 3, [LIGHT_SPECULAR] * 3
        light.castshadow = True
        _add_scenery(s)
    # The table: a world box that collides with the object only (as the gripper's geoms do: contype 1,
    # conaffinity 0), with its own friction (a higher priority than the object's); parked far below
    # when a trial has none.
    s.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5 * FLOOR_SIZE, 0.5 * FLOOR_SIZE,
                                                                            TABLE_HALF_THICKNESS],
                         pos=[0.0, 0.0, PARKED], contype=1, conaffinity=0, condim=3, priority=2,
                         friction=[table_friction, 0.0, 0.0], rgba=list(TABLE_RGBA), group=2)
    s.worldbody.add_body(name="target", mocap=True)
    palm = s.worldbody.add_body(name="palm", gravcomp=1.0)
    palm.add_freejoint(name="palm_free")
    box = mujoco.mjtGeom.mjGEOM_BOX
    # The profile's boxes with flat pads keep their geoms' own masses (the model as it always was); robot
    # hands and fingertip spheres give the bodies explicit inertials, so a drawn-only part weighs nothing.
    plain = spec.box_fingers and fingertips == "pads" and not grid
    if plain:
        palm.add_geom(gripper_class, name="palm", type=box, pos=spec.palm_center,
                      size=np.asarray(spec.palm_size) / 2.0, mass=spec.palm_mass, rgba=_PALM_RGBA)
    else:
        _set_inertial(palm, spec.palm_inertial())
        for part in spec.palm_parts():
            _add_part(s, palm, gripper_class, part, _PALM_RGBA)
    travel = spec.half_travel
    # The servo's critical damping sits inside the actuator, so that it is clipped with the force: a
    # finger pressing on the object squeezes with exactly the grip force, and a weak servo still closes
    # at the set speed. (As passive joint damping it dragged the fingers: at 5 N they closed at
    # 5 / 63 m/s, and the stiff drag against the soft contact made them oscillate by 0.2-0.5 mm.)
    servo_damping = 2.0 * np.sqrt(settings.finger_kp * spec.finger_mass)
    for k, axis in ((0, [1.0, 0.0, 0.0]), (1, [-1.0, 0.0, 0.0])):
        finger = palm.add_body(name=f"finger{k}", pos=spec.pad_center(k), gravcomp=1.0)
        finger.add_joint(name=f"finger{k}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, range=[0.0, travel])
        if plain:
            finger.add_geom(gripper_class, name=f"pad{k}", type=box, size=np.asarray(spec.pad_size) / 2.0,
                            mass=spec.finger_mass, rgba=_FINGER_RGBA)
            continue
        _set_inertial(finger, spec.finger_inertial(k))
        parts = spec.grid_parts(k, pads) if grid else spec.finger_parts(k, fingertips, fingertip_radius)
        for part in parts:
            _add_part(s, finger, gripper_class, part, _TIP_RGBA if part.kind == "sphere" else _FINGER_RGBA)
    # MuJoCo averages vertex normals across edges of up to 60 degrees (a box's corners): split the visual
    # mesh's vertices at sharp edges so that flat faces are drawn flat and curved ones smooth.
    add_object_body(s, obj, [str(p) for p in assets.piece_paths], None, object_class,
                    visual_mesh=trimesh.graph.smooth_shade(obj.mesh) if visual else None)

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
        self.mjspec = scene_spec(obj, assets, spec, config.mujoco, visual, config.fingertips, config.fingertip_radius,
                                 config.pads, config.table_friction)
        self.model = self.mjspec.compile()
        self.data = mujoco.MjData(self.model)
        self.timestep = float(self.model.opt.timestep)
        m = self.model
        self._object_body = m.body("object").id
        self._table = m.geom("table").id
        self._palm_body = m.body("palm").id
        self._object_geoms = np.array([m.geom(f"object_piece_{k}").id for k in range(len(assets.piece_paths))])
        self._finger_bodies = np.array([m.body("finger0").id, m.body("finger1").id])
        self._floor = m.geom("floor").id if visual else None
        self._scene_option = mujoco.MjvOption()
        if visual:
            # Draw the visual mesh, not the convex pieces under it (they would fight over the same pixels),
            # and let the shadow map span the floor around the object (a visual setting, like the floor).
            m.geom_group[self._object_geoms] = _PIECE_GROUP
            self._scene_option.geomgroup[_PIECE_GROUP] = 0
            m.vis.map.shadowclip = _SHADOW_REACH / max(float(m.stat.extent), 1e-3)
        self._obj_qpos = m.jnt_qposadr[m.joint("object_free").id]
        self._obj_qvel = m.jnt_dofadr[m.joint("object_free").id]
        self._palm_qpos = m.jnt_qposadr[m.joint("palm_free").id]
        self._finger_qpos = np.array([m.jnt_qposadr[m.joint(f"finger{k}").id] for k in (0, 1)])
        # The gripper's colliding geoms.
        bodies = [self._finger_bodies[0], self._finger_bodies[1], self._palm_body]
        self._gripper_geoms = np.flatnonzero(np.isin(m.geom_bodyid, bodies) & (m.geom_contype != 0))
        # A grid pad resists tilting by its spread of normal forces, not by rolling friction.
        grid = uses_grid(spec, config.fingertips, config.pads)
        self._rolling = config.rolling_coefficient() if config.mujoco.condim == 6 and not grid else 0.0
        self._target = TargetRamp()
        self._target_quat = QuatCache()
        self._renderer = None
        # What state() reads every control period, looked up once: which gripper part each geom is on
        # (0, 1: a finger, 2: the palm, -1: neither) and the engine's divergence warning.
        part = {int(self._finger_bodies[0]): 0, int(self._finger_bodies[1]): 1, self._palm_body: 2}
        self._geom_part = [part.get(int(b), -1) for b in m.geom_bodyid]
        self._bad_qacc = self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        # Views into the data's buffers (fixed for its life; each attribute access makes a new one).
        d = self.data
        self._xpos, self._xmat, self._qpos, self._qvel = d.xpos, d.xmat, d.qpos, d.qvel

    def reset(self, object_pose, gripper_pose, friction, grip_force, table=None):
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.geom_pos[self._table] = [0.0, 0.0, PARKED if table is None else float(table) - TABLE_HALF_THICKNESS]
        mu = float(friction)
        m.geom_friction[self._object_geoms] = [mu, contact_torsion(self.spec, self.config, mu), self._rolling]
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
        self.model.opt.gravity[2] = -GRAVITY if on else 0.0

    def set_palm_target(self, pose):
        self._target.set(pose[:3, 3], _quat_wxyz(pose[:3, :3], self._target_quat))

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
        mocap_pos, mocap_quat = d.mocap_pos, d.mocap_quat
        for pos, quat in zip(*ramp):
            mocap_pos[0], mocap_quat[0] = pos, quat
            mujoco.mj_step(m, d)

    def state(self) -> EngineState:
        d, xpos, xmat = self.data, self._xpos, self._xmat
        # Body poses from the last step's kinematics: the same instant as its contacts.
        obj_pose = _pose(xpos[self._object_body], xmat[self._object_body])
        palm_pose = _pose(xpos[self._palm_body], xmat[self._palm_body])
        vel = self._qvel[self._obj_qvel:self._obj_qvel + 6]
        # The free joint's angular velocity is in the body frame; the trial wants world.
        velocity = np.concatenate((vel[:3], obj_pose[:3, :3] @ vel[3:]))
        q = self._qpos[self._finger_qpos]
        opening = self.spec.max_opening - float(q[0] + q[1])
        pads = [False, False]
        deepest = 0.0
        touching = False
        ncon = d.ncon
        if ncon:
            # A handful of contacts: a plain loop beats array operations on them.
            contact, part = d.contact, self._geom_part
            for (g1, g2), dist in zip(contact.geom[:ncon].tolist(), contact.dist[:ncon].tolist()):
                k = max(part[g1], part[g2])
                if k < 0:
                    continue                    # the table's
                touching = True
                if k < 2:
                    pads[k] = True
                deepest = max(deepest, -dist)
        warning = "MuJoCo: bad acceleration (simulation diverged)" if self._bad_qacc.number else ""
        return EngineState(obj_pose, velocity, palm_pose, opening, np.array(pads), touching, deepest, warning)

    def contacts(self):
        # Every gripper-object contact MuJoCo keeps counts as touching (state()); its position is midway
        # between the two surfaces.
        d, ncon = self.data, self.data.ncon
        bodies = self.model.geom_bodyid[d.contact.geom[:ncon]]
        gripper = (bodies != 0).all(axis=1)
        bodies = bodies[gripper]
        which = np.where(bodies[:, 0] == self._object_body, bodies[:, 1], bodies[:, 0])
        finger = np.select([which == self._finger_bodies[0], which == self._finger_bodies[1]], [0, 1], -1)
        return np.array(d.contact.pos[:ncon][gripper], dtype=float).reshape(-1, 3), finger.astype(int)

    def clearances(self, reach):
        # Collision detection finds every pair closer than its margin and reports its distance (GJK on the
        # convex pieces): widen the gripper's margins to the reach for one pass, then put them back. The
        # midphase (a body's tree of its geoms' boxes) culls without the widened margin, so it is off for it.
        m, d = self.model, self.data
        saved = m.geom_margin[self._gripper_geoms].copy()
        gaps = np.full(3, float(reach))
        flags = m.opt.disableflags
        try:
            m.geom_margin[self._gripper_geoms] = reach
            m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_MIDPHASE
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            geoms = d.contact.geom[:d.ncon]
            dist = d.contact.dist[:d.ncon]
            for k, part in ((0, self._finger_bodies[0]), (1, self._finger_bodies[1]), (2, self._palm_body)):
                mine = (m.geom_bodyid[geoms] == part).any(axis=1)
                if mine.any():
                    gaps[k] = min(gaps[k], max(0.0, float(dist[mine].min())))
        finally:
            m.geom_margin[self._gripper_geoms] = saved
            m.opt.disableflags = flags
            mujoco.mj_collision(m, d)
        return gaps

    def shift_gripper(self, offset, closing):
        m, d = self.model, self.data
        d.qpos[self._palm_qpos:self._palm_qpos + 3] += offset
        d.qpos[self._finger_qpos] += closing
        d.act[:] += closing                  # the integrated-velocity servos' set points
        self._target.shift(np.asarray(offset, dtype=float))
        d.mocap_pos[0] = self._target.pos
        # The poses and contacts state() reads (derived quantities: the next step recomputes them).
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)

    def fingerprint(self):
        # mj_saveModel writes the whole compiled model (options, geoms, friction, solver settings) as bytes.
        buffer = np.zeros(mujoco.mj_sizeModel(self.model), dtype=np.uint8)
        mujoco.mj_saveModel(self.model, None, buffer)
        return hashlib.sha256(buffer.tobytes()).hexdigest()

    def render(self, width, height, view: View):
        if self._floor is None:
            raise RuntimeError("this MuJoCo scene was built without visual=True: it has no scenery to render")
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (width, height):
            if self._renderer is not None:
                self._renderer.close()
            try:
                self._renderer = mujoco.Renderer(self.model, height=height, width=width)
            except mujoco.FatalError as exc:
                raise RuntimeError(f"MuJoCo cannot render off-screen ({exc}); it was imported with "
                                   f"MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: set MUJOCO_GL=egl before "
                                   "anything imports mujoco") from None
        m = self.model
        # Drawn only: the floor's height and the light's direction are no part of the simulation.
        floor = [view.look_at[0], view.look_at[1], -10.0 if view.floor_height is None else view.floor_height]
        m.geom_pos[self._floor] = floor
        self.data.geom_xpos[self._floor] = floor          # world geoms' poses are computed only when stepping
        to_light = view.light_direction()
        m.light_dir[0] = self.data.light_xdir[0] = -to_light
        m.light_pos[0] = self.data.light_xpos[0] = np.asarray(view.look_at) + 0.5 * _SHADOW_REACH * to_light
        cam = mujoco.MjvCamera()
        cam.lookat[:] = view.look_at
        cam.distance = view.distance
        cam.azimuth = view.azimuth
        cam.elevation = view.elevation
        self._renderer.update_scene(self.data, camera=cam, scene_option=self._scene_option)
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

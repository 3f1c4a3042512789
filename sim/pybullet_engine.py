"""The PyBullet engine: the object's URDF (convex pieces, planning's inertia) and the gripper, loaded once.

Scene: the gripper is one multibody whose floating base (the palm) is held by
a fixed constraint to the world that the trial moves (changeConstraint);
the two fingers are prismatic links along the palm's x axis, coupled by a
gear constraint, each under a position motor towards fully closed with
maxVelocity = the closing speed and force = the grip force, so a blocked
finger presses with the grip force. Gravity is global in Bullet: the
gripper carries its own weight through the palm constraint and the motors.

Friction: Bullet multiplies the two bodies' lateral friction coefficients
and adds spinning * lateral cross terms (btManifoldResult). The fingers and
palm have lateral friction 1 and spinning 0; the object has lateral
friction mu and spinning friction (2/3) mu a; so every object-gripper
contact gets exactly mu and (2/3) mu a (tested on a tilted pad).

Grid pads (sim.config.PadSettings, model "grid"): each finger is a lattice of
spheres (more than 16 shapes ride on fixed child links of the finger) whose
contacts are compliant (pads.stiffness, pads.damping), the step and solver
iterations are bullet.grid_timestep / grid_solver_iterations, and the object
collides as its pieces inset by the 1 mm margin Bullet grows them by, so the
pads touch its true surface.

Each trial starts from restoreState of the state saved after loading, with
the object and gripper first parked apart so that no contact manifold (with
its warm-start impulses and friction anchors) survives from one trial to the next.
The fingers' motor force and the gear's limit are set per trial (the trial's
grip force); the palm constraint's pivot ramps over each control period's
steps (sim.engine.TargetRamp).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pybullet as pb
import trimesh

from planning.mesh import PreparedObject
from sim.assets import CollisionAssets, object_urdf
from sim.config import SimConfig
from planning.quality import GRAVITY
from sim.engine import (BACKGROUND, PARKED, TABLE_HALF_THICKNESS, FLOOR_SIZE, FOVY, LIGHT_AMBIENT, LIGHT_DIFFUSE,
                        LIGHT_SPECULAR, Engine, EngineState, QuatCache, TargetRamp, View, floor_texture, quat_xyzw)
from sim.gripper import GripperSpec, Inertial, Part, contact_torsion, uses_grid
from sim.robot_gripper import inset_convex

# A contact point closer than this (m) counts as touching; Bullet also reports
# points within its contact breaking threshold that do not touch yet.
TOUCH_DISTANCE = 5e-4
# Bullet's convex shapes keep a collision margin: bodies touch this far (m) outside the true
# surfaces and reported distances include it (a jaw 20.0 mm inside a box reads -21.0 mm).
# Penetration is reported against the true surfaces, as in MuJoCo.
COLLISION_MARGIN = 1e-3


# PyBullet's createCollisionShapeArray keeps at most this many shapes (MAX_COMPOUND_COLLISION_SHAPES); a
# finger with more (a grid pad) carries the rest on fixed child links.
_MAX_SHAPES = 16
# The mass (kg) of each such child link, taken from its finger's.
_CHILD_MASS = 1e-4

_PALM_RGBA = [0.2, 0.2, 0.25, 1]
_FINGER_RGBA = [0.3, 0.3, 0.35, 1]


def _principal(inertial: Inertial) -> tuple[list[float], list[float], list[float]]:
    """An inertial as Bullet takes it: the frame's position (3,) and orientation (x, y, z, w), and the
    diagonal (3,) in its principal axes."""
    diag, axes = np.linalg.eigh(np.asarray(inertial.inertia, dtype=float))
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    return list(inertial.com), quat_xyzw(axes).tolist(), np.maximum(diag, 1e-12).tolist()


def _diagonal_about_origin(inertial: Inertial) -> list[float]:
    """The diagonal (3,) of an inertia moved from the centre of mass to the frame's origin (parallel axes)."""
    d = np.asarray(inertial.com, dtype=float)
    moved = np.asarray(inertial.inertia, dtype=float) + inertial.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return np.maximum(np.diag(moved), 1e-12).tolist()


_KINDS = {"box": pb.GEOM_BOX, "sphere": pb.GEOM_SPHERE, "mesh": pb.GEOM_MESH}


def _bullet_file(part: Part) -> Path:
    """The OBJ file Bullet collides a mesh part with: its convex piece inset by COLLISION_MARGIN
    (sim.robot_gripper.inset_convex), since Bullet's hulls touch that far outside their vertices (a box's
    or a sphere's margin lies inside its surface), written beside the part's own file once."""
    path = Path(part.file).with_name(f"{Path(part.file).stem}_bullet.obj")
    if not path.exists():
        points, _ = inset_convex(part.vertices, COLLISION_MARGIN)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.obj")
        trimesh.convex.convex_hull(points).export(tmp)
        tmp.replace(path)
    return path


def _inset_urdf(obj: PreparedObject, assets: CollisionAssets) -> Path:
    """The object's URDF with its convex pieces inset by COLLISION_MARGIN (their OBJ files ``*_bullet.obj``
    beside the pieces), written once into the URDF's folder under a name keyed by the URDF's text (its mass
    properties): Bullet's margin grows them back to the true surface (the plain URDF's pieces touch 1 mm
    outside it)."""
    folder = Path(assets.urdf_path).parent
    text = Path(assets.urdf_path).read_text()
    path = folder / f"{Path(assets.urdf_path).stem}_bullet_{hashlib.sha256(text.encode()).hexdigest()[:12]}.urdf"
    if path.exists():
        return path
    names = []
    for piece, file in zip(assets.pieces, assets.piece_paths):
        target = folder / f"{Path(file).stem}_bullet.obj"
        if not target.exists():
            points, _ = inset_convex(np.asarray(piece.vertices), COLLISION_MARGIN)
            tmp = target.with_name(f".{target.stem}.{os.getpid()}.obj")
            trimesh.convex.convex_hull(points).export(tmp)
            tmp.replace(target)
        names.append(target.name)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.urdf")
    tmp.write_text(object_urdf(obj, names, None))
    tmp.replace(path)
    return path


def _shape_array(client: int, parts: list[Part], create, frame_key: str, files) -> int:
    """One compound shape (createCollisionShapeArray or createVisualShapeArray) of boxes, spheres and convex
    meshes (from the OBJ files ``files(part)``) in the link frame; -1 for no parts."""
    if not parts:
        return -1
    return create(shapeTypes=[_KINDS[p.kind] for p in parts],
                  halfExtents=[list(map(float, p.size)) if p.kind == "box" else [0.0, 0.0, 0.0] for p in parts],
                  radii=[float(p.size[0]) if p.kind == "sphere" else 0.0 for p in parts],
                  fileNames=[str(files(p)) if p.kind == "mesh" else "" for p in parts],
                  meshScales=[[1.0, 1.0, 1.0]] * len(parts),
                  **{frame_key: [list(map(float, p.pos)) for p in parts]}, physicsClientId=client)


def _shapes(client: int, parts: list[Part], visual: bool) -> tuple[int, int]:
    """A link's collision shape (its parts that collide) and visual shape (all of them; -1 without visual)."""
    collision = _shape_array(client, [p for p in parts if p.collides], pb.createCollisionShapeArray,
                             "collisionFramePositions", _bullet_file)
    drawn = (_shape_array(client, parts, pb.createVisualShapeArray, "visualFramePositions", lambda p: p.file)
             if visual else -1)
    return collision, drawn


def _matrix(pos, quat_xyzw) -> np.ndarray:
    out = np.empty((4, 4))
    out[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(quat_xyzw), (3, 3))
    out[:3, 3] = pos
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def _pos_quat(pose: np.ndarray) -> tuple[list[float], list[float]]:
    return pose[:3, 3].tolist(), quat_xyzw(pose[:3, :3]).tolist()


class PybulletEngine(Engine):
    """One object and the gripper in PyBullet (see the module docstring)."""

    name = "pybullet"

    def __init__(self, obj: PreparedObject, assets: CollisionAssets, spec: GripperSpec, config: SimConfig,
                 visual: bool = False):
        self.spec = spec
        self.config = config
        s = config.bullet
        grid = uses_grid(spec, config.fingertips, config.pads)
        self.timestep = s.grid_timestep if grid else s.timestep
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        self._parameters = dict(fixedTimeStep=self.timestep,
                                numSolverIterations=s.grid_solver_iterations if grid else s.solver_iterations,
                                numSubSteps=0, erp=s.erp, contactERP=s.contact_erp, frictionERP=s.erp,
                                deterministicOverlappingPairs=1)
        pb.setPhysicsEngineParameter(**self._parameters, physicsClientId=c)
        pb.setGravity(0, 0, 0, physicsClientId=c)
        flags = pb.URDF_USE_INERTIA_FROM_FILE
        # With grid pads the object collides as its true shape: its pieces inset by Bullet's margin, which
        # grows them back (a curved object otherwise touches the rows of spheres beside its contact line).
        urdf = _inset_urdf(obj, assets) if grid else assets.urdf_path
        self.object = pb.loadURDF(str(urdf), flags=flags, physicsClientId=c)
        info = pb.getDynamicsInfo(self.object, -1, physicsClientId=c)
        # Reported distances are short of the true surfaces by the object's margin, unless its pieces are inset.
        self._margin = 0.0 if grid else COLLISION_MARGIN
        # Bullet's base pose is its inertial frame (at the com, principal axes): keep the offset.
        self._inertial = _matrix(info[3], info[4])
        self._inertial_inv = np.linalg.inv(self._inertial)
        self.gripper = self._build_gripper(visual)
        self._floor = self._build_floor() if visual else None
        self._table = self._build_table()
        self._palm_constraint = pb.createConstraint(self.gripper, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0],
                                                    [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._gear = pb.createConstraint(self.gripper, self._joints[0], self.gripper, self._joints[1],
                                         pb.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._grip_force = spec.grip_force
        pb.changeConstraint(self._gear, gearRatio=-1, maxForce=10.0 * spec.grip_force, erp=0.2, physicsClientId=c)
        for link in self._links:
            pb.changeDynamics(self.gripper, link, lateralFriction=1.0, spinningFriction=0.0, rollingFriction=0.0,
                              physicsClientId=c)
            if s.contact_stiffness > 0:
                pb.changeDynamics(self.gripper, link, contactStiffness=s.contact_stiffness,
                                  contactDamping=s.contact_damping, physicsClientId=c)
        # Grid pads: every finger link's contacts are compliant springs of the pad's foundation.
        if uses_grid(spec, config.fingertips, config.pads) and config.pads.stiffness > 0:
            for link in self._links[1:]:
                pb.changeDynamics(self.gripper, link, contactStiffness=config.pads.stiffness,
                                  contactDamping=config.pads.damping, physicsClientId=c)
        # Sleeping would freeze a resting object (and its timer survives restoreState): never sleep.
        pb.changeDynamics(self.object, -1, rollingFriction=0.0, linearDamping=0.0, angularDamping=0.0,
                          activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=c)
        pb.changeDynamics(self.gripper, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
                          physicsClientId=c)
        for joint in self._joints:
            pb.setJointMotorControl2(self.gripper, joint, pb.VELOCITY_CONTROL, targetVelocity=0, force=0,
                                     physicsClientId=c)
        self._park()
        self._state_id = pb.saveState(physicsClientId=c)
        self._force = np.zeros(3)
        self._target = TargetRamp()
        self._target_quat = QuatCache()

    def _build_gripper(self, visual: bool) -> int:
        c, spec, config = self.client, self.spec, self.config
        # Which finger each link is (0, 1; the palm, link -1, is -1); _build_parts adds child links.
        self._finger_of_link = {-1: -1, 0: 0, 1: 1}
        # The fingers' prismatic joints (link indices).
        self._joints = (0, 1)
        if not spec.box_fingers or config.fingertips != "pads" or uses_grid(spec, config.fingertips, config.pads):
            return self._build_parts(visual)
        pad_half = (np.asarray(spec.pad_size) / 2.0).tolist()
        palm_half = (np.asarray(spec.palm_size) / 2.0).tolist()
        palm_col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=palm_half,
                                           collisionFramePosition=spec.palm_center.tolist(), physicsClientId=c)
        pad_col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=pad_half, physicsClientId=c)
        palm_vis = pad_vis = -1
        if visual:
            palm_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=palm_half, rgbaColor=[0.2, 0.2, 0.25, 1],
                                            visualFramePosition=spec.palm_center.tolist(), physicsClientId=c)
            pad_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=pad_half, rgbaColor=[0.3, 0.3, 0.35, 1],
                                           physicsClientId=c)
        return pb.createMultiBody(
            baseMass=spec.palm_mass, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
            linkMasses=[spec.finger_mass] * 2, linkCollisionShapeIndices=[pad_col] * 2,
            linkVisualShapeIndices=[pad_vis] * 2,
            linkPositions=[spec.pad_center(0).tolist(), spec.pad_center(1).tolist()],
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
            linkJointTypes=[pb.JOINT_PRISMATIC] * 2, linkJointAxis=[[1, 0, 0], [-1, 0, 0]],
            physicsClientId=c)

    def _build_parts(self, visual: bool) -> int:
        """The gripper from its parts (a robot hand's pieces, fingertip spheres with the pads drawn only, or
        grid pads), with explicit inertials: the same bodies, joints and masses as the plain build. A finger
        with more than _MAX_SHAPES colliding parts carries the rest on fixed child links (drawn: its other parts)."""
        c, spec, config = self.client, self.spec, self.config
        palm_col, palm_vis = _shapes(c, spec.palm_parts(), visual)
        grid = uses_grid(spec, config.fingertips, config.pads)
        finger_parts = [spec.grid_parts(k, config.pads) if grid else
                        spec.finger_parts(k, config.fingertips, config.fingertip_radius) for k in (0, 1)]
        chunks = []
        for parts in finger_parts:
            colliding = [p for p in parts if p.collides]
            drawn = [p for p in parts if not (grid and p.kind == "sphere")]     # a grid's spheres lie inside its pad
            groups = [colliding[i:i + _MAX_SHAPES] for i in range(0, max(len(colliding), 1), _MAX_SHAPES)]
            first = (_shape_array(c, groups[0], pb.createCollisionShapeArray, "collisionFramePositions", _bullet_file),
                     _shape_array(c, drawn, pb.createVisualShapeArray, "visualFramePositions", lambda p: p.file)
                     if visual else -1)
            rest = [_shape_array(c, g, pb.createCollisionShapeArray, "collisionFramePositions", _bullet_file)
                    for g in groups[1:]]
            chunks.append((first, rest))
        # Bullet poses, and the palm constraint, refer to the base's inertial frame: it stays at the gripper
        # frame (as in the plain build), with the palm's inertia about it (its products dropped).
        palm_in = ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], _diagonal_about_origin(spec.palm_inertial()))
        finger_in = [_principal(spec.finger_inertial(k)) for k in (0, 1)]
        # Links in Bullet's (depth-first) order: finger 0, its child links, finger 1, its child links.
        links = dict(masses=[], shapes=[], visuals=[], positions=[], inertial_pos=[], inertial_orn=[], parents=[],
                     types=[], axes=[])
        child_inertia = [0.4 * _CHILD_MASS * 1e-6] * 3
        joints = []
        for k, axis in ((0, [1, 0, 0]), (1, [-1, 0, 0])):
            (col, vis), rest = chunks[k]
            index = len(links["masses"])
            joints.append(index)
            self._finger_of_link[index] = k
            rows = [(spec.finger_inertial(k).mass - _CHILD_MASS * len(rest), col, vis, spec.pad_center(k).tolist(),
                     finger_in[k][0], finger_in[k][1], 0, pb.JOINT_PRISMATIC, axis)]
            rows += [(_CHILD_MASS, shape, -1, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0, 0, 0, 1], index + 1,
                      pb.JOINT_FIXED, [0, 0, 0]) for shape in rest]
            for j, row in enumerate(rows):
                for key, value in zip(links, row):
                    links[key].append(value)
                self._finger_of_link[index + j] = k
        self._joints = tuple(joints)
        body = pb.createMultiBody(
            baseMass=spec.palm_inertial().mass, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
            linkMasses=links["masses"], linkCollisionShapeIndices=links["shapes"],
            linkVisualShapeIndices=links["visuals"], linkPositions=links["positions"],
            linkOrientations=[[0, 0, 0, 1]] * len(links["masses"]), linkInertialFramePositions=links["inertial_pos"],
            linkInertialFrameOrientations=links["inertial_orn"], linkParentIndices=links["parents"],
            linkJointTypes=links["types"], linkJointAxis=links["axes"], physicsClientId=c)
        for link in self._finger_of_link:
            if link in joints:
                pb.changeDynamics(body, link, localInertiaDiagonal=finger_in[self._finger_of_link[link]][2],
                                  physicsClientId=c)
            elif link >= 0:
                pb.changeDynamics(body, link, localInertiaDiagonal=child_inertia, physicsClientId=c)
        pb.changeDynamics(body, -1, localInertiaDiagonal=palm_in[2], physicsClientId=c)
        if visual:
            for link, rgba in ((-1, _PALM_RGBA), (self._joints[0], _FINGER_RGBA), (self._joints[1], _FINGER_RGBA)):
                pb.changeVisualShape(body, link, rgbaColor=rgba, physicsClientId=c)
        return body

    @property
    def _links(self) -> list[int]:
        """The gripper's link indices: the palm (-1), the fingers (0, 1) and their child links."""
        return sorted(self._finger_of_link)

    def _build_table(self) -> int:
        """The table: a static box that collides with the object and never with the gripper, parked far
        below when a trial has none."""
        c = self.client
        half = [0.5 * FLOOR_SIZE, 0.5 * FLOOR_SIZE, TABLE_HALF_THICKNESS]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        table = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=[0.0, 0.0, PARKED],
                                   physicsClientId=c)
        for link in self._links:
            pb.setCollisionFilterPair(table, self.gripper, -1, link, 0, physicsClientId=c)
        return table

    def _build_floor(self) -> int:
        """The replays' checkered floor: a visual shape only (no collision shape, no mass), moved under the
        object when a frame is drawn; the texture is written once to the temporary folder."""
        c = self.client
        pixels = floor_texture()
        path = Path(tempfile.gettempdir()) / f"dexsim-floor-{hashlib.sha256(pixels.tobytes()).hexdigest()[:12]}.png"
        if not path.exists():
            tmp = path.with_name(f".{path.name}.{os.getpid()}.png")
            imageio.imwrite(tmp, pixels)
            tmp.replace(path)
        h = 0.5 * FLOOR_SIZE
        vertices = [[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]]
        shape = pb.createVisualShape(pb.GEOM_MESH, vertices=vertices, indices=[0, 1, 2, 0, 2, 3],
                                     uvs=[[0, 0], [1, 0], [1, 1], [0, 1]], normals=[[0, 0, 1]] * 4,
                                     physicsClientId=c)
        floor = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape,
                                   basePosition=[0.0, 0.0, -10.0], physicsClientId=c)
        texture = pb.loadTexture(str(path), physicsClientId=c)
        pb.changeVisualShape(floor, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=c)
        return floor

    def _park(self) -> None:
        """Move the object far from the gripper and run collision detection, so Bullet drops their
        contact manifold: restoreState does not, and a reused manifold's cached impulses and friction
        anchors made a trial depend on the one before it."""
        c = self.client
        pb.resetBasePositionAndOrientation(self.object, [0.0, 0.0, 100.0], [0, 0, 0, 1], physicsClientId=c)
        pb.resetBasePositionAndOrientation(self.gripper, [0.0, 0.0, -100.0], [0, 0, 0, 1], physicsClientId=c)
        pb.performCollisionDetection(physicsClientId=c)

    def reset(self, object_pose, gripper_pose, friction, grip_force, table=None):
        c = self.client
        pb.restoreState(self._state_id, physicsClientId=c)
        self._park()
        # The object's pieces keep Bullet's margin outside the true surface (unless inset): it rests that high.
        height = PARKED if table is None else float(table) - self._margin - TABLE_HALF_THICKNESS
        pb.resetBasePositionAndOrientation(self._table, [0.0, 0.0, height], [0, 0, 0, 1], physicsClientId=c)
        self._grip_force = float(grip_force)
        pb.changeConstraint(self._gear, gearRatio=-1, maxForce=10.0 * self._grip_force, erp=0.2, physicsClientId=c)
        mu = float(friction)
        pb.changeDynamics(self.object, -1, lateralFriction=mu,
                          spinningFriction=contact_torsion(self.spec, self.config, mu), physicsClientId=c)
        # Bullet multiplies the two bodies' coefficients: the table's makes the product table_friction.
        pb.changeDynamics(self._table, -1, lateralFriction=self.config.table_friction / max(mu, 1e-6),
                          physicsClientId=c)
        pos, quat = _pos_quat(object_pose @ self._inertial)
        pb.resetBasePositionAndOrientation(self.object, pos, quat, physicsClientId=c)
        pb.resetBaseVelocity(self.object, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        pos, quat = _pos_quat(gripper_pose)
        pb.resetBasePositionAndOrientation(self.gripper, pos, quat, physicsClientId=c)
        pb.resetBaseVelocity(self.gripper, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for joint in self._joints:
            pb.resetJointState(self.gripper, joint, 0.0, 0.0, physicsClientId=c)
        self._target.jump(*_pos_quat(gripper_pose))
        self._move_palm_constraint(self._target.pos, self._target.quat)
        self.set_gravity(False)
        self.set_fingers(False)
        self._force = np.zeros(3)
        pb.performCollisionDetection(physicsClientId=c)

    def set_gravity(self, on):
        pb.setGravity(0, 0, -GRAVITY if on else 0.0, physicsClientId=self.client)

    def set_palm_target(self, pose):
        self._target.set(pose[:3, 3], self._target_quat(pose[:3, :3]))

    def _move_palm_constraint(self, pos: np.ndarray, quat: np.ndarray) -> None:
        pb.changeConstraint(self._palm_constraint, jointChildPivot=pos.tolist(), jointChildFrameOrientation=quat.tolist(),
                            maxForce=self.config.bullet.palm_max_force, physicsClientId=self.client)

    def set_fingers(self, closing):
        c, spec = self.client, self.spec
        for joint in self._joints:
            if closing:
                pb.setJointMotorControl2(self.gripper, joint, pb.POSITION_CONTROL, targetPosition=spec.half_travel,
                                         maxVelocity=spec.closing_speed, force=self._grip_force, physicsClientId=c)
            else:
                pb.setJointMotorControl2(self.gripper, joint, pb.VELOCITY_CONTROL, targetVelocity=0.0,
                                         force=self._grip_force, physicsClientId=c)

    def set_object_force(self, force):
        self._force = np.asarray(force, dtype=float).copy()

    def step(self, n):
        c = self.client
        push = bool(np.any(self._force))
        ramp = self._target.substeps(n)
        for k in range(n):
            if ramp is not None:
                self._move_palm_constraint(ramp[0][k], ramp[1][k])
            if push:
                # Bullet clears external forces after every step.
                com, _ = pb.getBasePositionAndOrientation(self.object, physicsClientId=c)
                pb.applyExternalForce(self.object, -1, self._force.tolist(), com, pb.WORLD_FRAME, physicsClientId=c)
            pb.stepSimulation(physicsClientId=c)

    def state(self) -> EngineState:
        c = self.client
        pos, quat = pb.getBasePositionAndOrientation(self.object, physicsClientId=c)
        obj_pose = _matrix(pos, quat) @ self._inertial_inv
        lin, ang = pb.getBaseVelocity(self.object, physicsClientId=c)
        palm = _matrix(*pb.getBasePositionAndOrientation(self.gripper, physicsClientId=c))
        q = [s[0] for s in pb.getJointStates(self.gripper, list(self._joints), physicsClientId=c)]
        opening = self.spec.max_opening - float(q[0] + q[1])
        pads = np.zeros(2, dtype=bool)
        touching = False
        penetration = 0.0
        for point in pb.getContactPoints(self.gripper, self.object, physicsClientId=c):
            distance = point[8]
            if distance < TOUCH_DISTANCE:
                touching = True
                finger = self._finger_of_link.get(point[3], -1)
                if finger >= 0:
                    pads[finger] = True
                penetration = max(penetration, -distance - self._margin)
        return EngineState(obj_pose, np.array([*lin, *ang]), palm, opening, pads, touching, penetration)

    def contacts(self):
        # The points state() counts as touching, on the object's surface (Bullet's positionOnB).
        points = [p for p in pb.getContactPoints(self.gripper, self.object, physicsClientId=self.client)
                  if p[8] < TOUCH_DISTANCE]
        return (np.array([p[6] for p in points], dtype=float).reshape(-1, 3),
                np.array([self._finger_of_link.get(p[3], -1) for p in points], dtype=int))

    def clearances(self, reach):
        c = self.client
        gaps = np.full(3, float(reach))
        for point in pb.getClosestPoints(self.gripper, self.object, float(reach), physicsClientId=c):
            part = self._finger_of_link.get(point[3], -1)
            k = 2 if part < 0 else part
            # Reported gaps are short of the true ones by the margins (the side of caution here).
            gaps[k] = min(gaps[k], max(0.0, float(point[8])))
        return gaps

    def shift_gripper(self, offset, closing):
        c = self.client
        pos, quat = pb.getBasePositionAndOrientation(self.gripper, physicsClientId=c)
        linear, angular = pb.getBaseVelocity(self.gripper, physicsClientId=c)
        pb.resetBasePositionAndOrientation(self.gripper, (np.asarray(pos) + offset).tolist(), quat, physicsClientId=c)
        pb.resetBaseVelocity(self.gripper, linear, angular, physicsClientId=c)
        if closing:
            states = pb.getJointStates(self.gripper, list(self._joints), physicsClientId=c)
            for joint, (q, speed, *_) in zip(self._joints, states):
                pb.resetJointState(self.gripper, joint, q + closing, speed, physicsClientId=c)
        self._target.shift(np.asarray(offset, dtype=float))
        self._move_palm_constraint(self._target.pos, self._target.quat)

    def fingerprint(self):
        # Bullet reports back only some engine parameters, so those it was given are recorded too.
        c = self.client
        bodies = {name: [pb.getDynamicsInfo(body, link, physicsClientId=c) for link in links]
                  for name, body, links in (("object", self.object, (-1,)), ("gripper", self.gripper, self._links))}
        # The gripper's shapes: type, dimensions, mesh file, local frame (the first two fields are ids).
        shapes = [[list(d[2:]) for d in pb.getCollisionShapeData(self.gripper, link, physicsClientId=c)]
                  for link in self._links]
        record = {"engine": pb.getPhysicsEngineParameters(physicsClientId=c), "set": self._parameters,
                  "bodies": bodies, "shapes": shapes, "grip_force": self._grip_force}
        return hashlib.sha256(json.dumps(record, sort_keys=True, default=repr).encode()).hexdigest()

    def render(self, width, height, view: View):
        if self._floor is None:
            raise RuntimeError("this PyBullet scene was built without visual=True: it has no scenery to render")
        c = self.client
        look_at = [float(v) for v in view.look_at]
        floor = -10.0 if view.floor_height is None else float(view.floor_height)
        pb.resetBasePositionAndOrientation(self._floor, [look_at[0], look_at[1], floor], [0, 0, 0, 1],
                                           physicsClientId=c)
        matrix = pb.computeViewMatrixFromYawPitchRoll(look_at, view.distance, view.azimuth - 90.0, view.elevation,
                                                      0.0, 2, physicsClientId=c)
        proj = pb.computeProjectionMatrixFOV(FOVY, width / height, 0.01, 5.0, physicsClientId=c)
        img = pb.getCameraImage(width, height, matrix, proj, renderer=pb.ER_TINY_RENDERER,
                                lightDirection=view.light_direction().tolist(), lightColor=[1.0, 1.0, 1.0],
                                lightAmbientCoeff=LIGHT_AMBIENT, lightDiffuseCoeff=LIGHT_DIFFUSE,
                                lightSpecularCoeff=LIGHT_SPECULAR, shadow=1, physicsClientId=c)
        rgb = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))[..., :3].copy()
        # TinyRenderer clears to white: paint the pixels no body covers in the common background.
        empty = np.reshape(np.asarray(img[4]), (height, width)) < 0
        rgb[empty] = (np.asarray(BACKGROUND) * 255).round().astype(np.uint8)
        return rgb

    def close(self):
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

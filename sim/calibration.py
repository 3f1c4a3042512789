"""Friction calibration: a block on a tilted finger pad slips at atan(mu) when the engine's
effective object-finger friction is the draw's mu.

The gripper is held open with pad 0's inner face turned up and tilted by
theta from horizontal; a small cube object rests on it. The cube stays when
tan(theta) < mu and slides down the pad when tan(theta) > mu. This exercises
the very code that sets friction in a trial (Engine.reset), on the real
finger geometry, so it checks each engine's friction-combination rule.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from planning.mesh import PrepareConfig, PreparedObject, prepare_mesh
from planning.sdf import SdfConfig
from sim.engine import Engine, invert
from sim.gripper import GripperSpec

# Start the cube this far into the pad (m) so that it is in contact from the first step.
_PRESS = 2e-4


def calibration_cube(spec: GripperSpec, side: float | None = None) -> PreparedObject:
    """A cube (default: 70 % of the pad width) prepared for the spec's opening."""
    side = side or 0.7 * min(spec.pad_size[1], spec.pad_size[2])
    config = PrepareConfig(gripper_width=spec.max_opening, sdf=SdfConfig(resolution=24))
    return prepare_mesh(trimesh.creation.box((side, side, side)), "calibration_cube", config)


def tilted_pad_poses(spec: GripperSpec, side: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """(gripper pose, cube pose) (4, 4) for a pad tilted by ``tilt`` rad: pad 0's face normal (gripper +x)
    is tilted from world up, downhill is gripper -z (towards the palm), the cube sits face-down on the pad
    with room to slide."""
    s, c = math.sin(tilt), math.cos(tilt)
    x = np.array([-s, 0.0, c])
    z = np.array([c, 0.0, s])
    y = np.cross(z, x)
    gripper = np.eye(4)
    gripper[:3, :3] = np.column_stack([x, y, z])
    gripper[:3, 3] = [0.0, 0.0, 0.5]
    face = -0.5 * spec.max_opening
    local = np.eye(4)
    tip = spec.pad_size[2] - spec.palm_clearance
    local[:3, 3] = [face + 0.5 * side - _PRESS, 0.0, tip - 0.5 * side]
    return gripper, gripper @ local


def slide_distance(engine: Engine, spec: GripperSpec, cube: PreparedObject, friction: float, tilt: float,
                   duration: float = 1.0) -> float:
    """How far (m) the cube moves along the pad in ``duration`` s on a pad tilted by ``tilt`` rad."""
    side = float(cube.extents[0])
    gripper, start = tilted_pad_poses(spec, side, tilt)
    engine.reset(start, gripper, friction)
    engine.set_fingers(False)
    engine.set_gravity(True)
    steps = max(1, int(round(duration / engine.timestep)))
    engine.step(steps)
    s = engine.state()
    before = invert(gripper) @ start
    after = invert(s.palm_pose) @ s.object_pose
    return float(abs(after[2, 3] - before[2, 3]))


def critical_tilt(engine: Engine, spec: GripperSpec, cube: PreparedObject, friction: float,
                  angles: np.ndarray, slip: float = 0.002, duration: float = 1.0) -> float:
    """The smallest tilt (rad) among ``angles`` at which the cube slides more than ``slip`` m (NaN if none)."""
    for a in np.sort(np.asarray(angles, dtype=float)):
        if slide_distance(engine, spec, cube, friction, a, duration) > slip:
            return float(a)
    return float("nan")

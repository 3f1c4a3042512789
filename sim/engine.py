"""What a physics engine offers the trial protocol: one object and one gripper, reset per trial, stepped.

An engine holds one scene (one object, one gripper) built once. The trial
protocol (sim.trial) drives it only through this interface, so the protocol,
its timing and its outcome rules are the same code for every engine.
Poses are (4, 4) homogeneous transforms in the world frame, where the object
nominally sits at the identity (its principal frame); world z is up.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


# One look for both engines' replays (RGB in [0, 1]): a flat background, a checkered floor
# (visual only: nothing collides with it), and a key light above and behind the camera with
# the same ambient, diffuse and specular shares in both renderers.
BACKGROUND = (0.86, 0.88, 0.91)
FLOOR_COLOURS = ((0.55, 0.57, 0.60), (0.70, 0.72, 0.75))
FLOOR_SQUARE = 0.05          # m, one checker square
FLOOR_SIZE = 2.0             # m, the floor's side
LIGHT_AMBIENT = 0.45
LIGHT_DIFFUSE = 0.55
LIGHT_SPECULAR = 0.05
FOVY = 45.0                  # degrees, the vertical field of view
# The table's half thickness (m), and where it waits in a trial without one (world z, m).
TABLE_HALF_THICKNESS = 0.01
PARKED = -10.0


@dataclass(frozen=True)
class View:
    """What a rendered frame shows: an orbit camera looking at ``look_at`` (3,) (world, m) from ``distance`` m at
    ``azimuth`` and ``elevation`` (degrees, MuJoCo's convention: elevation < 0 looks down), and the floor's
    height (world z, m; None: no floor)."""

    look_at: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float
    floor_height: float | None = None

    def forward(self) -> np.ndarray:
        """The camera's viewing direction (3,), a unit vector in the world frame."""
        az, el = np.radians(self.azimuth), np.radians(self.elevation)
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])

    def light_direction(self) -> np.ndarray:
        """Unit vector (3,) from the scene towards the key light: above the camera, behind it and to its left, so
        the faces the camera sees are lit whatever the view."""
        f = self.forward()
        left = np.cross([0.0, 0.0, 1.0], f)
        n = np.linalg.norm(left)
        left = left / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
        d = -0.6 * f + 0.4 * left + np.array([0.0, 0.0, 1.0])
        return d / np.linalg.norm(d)


def floor_texture(pixels_per_square: int = 16) -> np.ndarray:
    """The floor's checkerboard (H, W, 3) uint8 covering FLOOR_SIZE with FLOOR_SQUARE squares."""
    n = int(round(FLOOR_SIZE / FLOOR_SQUARE))
    cells = (np.add.outer(np.arange(n), np.arange(n)) % 2).astype(int)
    colours = (np.asarray(FLOOR_COLOURS) * 255).round().astype(np.uint8)
    return np.repeat(np.repeat(colours[cells], pixels_per_square, axis=0), pixels_per_square, axis=1)


@dataclass(frozen=True)
class EngineState:
    """A snapshot of the scene.

    object_pose, palm_pose: (4, 4) world poses (the palm frame is the gripper frame).
    object_velocity: (6,) linear (m/s) and angular (rad/s) velocity in the world frame.
    opening: gap between the pad faces (m). pad_contact: (2,) bool, each pad
    touching the object. gripper_contact: any part of the gripper touching it.
    penetration: deepest gripper-object overlap (m, >= 0). warning: the
    engine's own report of numerical trouble ("" if none).
    """

    object_pose: np.ndarray
    object_velocity: np.ndarray
    palm_pose: np.ndarray
    opening: float
    pad_contact: np.ndarray
    gripper_contact: bool
    penetration: float
    warning: str = ""

    @property
    def finite(self) -> bool:
        # A sum is finite exactly when every term is (short of overflow, far past any bound here): one
        # check, read every control period.
        return math.isfinite(float(self.object_pose.sum()) + float(self.object_velocity.sum())
                             + float(self.palm_pose.sum()) + self.opening)


class Engine(ABC):
    """One engine's scene of one object and the gripper."""

    name: str
    timestep: float

    @abstractmethod
    def reset(self, object_pose: np.ndarray, gripper_pose: np.ndarray, friction: float, grip_force: float,
              table: float | None = None) -> None:
        """Start a trial: object at object_pose, gripper open at gripper_pose (palm target there too),
        everything at rest, gravity off, no external force, object-finger friction ``friction``, the
        fingers' force limit ``grip_force`` (N per finger) for this trial, and a table whose top is at
        world z = ``table`` (m; None: no table). The table touches the object only (SimConfig.table_friction),
        never the gripper."""

    @abstractmethod
    def set_gravity(self, on: bool) -> None:
        """Gravity (world -z, 9.81 m/s^2) on the object; the gripper is always gravity-compensated."""

    @abstractmethod
    def set_palm_target(self, pose: np.ndarray) -> None:
        """Where the palm is driven to (4, 4): the target moves there from where it was at a constant rate
        over the next step(n), so the palm is never jerked by a jump of its target (see TargetRamp)."""

    @abstractmethod
    def set_fingers(self, closing: bool) -> None:
        """Close at the spec's speed, force-limited at the trial's grip force, or stop (hold position)."""

    @abstractmethod
    def set_object_force(self, force: np.ndarray) -> None:
        """An external force (3,) N at the object's centre of mass, world frame, until changed."""

    @abstractmethod
    def step(self, n: int) -> None:
        """Advance n timesteps."""

    @abstractmethod
    def state(self) -> EngineState:
        """The current snapshot."""

    def contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """The gripper's contact points with the object now, the ones state() counts as touching: positions
        (n, 3) in the world frame (m) and the gripper body each is on (n,) int (0, 1: the -x, +x finger;
        -1: the palm). Engines that can tell implement it (both bundled ones do)."""
        raise NotImplementedError(f"{type(self).__name__} does not report contact points")

    def clearances(self, reach: float) -> np.ndarray:
        """The gaps (3,) (m) between the object and finger 0, finger 1 and the palm, on the engine's own
        collision shapes, each capped at ``reach`` (0 where they touch). The default, for an engine that
        cannot measure them, is no gap at all: a trial then simulates every step of its free travel."""
        return np.zeros(3)

    def shift_gripper(self, offset: np.ndarray, closing: float) -> None:
        """Move the gripper through free space without stepping: the palm and its target by ``offset`` (3,)
        (world, m), each finger ``closing`` m further closed (its servo's set point with it), every velocity
        as it was, the object left as it is. Only called where clearances() shows room for the move."""
        raise NotImplementedError(f"{type(self).__name__} cannot move its gripper without stepping")

    @abstractmethod
    def fingerprint(self) -> str:
        """A digest (hex) of every number the engine simulates the current trial with: the compiled model
        and its options (MuJoCo), or the physics parameters and every body's dynamics (PyBullet). Two
        settings that give the same digest after the same reset simulate the same thing."""

    @abstractmethod
    def render(self, width: int, height: int, view: View) -> np.ndarray:
        """An off-screen RGB frame (height, width, 3) uint8 of the scene as ``view`` sees it, in the common look
        (BACKGROUND, the floor, the light); needs an engine built with visual=True for the floor."""

    @abstractmethod
    def close(self) -> None:
        """Free the engine's resources."""


class TargetRamp:
    """A palm target that moves from where it was to where it was last set, linearly in position and by
    normalised linear interpolation of its quaternion (any component order), over the substeps of one
    step(n) call.

    Why: the protocol updates the target once per control period (20 ms). A target that jumps
    by a lift's 5 mm per period makes the palm's constraint (MuJoCo's weld, Bullet's fixed
    constraint) jerk it at tens of m/s^2 every period, and an object whose friction would carry
    the lift's real acceleration slipped by 5-20 mm.
    """

    def __init__(self) -> None:
        self.pos = np.zeros(3)
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._from: tuple[np.ndarray, np.ndarray] | None = None

    def jump(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Put the target at (pos (3,), quat (4,)) at once (at a reset)."""
        self.pos, self.quat = np.asarray(pos, dtype=float).copy(), np.asarray(quat, dtype=float).copy()
        self._from = None

    def set(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """The next target (pos (3,), quat (4,)), reached at the end of the next step(n)."""
        quat = np.asarray(quat, dtype=float)
        if quat @ self.quat < 0:              # the same rotation, on the near side of the double cover
            quat = -quat
        if self._from is None:
            self._from = (self.pos, self.quat)
        self.pos, self.quat = np.asarray(pos, dtype=float).copy(), quat.copy()

    def shift(self, offset: np.ndarray) -> None:
        """Translate the target, and where it ramps from, by ``offset`` (3,) m."""
        self.pos = self.pos + offset
        if self._from is not None:
            self._from = (self._from[0] + offset, self._from[1])

    def substeps(self, n: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The targets at the ends of the n substeps of this step, positions (n, 3) and unit quaternions
        (n, 4), or None if the target stands still."""
        if self._from is None:
            return None
        (p0, q0), self._from = self._from, None
        if np.array_equal(p0, self.pos) and np.array_equal(q0, self.quat):
            return None
        s = (np.arange(1, n + 1) / n)[:, None]
        quats = (1.0 - s) * q0 + s * self.quat
        return (1.0 - s) * p0 + s * self.pos, quats / np.linalg.norm(quats, axis=1, keepdims=True)


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse (4, 4) of a rigid transform (4, 4)."""
    out = np.empty((4, 4))
    rt = pose[:3, :3].T
    out[:3, :3] = rt
    out[:3, 3] = -rt @ pose[:3, 3]
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


class QuatCache:
    """quat_xyzw of the last rotation asked for, kept: the palm's target keeps its rotation through most
    of a trial, and the conversion is read every control period."""

    def __init__(self) -> None:
        self._rot = np.full((3, 3), np.nan)
        self._quat = np.zeros(4)

    def __call__(self, rot: np.ndarray) -> np.ndarray:
        if not (rot == self._rot).all():
            self._rot, self._quat = np.array(rot, dtype=float), quat_xyzw(rot)
        return self._quat.copy()


def quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) as (x, y, z, w) of a rotation matrix (3, 3), Shepperd's method.

    Hand-written because scipy's Rotation costs about 50 us a call, and the
    trial loop converts poses a few hundred times per trial.
    """
    m = rot
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


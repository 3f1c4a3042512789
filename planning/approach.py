"""Approach directions a parallel-jaw gripper can reach without hitting the object.

A grasp (x, v) fixes the jaws' line but not the rotation of the gripper about
it. The simulators execute the gripper's real boxes (two pads and a palm),
so a grasp whose every approach drives the palm or a pad into the object
cannot be executed at all. This module picks, per grasp, the approach that
keeps the open gripper farthest from the object, by sampling the boxes'
volumes against the SDF at a ring of rotations about the axis.

Gripper frame (as in planning.grasp and sim.gripper): x = closing axis,
z = approach (fingers point along +z), origin = grasp centre; the open pads'
inner faces at x = -/+ width / 2, the pads running along z from the palm's
face at z = -palm_clearance to their tips at pad_length - palm_clearance; the
palm spans both pads behind that face, palm_thickness deep.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.mesh import PreparedObject


@dataclass(frozen=True)
class JawGeometry:
    """Box sizes (m) of the gripper's pads (thickness along x, width along y, length
    along z), the distance from the grasp centre back to the palm's face, and the palm's
    depth along z. The defaults are the bundled PR2 profile's (assets/grippers/pr2.toml)."""

    pad_thickness: float = 0.008
    pad_width: float = 0.022
    pad_length: float = 0.055
    palm_clearance: float = 0.035
    palm_thickness: float = 0.030

    def __post_init__(self) -> None:
        if min(self.pad_thickness, self.pad_width, self.pad_length, self.palm_clearance, self.palm_thickness) <= 0:
            raise ValueError("jaw geometry sizes must be positive")
        if self.palm_clearance >= self.pad_length:
            raise ValueError("palm_clearance must be shorter than the pads")


def _box_grid(center: np.ndarray, size: np.ndarray, counts: tuple[int, int, int]) -> np.ndarray:
    axes = [np.linspace(c - s / 2, c + s / 2, n) for c, s, n in zip(center, size, counts)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def gripper_points(width: float, jaws: JawGeometry, spacing: float = 0.015) -> np.ndarray:
    """Points (P, 3) filling the open gripper's pads and palm, in the gripper frame (m),
    at most ``spacing`` apart along each box side."""
    def counts(size):
        return tuple(max(2, int(np.ceil(s / spacing)) + 1) for s in size)
    pad = np.array([jaws.pad_thickness, jaws.pad_width, jaws.pad_length])
    offset = 0.5 * width + 0.5 * jaws.pad_thickness
    pad_z = 0.5 * jaws.pad_length - jaws.palm_clearance
    palm = np.array([width + 2 * jaws.pad_thickness, jaws.pad_width, jaws.palm_thickness])
    palm_centre = np.array([0.0, 0.0, -jaws.palm_clearance - 0.5 * jaws.palm_thickness])
    return np.concatenate([_box_grid(np.array([-offset, 0, pad_z]), pad, counts(pad)),
                           _box_grid(np.array([offset, 0, pad_z]), pad, counts(pad)),
                           _box_grid(palm_centre, palm, counts(palm))])


def clearance(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, approaches: np.ndarray,
              width: float, jaws: JawGeometry) -> np.ndarray:
    """Smallest signed distance (m) from the open gripper's sampled volume to the object,
    per grasp and approach: centers, axes (..., 3); approaches (..., 3) orthogonal to the
    axes. Negative means the gripper starts inside the object."""
    pts = gripper_points(width, jaws)
    x = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    z = approaches / np.linalg.norm(approaches, axis=-1, keepdims=True)
    y = np.cross(z, x)
    world = (centers[..., None, :] + pts[:, 0, None] * x[..., None, :] + pts[:, 1, None] * y[..., None, :]
             + pts[:, 2, None] * z[..., None, :])
    return obj.sdf(world).min(axis=-1)


def choose_approaches(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, preferred: np.ndarray,
                      width: float, jaws: JawGeometry, n_angles: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """For K grasps, the approach (K, 3) among ``n_angles`` rotations of ``preferred`` about
    each axis that maximises clearance (the preferred one on ties), and that clearance (K,)
    in m. The largest clearance leaves the most room for the gripper's pose noise."""
    v = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    u = preferred - np.einsum("ki,ki->k", preferred, v)[:, None] * v
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    w = np.cross(v, u)
    theta = 2.0 * np.pi * np.arange(n_angles) / n_angles
    cands = np.cos(theta)[None, :, None] * u[:, None] + np.sin(theta)[None, :, None] * w[:, None]   # (K, A, 3)
    k = len(centers)
    gaps = clearance(obj, np.repeat(centers[:, None], n_angles, 1), np.repeat(v[:, None], n_angles, 1),
                     cands, width, jaws)                                                              # (K, A)
    best = np.argmax(gaps, axis=1)
    return cands[np.arange(k), best], gaps[np.arange(k), best]

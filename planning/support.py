"""What holds the object before the grasp: nothing (Dex-Net 1.0's floating object), or a table.

On a table the object rests in its most probable stable pose (trimesh's quasi-static drop model on
the convex hull, at the object's centre of mass): the principal frame turned by that pose's rotation
in the world, z up. Each draw perturbs the object and the gripper as always (planning.noise), the
whole scene turned with it; the table's top then lies under the object's lowest point, so the object
rests on it however the draw turned it. The gripper may not go through the table: its open boxes,
swept over the approach (planning.approach.gripper_boxes), must stay above the top, as they must stay
out of the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from planning.approach import JawGeometry, gripper_boxes
from planning.mesh import PreparedObject

# "none": the object floats, gravity off until the load (the paper's protocol); "table": it rests in its
# stable pose on a table, gravity on throughout.
SUPPORTS = ("none", "table")
# The gripper's boxes must stay this far (m) above the table's top.
TABLE_CLEARANCE = 0.001


@dataclass(frozen=True)
class StablePose:
    """A resting pose on a table: rotation (3, 3) of the principal frame in the world (z up), and the
    probability of landing in it when dropped at random."""

    rotation: np.ndarray
    probability: float


def stable_pose(obj: PreparedObject) -> StablePose:
    """The object's most probable stable pose on a flat table (ties: trimesh's first, deterministic)."""
    transforms, probabilities = trimesh.poses.compute_stable_poses(obj.mesh, center_mass=obj.mass.com)
    return StablePose(np.asarray(transforms[0][:3, :3], dtype=float), float(probabilities[0]))


def hull_vertices(obj: PreparedObject) -> np.ndarray:
    """(V, 3) the convex hull's vertices in the principal frame: all a table's height depends on."""
    return np.asarray(obj.mesh.convex_hull.vertices, dtype=float)


def table_heights(hull: np.ndarray, object_poses: np.ndarray) -> np.ndarray:
    """The table's top (world z, m) under each of N object poses (N, 4, 4): the hull's lowest point."""
    z = np.einsum("nj,vj->nv", object_poses[:, 2, :3], hull) + object_poses[:, 2, 3][:, None]
    return z.min(axis=1)


def table_clear(width: float, jaws: JawGeometry, gripper_poses: np.ndarray, heights: np.ndarray,
                clearance: float = TABLE_CLEARANCE) -> np.ndarray:
    """(N,) bool: the open gripper's boxes (swept over jaws' approach standoff) at N world poses (N, 4, 4)
    stay ``clearance`` above tables whose tops are at ``heights`` (N,)."""
    centres, halves = gripper_boxes(width, jaws)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = (centres[:, None, :] + signs[None] * halves[:, None, :]).reshape(-1, 3)       # (C, 3) gripper frame
    z = np.einsum("nj,cj->nc", gripper_poses[:, 2, :3], corners) + gripper_poses[:, 2, 3][:, None]
    return z.min(axis=1) > np.asarray(heights) + clearance


def world_poses(world: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) turned into the world by rotations (N, 3, 3): [W 0; 0 1] @ local."""
    out = np.array(local, dtype=float)
    out[:, :3, :] = np.einsum("nij,njk->nik", world, out[:, :3, :])
    return out

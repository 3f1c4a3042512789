"""Approach directions a parallel-jaw gripper can reach without hitting the object.

A grasp (x, v) fixes the jaws' line but not the rotation of the gripper about
it. The simulators execute the gripper's real boxes (two pads and a palm),
so a grasp whose every approach drives the palm or a pad into the object
cannot be executed at all. This module decides whether the open gripper's
boxes stay clear of the object by a margin (a branch and bound on the SDF)
and picks, per grasp, the approach that keeps them farthest, from a ring of
rotations about the axis.

Gripper frame (as in planning.grasp and sim.gripper): x = closing axis,
z = approach (fingers point along +z), origin = grasp centre; the open pads'
inner faces at x = -/+ width / 2, the pads running along z from the palm's
face at z = -palm_clearance to their tips at pad_length - palm_clearance; the
palm spans both pads behind that face, palm_thickness deep. A pad may start
pad_offset in front of the palm's face, a stem box joining it to the palm
(JawGeometry).

The simulators start the open gripper ``approach_standoff`` behind the grasp
pose and move it in along the approach axis (z). The boxes checked here are
the volume the open gripper sweeps on the way in: the pads at the grasp pose
(stretched back to the palm's face when they start in front of it) and the
palm stretched back by the standoff (behind the palm's face the pads' sweep
lies inside the palm's). So a grasp clear here can be approached
without touching the object, and its pregrasp pose is clear too.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from planning.mesh import PreparedObject


# How far (m) behind the grasp pose the simulators start the open gripper (sim.config.ProtocolConfig).
DEFAULT_APPROACH_STANDOFF = 0.06


# A box as six numbers (m): centre (x, y, z) and half sizes (x, y, z), in the gripper frame.
Box = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class JawGeometry:
    """Box sizes (m) of the gripper's pads (thickness along x, width along y, length
    along z), the distance from the grasp centre back to the palm's face, the palm's
    depth along z, and the approach standoff: how far back along z the gripper starts
    (the checked volume is swept over it; 0: the grasp pose alone). The defaults are
    the bundled PR2 profile's (assets/grippers/pr2.toml) and the simulators' standoff.

    A gripper built from a robot file (sim.gripper) has a body that three boxes do not
    describe: ``palm_boxes`` (fixed to the hand) and ``finger_boxes`` (the -x finger's,
    x measured from its pad face at x = 0, so the finger lies at x <= 0; the +x finger is
    its mirror image) then replace the pad and palm boxes of the clearance check, each
    swept back over the standoff. The pad fields still describe the pad's contact face:
    its width, its length, and palm_clearance, from the grasp centre back to the face's
    near end.

    ``pad_offset`` (sim.gripper.GripperSpec's): the pads' near ends lie that far in front
    of the palm's face (0: at it), and a stem box joins each pad to the palm: the pad's
    width, its back flush with the pad's, its inner face ``stem_recess`` behind the pad
    face. The grasp centre lies on the pads: pad_offset < palm_clearance < pad_offset +
    pad_length."""

    pad_thickness: float = 0.008
    pad_width: float = 0.022
    pad_length: float = 0.055
    palm_clearance: float = 0.035
    palm_thickness: float = 0.030
    approach_standoff: float = DEFAULT_APPROACH_STANDOFF
    palm_boxes: tuple[Box, ...] = ()
    finger_boxes: tuple[Box, ...] = ()
    pad_offset: float = 0.0
    stem_recess: float = 0.0

    def __post_init__(self) -> None:
        if min(self.pad_thickness, self.pad_width, self.pad_length, self.palm_clearance, self.palm_thickness) <= 0:
            raise ValueError("jaw geometry sizes must be positive")
        if not self.pad_offset < self.palm_clearance < self.pad_offset + self.pad_length:
            raise ValueError("palm_clearance must lie between pad_offset and pad_offset + pad_length (the grasp "
                             "centre on the pads)")
        if self.pad_offset > 0 and not 0 < self.stem_recess < self.pad_thickness:
            raise ValueError(f"stem_recess must be positive and less than the pad's thickness, got {self.stem_recess}")
        if self.approach_standoff < 0:
            raise ValueError(f"approach_standoff must be non-negative, got {self.approach_standoff}")
        if bool(self.palm_boxes) != bool(self.finger_boxes):
            raise ValueError("palm_boxes and finger_boxes are given together or not at all")
        for box in (*self.palm_boxes, *self.finger_boxes):
            if len(box) != 6 or min(box[3:]) <= 0:
                raise ValueError(f"a box is a centre and three positive half sizes, got {box}")

    def at_pose(self) -> "JawGeometry":
        """The same boxes at the grasp pose alone (no approach swept)."""
        return dataclasses.replace(self, approach_standoff=0.0)


def gripper_boxes(width: float, jaws: JawGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Centres (B, 3) and half sizes (B, 3) of the open gripper's boxes in the gripper frame (m):
    the -x pad, the +x pad and the palm (B = 3), the palm stretched back by the approach standoff
    (the volume swept on the way in); with a pad_offset also the -x and the +x stem (B = 5), the
    pads stretched back by the standoff up to the palm's face; or, for explicit boxes, the -x
    finger's, the +x finger's and the palm's, each stretched back by the standoff."""
    if jaws.finger_boxes:
        finger = np.asarray(jaws.finger_boxes, dtype=float)
        near = finger.copy()
        near[:, 0] -= 0.5 * width
        far = near * np.array([-1.0, 1, 1, 1, 1, 1])
        boxes = np.concatenate([near, far, np.asarray(jaws.palm_boxes, dtype=float)])
        boxes[:, 2] -= 0.5 * jaws.approach_standoff
        boxes[:, 5] += 0.5 * jaws.approach_standoff
        return boxes[:, :3], boxes[:, 3:]
    offset = 0.5 * width + 0.5 * jaws.pad_thickness
    # A pad in front of the palm sweeps the space in front of its stem on the way in.
    back = min(jaws.approach_standoff, jaws.pad_offset)
    pad_z = 0.5 * (jaws.pad_length - back) - jaws.palm_clearance + jaws.pad_offset
    pad_half = 0.5 * np.array([jaws.pad_thickness, jaws.pad_width, jaws.pad_length + back])
    palm_half = 0.5 * np.array([width + 2 * jaws.pad_thickness, jaws.pad_width,
                                jaws.palm_thickness + jaws.approach_standoff])
    centres = np.array([[-offset, 0.0, pad_z], [offset, 0.0, pad_z],
                        [0.0, 0.0, -jaws.palm_clearance - palm_half[2]]])
    if jaws.pad_offset <= 0:
        return centres, np.stack([pad_half, pad_half, palm_half])
    stem_x = offset + 0.5 * jaws.stem_recess
    stem_z = 0.5 * jaws.pad_offset - jaws.palm_clearance
    stem_half = 0.5 * np.array([jaws.pad_thickness - jaws.stem_recess, jaws.pad_width, jaws.pad_offset])
    centres = np.concatenate([centres, [[-stem_x, 0.0, stem_z], [stem_x, 0.0, stem_z]]])
    return centres, np.stack([pad_half, pad_half, palm_half, stem_half, stem_half])


@functools.lru_cache(maxsize=16)
def _initial_cells(width: float, jaws: JawGeometry, side: float) -> tuple[np.ndarray, np.ndarray]:
    """The boxes cut into cells no longer than ``side``: centres (C, 3) and half sizes (C, 3)
    (read-only: one gripper's cells serve every clearance check, a few hundred per object)."""
    centres, halves = gripper_boxes(width, jaws)
    cells_c, cells_h = [], []
    for c, h in zip(centres, halves):
        n = np.maximum(1, np.ceil(2 * h / side)).astype(int)
        step = 2 * h / n
        grid = np.stack(np.meshgrid(*[(np.arange(k) + 0.5) * s - hh for k, s, hh in zip(n, step, h)],
                                    indexing="ij"), axis=-1).reshape(-1, 3)
        cells_c.append(c + grid)
        cells_h.append(np.broadcast_to(step / 2, grid.shape))
    centres, halves = np.concatenate(cells_c), np.concatenate(cells_h)
    centres.setflags(write=False)
    halves.setflags(write=False)
    return centres, halves


_CHILD_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def clear_of(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, approaches: np.ndarray,
             width: float, jaws: JawGeometry, margin: float, resolution: float = 0.0005,
             chunk: int = 2000) -> np.ndarray:
    """Whether the open gripper's boxes stay at least ``margin`` (m) from the object, per
    grasp and approach: centers, axes (..., 3); approaches (..., 3) orthogonal to the axes.
    A negative margin tolerates that much penetration.

    Branch and bound on the SDF, which is 1-Lipschitz: a cell of circumradius r whose
    centre is at distance f holds no point closer than f - r, so it is safe when
    f - r >= margin and a violation when f < margin; otherwise it is split into eight,
    down to cells of radius ``resolution`` (treated as safe: the answer errs by at
    most that much). Work stays near the threshold, so deciding is cheap.
    """
    shape = np.broadcast_shapes(centers.shape, axes.shape, approaches.shape)[:-1]
    c = np.broadcast_to(centers, (*shape, 3)).reshape(-1, 3)
    x = np.broadcast_to(axes, (*shape, 3)).reshape(-1, 3)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.broadcast_to(approaches, (*shape, 3)).reshape(-1, 3)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    frames = np.stack([x, np.cross(z, x), z], axis=1)                       # (N, 3 axes, 3)
    cell_c, cell_h = _initial_cells(width, jaws, side=0.016)
    cell_r = np.linalg.norm(cell_h, axis=1)
    ok = np.ones(len(c), dtype=bool)
    for start in range(0, len(c), chunk):
        ids = np.arange(start, min(start + chunk, len(c)))
        inst = np.repeat(ids, len(cell_c))
        loc = np.tile(cell_c, (len(ids), 1))
        half = np.tile(cell_h, (len(ids), 1))
        r = np.tile(cell_r, len(ids))
        while len(inst):
            f = obj.sdf(c[inst] + np.einsum("ni,nij->nj", loc, frames[inst]))
            ok[inst[f < margin]] = False
            split = ok[inst] & (f - r < margin) & (r > resolution)
            # Halving a cell halves its circumradius exactly (powers of two scale without rounding).
            half, r = half[split] / 2, np.repeat(r[split] / 2, 8)
            inst = np.repeat(inst[split], 8)
            loc = (loc[split][:, None, :] + _CHILD_SIGNS[None] * half[:, None, :]).reshape(-1, 3)
            half = np.repeat(half, 8, axis=0)
    return ok.reshape(shape)


# The clearance levels (m) choose_approaches ranks approaches by, best first.
CLEARANCE_LEVELS = (0.010, 0.005, 0.002, 0.0)


def clearance_reference(obj: PreparedObject, center: np.ndarray, axis: np.ndarray, approach: np.ndarray,
                        width: float, jaws: JawGeometry, spacing: float = 0.001) -> float:
    """Slow reference for :func:`clear_of`, one grasp: the minimum of the SDF over a dense
    grid (``spacing`` apart, faces included) filling each box (m)."""
    x = axis / np.linalg.norm(axis)
    z = approach / np.linalg.norm(approach)
    frame = np.stack([x, np.cross(z, x), z])
    best = np.inf
    for c, h in zip(*gripper_boxes(width, jaws)):
        axes = [np.linspace(cc - hh, cc + hh, int(np.ceil(2 * hh / spacing)) + 1) for cc, hh in zip(c, h)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        best = min(best, float(obj.sdf(center + pts @ frame).min()))
    return best


def choose_approaches(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, preferred: np.ndarray,
                      width: float, jaws: JawGeometry, n_angles: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """For K grasps, the approach (K, 3) among ``n_angles`` rotations of ``preferred`` about
    each axis that keeps the open gripper farthest from the object, and that clearance
    (K,) in m, as the highest of CLEARANCE_LEVELS it reaches (-inf: none; the gripper
    starts in the object at every rotation). Ties go to the rotation nearest ``preferred``;
    the largest clearance leaves the most room for the gripper's pose noise."""
    v = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    u = preferred - np.einsum("ki,ki->k", preferred, v)[:, None] * v
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    w = np.cross(v, u)
    # Rotations ordered by distance from the preferred one: 0, +1, -1, +2, -2, ...
    steps = np.array([0] + [s * k for k in range(1, n_angles // 2 + 1) for s in (1, -1)])[:n_angles]
    theta = 2.0 * np.pi * steps / n_angles
    cands = np.cos(theta)[None, :, None] * u[:, None] + np.sin(theta)[None, :, None] * w[:, None]   # (K, A, 3)
    k = len(centers)
    level = np.full((k, n_angles), -np.inf)
    for margin in CLEARANCE_LEVELS:
        # Only grasps that have not yet reached a higher level need checking, and of their
        # rotations, in order, only up to the first that reaches this one: the answer is the
        # first maximum. (A rotation that passes by grazing the object, as the swept palm does
        # along the lego's faces, is refined down to the resolution: the costliest check, and
        # now made once per grasp.)
        rows = np.flatnonzero(~np.isfinite(level).any(axis=1))
        for angle in range(n_angles):
            if not rows.size:
                break
            passed = clear_of(obj, centers[rows], v[rows], cands[rows, angle], width, jaws, margin)
            level[rows[passed], angle] = margin
            rows = rows[~passed]
    best = np.argmax(level, axis=1)                 # first maximum: the rotation nearest the preferred one
    return cands[np.arange(k), best], level[np.arange(k), best]

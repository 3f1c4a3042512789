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
        finger = _merge_near_duplicates(np.asarray(jaws.finger_boxes, dtype=float))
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


# Boxes whose faces all lie within this (m) of each other's are one box, their bounding box: a robot
# file's mirrored collision meshes give the Franka finger each of its slabs twice, 0.2 mm apart, and
# checking both doubles the search's work near the object for nothing its 0.5 mm resolution can tell.
_DUPLICATE_TOLERANCE = 2e-4


def _merge_near_duplicates(boxes: np.ndarray) -> np.ndarray:
    """Boxes (B, 6) (centre, half sizes) with each group of near-duplicates replaced by its bounding box
    (which holds them all, so a clear verdict stays a guarantee); order kept, first of a group first."""
    lo, hi = boxes[:, :3] - boxes[:, 3:], boxes[:, :3] + boxes[:, 3:]
    out, used = [], np.zeros(len(boxes), dtype=bool)
    for i in range(len(boxes)):
        if used[i]:
            continue
        same = ~used & (np.abs(lo - lo[i]).max(axis=1) <= _DUPLICATE_TOLERANCE) \
            & (np.abs(hi - hi[i]).max(axis=1) <= _DUPLICATE_TOLERANCE)
        used |= same
        a, b = lo[same].min(axis=0), hi[same].max(axis=0)
        out.append(np.concatenate([(a + b) / 2, (b - a) / 2]))
    return np.array(out)


def _cells(width: float, jaws: JawGeometry, side: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The boxes cut into cells no longer than ``side``: centres (C, 3), half sizes (C, 3), and where
    each lies (C, 4) int: its box and its index along x, y, z in that box's grid."""
    centres, halves = gripper_boxes(width, jaws)
    cells_c, cells_h, where = [], [], []
    for b, (c, h) in enumerate(zip(centres, halves)):
        n = np.maximum(1, np.ceil(2 * h / side)).astype(int)
        step = 2 * h / n
        grid = np.stack(np.meshgrid(*[(np.arange(k) + 0.5) * s - hh for k, s, hh in zip(n, step, h)],
                                    indexing="ij"), axis=-1).reshape(-1, 3)
        index = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), axis=-1).reshape(-1, 3)
        cells_c.append(c + grid)
        cells_h.append(np.broadcast_to(step / 2, grid.shape))
        where.append(np.column_stack([np.full(len(grid), b), index]))
    return np.concatenate(cells_c), np.concatenate(cells_h), np.concatenate(where)


def _covered(centres: np.ndarray, halves: np.ndarray, box: np.ndarray, box_c: np.ndarray,
             box_h: np.ndarray) -> np.ndarray:
    """Which cells (C,) lie wholly inside a larger box than their own (ties: an earlier one), whose own
    cells check that volume: a many-box gripper's boxes overlap (the Franka hand's slabs, each swept back
    over the approach, mostly do), and each would otherwise search the overlap again. Larger boxes come
    first, so every removed cell's volume lies in a box whose cells are kept or lie in a larger one in
    turn: the kept cells still fill the gripper. Boxes that do not overlap (a box gripper's) lose none."""
    volume = np.prod(2 * box_h, axis=1)
    rank = np.empty(len(volume), dtype=int)
    rank[np.lexsort((np.arange(len(volume)), -volume))] = np.arange(len(volume))
    lo, hi = box_c - box_h, box_c + box_h
    inside = ((centres - halves)[:, None, :] >= lo[None]).all(axis=-1) & \
        ((centres + halves)[:, None, :] <= hi[None]).all(axis=-1)
    return (inside & (rank[None, :] < rank[box][:, None])).any(axis=1)


def _groups(centres: np.ndarray, halves: np.ndarray, where: np.ndarray, size: int):
    """Cells grouped by ``size`` x ``size`` x ``size`` blocks of their box's grid: the group of each
    cell (C,), and each group's centre (G, 3) and the radius (G,) of a ball holding all its cells."""
    key = np.column_stack([where[:, 0], where[:, 1:] // size])
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    lo = np.full((group.max() + 1, 3), np.inf)
    hi = np.full((group.max() + 1, 3), -np.inf)
    np.minimum.at(lo, group, centres - halves)
    np.maximum.at(hi, group, centres + halves)
    middle = (lo + hi) / 2
    radius = np.zeros(len(middle))
    np.maximum.at(radius, group, np.linalg.norm(centres - middle[group], axis=1) + np.linalg.norm(halves, axis=1))
    return group, middle, radius


def _fall(radius: np.ndarray, outside: np.ndarray, lipschitz: float) -> np.ndarray:
    """How far the SDF can fall from a ball's centre to any point of it (m), for balls of ``radius`` whose
    centres lie ``outside`` beyond the grid box. The field is the interpolated value at the nearest
    point of the box (changing by at most ``lipschitz`` per m) plus the distance to the box; moving by
    (dq along the box, dd away from it), dq^2 + dd^2 <= radius^2 (projection onto a convex set) and
    dd <= outside (the distance stays >= 0), so the fall is the largest lipschitz dq + dd under both."""
    unconstrained = radius / np.sqrt(lipschitz ** 2 + 1)
    dd = np.minimum(outside, unconstrained)
    return lipschitz * np.sqrt(np.maximum(radius ** 2 - dd ** 2, 0.0)) + dd


def _members(group: np.ndarray, member_group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For blocks ``group`` of the cells and the finer partition ``member_group`` of them (each finer
    part inside one block): each block's finer parts, as offsets (G + 1,) into a list of them."""
    pairs = np.unique(np.column_stack([group, member_group]), axis=0)
    offsets = np.searchsorted(pairs[:, 0], np.arange(group.max() + 2))
    return offsets, pairs[:, 1]


def _expand(inst: np.ndarray, g: np.ndarray, offsets: np.ndarray, members: np.ndarray):
    """Pairs (pose, block) as pairs (pose, member) for every member of each block (CSR ``offsets``)."""
    counts = offsets[g + 1] - offsets[g]
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(inst, counts), members[np.repeat(offsets[g], counts) + within]


_CHILD_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
# Blocks of first cells (4 x 4 x 4, then 2 x 2 x 2 of a box's grid) looked at as one ball first: a block
# whose ball is clear by the margin, by a bound on how fast the field can change that holds for the field
# as it is (SignedDistanceField.lipschitz: 1.3 to 3 on the bundled objects, not the 1 the search assumes of
# its cells), holds only cells the search would find clear at once, so its cells are not looked at. Most
# of a gripper is far from the object.
_BLOCKS = (4, 2)
# The first cells that remain are looked at in rounds, nearest the grasp centre first, so that a pose in
# collision (most of a many-box gripper's poses on most objects) is found after a few look-ups: each round
# takes these many of every pose's cells more.
_ROUNDS = (64, 512)
# SDF look-ups at a time, at most (memory: a few dozen bytes each).
_POINTS = 1_000_000


def _round_of(centres: np.ndarray) -> np.ndarray:
    """Each first cell's round (C,): the cells nearest the grasp centre first (the object is there, so a
    pose in collision shows it there most often), then a wider ring, then the rest."""
    order = np.argsort(np.linalg.norm(centres, axis=1), kind="stable")
    out = np.full(len(centres), len(_ROUNDS))
    for r, end in reversed(list(enumerate(np.cumsum(_ROUNDS)))):
        out[order[:end]] = r
    return out


class _Clearance:
    """The branch and bound of :func:`clear_of` for many poses, split so that several margins reuse
    its first step. The first cells (the boxes cut into cells of at most 16 mm; a cell inside a larger
    box left to that box's cells) are looked at once per pose (first_cells): a pose in collision is
    given up at its first cell that shows it, a block of cells clear as a whole is passed over. Then,
    for each margin, a pose with a first cell closer than the margin is in violation, and the others
    refine the first cells within reach of it (refine). For boxes that do not overlap (a box gripper)
    the verdicts are exactly those of the plain search, margin by margin; overlapping boxes check
    their overlap once, which can change a verdict only within the search's resolution (on the
    poses tests/test_approach.py tries, none changes)."""

    def __init__(self, obj: PreparedObject, centers, axes, approaches, width: float, jaws: JawGeometry,
                 lowest: float, highest: float, resolution: float):
        shape = np.broadcast_shapes(centers.shape, axes.shape, approaches.shape)[:-1]
        self.shape, self.obj, self.resolution, self.lowest = shape, obj, resolution, lowest
        self.c = np.broadcast_to(centers, (*shape, 3)).reshape(-1, 3)
        x = np.broadcast_to(axes, (*shape, 3)).reshape(-1, 3)
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
        z = np.broadcast_to(approaches, (*shape, 3)).reshape(-1, 3)
        z = z / np.linalg.norm(z, axis=-1, keepdims=True)
        self.frames = np.stack([x, np.cross(z, x), z], axis=1)                       # (N, 3 axes, 3)
        self.cell_c, self.cell_h, where = _cells(width, jaws, side=0.016)
        keep = ~_covered(self.cell_c, self.cell_h, where[:, 0], *gripper_boxes(width, jaws))
        self.cell_c, self.cell_h, where = self.cell_c[keep], self.cell_h[keep], where[keep]
        self.cell_r = np.linalg.norm(self.cell_h, axis=1)
        groups = [_groups(self.cell_c, self.cell_h, where, size) for size in _BLOCKS]
        self.blocks = [(middle, radius) for _, middle, radius in groups]
        # What each block holds: the finer blocks inside it, and the finest blocks' cells (CSR lists).
        members = [g for g, _, _ in groups[1:]] + [np.arange(len(self.cell_c))]
        self.inside = [_members(coarse, fine) for (coarse, _, _), fine in zip(groups, members)]
        self.first_cells(lowest, highest)

    def _sdf(self, inst: np.ndarray, loc: np.ndarray) -> np.ndarray:
        """The SDF at points ``loc`` (P, 3) of the gripper frames of poses ``inst`` (P,)."""
        out = np.empty(len(inst))
        for start in range(0, len(inst), _POINTS):
            sl = slice(start, start + _POINTS)
            out[sl] = self.obj.sdf(self.c[inst[sl]] + np.einsum("ni,nij->nj", loc[sl], self.frames[inst[sl]]))
        return out

    def _open_cells(self, ids: np.ndarray, highest: float) -> tuple[np.ndarray, np.ndarray]:
        """(pose, cell) pairs of poses ``ids`` whose cells are not all clear by ``highest`` as a block."""
        inst, g = np.repeat(ids, len(self.blocks[0][0])), np.tile(np.arange(len(self.blocks[0][0])), len(ids))
        # At least 1: a block clear by this bound then holds only cells clear by the search's own test.
        lipschitz = max(1.0, self.obj.sdf.lipschitz(self.lowest))
        for (middle, radius), inside in zip(self.blocks, self.inside):
            points = self.c[inst] + np.einsum("ni,nij->nj", middle[g], self.frames[inst])
            f, outside = self.obj.sdf(points), self.obj.sdf.outside(points)
            keep = f - _fall(radius[g], outside, lipschitz) < highest
            inst, g = _expand(inst[keep], g[keep], *inside)
        return inst, g

    def first_cells(self, lowest: float, highest: float) -> None:
        """Look at every pose's first cells: ``closest`` (N,), the smallest SDF at a first cell's centre
        (-inf: some centre is closer than ``lowest``, the pose is in violation at every margin; a
        cell of a block clear by ``highest`` counts as clear), and the first cells a margin up to
        ``highest`` may need to refine (within reach: f - r < highest), as (pose, cell, f) triples.
        First a sparse sample of every pose's cells (a pose in collision is most often found there),
        then the blocks of the poses that remain, then their open cells in rounds."""
        n = len(self.c)
        self.closest = np.full(n, np.inf)
        rounds = _round_of(self.cell_c)
        probe = np.flatnonzero(rounds == 0)
        empty = np.zeros(0, dtype=int)
        near = [(empty, empty, np.zeros(0))]
        chunk = max(1, _POINTS // len(self.cell_c))
        alive = np.zeros(n, dtype=bool)
        for start in range(0, n, chunk):
            ids = np.arange(start, min(start + chunk, n))
            alive[ids] = True
            inst0, cell0 = np.repeat(ids, len(probe)), np.tile(probe, len(ids))
            f0 = self._sdf(inst0, self.cell_c[cell0])
            alive[inst0[f0 < lowest]] = False
            inst, cell = self._open_cells(ids[alive[ids]], highest)
            keep = rounds[cell] > 0
            order = np.argsort(rounds[cell[keep]], kind="stable")
            inst, cell = inst[keep][order], cell[keep][order]
            f = np.full(len(inst), np.inf)
            bounds = np.searchsorted(rounds[cell], np.arange(1, len(_ROUNDS) + 2))
            for lo, hi in zip(bounds[:-1], bounds[1:]):
                todo = lo + np.flatnonzero(alive[inst[lo:hi]])
                f[todo] = self._sdf(inst[todo], self.cell_c[cell[todo]])
                alive[inst[todo[f[todo] < lowest]]] = False
            inst, cell, f = np.concatenate([inst0, inst]), np.concatenate([cell0, cell]), np.concatenate([f0, f])
            np.minimum.at(self.closest, inst, f)
            self.closest[ids[~alive[ids]]] = -np.inf
            pick = alive[inst] & (f - self.cell_r[cell] < highest)
            near.append((inst[pick], cell[pick], f[pick]))
        self.near_inst, self.near_cell, self.near_f = (np.concatenate(a) for a in zip(*near))

    def refine(self, poses: np.ndarray, margin: float) -> np.ndarray:
        """Whether each of ``poses`` (flat indices) is clear by ``margin`` (bool, same length)."""
        ok = np.zeros(len(self.c), dtype=bool)
        ok[poses] = self.closest[poses] >= margin
        pick = ok[self.near_inst] & (self.near_f - self.cell_r[self.near_cell] < margin) \
            & (self.cell_r[self.near_cell] > self.resolution)
        inst, cell = self.near_inst[pick], self.near_cell[pick]
        half = self.cell_h[cell] / 2
        inst = np.repeat(inst, 8)
        loc = (self.cell_c[cell][:, None, :] + _CHILD_SIGNS[None] * half[:, None, :]).reshape(-1, 3)
        half = np.repeat(half, 8, axis=0)
        while len(inst):
            f = self._sdf(inst, loc)
            ok[inst[f < margin]] = False
            r = np.linalg.norm(half, axis=1)
            split = ok[inst] & (f - r < margin) & (r > self.resolution)
            half = half[split] / 2
            inst = np.repeat(inst[split], 8)
            loc = (loc[split][:, None, :] + _CHILD_SIGNS[None] * half[:, None, :]).reshape(-1, 3)
            half = np.repeat(half, 8, axis=0)
        return ok[poses]


def clear_of(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, approaches: np.ndarray,
             width: float, jaws: JawGeometry, margin: float, resolution: float = 0.0005) -> np.ndarray:
    """Whether the open gripper's boxes stay at least ``margin`` (m) from the object, per
    grasp and approach: centers, axes (..., 3); approaches (..., 3) orthogonal to the axes.
    A negative margin tolerates that much penetration.

    Branch and bound on the SDF, which is 1-Lipschitz: a cell of circumradius r whose
    centre is at distance f holds no point closer than f - r, so it is safe when
    f - r >= margin and a violation when f < margin; otherwise it is split into eight,
    down to cells of radius ``resolution`` (treated as safe: the answer errs by at
    most that much). Work stays near the threshold, so deciding is cheap; a pose in
    violation is given up as soon as one of its first cells shows it (:class:`_Clearance`).
    """
    search = _Clearance(obj, centers, axes, approaches, width, jaws, margin, margin, resolution)
    return search.refine(np.arange(len(search.c)), margin).reshape(search.shape)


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
    # One search for every level: each rotation's first cells are looked at once.
    search = _Clearance(obj, centers[:, None], v[:, None], cands, width, jaws, min(CLEARANCE_LEVELS),
                        max(CLEARANCE_LEVELS), 0.0005)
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
            passed = search.refine(rows * n_angles + angle, margin)
            level[rows[passed], angle] = margin
            rows = rows[~passed]
    best = np.argmax(level, axis=1)                 # first maximum: the rotation nearest the preferred one
    return cands[np.arange(k), best], level[np.arange(k), best]

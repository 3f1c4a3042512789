"""Grasps in and out: read and write any planner's grasps in the object file's frame.

Frames. A grasps file holds gripper poses (4 x 4, or position + quaternion)
in the *object file's frame*: the mesh file's own axes and origin, in
metres at the object's true size (file coordinates times
``PreparedObject.unit_scale``; for URDF and MJCF objects the root link's or
body's frame). dexsim plans in the principal frame; ``PreparedObject.transform``
maps the one to the other (any rescale included: grasps scale with the object).

The gripper frame in a file is described by a :class:`GripperFrame`:

* ``center`` (dexsim's own, planning.grasp): origin at the grasp centre
  between the jaws, x the closing axis (jaw 1 at -w/2, jaw 2 at +w/2), z the
  approach (the fingers point along +z), y = z x x.
* ``franka_hand`` (ACRONYM, Contact-GraspNet, GraspGen): the Franka hand
  frame, the same axes (fingers at x = +-w/2, approach +z) but the origin at
  the hand's base, 0.1034 m behind the grasp centre along z (Franka's
  flange-to-TCP distance, the ``gripper_depth`` of Contact-GraspNet and
  GraspGen). The grasp centre is origin + 0.1034 z.

Any other convention is a GripperFrame(closing axis, approach axis, depth).

Layouts (docs/formats.md has the same):

* CSV: a header row, one grasp per row. Columns ``x, y, z`` (m) and either
  ``qw, qx, qy, qz`` (unit quaternion, scalar first, the gripper frame's
  orientation) or ``r00 ... r22`` (the rotation matrix, row-major);
  optional ``width`` (m); every other column is a per-grasp value (e.g.
  ``pf``). Leading ``# key: value`` lines give ``frame`` (a name above),
  ``closing``, ``approach``, ``depth``, ``object_file``, ``object_scale``.
* NPZ: ``poses`` (N, 4, 4), or ``position`` (N, 3) and ``quaternion``
  (N, 4, scalar first); optional ``width`` (N,); optional 0-d ``frame``,
  ``closing``, ``approach``, ``depth``, ``object_file``, ``object_scale``;
  every other (N,) array is a per-grasp value.
* JSON: ``{"format": "dexsim-grasps", "version": 1, "frame": ..., "closing",
  "approach", "depth", "object_file", "object_scale", "poses": [N x 4 x 4],
  "width": [N], "columns": {name: [N]}}``. ACRONYM's JSON (``transforms``,
  ``quality_flex_object_in_gripper``, ``object``, ``object_scale``) is read too.
* HDF5, ACRONYM's layout: ``grasps/transforms`` (N, 4, 4) in the
  franka_hand frame, ``grasps/qualities/<group>/<name>`` (N,) per-grasp
  values (ACRONYM's ``flex/object_in_gripper``, ...; dexsim writes its own
  under ``dexsim/``), ``object/file``, ``object/scale``, ``gripper/type``,
  ``gripper/configuration`` (ACRONYM: the finger position, half the
  opening). dexsim adds ``grasps/width`` (N,) and the frame as attributes
  of ``grasps/transforms`` (``frame``, ``closing``, ``approach``, ``depth``),
  which ACRONYM's own readers ignore.

Real trials. A file may also carry, per row, the object's pose when the
grasp was tried (CSV ``object_x, object_y, object_z`` and ``object_qw ...
object_qz`` or ``object_r00 ... object_r22``; NPZ/JSON ``object_poses``
(N, 4, 4); HDF5 ``grasps/object_poses``): the grasp poses are then in that
world frame, and the object's pose says how it stood to gravity. Real
outcomes are per-grasp columns (``success``: one trial's outcome, 0/1;
``success_rate`` with an optional ``trials`` count), and the object's mass
a key (CSV ``# object_mass: 0.003``, NPZ/JSON ``object_mass``, HDF5
``object/mass`` as ACRONYM writes it), in kg.

Checks: wrong shapes, NaN or infinite values, rotations that are not
orthonormal or are reflections, quaternions not of unit length, an object
scale other than the prepared object's, widths other than the gripper's
opening, and grasps whose centres lie far from the object (a frame or unit
mistake) are each reported in one line naming the file and the rows, never
accepted silently. Measured poses are a little off: rotations within
MEASURED_TOLERANCE of orthonormal and quaternions within it of unit length
are made exact (the nearest rotation) with a warning naming the rows and
the largest correction; beyond it they are refused.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from planning.errors import GraspFileError
from planning.grasp import GraspSet
from planning.mesh import PreparedObject

log = logging.getLogger(__name__)

FORMATS = {".csv": "csv", ".npz": "npz", ".json": "json", ".h5": "hdf5", ".hdf5": "hdf5"}
WIDTH_POLICIES = ("exact", "opening")
# Widths within this (m) of the gripper's opening are that opening: a file's rounding, or another model
# of the same hand (ACRONYM's Franka opens 0.08 m, the Franka URDF's fingers 0.07973 m).
WIDTH_TOLERANCE = 1e-3
# |R^T R - I| and | |q| - 1 | up to these are exact (float32 and 6-decimal text stay well inside) ...
_ORTHONORMAL_TOL = 1e-5
_UNIT_TOL = 1e-5
# ... up to this they are measured poses, made exact with a warning; beyond it, malformed.
MEASURED_TOLERANCE = 0.05
# Rows named in a message, at most.
_SHOW_ROWS = 5
_AXES = "xyz"


@dataclass(frozen=True)
class GripperFrame:
    """A file's gripper pose convention: which columns of the pose's rotation are the
    closing axis and the approach (axis indices 0, 1, 2 = x, y, z), and the distance
    depth (m) from the pose's origin to the grasp centre along the approach."""

    closing: int = 0
    approach: int = 2
    depth: float = 0.0
    name: str = "center"

    def __post_init__(self) -> None:
        if {self.closing, self.approach} - {0, 1, 2} or self.closing == self.approach:
            raise ValueError(f"closing and approach must be two different axes 0, 1, 2; got "
                             f"{self.closing}, {self.approach}")
        if not np.isfinite(self.depth):
            raise ValueError(f"depth must be finite, got {self.depth}")

    def to_dict(self) -> dict:
        return {"frame": self.name, "closing": self.closing, "approach": self.approach, "depth": self.depth}


CENTER = GripperFrame()
# ACRONYM's transforms are the Franka hand frame: TCP 0.1034 m along its z.
FRANKA_HAND = GripperFrame(0, 2, 0.1034, "franka_hand")
FRAMES = {"center": CENTER, "franka_hand": FRANKA_HAND}


def gripper_frame(name: str | GripperFrame) -> GripperFrame:
    """A GripperFrame by name ("center", "franka_hand"), or the frame itself."""
    if isinstance(name, GripperFrame):
        return name
    if name not in FRAMES:
        raise ValueError(f"unknown gripper frame {name!r} (known: {', '.join(FRAMES)})")
    return FRAMES[name]


@dataclass(frozen=True)
class GraspTable:
    """Grasps as a file holds them.

    poses: (N, 4, 4) gripper poses in the object file's frame (m), in ``frame``'s
    convention, or in the world frame of object_poses when given; widths: (N,) m,
    or None when the file has none; columns: {name: (N,)} per-grasp values (P_F,
    success, ids); object_file and object_scale: the mesh and the
    file-units-to-metres factor the grasps were made for, when the file says (""
    and None otherwise); object_poses: (N, 4, 4) the object file frame's pose in
    the world when each grasp was tried, or None; object_mass: kg, or None;
    notes: what reading had to correct (measured rotations made exact).
    """

    poses: np.ndarray
    widths: np.ndarray | None = None
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    frame: GripperFrame = CENTER
    object_file: str = ""
    object_scale: float | None = None
    object_poses: np.ndarray | None = None
    object_mass: float | None = None
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.poses)


@dataclass(frozen=True)
class ImportedGrasps:
    """Grasps read into an object's principal frame: the GraspSet (at the gripper's
    opening), the file's per-grasp columns, notes for the user, the object's
    orientation in the world per grasp ((K, 3, 3) rotations of the principal frame;
    None when the file gives no object poses) and the object's mass (kg, or None)."""

    grasps: GraspSet
    columns: dict[str, np.ndarray]
    notes: tuple[str, ...] = ()
    object_world: np.ndarray | None = None
    object_mass: float | None = None


def _rows(mask: np.ndarray) -> str:
    idx = np.flatnonzero(mask)
    shown = ", ".join(str(i) for i in idx[:_SHOW_ROWS])
    return f"row{'s' if len(idx) > 1 else ''} {shown}{', ...' if len(idx) > _SHOW_ROWS else ''}"


def check_table(table: GraspTable, source: str) -> None:
    """Raise GraspFileError (naming source and the rows) for a malformed table: shapes,
    non-finite values, rotations that are not proper orthonormal, a bad bottom row,
    column lengths."""
    poses = np.asarray(table.poses)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise GraspFileError(source, f"grasp poses have shape {poses.shape}, expected (N, 4, 4)")
    n = len(poses)
    if n == 0:
        raise GraspFileError(source, "no grasps in the file")
    _check_poses(poses, "grasp", source)
    if table.object_poses is not None:
        if np.shape(table.object_poses) != (n, 4, 4):
            raise GraspFileError(source, f"object poses have shape {np.shape(table.object_poses)}, expected ({n}, 4, 4)")
        _check_poses(np.asarray(table.object_poses), "object", source)
    if table.object_mass is not None and not (np.isfinite(table.object_mass) and table.object_mass > 0):
        raise GraspFileError(source, f"object_mass must be a positive number of kg, got {table.object_mass!r}")
    if table.widths is not None:
        widths = np.asarray(table.widths, dtype=float)
        if widths.shape != (n,):
            raise GraspFileError(source, f"widths have shape {widths.shape}, expected ({n},)")
        bad = ~np.isfinite(widths) | (widths <= 0)
        if bad.any():
            raise GraspFileError(source, f"{int(bad.sum())} of {n} widths are not positive numbers ({_rows(bad)})")
    for name, values in table.columns.items():
        if np.shape(values) != (n,):
            raise GraspFileError(source, f"column {name!r} has shape {np.shape(values)}, expected ({n},)")


def _check_poses(poses: np.ndarray, what: str, source: str) -> None:
    """Finite poses (N, 4, 4) ending in 0 0 0 1 with proper rotations, or GraspFileError naming the rows."""
    n = len(poses)
    bad = ~np.isfinite(poses).all(axis=(1, 2))
    if bad.any():
        raise GraspFileError(source, f"{int(bad.sum())} of {n} {what} poses have NaN or infinite values ({_rows(bad)})")
    bottom = np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) > 1e-6
    if bottom.any():
        raise GraspFileError(source, f"{int(bottom.sum())} of {n} {what} poses do not end in the row 0 0 0 1 "
                                     f"({_rows(bottom)})")
    error, det = _rotation_error(poses[:, :3, :3])
    bad = (error > _ORTHONORMAL_TOL) | (det < 0)
    if bad.any():
        worst = int(np.argmax(np.where(bad, error, -1.0)))
        raise GraspFileError(source, f"{int(bad.sum())} of {n} {what} rotations are not orthonormal right-handed "
                                     f"rotations ({_rows(bad)}; row {worst}: |R^T R - I| = {error[worst]:.2g}, "
                                     f"det {det[worst]:.3g}; measured poses within {MEASURED_TOLERANCE:g} are made "
                                     "exact, these are beyond it)")


def _rotation_error(rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """max |R^T R - I| and det R of rotations (N, 3, 3)."""
    return np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2)), np.linalg.det(rot)


def nearest_rotations(rot: np.ndarray) -> np.ndarray:
    """The proper rotations (N, 3, 3) nearest in the Frobenius norm to matrices (N, 3, 3) with a
    positive determinant: U V^T of their singular value decomposition (the orthogonal polar factor)."""
    u, _, vt = np.linalg.svd(rot)
    return u @ vt


def _repair_rotations(poses: np.ndarray | None, what: str) -> tuple[np.ndarray | None, str]:
    """Measured poses: rotations within MEASURED_TOLERANCE of orthonormal (and proper) replaced by the
    nearest rotation; a note naming the rows and the largest correction ("" if none needed it)."""
    if poses is None or np.ndim(poses) != 3 or np.shape(poses)[1:] != (4, 4) or not np.isfinite(poses).all():
        return poses, ""                          # check_table names the problem
    error, det = _rotation_error(poses[:, :3, :3])
    fix = (error > _ORTHONORMAL_TOL) & (error <= MEASURED_TOLERANCE) & (det > 0)
    if not fix.any():
        return poses, ""
    out = np.array(poses, dtype=float)
    exact = nearest_rotations(out[fix, :3, :3])
    moved = np.abs(exact - out[fix, :3, :3]).max(axis=(1, 2))
    out[fix, :3, :3] = exact
    return out, (f"{int(fix.sum())} of {len(out)} {what} rotations were {error[fix].max():.2g} off orthonormal, as "
                 f"measured poses are ({_rows(fix)}); each replaced by its nearest rotation (largest change of an "
                 f"entry {moved.max():.2g})")


def _third(closing: int, approach: int) -> int:
    return 3 - closing - approach


def _orthonormal_axes(rot: np.ndarray, frame: GripperFrame) -> tuple[np.ndarray, np.ndarray]:
    """Closing axes and approaches (N, 3) from rotations (N, 3, 3): the closing column
    normalised, the approach column made orthogonal to it (within tolerance already)."""
    x = rot[:, :, frame.closing]
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    z = rot[:, :, frame.approach]
    z = z - np.einsum("ni,ni->n", z, x)[:, None] * x
    return x, z / np.linalg.norm(z, axis=1, keepdims=True)


def _poses(origins: np.ndarray, closing: np.ndarray, approach: np.ndarray, frame: GripperFrame) -> np.ndarray:
    """(N, 4, 4) poses whose rotation has closing and approach in frame's columns and the
    third column completing a right-handed frame."""
    n = len(origins)
    pose = np.zeros((n, 4, 4))
    pose[:, :3, frame.closing] = closing
    pose[:, :3, frame.approach] = approach
    t = _third(frame.closing, frame.approach)
    pose[:, :3, t] = np.cross(pose[:, :3, (t + 1) % 3], pose[:, :3, (t + 2) % 3])
    pose[:, :3, 3] = origins
    pose[:, 3, 3] = 1.0
    return pose


def from_grasp_set(grasps: GraspSet, obj: PreparedObject, frame: GripperFrame | str = CENTER,
                   columns: dict[str, np.ndarray] | None = None) -> GraspTable:
    """dexsim's grasps (principal frame) as a GraspTable in the object file's frame.

    grasps: K grasps of ``obj``; frame: the convention to write; columns:
    per-grasp values (K,) to carry along (P_F, outcomes, grasp ids).
    """
    frame = gripper_frame(frame)
    to_principal = np.asarray(obj.transform, dtype=float)
    to_file = np.linalg.inv(to_principal)
    rot = to_principal[:3, :3] / obj.rescale               # the rotation part, without the rescale
    centres = grasps.centers @ to_file[:3, :3].T + to_file[:3, 3]
    axes = grasps.axes / np.linalg.norm(grasps.axes, axis=1, keepdims=True)
    approaches = grasps.approaches - np.einsum("ni,ni->n", grasps.approaches, axes)[:, None] * axes
    approaches /= np.linalg.norm(approaches, axis=1, keepdims=True)
    closing_f, approach_f = axes @ rot, approaches @ rot    # R^T v for each row
    origins = centres - frame.depth * approach_f
    cols = {k: np.asarray(v) for k, v in (columns or {}).items()}
    return GraspTable(_poses(origins, closing_f, approach_f, frame), np.full(len(grasps), float(grasps.width)),
                      cols, frame, obj.source, obj.unit_scale)


def to_grasp_set(table: GraspTable, obj: PreparedObject, source: str = "<memory>",
                 width_policy: str = "exact", width_tolerance: float = WIDTH_TOLERANCE) -> ImportedGrasps:
    """A GraspTable in the object file's frame as dexsim grasps of ``obj`` (principal frame).

    width_policy: "exact" refuses widths other than the gripper's opening
    (``obj.gripper_width``, within width_tolerance m); "opening" evaluates them
    from the full opening, as dexsim's jaws always start, with a note.
    Raises GraspFileError for malformed tables, an object scale other than
    obj's, widths (with "exact"), or grasps that are mostly far from the object.
    """
    if width_policy not in WIDTH_POLICIES:
        raise ValueError(f"width_policy must be one of {', '.join(WIDTH_POLICIES)}, got {width_policy!r}")
    check_table(table, source)
    n = len(table)
    notes = []
    if table.object_scale is not None and not np.isclose(table.object_scale, obj.unit_scale, rtol=1e-9, atol=0):
        raise GraspFileError(source, f"the grasps are for the mesh at scale {table.object_scale:.6g} (file units to "
                                     f"metres), but the object was prepared at scale {obj.unit_scale:.6g}; "
                                     f"prepare it with --scale {table.object_scale:.6g}")
    width = obj.gripper_width
    if table.widths is not None:
        off = np.abs(np.asarray(table.widths, dtype=float) - width) > width_tolerance
        if off.any():
            w = np.asarray(table.widths)[off]
            span = f"{w.min():.4g} m" if w.min() == w.max() else f"{w.min():.4g} to {w.max():.4g} m"
            message = (f"{int(off.sum())} of {n} grasps have width {span} ({_rows(off)}), not the gripper's "
                       f"{width:.4g} m opening (within {width_tolerance * 1e3:g} mm)")
            if width_policy == "exact":
                raise GraspFileError(source, f"{message}; dexsim's jaws close from the full opening: use the "
                                             "gripper the grasps were planned for, or evaluate them from the "
                                             "full opening (width policy 'opening')")
            notes.append(f"{message}: evaluated from the full opening")
    poses = np.asarray(table.poses, dtype=float)
    to_principal = np.asarray(obj.transform, dtype=float)
    rot = to_principal[:3, :3] / obj.rescale               # the file-to-principal rotation, without the rescale
    object_world = None
    if table.object_poses is not None:
        # Poses in the world of the real trials: the grasp relative to the object, and the principal
        # frame's orientation in that world (how the object stood to gravity).
        objects = np.asarray(table.object_poses, dtype=float)
        poses = np.linalg.inv(objects) @ poses
        object_world = objects[:, :3, :3] @ rot.T
        notes.append(f"{n} grasps given in the world frame of their object poses: the object's orientation in "
                     "each trial is kept (gravity as it was)")
    closing_f, approach_f = _orthonormal_axes(poses[:, :3, :3], table.frame)
    centres_f = poses[:, :3, 3] + table.frame.depth * approach_f
    centres = centres_f @ to_principal[:3, :3].T + to_principal[:3, 3]
    grasps = GraspSet(centres, closing_f @ rot.T, approach_f @ rot.T, float(width))
    far = obj.sdf(centres) > width
    if far.mean() > 0.5:
        raise GraspFileError(source, f"{int(far.sum())} of {n} grasp centres lie more than {width * 1e3:.0f} mm from "
                                     f"the object ({_rows(far)}): are the grasps in the mesh file's frame, in "
                                     f"metres, with the {table.frame.name} gripper frame?")
    if far.any():
        notes.append(f"{int(far.sum())} of {n} grasp centres lie more than {width * 1e3:.0f} mm from the object "
                     f"({_rows(far)})")
    return ImportedGrasps(grasps, dict(table.columns), (*table.notes, *notes), object_world, table.object_mass)


# ---------------------------------------------------------------- files

def _format(path: Path, format: str | None) -> str:
    if format is not None:
        if format not in FORMATS.values():
            raise ValueError(f"format must be one of {', '.join(sorted(set(FORMATS.values())))}, got {format!r}")
        return format
    try:
        return FORMATS[path.suffix.lower()]
    except KeyError:
        raise GraspFileError(path, f"unknown grasps format {path.suffix!r} (expected "
                                   f"{', '.join(FORMATS)})") from None


def _frame_from(meta: dict, default: GripperFrame) -> GripperFrame:
    """The gripper frame a file's metadata states (name, or closing/approach/depth), else default."""
    name = str(meta.get("frame") or "")
    base = FRAMES.get(name, default)
    try:
        if any(k in meta for k in ("closing", "approach", "depth")):
            return GripperFrame(int(meta.get("closing", base.closing)), int(meta.get("approach", base.approach)),
                                float(meta.get("depth", base.depth)), name or "custom")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"bad gripper frame {meta} ({exc})") from None
    if name and name not in FRAMES:
        raise ValueError(f"unknown gripper frame {name!r} without closing, approach and depth "
                         f"(known: {', '.join(FRAMES)})")
    return base


def _pose_from(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    n = len(position)
    poses = np.zeros((n, 4, 4))
    poses[:, :3, :3] = rotation
    poses[:, :3, 3] = position
    poses[:, 3, 3] = 1.0
    return poses


def _rotations_from_quaternions(q: np.ndarray, source: Path, what: str = "grasp") -> tuple[np.ndarray, str]:
    """(N, 3, 3) from unit quaternions (N, 4), scalar first, and a note naming the measured ones normalised
    (within MEASURED_TOLERANCE of unit length; "" if none); GraspFileError for bad ones."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise GraspFileError(source, f"{what} quaternions have shape {q.shape}, expected (N, 4)")
    off = np.abs(np.linalg.norm(q, axis=1) - 1.0)
    bad = ~np.isfinite(q).all(axis=1) | (off > MEASURED_TOLERANCE)
    if bad.any():
        raise GraspFileError(source, f"{int(bad.sum())} of {len(q)} {what} quaternions are not of unit length "
                                     f"({_rows(bad)}; expected qw, qx, qy, qz with qw^2 + qx^2 + qy^2 + qz^2 = 1, "
                                     f"within {MEASURED_TOLERANCE:g} for measured poses)")
    fix = off > _UNIT_TOL
    note = (f"{int(fix.sum())} of {len(q)} {what} quaternions were up to {off[fix].max():.2g} off unit length, as "
            f"measured poses are ({_rows(fix)}); normalised" if fix.any() else "")
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(), note


def _read_csv(path: Path, frame: GripperFrame | None) -> GraspTable:
    import pandas as pd

    meta, skip = {}, 0
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if not line.startswith("#"):
                    break
                skip += 1
                key, sep, value = line[1:].partition(":")
                if sep:
                    meta[key.strip()] = value.strip()
        df = pd.read_csv(path, skiprows=skip)
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise GraspFileError(path, f"not a readable CSV file ({exc})") from None
    cols = set(df.columns)
    notes = []
    try:
        poses, used = _csv_poses(df, "", path, notes)
        object_poses = None
        if "object_x" in cols:
            object_poses, object_used = _csv_poses(df, "object_", path, notes)
            used += object_used
        widths = df["width"].to_numpy(dtype=float) if "width" in cols else None
        mass = float(meta["object_mass"]) if meta.get("object_mass") else None
    except GraspFileError:
        raise
    except ValueError as exc:
        raise GraspFileError(path, f"non-numeric pose values ({exc})") from None
    used += ["width"] if widths is not None else []
    columns = {str(c): df[c].to_numpy() for c in df.columns if c not in used}
    return GraspTable(poses, widths, columns, frame or _frame_from(meta, CENTER), meta.get("object_file", ""),
                      float(meta["object_scale"]) if meta.get("object_scale") else None, object_poses, mass,
                      tuple(notes))


def _csv_poses(df, prefix: str, path: Path, notes: list[str]) -> tuple[np.ndarray, list[str]]:
    """Poses (N, 4, 4) from a CSV's <prefix>x, y, z and <prefix>qw ... qz (or r00 ... r22) columns, and the
    columns used; a note for measured quaternions normalised."""
    what = "object" if prefix else "grasp"
    xyz = [f"{prefix}{c}" for c in "xyz"]
    quat = [f"{prefix}q{c}" for c in "wxyz"]
    mat = [f"{prefix}r{i}{j}" for i in range(3) for j in range(3)]
    cols = set(df.columns)
    if not set(xyz) <= cols:
        raise GraspFileError(path, f"needs columns {', '.join(xyz)} and {', '.join(quat)} (or {mat[0]} ... {mat[-1]}); "
                                   f"found {', '.join(map(str, df.columns)) or 'none'}")
    position = df[xyz].to_numpy(dtype=float)
    if set(quat) <= cols:
        rotation, note = _rotations_from_quaternions(df[quat].to_numpy(dtype=float), path, what)
        notes += [note] if note else []
        return _pose_from(position, rotation), [*xyz, *quat]
    if set(mat) <= cols:
        return _pose_from(position, df[mat].to_numpy(dtype=float).reshape(-1, 3, 3)), [*xyz, *mat]
    raise GraspFileError(path, f"needs {what} orientations: columns {', '.join(quat)} or {mat[0]} ... {mat[-1]}")


def _scalar(value):
    value = np.asarray(value)
    return value.item() if value.ndim == 0 else value


def _read_npz(path: Path, frame: GripperFrame | None) -> GraspTable:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise GraspFileError(path, f"not a readable NPZ file ({exc})") from None
    meta_keys = ("frame", "closing", "approach", "depth", "object_file", "object_scale", "object_mass")
    meta = {k: _scalar(arrays[k]) for k in meta_keys if k in arrays}
    notes = []
    if "poses" in arrays:
        poses = np.asarray(arrays["poses"], dtype=float)
        used = {"poses"}
    elif "position" in arrays and "quaternion" in arrays:
        position = np.asarray(arrays["position"], dtype=float)
        if position.ndim != 2 or position.shape[1] != 3:
            raise GraspFileError(path, f"position has shape {position.shape}, expected (N, 3)")
        rotation, note = _rotations_from_quaternions(arrays["quaternion"], path)
        notes += [note] if note else []
        if len(rotation) != len(position):
            raise GraspFileError(path, f"{len(position)} positions but {len(rotation)} quaternions")
        poses, used = _pose_from(position, rotation), {"position", "quaternion"}
    else:
        raise GraspFileError(path, f"needs an array 'poses' (N, 4, 4), or 'position' and 'quaternion'; found "
                                   f"{', '.join(arrays) or 'none'}")
    widths = np.asarray(arrays["width"], dtype=float) if "width" in arrays else None
    object_poses = np.asarray(arrays["object_poses"], dtype=float) if "object_poses" in arrays else None
    used |= {"width", "object_poses", *meta_keys}
    columns = {k: v for k, v in arrays.items() if k not in used}
    return GraspTable(poses, widths, columns, frame or _frame_from(meta, CENTER), str(meta.get("object_file", "")),
                      float(meta["object_scale"]) if "object_scale" in meta else None, object_poses,
                      float(meta["object_mass"]) if "object_mass" in meta else None, tuple(notes))


def _read_json(path: Path, frame: GripperFrame | None) -> GraspTable:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise GraspFileError(path, f"not a readable JSON file ({exc})") from None
    if not isinstance(data, dict):
        raise GraspFileError(path, "expected a JSON object with 'poses' (or ACRONYM's 'transforms')")
    try:
        if "transforms" in data:                                # ACRONYM's JSON
            poses = np.asarray(data["transforms"], dtype=float)
            columns = {"flex/object_in_gripper": np.asarray(data["quality_flex_object_in_gripper"])} \
                if "quality_flex_object_in_gripper" in data else {}
            return GraspTable(poses, None, columns, frame or FRANKA_HAND, str(data.get("object", "")),
                              float(data["object_scale"]) if "object_scale" in data else None)
        if "poses" not in data:
            raise GraspFileError(path, f"needs 'poses' (N x 4 x 4); found {', '.join(data) or 'nothing'}")
        poses = np.asarray(data["poses"], dtype=float)
        widths = np.asarray(data["width"], dtype=float) if data.get("width") is not None else None
        columns = {str(k): np.asarray(v) for k, v in (data.get("columns") or {}).items()}
        object_poses = np.asarray(data["object_poses"], dtype=float) if data.get("object_poses") is not None else None
        mass = float(data["object_mass"]) if data.get("object_mass") is not None else None
    except (ValueError, TypeError) as exc:
        raise GraspFileError(path, f"malformed grasp arrays ({exc})") from None
    return GraspTable(poses, widths, columns, frame or _frame_from(data, CENTER), str(data.get("object_file") or ""),
                      float(data["object_scale"]) if data.get("object_scale") is not None else None, object_poses,
                      mass)


def _read_hdf5(path: Path, frame: GripperFrame | None) -> GraspTable:
    try:
        return _read_hdf5_groups(path, frame)
    except (OSError, KeyError, RuntimeError, TypeError) as exc:
        # h5py reports damaged files as any of these, at open or at the first damaged object.
        raise GraspFileError(path, f"not a readable HDF5 file ({exc})") from None


def _read_hdf5_groups(path: Path, frame: GripperFrame | None) -> GraspTable:
    import h5py

    with h5py.File(path, "r") as f:
        if "grasps/transforms" not in f:
            raise GraspFileError(path, "no dataset grasps/transforms (ACRONYM's layout)")
        ds = f["grasps/transforms"]
        poses = np.asarray(ds[()], dtype=float)
        meta = {k: _scalar(v) for k, v in ds.attrs.items()}
        columns = {}
        if "grasps/qualities" in f:
            def visit(name, obj):
                if isinstance(obj, h5py.Dataset):
                    key = name[len("dexsim/"):] if name.startswith("dexsim/") else name
                    columns[key] = np.asarray(obj[()])
            f["grasps/qualities"].visititems(visit)
        widths = None
        if "grasps/width" in f:
            widths = np.asarray(f["grasps/width"][()], dtype=float)
        elif "gripper/configuration" in f:
            config = np.ravel(np.asarray(f["gripper/configuration"][()], dtype=float))
            if config.size:                        # ACRONYM: the finger position, half the opening
                widths = np.full(len(poses), 2.0 * config[0])
        object_file = f["object/file"][()] if "object/file" in f else b""
        object_scale = float(np.ravel(f["object/scale"][()])[0]) if "object/scale" in f else None
        mass = float(np.ravel(f["object/mass"][()])[0]) if "object/mass" in f else None
        object_poses = np.asarray(f["grasps/object_poses"][()], dtype=float) if "grasps/object_poses" in f else None
    if isinstance(object_file, bytes):
        object_file = object_file.decode("utf-8", "replace")
    return GraspTable(poses, widths, columns, frame or _frame_from(meta, FRANKA_HAND), str(object_file), object_scale,
                      object_poses, mass)


def read_grasps(path: str | Path, frame: GripperFrame | str | None = None, format: str | None = None) -> GraspTable:
    """Read a grasps file (layouts in the module docstring; format by suffix unless given).

    frame: the gripper convention, overriding what the file states (HDF5
    defaults to ACRONYM's franka_hand, the rest to center). Raises
    GraspFileError, one line naming the file, for a missing, unreadable or
    malformed file.
    """
    path = Path(path)
    fmt = _format(path, format)
    if not path.is_file():
        raise GraspFileError(path, "no such file")
    frame = gripper_frame(frame) if frame is not None else None
    reader = {"csv": _read_csv, "npz": _read_npz, "json": _read_json, "hdf5": _read_hdf5}[fmt]
    try:
        table = reader(path, frame)
    except ValueError as exc:
        if isinstance(exc, GraspFileError):
            raise
        raise GraspFileError(path, str(exc)) from None
    poses, note = _repair_rotations(table.poses, "grasp")
    object_poses, object_note = _repair_rotations(table.object_poses, "object")
    notes = tuple(n for n in (*table.notes, note, object_note) if n)
    table = dataclasses.replace(table, poses=poses, object_poses=object_poses, notes=notes)
    check_table(table, str(path))
    for n in notes:
        log.warning("%s: %s", path, n)
    return table


def _atomic(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename (never a half file).
    The file gets the umask's default mode, readable by others as usual."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_csv(path: Path, table: GraspTable) -> None:
    import pandas as pd

    def pose_columns(poses: np.ndarray, prefix: str) -> dict[str, np.ndarray]:
        q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()      # x, y, z, w
        return {f"{prefix}{c}": poses[:, i, 3] for i, c in enumerate("xyz")} | {
            f"{prefix}q{c}": q[:, (3, 0, 1, 2)[i]] for i, c in enumerate("wxyz")}

    cols = pose_columns(table.poses, "")
    if table.widths is not None:
        cols["width"] = table.widths
    if table.object_poses is not None:
        cols |= pose_columns(table.object_poses, "object_")
    cols |= {k: np.asarray(v) for k, v in table.columns.items()}
    meta = table.frame.to_dict() | {"object_file": table.object_file}
    if table.object_scale is not None:
        meta["object_scale"] = repr(float(table.object_scale))
    if table.object_mass is not None:
        meta["object_mass"] = repr(float(table.object_mass))
    with open(path, "w", encoding="utf-8", newline="") as fh:
        for key, value in meta.items():
            fh.write(f"# {key}: {value}\n")
        pd.DataFrame(cols).to_csv(fh, index=False, float_format="%.17g")


def _write_npz(path: Path, table: GraspTable) -> None:
    arrays = {"poses": table.poses, **{k: np.asarray(v) for k, v in table.columns.items()},
              "frame": np.array(table.frame.name), "closing": np.array(table.frame.closing),
              "approach": np.array(table.frame.approach), "depth": np.array(table.frame.depth),
              "object_file": np.array(table.object_file)}
    if table.widths is not None:
        arrays["width"] = table.widths
    if table.object_scale is not None:
        arrays["object_scale"] = np.array(float(table.object_scale))
    if table.object_poses is not None:
        arrays["object_poses"] = table.object_poses
    if table.object_mass is not None:
        arrays["object_mass"] = np.array(float(table.object_mass))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _write_json(path: Path, table: GraspTable) -> None:
    data = {"format": "dexsim-grasps", "version": 1, **table.frame.to_dict(),
            "object_file": table.object_file, "object_scale": table.object_scale,
            "poses": table.poses.tolist(), "width": None if table.widths is None else table.widths.tolist(),
            "columns": {k: np.asarray(v).tolist() for k, v in table.columns.items()},
            "object_poses": None if table.object_poses is None else np.asarray(table.object_poses).tolist(),
            "object_mass": table.object_mass}
    path.write_text(json.dumps(data) + "\n", encoding="utf-8")


def _write_hdf5(path: Path, table: GraspTable) -> None:
    import h5py

    with h5py.File(path, "w") as f:
        ds = f.create_dataset("grasps/transforms", data=table.poses)
        ds.attrs.update(table.frame.to_dict())
        for name, values in table.columns.items():
            f.create_dataset(f"grasps/qualities/{name if '/' in name else 'dexsim/' + name}", data=np.asarray(values))
        if table.widths is not None:
            f.create_dataset("grasps/width", data=table.widths)
            f.create_dataset("gripper/configuration", data=np.array([table.widths[0] / 2.0]))
        f.create_dataset("gripper/type", data=table.frame.name)
        f.create_dataset("object/file", data=table.object_file)
        if table.object_scale is not None:
            f.create_dataset("object/scale", data=float(table.object_scale))
        if table.object_poses is not None:
            f.create_dataset("grasps/object_poses", data=table.object_poses)
        if table.object_mass is not None:
            f.create_dataset("object/mass", data=float(table.object_mass))


def write_grasps(path: str | Path, table: GraspTable, format: str | None = None) -> None:
    """Write a GraspTable (layouts in the module docstring; format by suffix unless
    given), atomically, readable by others (the umask's default mode)."""
    path = Path(path)
    fmt = _format(path, format)
    check_table(table, str(path))
    writer = {"csv": _write_csv, "npz": _write_npz, "json": _write_json, "hdf5": _write_hdf5}[fmt]
    _atomic(path, lambda tmp: writer(tmp, table))


def export_grasps(path: str | Path, grasps: GraspSet, obj: PreparedObject,
                  columns: dict[str, np.ndarray] | None = None, frame: GripperFrame | str | None = None,
                  format: str | None = None) -> GraspTable:
    """Write dexsim grasps of obj, with per-grasp columns (K,), in the object file's frame.
    frame: the gripper convention (default center; franka_hand for HDF5, ACRONYM's).
    Returns the table written."""
    path = Path(path)
    fmt = _format(path, format)
    frame = gripper_frame(frame) if frame is not None else (FRANKA_HAND if fmt == "hdf5" else CENTER)
    table = from_grasp_set(grasps, obj, frame, columns)
    write_grasps(path, table, fmt)
    return table


@dataclass(frozen=True)
class RealOutcomes:
    """Real robot outcomes of a file's grasps: trials (K,) per grasp (0: none) and successes (K,) among them."""

    trials: np.ndarray
    successes: np.ndarray

    @property
    def rate(self) -> np.ndarray:
        """(K,) success rate, NaN for grasps without a trial."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.trials > 0, self.successes / self.trials, np.nan)


_SUCCESS_WORDS = {"success": 1.0, "succeeded": 1.0, "held": 1.0, "true": 1.0, "yes": 1.0,
                  "failure": 0.0, "failed": 0.0, "fail": 0.0, "dropped": 0.0, "false": 0.0, "no": 0.0}


def real_outcomes(columns: dict[str, np.ndarray], source: str) -> RealOutcomes | None:
    """The real outcomes among a file's per-grasp columns: ``success`` (each row one trial: 0/1, true/false,
    or success/failure), or ``success_rate`` in [0, 1] with an optional ``trials`` count (default 1);
    None when the file has neither. Raises GraspFileError naming the rows of a bad value."""
    if "success" in columns:
        raw = np.asarray(columns["success"])
        if raw.dtype.kind in "OUS":
            values = np.array([_SUCCESS_WORDS.get(str(v).strip().lower(), np.nan) for v in raw])
        else:
            values = raw.astype(float)
        bad = ~np.isin(values, (0.0, 1.0))
        if bad.any():
            raise GraspFileError(source, f"{int(bad.sum())} of {len(values)} real outcomes in column 'success' are "
                                         f"not 0/1, true/false or success/failure ({_rows(bad)})")
        return RealOutcomes(np.ones(len(values), dtype=np.int64), values)
    if "success_rate" in columns:
        rate = np.asarray(columns["success_rate"], dtype=float)
        trials = np.asarray(columns.get("trials", np.ones(len(rate))), dtype=float)
        bad = ~np.isfinite(rate) | (rate < 0) | (rate > 1) | ~(trials >= 1) | (trials != np.round(trials))
        if bad.any():
            raise GraspFileError(source, f"{int(bad.sum())} of {len(rate)} rows have a success_rate outside [0, 1] "
                                         f"or a trials count that is not a whole number >= 1 ({_rows(bad)})")
        return RealOutcomes(trials.astype(np.int64), rate * trials)
    return None


def import_grasps(path: str | Path, obj: PreparedObject, frame: GripperFrame | str | None = None,
                  width_policy: str = "exact", format: str | None = None) -> ImportedGrasps:
    """Read a grasps file made for obj's mesh file and convert it to dexsim grasps of obj
    (see :func:`read_grasps` and :func:`to_grasp_set`). Raises GraspFileError."""
    table = read_grasps(path, frame, format)
    return to_grasp_set(table, obj, str(path), width_policy)


__all__ = ["GripperFrame", "CENTER", "FRANKA_HAND", "FRAMES", "gripper_frame", "GraspTable", "ImportedGrasps",
           "check_table", "from_grasp_set", "to_grasp_set", "read_grasps", "write_grasps", "export_grasps",
           "import_grasps", "FORMATS", "WIDTH_POLICIES", "MEASURED_TOLERANCE", "RealOutcomes", "real_outcomes",
           "nearest_rotations"]

"""One parallel-jaw gripper spec, read from assets/grippers/*.toml, for both engines and the planner.

The gripper frame is the grasp frame of planning.grasp: x is the closing
axis, z the approach (the fingers point along +z), origin the grasp centre.
Each finger is one box pad; when the gripper is fully open the inner faces
of the pads sit at x = -/+ max_opening / 2. The palm's front face is
``palm_clearance`` behind the grasp centre (z = -palm_clearance); the pads
run from there to their tips at z = pad_length - palm_clearance, so a
grasp's contacts fall on the pads, ``pad_length - palm_clearance`` short of
the tips. The palm is a box behind the fingers, spanning both of them.

A profile may set the pad ``pad_offset`` in front of the palm's face (a pad
at the tip of a longer finger): the pad then runs from z = pad_offset -
palm_clearance to its tip, and a stem box joins it to the palm, the pad's
width, its back flush with the pad's and its inner face ``stem_recess``
behind the pad face, so that an object held on the pad touches the pad only.
``pad_radius`` rounds the pad face across its width (a convex mesh part:
the crown line y = 0 on the flat face's plane, the edges set back).

The fingers are coupled (as on the PR2, the Franka hand and the Robotiq 2F-85
in parallel mode): both move by the same amount. Each is driven by a
velocity servo at ``closing_speed`` whose force saturates at ``grip_force``,
so a closed grasp squeezes with ``grip_force`` per finger.

The planning side must use the same jaw opening: ``PrepareConfig.gripper_width``
and ``GraspSet.width`` equal ``max_opening`` (see :func:`check_width`).

Profiles are found and read by sim.gripper_profiles: a box profile's TOML (read here,
:func:`box_gripper`), or a robot file (sim.robot_gripper): a TOML profile
with ``urdf = ...`` and the hand's link names, or a .urdf path. Its hand and
fingers are then convex pieces of the links' collision geometry
(``GripperSpec.robot``), and the planner checks the boxes that bound them.

The engines build the gripper from :meth:`GripperSpec.palm_parts` and
:meth:`GripperSpec.finger_parts`, which also carry the simulator's fingertip
option: flat pads (the profile's) or small rigid spheres on the jaw line.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import trimesh

from planning.approach import DEFAULT_APPROACH_STANDOFF, Box, JawGeometry
from sim.config import Fingertips, PadSettings

# Openings that differ by less than this (m) are the same gripper.
WIDTH_TOLERANCE = 1e-6
# Where the OBJ files of mesh parts (robot hands' pieces, rounded pads) are written, by content.
GRIPPER_CACHE = Path(tempfile.gettempdir()) / "dexsim-grippers"
# Points on a rounded pad's arc (odd, so that one lies on the crown, y = 0): on a half circle the
# chords then stay within 0.5 % of the radius of the arc (0.04 mm on a 9 mm radius).
ROUNDED_PAD_POINTS = 17


FINGERTIPS: tuple[str, ...] = get_args(Fingertips)


class GripperError(ValueError):
    """A gripper profile that cannot be used; the message names the file or profile."""


@dataclass(frozen=True, eq=False)
class Part:
    """One rigid shape of the gripper, in its body's frame (m): kind "box" (``size`` = half sizes (3,)),
    "sphere" (``size`` = (radius,)) or "mesh" (a convex hull of ``vertices`` (V, 3), with ``file`` an OBJ of
    it for engines that load files), centred at ``pos`` (3,). collides False: drawn in videos, never touched."""

    name: str
    kind: Literal["box", "sphere", "mesh"]
    pos: np.ndarray
    size: np.ndarray
    vertices: np.ndarray | None = None
    file: Path | None = None
    collides: bool = True


@dataclass(frozen=True)
class Inertial:
    """A body's mass (kg), centre of mass (3,) and inertia (3, 3) about it (kg m^2), in the body's frame."""

    mass: float
    com: tuple[float, float, float]
    inertia: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True, eq=False)
class RobotHand:
    """The hand of a profile read from a robot file (sim.robot_gripper), SI units.

    palm_pieces: convex pieces of the hand link's collision geometry, vertices (V, 3) in the gripper frame,
    with their OBJ files (palm_files); finger_pieces / finger_files: each finger's pieces in its body frame
    (the finger body sits at GripperSpec.pad_center(k) when open); palm_boxes, finger_boxes: the boxes that
    bound the pieces, in planning.approach.JawGeometry's convention (the planner's clearance check);
    palm_inertial, finger_inertial: mass from the file, inertia of the pieces at uniform density;
    source: the robot file; links: (hand, -x finger, +x finger); notes: what was read and what assumed.
    """

    palm_pieces: tuple[np.ndarray, ...]
    palm_files: tuple[Path, ...]
    finger_pieces: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]
    finger_files: tuple[tuple[Path, ...], tuple[Path, ...]]
    palm_boxes: tuple[Box, ...]
    finger_boxes: tuple[Box, ...]
    palm_inertial: Inertial
    finger_inertial: tuple[Inertial, Inertial]
    source: str
    links: tuple[str, str, str]
    notes: tuple[str, ...] = ()


def write_pieces(name: str, groups: dict[str, list[np.ndarray]]) -> dict[str, list[Path]]:
    """OBJ files of every piece (for engines that load shapes from files), in a content-addressed folder."""
    h = hashlib.sha256()
    for key in sorted(groups):
        for v in groups[key]:
            h.update(key.encode())
            h.update(np.ascontiguousarray(v, dtype=np.float64).tobytes())
    folder = GRIPPER_CACHE / f"{name}-{h.hexdigest()[:16]}"
    files = {key: [folder / f"{key}_{i:03d}.obj" for i in range(len(vs))] for key, vs in groups.items()}
    if not folder.is_dir():
        GRIPPER_CACHE.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=GRIPPER_CACHE, prefix=f".{folder.name}."))
        try:
            for key, vs in groups.items():
                for v, f in zip(vs, files[key]):
                    trimesh.convex.convex_hull(v).export(tmp / f.name)
            try:
                os.rename(tmp, folder)
            except OSError:
                if not folder.is_dir():        # another process wrote the same folder first: theirs is identical
                    raise
        finally:
            if tmp.exists():
                shutil.rmtree(tmp)
    return files


def box_inertia(mass: float, half: np.ndarray) -> np.ndarray:
    """Inertia (3, 3) about its centre of a uniform box of ``mass`` kg and half sizes ``half`` (3,) m."""
    a, b, c = (2.0 * np.asarray(half, dtype=float)) ** 2
    return np.diag([b + c, a + c, a + b]) * mass / 12.0


@dataclass(frozen=True)
class GripperSpec:
    """A parallel-jaw gripper (SI units).

    max_opening: gap between the pad faces when fully open (m).
    pad_size: (thickness along x, width along y, length along z) of each pad box (m).
    finger_mass, palm_mass: kg. palm_thickness: depth of the palm box along z (m).
    palm_clearance: from the grasp centre back to the palm's face (m); the grasp centre lies on the pad:
        pad_offset < palm_clearance < pad_offset + pad length.
    closing_speed: speed of each finger while closing (m/s).
    grip_force: the most each finger presses with (N).
    robot: the hand's pieces when the profile comes from a robot file (None: the boxes above). The pad
        fields then describe the pad's contact face (thickness of the finger behind it, its width and
        length) and palm_clearance the distance from the grasp centre back to the face's near end.
    pad_offset: from the palm's face to the pad's near end (m; 0: the pad starts at the palm, as it
        always did). The finger between them is a stem box (see stem_recess); the finger is pad_offset
        + pad length long.
    stem_recess: how far (m) the stem's inner face lies behind the pad face (outwards, away from the
        object), less than the pad's thickness; the stem's back is flush with the pad's. Only used with
        a pad_offset.
    pad_radius: the pad face's radius of curvature across its width (m; None: flat). The face is a
        circular arc about an axis along z: its crown line (y = 0) lies on the flat face's plane (the
        opening is unchanged), its edges (y = -/+ width / 2) are set back by the sagitta r - sqrt(r^2 -
        width^2 / 4), which must be less than the pad's thickness. Built as a convex mesh; the planner's
        pad box bounds it exactly. The analytic predictors do not model the curvature: the jaw line
        (planning.grasp) meets the crown, and the seated-pad predictor (planning.pads) samples the flat
        face's patch, as for a flat pad.
    """

    name: str
    max_opening: float
    pad_size: tuple[float, float, float]
    finger_mass: float
    palm_thickness: float
    palm_mass: float
    closing_speed: float
    grip_force: float
    palm_clearance: float
    description: str = ""
    robot: RobotHand | None = field(default=None, compare=False)
    pad_offset: float = 0.0
    stem_recess: float = 0.002
    pad_radius: float | None = None

    def __post_init__(self) -> None:
        if len(self.pad_size) != 3 or min(self.pad_size) <= 0:
            raise GripperError(f"gripper {self.name!r}: pad_size must be three positive lengths, got {self.pad_size}")
        for key in ("max_opening", "finger_mass", "palm_thickness", "palm_mass", "closing_speed", "grip_force",
                    "palm_clearance"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise GripperError(f"gripper {self.name!r}: {key} must be positive, got {value}")
        thickness, width, length = self.pad_size
        if not (np.isfinite(self.pad_offset) and self.pad_offset >= 0):
            raise GripperError(f"gripper {self.name!r}: pad_offset must be zero or positive, got {self.pad_offset}")
        if not self.pad_offset < self.palm_clearance < self.pad_offset + length:
            raise GripperError(f"gripper {self.name!r}: palm_clearance {self.palm_clearance} must put the grasp "
                               f"centre on the pad: between pad_offset {self.pad_offset} and pad_offset + pad "
                               f"length {self.pad_offset + length:.6g}")
        if self.pad_offset > 0 and not 0 < self.stem_recess < thickness:
            raise GripperError(f"gripper {self.name!r}: stem_recess must be positive and less than the pad's "
                               f"thickness {thickness}, got {self.stem_recess}")
        if self.pad_radius is not None:
            if not (np.isfinite(self.pad_radius) and self.pad_radius >= 0.5 * width):
                raise GripperError(f"gripper {self.name!r}: pad_radius must be at least half the pad's width "
                                   f"({0.5 * width:.6g}), got {self.pad_radius}")
            if self.pad_sagitta >= thickness:
                raise GripperError(f"gripper {self.name!r}: pad_radius {self.pad_radius} sets the pad's edges "
                                   f"back by {self.pad_sagitta:.6g}, not less than its thickness {thickness}")

    def jaw_geometry(self, approach_standoff: float = DEFAULT_APPROACH_STANDOFF) -> JawGeometry:
        """The boxes as the planner sees them (collision-free approaches, gripper-body checks), swept
        over the simulators' approach from ``approach_standoff`` (m; sim.config.ProtocolConfig's). A robot
        hand's boxes bound its pieces, so a pose the planner calls clear is clear in both engines."""
        boxes = {} if self.robot is None else dict(palm_boxes=self.robot.palm_boxes,
                                                   finger_boxes=self.robot.finger_boxes)
        if self.pad_offset > 0:
            boxes.update(pad_offset=self.pad_offset, stem_recess=self.stem_recess)
        return JawGeometry(pad_thickness=self.pad_size[0], pad_width=self.pad_size[1],
                           pad_length=self.pad_size[2], palm_clearance=self.palm_clearance,
                           palm_thickness=self.palm_thickness, approach_standoff=approach_standoff, **boxes)

    def palm_parts(self) -> list[Part]:
        """The palm body's shapes, in the gripper frame: the palm box, or the robot hand's pieces."""
        if self.robot is None:
            return [Part("palm", "box", self.palm_center, 0.5 * np.asarray(self.palm_size))]
        return [Part("palm" if i == 0 else f"palm_{i}", "mesh", np.zeros(3), np.zeros(3), v, f)
                for i, (v, f) in enumerate(zip(self.robot.palm_pieces, self.robot.palm_files))]

    def grid_radius(self, pads: PadSettings) -> float:
        """The radius (m) of a grid pad's spheres: pads.radius, or half the smallest of its strip width
        (pad width / columns), its pitch and the pad's thickness."""
        if pads.radius is not None:
            return float(pads.radius)
        return 0.5 * min(self.pad_size[1] / pads.columns, pads.pitch, self.pad_size[0])

    def grid_points(self, pads: PadSettings) -> np.ndarray:
        """The grid pad's sphere centres (P, 2) as (y, z) in the gripper frame (m): pads.columns across the
        width at the centres of equal strips, rows every pads.pitch along the length anchored on the jaw line
        (z = 0), every row whose spheres lie inside the pad face (never on the stem)."""
        _, width, length = self.pad_size
        near, tip = self.pad_span
        r = self.grid_radius(pads)
        n = int(pads.columns)
        ys = (np.arange(n) - 0.5 * (n - 1)) * width / n
        ys = ys[np.abs(ys) <= 0.5 * width - r + 1e-12]
        zs = pads.pitch * np.arange(-int(length / pads.pitch) - 1, int(length / pads.pitch) + 2)
        zs = zs[(zs >= near + r - 1e-12) & (zs <= tip - r + 1e-12)]
        yy, zz = np.meshgrid(ys, zs, indexing="ij")
        return np.stack([yy.ravel(), zz.ravel()], axis=1)

    def grid_parts(self, finger: int, pads: PadSettings) -> list[Part]:
        """Finger ``finger``'s shapes with a grid pad (sim.config.PadSettings, model "grid"), in its body frame:
        a sphere at each of grid_points, its innermost point on the pad face (x = -/+ max_opening / 2 when
        open), the pad box drawn only, and the stem (with a pad_offset), which collides. Raises GripperError
        for spheres that would stick out of the pad box (the planner's), none that fit, or a robot hand (its
        fingers are its own pieces)."""
        if self.robot is not None:
            raise GripperError(f"gripper {self.name!r}: a grid pad replaces a box pad; a robot hand's fingers are "
                               "its own pieces (use pads.model = 'box')")
        t = self.pad_size[0]
        r = self.grid_radius(pads)
        if r > 0.5 * t + 1e-12:
            raise GripperError(f"gripper {self.name!r}: pad grid spheres of radius {r * 1e3:.3g} mm stick out of "
                               f"the {t * 1e3:.3g} mm thick pad box")
        points = self.grid_points(pads)
        if not len(points):
            raise GripperError(f"gripper {self.name!r}: no pad grid sphere of radius {r * 1e3:.3g} mm fits its pad")
        sign = -1.0 if finger == 0 else 1.0
        x = -sign * (0.5 * t - r)                                     # the inner face is at -sign t / 2
        centre = self.pad_center(finger)
        parts = [Part(f"pad{finger}_g{i}", "sphere", np.array([x, y - centre[1], z - centre[2]]), np.array([r]))
                 for i, (y, z) in enumerate(points)]
        parts.append(Part(f"pad{finger}", "box", np.zeros(3), 0.5 * np.asarray(self.pad_size, dtype=float),
                          collides=False))
        return parts + self._stem(finger)

    def grid_cell_arm(self, pads: PadSettings) -> float:
        """The torsion arm (m per unit mu) of one grid cell (a strip's width by the pitch) under uniform
        pressure: its mean distance from its centre (planning.limit_surface), each sphere's torsion with
        pads.torsion = "cell"."""
        from planning.limit_surface import Patch
        return Patch((self.pad_size[1] / pads.columns, pads.pitch)).torsion_arm()

    def finger_parts(self, finger: int, fingertips: str = "pads", radius: float = 0.004) -> list[Part]:
        """Finger ``finger``'s shapes (0: the -x jaw, 1: the +x jaw) in its body frame (the body sits at
        pad_center(finger) when open). fingertips "pads": the pad (a box, or a convex mesh with a pad_radius)
        and its stem (with a pad_offset), or the robot finger's pieces; "spheres": a rigid sphere of
        ``radius`` (m) on the jaw line (y = 0, z = 0 of the gripper frame) whose innermost point is the pad
        face's, so the opening is unchanged, and the pad drawn but never touched (the stem still collides):
        one point contact per finger, as the analytic model's. Raises GripperError for a sphere that would
        stick out of the pad's box the planner checks."""
        if fingertips not in FINGERTIPS:
            raise GripperError(f"fingertips must be one of {', '.join(FINGERTIPS)}, got {fingertips!r}")
        if self.robot is None:
            parts = [self._pad(finger)]
            stem = self._stem(finger)
        else:
            parts = [Part(f"pad{finger}" if i == 0 else f"pad{finger}_{i}", "mesh", np.zeros(3), np.zeros(3), v, f)
                     for i, (v, f) in enumerate(zip(self.robot.finger_pieces[finger], self.robot.finger_files[finger]))]
            stem = []
        if fingertips == "pads":
            return parts + stem
        t, width, _ = self.pad_size
        near, tip = self.pad_span
        room = min(0.5 * t, 0.5 * width, -near, tip)
        if not 0 < radius <= room + 1e-12:
            raise GripperError(f"gripper {self.name!r}: a fingertip sphere of radius {radius * 1e3:.3g} mm does not fit "
                               f"in its pad's box (at most {room * 1e3:.3g} mm: half the pad's thickness and width, "
                               "and the pad's reach on either side of the grasp centre)")
        sign = -1.0 if finger == 0 else 1.0
        centre = np.array([sign * (0.5 * self.max_opening + radius), 0.0, 0.0]) - self.pad_center(finger)
        drawn = [Part(p.name + "_drawn", p.kind, p.pos, p.size, p.vertices, p.file, collides=False) for p in parts]
        return [Part(f"tip{finger}", "sphere", centre, np.array([radius])), *drawn, *stem]

    def _pad(self, finger: int) -> Part:
        """Finger ``finger``'s pad in its body frame: the box, or with a pad_radius the convex mesh of its
        rounded face (an arc of ROUNDED_PAD_POINTS points, the crown on the box's inner face) and its back
        face, along the pad's length."""
        half = 0.5 * np.asarray(self.pad_size, dtype=float)
        if self.pad_radius is None:
            return Part(f"pad{finger}", "box", np.zeros(3), half)
        r, (t, w, length) = self.pad_radius, half
        reach = np.arcsin(min(1.0, w / r))
        theta = np.linspace(-reach, reach, ROUNDED_PAD_POINTS)
        # Finger 0's inner face is its +x side (it faces the object, at +x of it); finger 1 is its mirror.
        inward = 1.0 if finger == 0 else -1.0
        section = np.concatenate([np.stack([inward * (t - r * (1.0 - np.cos(theta))), r * np.sin(theta)], axis=1),
                                  [[-inward * t, w], [-inward * t, -w]]])
        vertices = np.concatenate([np.column_stack([section, np.full(len(section), z)]) for z in (-length, length)])
        file = write_pieces(f"{self.name}-pad", {f"pad{finger}": [vertices]})[f"pad{finger}"][0]
        return Part(f"pad{finger}", "mesh", np.zeros(3), np.zeros(3), vertices, file)

    def _stem(self, finger: int) -> list[Part]:
        """Finger ``finger``'s stem in its body frame ([] without a pad_offset): a box from the palm's face
        to the pad's near end, the pad's width, its back flush with the pad's, its inner face stem_recess
        behind the pad face."""
        if self.pad_offset <= 0:
            return []
        t, w, length = self.pad_size
        outward = -1.0 if finger == 0 else 1.0
        pos = np.array([0.5 * outward * self.stem_recess, 0.0, -0.5 * (self.pad_offset + length)])
        return [Part(f"stem{finger}", "box", pos, 0.5 * np.array([t - self.stem_recess, w, self.pad_offset]))]

    def palm_inertial(self) -> Inertial:
        """The palm body's mass, centre of mass and inertia in the gripper frame."""
        if self.robot is not None:
            return self.robot.palm_inertial
        return Inertial(self.palm_mass, tuple(self.palm_center),
                        tuple(map(tuple, box_inertia(self.palm_mass, 0.5 * np.asarray(self.palm_size)))))

    def finger_inertial(self, finger: int) -> Inertial:
        """Finger ``finger``'s mass, centre of mass and inertia in its body frame (its pad and stem at one
        uniform density, or the robot finger's pieces'), whatever its fingertips."""
        if self.robot is not None:
            return self.robot.finger_inertial[finger]
        parts = [self._pad(finger), *self._stem(finger)]
        hulls = [None if p.kind == "box" else trimesh.convex.convex_hull(p.vertices) for p in parts]
        volumes = [float(np.prod(2.0 * p.size)) if h is None else float(h.volume) for p, h in zip(parts, hulls)]
        centres = [p.pos if h is None else p.pos + h.center_mass for p, h in zip(parts, hulls)]
        masses = [self.finger_mass * (v / sum(volumes)) for v in volumes]
        com = sum(m * c for m, c in zip(masses, centres)) / self.finger_mass
        inertia = np.zeros((3, 3))
        for p, h, m, c in zip(parts, hulls, masses, centres):
            d = c - com
            own = box_inertia(m, p.size) if h is None else m * h.moment_inertia / h.volume
            inertia += own + m * (d @ d * np.eye(3) - np.outer(d, d))
        return Inertial(self.finger_mass, tuple(map(float, com)), tuple(map(tuple, inertia)))

    @property
    def box_fingers(self) -> bool:
        """Whether each finger is its pad box alone (a box profile with no pad_offset and a flat pad): the
        engines' plain build."""
        return self.robot is None and self.pad_offset == 0 and self.pad_radius is None

    @property
    def pad_span(self) -> tuple[float, float]:
        """The pad's near end and its tip along z in the gripper frame (m): pad_offset - palm_clearance and
        that plus the pad's length."""
        near = self.pad_offset - self.palm_clearance
        return near, near + self.pad_size[2]

    @property
    def pad_sagitta(self) -> float:
        """How far (m) a rounded pad's edges lie behind its crown (0 for a flat pad)."""
        if self.pad_radius is None:
            return 0.0
        return self.pad_radius - float(np.sqrt(max(self.pad_radius ** 2 - 0.25 * self.pad_size[1] ** 2, 0.0)))

    @property
    def half_travel(self) -> float:
        """How far each finger moves from fully open to fully closed (m)."""
        return 0.5 * self.max_opening

    @property
    def palm_size(self) -> tuple[float, float, float]:
        """Palm box side lengths (x, y, z) in m: spans both open pads."""
        return (self.max_opening + 2.0 * self.pad_size[0], self.pad_size[1], self.palm_thickness)

    @property
    def palm_center(self) -> np.ndarray:
        """Palm box centre (3,) in the gripper frame (m)."""
        return np.array([0.0, 0.0, -self.palm_clearance - 0.5 * self.palm_thickness])

    def pad_center(self, finger: int, opening: float | None = None) -> np.ndarray:
        """Centre (3,) of pad ``finger`` (0: the -x jaw, 1: the +x jaw) at a pad-face gap ``opening`` (m)."""
        gap = self.max_opening if opening is None else opening
        sign = -1.0 if finger == 0 else 1.0
        return np.array([sign * (0.5 * gap + 0.5 * self.pad_size[0]), 0.0,
                         0.5 * self.pad_size[2] - self.palm_clearance + self.pad_offset])


# The keys a box profile may leave out (GripperSpec's defaults).
OPTIONAL_KEYS = frozenset({"description", "pad_offset", "stem_recess", "pad_radius"})


def box_gripper(path: Path, data: dict) -> GripperSpec:
    """The spec of a box profile: the table ``data`` read from the TOML file ``path``.
    Raises GripperError naming the file for an unknown key, a missing key or a bad value."""
    known = set(GripperSpec.__dataclass_fields__) - {"robot"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise GripperError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    missing = sorted(k for k in known - OPTIONAL_KEYS - set(data))
    if missing:
        raise GripperError(f"{path}: missing key {missing[0]!r}")
    try:
        data["pad_size"] = tuple(float(v) for v in data["pad_size"])
        for key in ("max_opening", "finger_mass", "palm_thickness", "palm_mass", "closing_speed", "grip_force",
                    "palm_clearance", "pad_offset", "stem_recess", "pad_radius"):
            if key in data:
                data[key] = float(data[key])
    except (TypeError, ValueError) as exc:
        raise GripperError(f"{path}: {exc}") from None
    try:
        return GripperSpec(**data)
    except GripperError as exc:
        raise GripperError(f"{path}: {exc}") from None


def check_width(spec: GripperSpec, width: float, what: str) -> None:
    """Raise GripperError unless ``width`` (m; the planning side's jaw opening) equals the spec's."""
    if abs(float(width) - spec.max_opening) > WIDTH_TOLERANCE:
        raise GripperError(f"{what} was planned for a {float(width) * 1e3:.1f} mm opening but gripper "
                           f"{spec.name!r} opens {spec.max_opening * 1e3:.1f} mm; label it again with "
                           f"--gripper {spec.name} or simulate the gripper it was planned for")


def uses_grid(spec: GripperSpec, fingertips: str, pads: PadSettings) -> bool:
    """Whether the engines build ``spec``'s fingers as grid pads: flat pads (fingertips "pads") of a box
    profile with pads.model "grid"."""
    return spec.robot is None and fingertips == "pads" and pads.model == "grid"


def contact_torsion(spec: GripperSpec, config, friction: float) -> float:
    """The torsional friction arm (m) every object-gripper contact gets at sliding friction ``friction``:
    a grid pad's cell arm times mu (pads.torsion "cell"; 0 for "none"), otherwise the config's
    (2/3) mu a (SimConfig.torsional_coefficient)."""
    if uses_grid(spec, config.fingertips, config.pads):
        return float(friction) * spec.grid_cell_arm(config.pads) if config.pads.torsion == "cell" else 0.0
    return config.torsional_coefficient(friction)


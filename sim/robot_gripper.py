"""Gripper profiles from robot files: a URDF's hand and finger links as a GripperSpec for the planner and both engines.

A profile is a TOML file with ``urdf = "..."`` (a path relative to the TOML file, or
``pybullet_data:franka_panda/panda.urdf`` for pybullet's bundled models) and optionally
``hand_link``, ``finger_links = [-x finger, +x finger]``, ``tcp_link``, and any of
``name``, ``description``, ``grip_force``, ``closing_speed``, ``palm_mass``,
``finger_mass``, ``pad_tolerance``, ``slab_tolerance``; or a .urdf path by itself.

What is read from the URDF:

* the finger joints: the two prismatic joints of the hand (``finger_links`` names their
  child links; default: the hand's two prismatic child joints, the +x finger the first
  one in the file). Their axes are the closing axis (they must be opposite); their
  limits give the opening: the gap between the two fingers' collision geometry at the
  open limit (``max_opening``); at the other limit the gap must be under 1 mm (fingers
  that do not close fully are not modelled). ``effort`` is the grip force and
  ``velocity`` the closing speed unless the profile sets them (robot files often carry
  placeholders: the Franka's says 20 N, the hand's datasheet 70 N continuous).
* the collision geometry (meshes with scale and origin, or primitives, read by
  planning.files.robots) of the hand link and of every link fixed to it (the palm), and
  of each finger link and the links fixed to it, placed by the joints;
* the links' masses (``<inertial><mass>``), summed per body.
* the grasp centre: ``tcp_link``'s origin (a link fixed to the hand); without it, the
  centre of the pads' contact faces. Its offset along the closing axis is ignored: the
  centre lies midway between the fingers.

What is assumed:

* the approach axis (the gripper's z) points from the middle of the hand's bounding box
  towards the middle of the fingers', square to the closing axis, snapped to the hand
  link's nearest frame axis when within SNAP_DEGREES (5 deg);
* PyBullet collides each piece inset by its hull margin (sim.pybullet_engine), so both
  engines touch the same surface;
* each finger's contact face (its pad): the finger's cross-section within
  ``pad_tolerance`` (0.5 mm) of its innermost point along the closing axis, as the
  rectangle that bounds it; the pad thickness is the finger's depth behind that face;
* the pieces: every collision element is cut into slabs along the approach axis,
  starting a new slab where its outline changes by more than ``slab_tolerance`` (2 mm);
  each slab's convex hull is an engine piece, and its bounding box one of the planner's
  boxes (planning.approach.JawGeometry.palm_boxes / finger_boxes), so the boxes contain
  what the engines simulate and a pose the planner calls clear is clear in both;
* inertia: uniform density over the pieces (the URDF's inertia tensors are not used:
  the Franka's are 0.1 kg m^2 placeholders for 0.1 kg fingers).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from planning.errors import MeshError
from planning.files.robots import urdf_origin, urdf_piece
from sim.gripper import GripperError, GripperSpec, Inertial, RobotHand, write_pieces

log = logging.getLogger(__name__)

PYBULLET_DATA = "pybullet_data:"
# The gap (m) at the closed limit beyond which the fingers do not close fully.
CLOSED_GAP_TOLERANCE = 1e-3
# Slabs thinner than this (m) are merged into the next: a hull needs some depth.
MIN_SLAB = 1e-3
# An estimated approach axis this close (degrees) to an axis of the hand link's frame is taken to be it.
SNAP_DEGREES = 5.0


@dataclass(frozen=True)
class RobotProfile:
    """What a robot-file profile says beyond its URDF; None: read from the file (N, m/s, kg, m)."""

    name: str | None = None
    """The profile's name (default: the URDF's robot name)."""
    description: str = ""
    hand_link: str | None = None
    """The link the two prismatic finger joints hang from (default: the one link that has two)."""
    finger_links: tuple[str, str] | None = None
    """The -x and the +x finger link (default: the hand link's two prismatic children)."""
    tcp_link: str | None = None
    """A link fixed to the hand whose origin is the grasp centre (default: the middle of the pads' faces)."""
    grip_force: float | None = None
    """N per finger (default: the finger joints' effort limit)."""
    closing_speed: float | None = None
    """m/s (default: the finger joints' velocity limit)."""
    palm_mass: float | None = None
    finger_mass: float | None = None
    pad_tolerance: float = 5e-4
    """A finger's contact face: its cross-section within this (m) of its innermost point."""
    slab_tolerance: float = 2e-3
    """How far (m) the convex slabs of a non-convex link may stray outside it."""


PROFILE_KEYS = ("urdf", *RobotProfile.__dataclass_fields__)


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    effort: float
    velocity: float


def resolve_urdf(text: str, base: Path) -> Path:
    """A profile's ``urdf`` value as a path: ``pybullet_data:REL`` in pybullet's data folder, else relative to
    ``base`` (the profile's folder)."""
    if text.startswith(PYBULLET_DATA):
        import pybullet_data
        return Path(pybullet_data.getDataPath()) / text[len(PYBULLET_DATA):]
    p = Path(text).expanduser()
    return p if p.is_absolute() else base / p


def load_robot_profile(path: Path, data: dict) -> GripperSpec:
    """A GripperSpec from a TOML profile (already parsed into ``data``) that names a URDF."""
    unknown = sorted(set(data) - set(PROFILE_KEYS))
    if unknown:
        raise GripperError(f"{path}: unknown key {unknown[0]!r} for a robot-file profile (known: {', '.join(PROFILE_KEYS)})")
    options = {k: v for k, v in data.items() if k != "urdf"}
    if "finger_links" in options:
        links = options["finger_links"]
        if not (isinstance(links, list) and len(links) == 2 and all(isinstance(x, str) for x in links)):
            raise GripperError(f"{path}: finger_links must be two link names [-x finger, +x finger], got {links!r}")
        options["finger_links"] = tuple(links)
    for key in ("grip_force", "closing_speed", "palm_mass", "finger_mass", "pad_tolerance", "slab_tolerance"):
        if key in options:
            try:
                options[key] = float(options[key])
            except (TypeError, ValueError):
                raise GripperError(f"{path}: {key} must be a number, got {options[key]!r}") from None
            if not (np.isfinite(options[key]) and options[key] > 0):
                raise GripperError(f"{path}: {key} must be positive, got {options[key]}")
    urdf = resolve_urdf(str(data["urdf"]), path.parent)
    try:
        return gripper_from_urdf(urdf, RobotProfile(**options))
    except GripperError as exc:
        raise GripperError(f"{path}: {exc}") from None


def gripper_from_urdf(urdf: str | Path, profile: RobotProfile = RobotProfile()) -> GripperSpec:
    """A GripperSpec from a URDF's hand and two finger links (see the module docstring for what is read and
    what is assumed); the profile's values override the file's. Raises GripperError naming the file."""
    urdf = Path(urdf)
    if not urdf.is_file():
        raise GripperError(f"{urdf}: no such URDF file")
    return _cached(str(urdf.resolve()), urdf.stat().st_mtime_ns, profile)


@functools.lru_cache(maxsize=16)
def _cached(urdf: str, stamp: int, profile: RobotProfile) -> GripperSpec:
    path = Path(urdf)
    try:
        return _build(path, profile)
    except MeshError as exc:
        raise GripperError(f"{path}: {exc.problem}") from None


def _parse(path: Path) -> tuple[dict[str, ET.Element], list[_Joint], str]:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise GripperError(f"{path}: not valid URDF XML ({exc})") from None
    if root.tag != "robot":
        raise GripperError(f"{path}: not a URDF file (root element <{root.tag}>)")
    links = {link.get("name"): link for link in root.findall("link")}
    joints = []
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise GripperError(f"{path}: joint {j.get('name')!r} needs <parent> and <child>")
        axis_elem, limit = j.find("axis"), j.find("limit")
        axis = np.array([float(v) for v in (axis_elem.get("xyz", "1 0 0") if axis_elem is not None else "1 0 0").split()])
        norm = np.linalg.norm(axis)
        where = f"joint {j.get('name')!r}"
        get = (lambda key, default: float(limit.get(key, default))) if limit is not None else (lambda key, default: default)
        joints.append(_Joint(j.get("name", "?"), j.get("type", "fixed"), parent.get("link"), child.get("link"),
                             urdf_origin(j.find("origin"), where, path), axis / norm if norm > 0 else axis,
                             get("lower", 0.0), get("upper", 0.0), get("effort", 0.0), get("velocity", 0.0)))
    return links, joints, root.get("name", path.stem)


def _fixed_group(root: str, joints: list[_Joint], stop: set[str]) -> dict[str, np.ndarray]:
    """Links rigidly attached to ``root`` by fixed joints (not crossing into ``stop``), with their poses (4, 4)
    in root's frame."""
    poses = {root: np.eye(4)}
    todo = [root]
    while todo:
        parent = todo.pop()
        for j in joints:
            if j.parent == parent and j.kind == "fixed" and j.child not in poses and j.child not in stop:
                poses[j.child] = poses[parent] @ j.origin
                todo.append(j.child)
    return poses


def _collision_meshes(path: Path, links: dict[str, ET.Element], poses: dict[str, np.ndarray]) -> list[trimesh.Trimesh]:
    """Every collision element of the links, placed by ``poses`` (link -> (4, 4))."""
    meshes = []
    for name, pose in poses.items():
        link = links.get(name)
        if link is None:
            continue
        for i, elem in enumerate(link.findall("collision")):
            where = f"link {name!r} collision {i + 1}"
            geom = elem.find("geometry")
            if geom is None:
                raise GripperError(f"{path}: {where}: no <geometry>")
            piece = urdf_piece(geom, where, path, [])
            piece.apply_transform(pose @ urdf_origin(elem.find("origin"), where, path))
            meshes.append(piece)
    return meshes


def _mass(links: dict[str, ET.Element], names) -> float:
    return sum(float(m.get("value", 0.0)) for n in names if n in links for m in links[n].findall("inertial/mass"))


def _clip(mesh: trimesh.Trimesh, axis: int, lo: float, hi: float) -> np.ndarray:
    """Vertices (P, 3) of the mesh's surface between lo <= x[axis] <= hi: the triangles' corners inside, and
    where their edges cross the two planes (the corners of the triangles clipped to the slab).

    Hand-written (a few lines of numpy) because trimesh's plane slicing needs shapely."""
    tri = np.asarray(mesh.triangles, dtype=float)
    corners = tri.reshape(-1, 3)
    inside = corners[(corners[:, axis] >= lo) & (corners[:, axis] <= hi)]
    a = tri.reshape(-1, 3)
    b = tri[:, [1, 2, 0], :].reshape(-1, 3)
    da = b[:, axis] - a[:, axis]
    out = [inside]
    for value in (lo, hi):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (value - a[:, axis]) / da
        hit = (da != 0) & (t >= 0) & (t <= 1)
        out.append(a[hit] + t[hit, None] * (b[hit] - a[hit]))
    return np.concatenate(out)


def slabs(mesh: trimesh.Trimesh, tolerance: float) -> list[np.ndarray]:
    """The mesh cut into slabs along z (its frame's), a new slab wherever the x-y outline of the next
    0.1 mm-resolved interval differs from the slab's by more than ``tolerance`` (m); each slab's points
    (P, 3) (its surface's vertices and cut points)."""
    z = np.unique(np.round(np.asarray(mesh.vertices)[:, 2], 4))
    cuts = [z[0]]
    for v in z[1:]:
        if v - cuts[-1] >= MIN_SLAB:
            cuts.append(v)
    if len(cuts) == 1:
        cuts.append(z[-1])
    elif cuts[-1] < z[-1]:
        cuts[-1] = z[-1]               # a last interval thinner than MIN_SLAB joins the one before
    # The ends exactly (the cuts between are rounded to 0.1 mm): no vertex beyond the first and last slab.
    heights = np.asarray(mesh.vertices)[:, 2]
    cuts[0], cuts[-1] = float(heights.min()), float(heights.max())
    pieces, current, bounds = [], None, None
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        pts = _clip(mesh, 2, lo, hi)
        if not len(pts):
            continue
        b = np.concatenate([pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)])
        if current is not None and np.abs(b - bounds).max() <= tolerance:
            current = np.concatenate([current, pts])
            bounds = np.concatenate([np.minimum(bounds[:2], b[:2]), np.maximum(bounds[2:], b[2:])])
        else:
            if current is not None:
                pieces.append(current)
            current, bounds = pts, b
    if current is not None:
        pieces.append(current)
    return pieces


def _hull(points: np.ndarray) -> trimesh.Trimesh | None:
    try:
        hull = trimesh.convex.convex_hull(points)
    except (QhullError, ValueError):       # qhull refuses flat point sets; a flat slab holds no volume
        return None
    return hull if hull.volume > 1e-12 else None


def _pieces(meshes: list[trimesh.Trimesh], to_gripper: np.ndarray, tolerance: float) -> list[trimesh.Trimesh]:
    """Convex slab pieces (gripper frame) of collision meshes given in the hand's frame."""
    out = []
    for m in meshes:
        m = m.copy()
        m.apply_transform(to_gripper)
        for pts in slabs(m, tolerance):
            hull = _hull(pts)
            if hull is not None:
                out.append(hull)
    return out


def _chebyshev(eq: np.ndarray) -> tuple[np.ndarray, float]:
    """The centre (3,) and radius (m) of the largest ball inside the halfspaces ``eq`` (n . x + d <= 0)."""
    lp = linprog(c=[0.0, 0.0, 0.0, -1.0], A_ub=np.column_stack([eq[:, :3], np.ones(len(eq))]), b_ub=-eq[:, 3],
                 bounds=[(None, None)] * 3 + [(0.0, None)])
    return lp.x[:3], float(lp.x[3])


def inset_convex(vertices: np.ndarray, depth: float) -> tuple[np.ndarray, float]:
    """The convex hull of slab piece ``vertices`` (V, 3) with its faces moved inwards (m): by ``depth`` across
    the approach axis (z), and by at most 0.45 of the piece's thickness along z, where the slab meets its
    neighbours (a thin slab's outer z faces move in less); faces in between by the blend of the two by their
    normal's z. Returns the inset's vertices (P, 3) and the smallest depth any face moved (m).

    For engines that collide convex hulls a margin outside their vertices (Bullet): the inset hull, grown
    by the margin, is the piece again (corners rounded). Hand-written (scipy's halfspace intersection about
    the Chebyshev centre, found by a linear program) because trimesh has no polytope offset."""
    vertices = np.asarray(vertices, dtype=float)
    eq = ConvexHull(vertices).equations                  # rows (n, d): n . x + d <= 0 inside, |n| = 1
    along = min(depth, 0.45 * float(np.ptp(vertices[:, 2])))
    nz = np.abs(eq[:, 2])
    offset = (1.0 - nz) * depth + nz * along
    shifted = eq.copy()
    shifted[:, 3] += offset
    centre, radius = _chebyshev(shifted)
    if radius <= 1e-6:                                   # too thin across as well: half its inradius all round
        centre, inradius = _chebyshev(eq)
        offset = np.full(len(eq), min(depth, 0.5 * inradius))
        shifted = eq.copy()
        shifted[:, 3] += offset
    return HalfspaceIntersection(shifted, centre).intersections, float(offset.min())


def _inertial(pieces: list[trimesh.Trimesh], mass: float, origin: np.ndarray) -> Inertial:
    """Mass properties of pieces at one uniform density, in a frame at ``origin`` (3,) (gripper axes)."""
    volumes = np.array([p.volume for p in pieces])
    density = mass / volumes.sum()
    com = sum(v * p.center_mass for v, p in zip(volumes, pieces)) / volumes.sum()
    inertia = np.zeros((3, 3))
    for v, p in zip(volumes, pieces):
        d = p.center_mass - com
        m = density * v
        inertia += density * p.moment_inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
    return Inertial(float(mass), tuple(map(float, com - origin)), tuple(map(tuple, inertia.tolist())))


def _box(points: np.ndarray) -> tuple[float, ...]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (*map(float, 0.5 * (lo + hi)), *map(float, 0.5 * (hi - lo)))


def _finger_joints(path: Path, joints: list[_Joint], profile: RobotProfile) -> list[_Joint]:
    """The -x and the +x finger's prismatic joints, both children of one hand link, with opposite axes."""
    prismatic = [j for j in joints if j.kind == "prismatic"]
    if profile.finger_links is not None:
        by_child = {j.child: j for j in prismatic}
        missing = [f for f in profile.finger_links if f not in by_child]
        if missing:
            raise GripperError(f"{path}: finger link {missing[0]!r} is not the child of a prismatic joint")
        finger_joints = [by_child[f] for f in profile.finger_links]
    else:
        parents = [j.parent for j in prismatic if profile.hand_link is None or j.parent == profile.hand_link]
        hands = sorted({p for p in parents if parents.count(p) == 2})
        if len(hands) != 1:
            raise GripperError(f"{path}: expected one link with two prismatic finger joints, found "
                               f"{len(hands)}; name them (hand_link, finger_links)")
        first, second = [j for j in prismatic if j.parent == hands[0]]
        finger_joints = [second, first]               # the first joint in the file opens along +x
    hand = finger_joints[0].parent
    if finger_joints[1].parent != hand or (profile.hand_link is not None and hand != profile.hand_link):
        raise GripperError(f"{path}: the finger joints {finger_joints[0].name!r} and {finger_joints[1].name!r} "
                           f"must both be children of the hand link{f' {profile.hand_link!r}' if profile.hand_link else ''}")
    axes = [j.origin[:3, :3] @ j.axis for j in finger_joints]       # hand frame, the direction of +q
    if axes[0] @ axes[1] > -0.999:
        raise GripperError(f"{path}: the finger joints' axes are not opposite: {axes[0].round(3)} and "
                           f"{axes[1].round(3)} (only parallel grippers are modelled)")
    return finger_joints


def _finger_pose(joint: _Joint, q: float) -> np.ndarray:
    """The finger link's pose (4, 4) in the hand frame at joint position q (m)."""
    slide = np.eye(4)
    slide[:3, 3] = joint.axis * q
    return joint.origin @ slide


def _middle(points: np.ndarray) -> np.ndarray:
    return 0.5 * (points.min(axis=0) + points.max(axis=0))


def _gripper_axes(path: Path, finger_joints: list[_Joint], palm_meshes: list, finger_meshes: list[list]) -> np.ndarray:
    """The gripper frame's axes in the hand's (3, 3 rows): x the closing axis (the +x finger opens along
    it), z the approach."""
    opens = finger_joints[1].origin[:3, :3] @ finger_joints[1].axis
    x = opens / np.linalg.norm(opens)
    # The approach: from the middle of the hand's bounding box to the middle of the fingers' (a vertex mean
    # would lean towards where the meshes are finest), snapped to the hand frame's nearest axis within
    # SNAP_DEGREES (robot files align their hands with the link's frame; a mesh's asymmetry tilts the estimate).
    hand_centre = _middle(np.concatenate([m.vertices for m in palm_meshes])) if palm_meshes else np.zeros(3)
    finger_centre = _middle(np.concatenate([np.asarray(m.vertices) @ _finger_pose(finger_joints[k], 0)[:3, :3].T
                                            + _finger_pose(finger_joints[k], 0)[:3, 3]
                                            for k in (0, 1) for m in finger_meshes[k]]))
    towards = finger_centre - hand_centre
    z = towards - (towards @ x) * x
    if np.linalg.norm(z) < 1e-6:
        raise GripperError(f"{path}: cannot tell the approach axis: the fingers' geometry is not ahead of the hand's")
    z /= np.linalg.norm(z)
    nearest = np.eye(3)[int(np.argmax(np.abs(z)))] * np.sign(z[int(np.argmax(np.abs(z)))])
    if abs(nearest @ x) < 1e-9 and nearest @ z > np.cos(np.radians(SNAP_DEGREES)):
        z = nearest
    return np.stack([x, np.cross(z, x), z])


def _opening(path: Path, finger_joints: list[_Joint], finger_meshes: list[list],
             rot: np.ndarray) -> tuple[float, float, float, list[float]]:
    """The opening (m), the inner faces' x at it (gripper axes, hand origin), and the joint positions there."""
    def inner(k: int, q: float) -> float:
        pose = _finger_pose(finger_joints[k], q)
        x = np.concatenate([np.asarray(m.vertices) @ pose[:3, :3].T + pose[:3, 3] for m in finger_meshes[k]]) @ rot.T
        return float(x[:, 0].max() if k == 0 else x[:, 0].min())

    limits = [(j.lower, j.upper) for j in finger_joints]
    gaps = [(inner(1, limits[1][i]) - inner(0, limits[0][i]), inner(0, limits[0][i]), inner(1, limits[1][i]))
            for i in (0, 1)]
    open_i = int(np.argmax([g[0] for g in gaps]))
    opening, inner0, inner1 = gaps[open_i]
    closed = gaps[1 - open_i][0]
    if not opening > 0:
        raise GripperError(f"{path}: the fingers never open (gap {opening * 1e3:.3g} mm at both limits)")
    if abs(closed) > CLOSED_GAP_TOLERANCE:
        raise GripperError(f"{path}: the fingers close to a gap of {closed * 1e3:.3g} mm, not to 0 (fingers that "
                           "do not close fully are not modelled)")
    return opening, inner0, inner1, [limits[k][open_i] for k in (0, 1)]


def _contact_faces(finger_joints, finger_meshes, rot, q_open, inner0, inner1, tolerance: float) -> np.ndarray:
    """Both fingers' contact faces (P, 3): each finger's cross-section within ``tolerance`` of its
    innermost point, in gripper axes about the hand origin."""
    faces = []
    for k, inner in ((0, inner0), (1, inner1)):
        pose = _finger_pose(finger_joints[k], q_open[k])
        for m in finger_meshes[k]:
            mg = m.copy()
            mg.apply_transform(pose)
            mg.vertices = np.asarray(mg.vertices) @ rot.T
            lo, hi = (inner - tolerance, inner + 1.0) if k == 0 else (inner - 1.0, inner + tolerance)
            faces.append(_clip(mg, 0, lo, hi))
    return np.concatenate(faces)


def _grasp_centre(path: Path, face: np.ndarray, rot: np.ndarray, hand: str, joints: list[_Joint], fingers: list[str],
                  tcp_link: str | None, inner0: float, inner1: float) -> tuple[np.ndarray, str]:
    """The grasp centre (3,) in gripper axes about the hand origin, midway between the faces along x,
    and a note saying where it came from."""
    if tcp_link is not None:
        group = _fixed_group(hand, joints, set(fingers))
        if tcp_link not in group:
            raise GripperError(f"{path}: tcp_link {tcp_link!r} is not fixed to the hand link {hand!r}")
        centre, note = rot @ group[tcp_link][:3, 3], f"grasp centre at {tcp_link!r}"
    else:
        centre, note = _middle(face), "grasp centre at the middle of the pads' faces"
    centre[0] = 0.5 * (inner0 + inner1)
    return centre, note


def _masses_and_drive(path: Path, links, palm_links, finger_group, finger_joints,
                      profile: RobotProfile) -> tuple[dict[str, float], float, float]:
    """The palm's and a finger's mass (kg), the grip force (N) and closing speed (m/s): the profile's, or the URDF's."""
    masses = {"palm": profile.palm_mass if profile.palm_mass is not None else _mass(links, palm_links),
              "finger": profile.finger_mass if profile.finger_mass is not None else _mass(links, finger_group)}
    for key, value in masses.items():
        if not value > 0:
            raise GripperError(f"{path}: no {key} mass in the URDF (<inertial><mass>): give {key}_mass in the profile")
    force = profile.grip_force if profile.grip_force is not None else min(j.effort for j in finger_joints)
    speed = profile.closing_speed if profile.closing_speed is not None else min(j.velocity for j in finger_joints)
    if not (force > 0 and speed > 0):
        raise GripperError(f"{path}: the finger joints give no effort or velocity limit: give grip_force and "
                           "closing_speed in the profile")
    return masses, float(force), float(speed)


def _build(path: Path, profile: RobotProfile) -> GripperSpec:
    """Read the URDF, find the fingers and the gripper frame, measure the opening and the pads, and cut
    the hand and the fingers into convex pieces for both engines (see the module docstring)."""
    links, joints, robot_name = _parse(path)
    finger_joints = _finger_joints(path, joints, profile)
    hand = finger_joints[0].parent
    fingers = [j.child for j in finger_joints]
    palm_links = _fixed_group(hand, joints, set(fingers))
    finger_groups = [_fixed_group(f, joints, set()) for f in fingers]
    palm_meshes = _collision_meshes(path, links, palm_links)
    finger_meshes = [_collision_meshes(path, links, g) for g in finger_groups]
    if not all(finger_meshes):
        raise GripperError(f"{path}: finger links {fingers} need collision geometry")

    rot = _gripper_axes(path, finger_joints, palm_meshes, finger_meshes)
    opening, inner0, inner1, q_open = _opening(path, finger_joints, finger_meshes, rot)
    face = _contact_faces(finger_joints, finger_meshes, rot, q_open, inner0, inner1, profile.pad_tolerance)
    centre, tcp_note = _grasp_centre(path, face, rot, hand, joints, fingers, profile.tcp_link, inner0, inner1)
    to_gripper = np.eye(4)
    to_gripper[:3, :3] = rot
    to_gripper[:3, 3] = -centre                                    # applied after the rotation
    face = face - centre
    half_width = float(np.abs(face[:, 1]).max())
    z_lo, z_hi = float(face[:, 2].min()), float(face[:, 2].max())
    if not z_lo < 0 < z_hi:
        raise GripperError(f"{path}: the grasp centre is not between the ends of the pads' faces "
                           f"({z_lo * 1e3:.3g} to {z_hi * 1e3:.3g} mm along the approach)")

    palm_pieces = _pieces(palm_meshes, to_gripper, profile.slab_tolerance)
    finger_pieces = [_pieces([m.copy().apply_transform(_finger_pose(finger_joints[k], q_open[k]))
                              for m in finger_meshes[k]], to_gripper, profile.slab_tolerance) for k in (0, 1)]
    if not palm_pieces:
        raise GripperError(f"{path}: the hand link {hand!r} has no collision geometry")
    # The pad's thickness: the finger's depth behind its face on the jaw line (z = 0).
    depth = [float(np.ptp(np.concatenate([_clip(p, 2, -2.5e-4, 2.5e-4) for p in finger_pieces[k]])[:, 0]))
             for k in (0, 1)]
    masses, force, speed = _masses_and_drive(path, links, palm_links, finger_groups[0], finger_joints, profile)

    profile_name = profile.name or robot_name
    spec0 = GripperSpec(name=profile_name, max_opening=float(opening), pad_size=(min(depth), 2.0 * half_width,
                                                                                z_hi - z_lo),
                        finger_mass=float(masses["finger"]), palm_thickness=float(np.ptp(np.concatenate(
                            [p.vertices for p in palm_pieces])[:, 2])), palm_mass=float(masses["palm"]),
                        closing_speed=speed, grip_force=force, palm_clearance=float(-z_lo),
                        description=profile.description or f"{robot_name} from {path.name}")
    body = [spec0.pad_center(k) for k in (0, 1)]
    local = [[p.vertices - body[k] for p in finger_pieces[k]] for k in (0, 1)]
    palm_vertices = [np.asarray(p.vertices) for p in palm_pieces]
    files = write_pieces(profile_name, {"palm": palm_vertices, "finger0": local[0], "finger1": local[1]})
    # The planner's finger boxes: finger 0's, x from its face; finger 1's mirrored; both kept (conservative).
    w2 = 0.5 * opening
    finger_boxes = [_box(p.vertices + np.array([w2, 0.0, 0.0])) for p in finger_pieces[0]]
    finger_boxes += [_box(p.vertices * np.array([-1.0, 1.0, 1.0]) + np.array([w2, 0.0, 0.0])) for p in finger_pieces[1]]
    notes = [f"opening {opening * 1e3:.2f} mm from the limits of {finger_joints[0].name!r} and "
             f"{finger_joints[1].name!r}", tcp_note,
             f"grip force {force:g} N ({'profile' if profile.grip_force is not None else 'joint effort'}), closing "
             f"speed {speed:g} m/s ({'profile' if profile.closing_speed is not None else 'joint velocity'})",
             f"masses: hand {masses['palm']:g} kg, finger {masses['finger']:g} kg; inertia from the pieces"]
    robot = RobotHand(
        palm_pieces=tuple(palm_vertices), palm_files=tuple(files["palm"]),
        finger_pieces=(tuple(local[0]), tuple(local[1])),
        finger_files=(tuple(files["finger0"]), tuple(files["finger1"])),
        palm_boxes=tuple(_box(v) for v in palm_vertices), finger_boxes=tuple(finger_boxes),
        palm_inertial=_inertial(palm_pieces, masses["palm"], np.zeros(3)),
        finger_inertial=tuple(_inertial(finger_pieces[k], masses["finger"], body[k]) for k in (0, 1)),
        source=str(path), links=(hand, fingers[0], fingers[1]), notes=tuple(notes))
    log.info("gripper %r from %s: %s", profile_name, path, "; ".join(notes))
    return dataclasses.replace(spec0, robot=robot)

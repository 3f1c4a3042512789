"""Parallel-jaw grasps, their contacts, and the antipodal candidate sampler.

A grasp is a centre x and a unit closing axis v (Section III-A); the jaws
open to the gripper's maximum width w. Jaw 1 starts at x - (w/2) v and
closes along +v, jaw 2 starts at x + (w/2) v and closes along -v; each stops
at the first point where it enters the object (Section III-C; the sign change
of the SDF is refined by false position instead of stopping in an epsilon band).

For the simulators a grasp also carries an approach direction a, orthogonal
to v, along which the fingers point (palm on the -a side). The gripper frame
has x = v, z = a, y = z cross x.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from planning.approach import JawGeometry, choose_approaches
from planning.mesh import MeshError, PreparedObject
from planning.quality import friction_cone_facet_normals

# Contact status codes, per jaw pair.
CONTACT_OK = 0
CONTACT_MISSED = 1          # the jaws closed on nothing
CONTACT_START_INSIDE = 2    # a jaw starts inside the object (object wider than the opening there)
CONTACT_STATUS_NAMES = {CONTACT_OK: "ok", CONTACT_MISSED: "missed", CONTACT_START_INSIDE: "start_inside"}
# Ray status codes (as SignedDistanceField.first_crossing and planning.contacts.first_hits): 0 hit,
# 1 nothing within the length, 2 the ray starts inside the object.
RAY_HIT, RAY_NONE, RAY_START_INSIDE = 0, 1, 2


class NoGraspError(MeshError):
    """No antipodal grasp fits the gripper on this object."""


@dataclass(frozen=True)
class Grasp:
    """One parallel-jaw grasp in the object's principal frame: centre (3,) m, unit axis (3,),
    unit approach (3,) orthogonal to the axis, width m (maximum opening)."""

    center: np.ndarray
    axis: np.ndarray
    approach: np.ndarray
    width: float

    def pose(self) -> np.ndarray:
        """Gripper frame (4, 4) in the object frame: x = axis, z = approach, origin = centre."""
        return grasp_poses(self.center[None], self.axis[None], self.approach[None])[0]


@dataclass(frozen=True)
class GraspSet:
    """K grasps as arrays: centers (K, 3) m, axes (K, 3), approaches (K, 3), common width m."""

    centers: np.ndarray
    axes: np.ndarray
    approaches: np.ndarray
    width: float

    def __len__(self) -> int:
        return len(self.centers)

    def __getitem__(self, k: int) -> Grasp:
        return Grasp(self.centers[k], self.axes[k], self.approaches[k], self.width)

    def take(self, idx) -> "GraspSet":
        idx = np.asarray(idx)
        return GraspSet(self.centers[idx], self.axes[idx], self.approaches[idx], self.width)

    def poses(self) -> np.ndarray:
        """Gripper frames (K, 4, 4) in the object frame."""
        return grasp_poses(self.centers, self.axes, self.approaches)


def grasp_poses(centers: np.ndarray, axes: np.ndarray, approaches: np.ndarray) -> np.ndarray:
    """Homogeneous gripper frames (..., 4, 4) from centres, axes (frame x) and approaches (frame z)."""
    x = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    z = approaches - np.einsum("...i,...i->...", approaches, x)[..., None] * x
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    pose = np.zeros((*centers.shape[:-1], 4, 4))
    pose[..., :3, 0], pose[..., :3, 1], pose[..., :3, 2] = x, y, z
    pose[..., :3, 3] = centers
    pose[..., 3, 3] = 1.0
    return pose


def default_approaches(centers: np.ndarray, axes: np.ndarray, com: np.ndarray) -> np.ndarray:
    """Approach directions (K, 3): towards the centre of mass, orthogonal to the axis.

    The palm comes from the side of the grasp centre that faces away from the
    centre of mass. Where the centre is (nearly) on the axis through the
    centre of mass, the first of -z, -y, -x with a usable component
    orthogonal to the axis is used instead (deterministic).
    """
    v = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    to_com = np.asarray(com) - centers
    perp = to_com - np.einsum("ki,ki->k", to_com, v)[:, None] * v
    norm = np.linalg.norm(perp, axis=-1)
    out = np.empty_like(perp)
    good = norm > 1e-3
    out[good] = perp[good] / norm[good, None]
    for fallback in (np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0]), np.array([-1.0, 0.0, 0.0])):
        todo = ~good
        if not todo.any():
            break
        p = fallback - (v[todo] @ fallback)[:, None] * v[todo]
        pn = np.linalg.norm(p, axis=-1)
        ok = pn > 0.5
        idx = np.flatnonzero(todo)[ok]
        out[idx] = p[ok] / pn[ok, None]
        good[idx] = True
    return out


@dataclass(frozen=True)
class Contacts:
    """Contacts of N jaw closings: points (N, 2, 3) m, unit inward normals (N, 2, 3),
    status (N,) int8 (CONTACT_*). Points and normals are NaN where status is not ok."""

    points: np.ndarray
    normals: np.ndarray
    status: np.ndarray


def jaw_rays(centers: np.ndarray, axes: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The two jaws' rays of N closings (centers (N, 3) m, unit axes (N, 3)): origins and directions
    (2N, 3), jaw 1 of every grasp first (from x - (w/2) v along +v), then jaw 2 (from x + (w/2) v
    along -v); and N."""
    c = np.asarray(centers, dtype=float).reshape(-1, 3)
    v = np.asarray(axes, dtype=float).reshape(-1, 3)
    half = 0.5 * width
    return np.concatenate([c - half * v, c + half * v]), np.concatenate([v, -v]), len(c)


def close_jaws(origins: np.ndarray, dirs: np.ndarray, t: np.ndarray, ray_status: np.ndarray,
               n: int) -> tuple[np.ndarray, np.ndarray]:
    """Status (N,) int8 (CONTACT_*: missed when either jaw's ray meets nothing, start_inside when
    either starts inside) and contact points (N, 2, 3) (NaN unless ok) of N closings from their
    jaw_rays' distances t (2N,) and RAY_* statuses (2N,)."""
    t = t.reshape(2, n).T
    st = ray_status.reshape(2, n).T
    status = np.full(n, CONTACT_OK, dtype=np.int8)
    status[(st == RAY_NONE).any(axis=1)] = CONTACT_MISSED
    status[(st == RAY_START_INSIDE).any(axis=1)] = CONTACT_START_INSIDE
    ok = status == CONTACT_OK
    points = np.full((n, 2, 3), np.nan)
    o = origins.reshape(2, n, 3).transpose(1, 0, 2)
    d = dirs.reshape(2, n, 3).transpose(1, 0, 2)
    points[ok] = o[ok] + t[ok][..., None] * d[ok]
    return status, points


def find_contacts(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, width: float,
                  reference: bool = False) -> Contacts:
    """Close the jaws of N grasps (centers (N, 3) m, unit axes (N, 3)) on the object's SDF.

    reference=True uses the slow dense ray marcher (for tests).
    """
    origins, dirs, n = jaw_rays(centers, axes, width)
    march = obj.sdf.first_crossing_reference if reference else obj.sdf.first_crossing
    status, points = close_jaws(origins, dirs, *march(origins, dirs, width), n)
    ok = status == CONTACT_OK
    normals = np.full((n, 2, 3), np.nan)
    if ok.any():
        nrm = -obj.sdf.surface_normals(points[ok])
        normals[ok] = nrm
        bad = ~np.isfinite(nrm).all(axis=(-1, -2))
        if bad.any():
            # A vanishing SDF gradient (e.g. a medial point) defines no normal: no contact.
            idx = np.flatnonzero(ok)[bad]
            status[idx] = CONTACT_MISSED
            points[idx] = np.nan
            normals[idx] = np.nan
    return Contacts(points, normals, status)


@dataclass(frozen=True)
class AntipodalConfig:
    """Section V-A sampler settings.

    n_grasps: K candidates; friction: the sampling friction coefficient;
    cone_facets: facets of the polygonal cone both contacts must hold the axis in;
    dedupe_distance (m) and dedupe_angle (rad): a candidate closer than both to
    an accepted grasp (axis sign ignored) is a near duplicate and dropped;
    batch: contact points tried per vectorised round; max_rounds: give up after.
    jaws, approach_angles: the gripper's boxes and how many rotations about the
    axis are tried for a collision-free approach (planning.approach);
    require_clear_approach: drop candidates the open gripper cannot reach at
    any of those rotations (they could never be executed).
    """

    n_grasps: int = 250
    friction: float = 0.5
    cone_facets: int = 8
    dedupe_distance: float = 0.0025
    dedupe_angle: float = np.deg2rad(10.0)
    batch: int = 2000
    max_rounds: int = 20
    jaws: JawGeometry = field(default_factory=JawGeometry)
    approach_angles: int = 16
    require_clear_approach: bool = True

    def __post_init__(self) -> None:
        if self.n_grasps < 1:
            raise ValueError(f"n_grasps must be at least 1, got {self.n_grasps}")
        if not self.friction > 0:
            raise ValueError(f"sampling friction must be positive, got {self.friction}")


def sample_surface_points(obj: PreparedObject, count: int, rng: np.random.Generator) -> np.ndarray:
    """Points (count, 3) uniform by area on the mesh, projected onto the SDF's zero level set."""
    pts, _ = trimesh.sample.sample_surface(obj.mesh, count, seed=rng)
    pts = np.asarray(pts, dtype=float)
    for _ in range(3):
        pts = pts - obj.sdf(pts)[:, None] * obj.sdf.surface_normals(pts)
    return pts[np.isfinite(pts).all(axis=1)]


def _uniform_in_cone(axis: np.ndarray, half_angle: float, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors (N, 3) uniform on the spherical cap of the given half angle around unit axes (N, 3)."""
    n = len(axis)
    cos_t = rng.uniform(np.cos(half_angle), 1.0, n)
    sin_t = np.sqrt(1.0 - cos_t ** 2)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    helper = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(axis, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(axis, t1)
    return (cos_t[:, None] * axis + sin_t[:, None] * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2))


def axis_in_cones(contacts: Contacts, axes: np.ndarray, friction: float, facets: int) -> np.ndarray:
    """Antipodality (N,): the axis lies strictly inside contact 1's polygonal friction cone
    and its negation inside contact 2's (the cones are those of :mod:`planning.quality`)."""
    ok = contacts.status == CONTACT_OK
    result = np.zeros(len(axes), dtype=bool)
    if not ok.any():
        return result
    n = contacts.normals[ok]
    v = axes[ok]
    p1 = friction_cone_facet_normals(n[:, 0], np.full(len(v), friction), facets)
    p2 = friction_cone_facet_normals(n[:, 1], np.full(len(v), friction), facets)
    in1 = (np.einsum("nki,ni->nk", p1, v) < 0).all(axis=1)
    in2 = (np.einsum("nki,ni->nk", p2, -v) < 0).all(axis=1)
    result[ok] = in1 & in2
    return result


def _near_duplicate(center, axis, centers, axes, config: AntipodalConfig) -> bool:
    if not len(centers):
        return False
    close = np.linalg.norm(centers - center, axis=1) < config.dedupe_distance
    aligned = np.abs(axes @ axis) > np.cos(config.dedupe_angle)
    return bool((close & aligned).any())


def sample_antipodal(obj: PreparedObject, config: AntipodalConfig = AntipodalConfig(),
                     seed: int = 0) -> GraspSet:
    """Up to ``config.n_grasps`` antipodal candidates on the object (Section V-A), deterministic by seed.

    Each round samples contact points c1 on the surface and axes v uniformly
    in the friction cone around c1's inward normal, finds the far contact c2
    as the first surface met coming back from c1 + w v, and forms x = (c1 + c2) / 2.
    A candidate is kept when the jaws, closing from x -+ (w/2) v, touch the
    object with the axis inside both friction cones, the open gripper can
    approach it without touching the object (unless not required; the
    approach is the clearest of ``approach_angles`` rotations about the axis,
    preferring the one towards the centre of mass), and it is not a near
    duplicate of a kept one. Raises NoGraspError if no candidate survives.
    """
    rng = np.random.default_rng(seed)
    width = obj.gripper_width
    half_angle = np.arctan(config.friction)
    centers: list[np.ndarray] = []
    axes: list[np.ndarray] = []
    approaches: list[np.ndarray] = []
    tried = 0
    for _ in range(config.max_rounds):
        c1 = sample_surface_points(obj, config.batch, rng)
        tried += len(c1)
        n1 = -obj.sdf.surface_normals(c1)
        good = np.isfinite(n1).all(axis=1)
        c1, n1 = c1[good], n1[good]
        v = _uniform_in_cone(n1, half_angle, rng)
        t, st = obj.sdf.first_crossing(c1 + width * v, -v, width)
        hit = st == 0
        c2 = c1 + (width - np.where(hit, t, 0.0))[:, None] * v
        separation = np.linalg.norm(c2 - c1, axis=1)
        hit &= separation > 2.0 * obj.sdf.spacing
        x = 0.5 * (c1[hit] + c2[hit])
        v = v[hit]
        contacts = find_contacts(obj, x, v, width)
        keep = axis_in_cones(contacts, v, config.friction, config.cone_facets)
        x, v = x[keep], v[keep]
        # A near duplicate of a grasp kept in an earlier round is dropped whatever its approach:
        # spare it the approach search.
        kept_c, kept_a = np.array(centers).reshape(-1, 3), np.array(axes).reshape(-1, 3)
        fresh = np.array([not _near_duplicate(xi, vi, kept_c, kept_a, config) for xi, vi in zip(x, v)], dtype=bool)
        x, v = x[fresh], v[fresh]
        a, gap = choose_approaches(obj, x, v, default_approaches(x, v, obj.mass.com), width, config.jaws,
                                   config.approach_angles)
        if config.require_clear_approach:
            reachable = np.isfinite(gap)
            x, v, a = x[reachable], v[reachable], a[reachable]
        for xi, vi, ai in zip(x, v, a):
            if not _near_duplicate(xi, vi, np.array(centers).reshape(-1, 3), np.array(axes).reshape(-1, 3), config):
                centers.append(xi)
                axes.append(vi)
                approaches.append(ai)
                if len(centers) == config.n_grasps:
                    break
        if len(centers) == config.n_grasps:
            break
    if not centers:
        reach = " with a collision-free approach" if config.require_clear_approach else ""
        raise NoGraspError(obj.source, f"no antipodal grasp fits the {width * 1e3:.0f} mm gripper{reach} "
                                       f"(tried {tried} contact points at friction {config.friction})")
    return GraspSet(np.array(centers), np.array(axes), np.array(approaches), width)

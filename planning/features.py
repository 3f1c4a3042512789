"""Grasp feature maps for the correlated bandit kernel (Section IV-B): grasp parameters,
moment arms and local contact heightmaps.

``grasp_features(obj, grasps)`` returns one (K, d_m) array per feature map:

* ``"center"`` (K, 3), m: the grasp centre x (already invariant to swapping the jaws).
* ``"axis"`` (K, 6): the axis v as the upper triangle of v v^T, off-diagonal terms times
  sqrt 2, so that (x, v) and its jaw-swapped twin (x, -v) get identical values and the
  squared Euclidean distance between two encodings is 2 sin^2 of the angle between the
  axes. (The paper uses v itself, which would call the twin 180 degrees away.)
* ``"moment_arms"`` (K, 2), m: ||c_i - z|| for the two nominal contacts, in canonical
  contact order (below).
* ``"heightmaps"`` (K, 2 (2 d_h + 1)^2), m: the two contact heightmaps, flattened row-major,
  in canonical contact order.

Heightmap of one contact c with jaw closing direction d (d = v for jaw 1, -v for jaw 2):
pixel (i, j), i, j in -d_h..d_h, sits at p = c + delta (i e1 + j e2) on the plane through
c orthogonal to the axis, and its value is the signed distance h along d from that plane
to the surface, found by marching the SDF from p - r d (``obj.sdf.first_crossing``). So
h = 0 at the contact, h < 0 where the surface bulges towards the jaw (down to -r; a ray
that starts inside the object reads -r) and h > 0 where it recedes; a ray that meets
nothing within ``max_depth`` reads ``max_depth``.

Rotation invariance (the paper's "eigenvectors of the weighted covariance of the contact
points", after Tombari et al.'s SHOT frame): a first heightmap in an arbitrary tangent
basis gives the surface points it hit; their in-plane coordinates, weighted by
max(0, d_h delta - distance from the contact in 3-D), have a 2 x 2 weighted covariance
whose major eigenvector is e1; e2 = d x e1. Signs are fixed deterministically: the
weighted centroid of the hit points, if it is off the contact, else the height-weighted
first moment (the uphill direction), must have a positive component along whichever
of e1, e2 it is more aligned with. When the two
eigenvalues are (nearly) equal the centroid direction replaces e1, and when that
vanishes too the patch is rotationally symmetric and the arbitrary basis is kept. The
heightmap is then marched again on the aligned grid (exact, no image resampling).

Contact-order invariance: the contacts are put in lexicographic order of (moment arm,
heightmap pixels), so the order in which the jaws are numbered never shows.

Contacts come from ``planning.grasp.find_contacts`` at the nominal pose. A grasp whose
jaws miss the object or start inside it has no contacts; both of its "contacts" are
taken at the grasp centre (moment arms ||x - z||; heightmaps from there), a documented
convention so every feature stays finite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning.grasp import CONTACT_OK, GraspSet, find_contacts
from planning.mesh import PreparedObject

FEATURE_NAMES = ("center", "axis", "moment_arms", "heightmaps")

# Relative eigenvalue gap below which the covariance fixes no in-plane direction.
_EIGEN_GAP = 1e-3
# A centroid offset or height moment this small (relative to the pixel size) gives no direction.
_DIRECTION_TOL = 1e-3


@dataclass(frozen=True)
class HeightmapConfig:
    """Contact heightmaps (Section IV-B.2).

    half_width: d_h, pixels either side of the contact, so each map has (2 d_h + 1)^2
        pixels (default 5: 11 x 11 = 121).
    pixel_size: delta, m, spacing of the pixels on the tangent plane (default 2 mm, so a
        map spans 20 mm, about a PR2 finger pad; the default SDF cell of a 100 mm object is 1.6 mm).
    back_up: r, m, how far in front of the contact plane (towards the jaw) the rays
        start (default 10 mm), the most negative height.
    max_depth: m, the height recorded where a ray meets no surface (default 20 mm).
    """

    half_width: int = 5
    pixel_size: float = 0.002
    back_up: float = 0.01
    max_depth: float = 0.02

    def __post_init__(self) -> None:
        if self.half_width < 1:
            raise ValueError(f"heightmap half_width must be at least 1, got {self.half_width}")
        if not self.pixel_size > 0:
            raise ValueError(f"heightmap pixel_size must be positive, got {self.pixel_size}")
        if self.back_up < 0:
            raise ValueError(f"heightmap back_up must be non-negative, got {self.back_up}")
        if not self.max_depth > 0:
            raise ValueError(f"heightmap max_depth must be positive, got {self.max_depth}")

    @property
    def pixels(self) -> int:
        """Pixels per heightmap, (2 d_h + 1)^2."""
        return (2 * self.half_width + 1) ** 2


def feature_dims(config: HeightmapConfig = HeightmapConfig()) -> dict[str, int]:
    """Width d_m of each feature map returned by :func:`grasp_features`."""
    return {"center": 3, "axis": 6, "moment_arms": 2, "heightmaps": 2 * config.pixels}


def axis_encoding(axes: np.ndarray) -> np.ndarray:
    """Sign-invariant encoding (K, 6) of unit axes (K, 3): v_x^2, v_y^2, v_z^2,
    sqrt2 v_x v_y, sqrt2 v_x v_z, sqrt2 v_y v_z."""
    v = np.asarray(axes, dtype=float).reshape(-1, 3)
    s = np.sqrt(2.0)
    return np.stack([v[:, 0] ** 2, v[:, 1] ** 2, v[:, 2] ** 2,
                     s * v[:, 0] * v[:, 1], s * v[:, 0] * v[:, 2], s * v[:, 1] * v[:, 2]], axis=1)


def tangent_frame(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic orthonormal basis (t1, t2), each (N, 3), of the plane orthogonal to
    unit directions (N, 3), with t2 = d x t1. It depends on d alone (not on which jaw)."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    # The world axis least aligned with d keeps the cross product well conditioned.
    helper = np.eye(3)[np.argmin(np.abs(d), axis=1)]
    t1 = np.cross(d, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(d, t1)


def _pixel_offsets(config: HeightmapConfig) -> np.ndarray:
    """Pixel indices (P, 2) as (i, j), row-major, i and j in -d_h..d_h."""
    r = np.arange(-config.half_width, config.half_width + 1)
    i, j = np.meshgrid(r, r, indexing="ij")
    return np.stack([i.ravel(), j.ravel()], axis=1).astype(float)


def _march_heights(obj: PreparedObject, origins: np.ndarray, directions: np.ndarray,
                   config: HeightmapConfig, reference: bool) -> np.ndarray:
    """Heights (N,) of rays starting r before their pixel (origins (N, 3) are the pixels)."""
    start = origins - config.back_up * directions
    march = obj.sdf.first_crossing_reference if reference else obj.sdf.first_crossing
    t, status = march(start, directions, config.back_up + config.max_depth)
    h = np.full(len(origins), config.max_depth)
    hit = status == 0
    h[hit] = t[hit] - config.back_up
    h[status == 2] = -config.back_up
    return h


def _aligned_axes(uv: np.ndarray, heights: np.ndarray, config: HeightmapConfig) -> np.ndarray:
    """In-plane unit direction e1 (N, 2), in tangent-basis coordinates, from first-pass maps.

    uv: (P, 2) pixel positions (m); heights: (N, P). Vectorised over N patches.
    """
    n = len(heights)
    hit = heights < config.max_depth
    dist = np.sqrt((uv ** 2).sum(axis=1)[None, :] + heights ** 2)
    w = np.where(hit, np.maximum(config.half_width * config.pixel_size - dist, 0.0), 0.0)
    total = w.sum(axis=1)
    safe = np.where(total > 0, total, 1.0)
    centroid = (w @ uv) / safe[:, None]                                   # (N, 2)
    du = uv[None, :, :] - centroid[:, None, :]                            # (N, P, 2)
    cov = np.einsum("np,npi,npj->nij", w, du, du) / safe[:, None, None]
    evals, evecs = np.linalg.eigh(cov)                                    # ascending
    e1 = evecs[:, :, 1]
    gap = (evals[:, 1] - evals[:, 0]) / np.maximum(evals[:, 1] + evals[:, 0], 1e-300)
    mean_h = (w * heights).sum(axis=1) / safe
    moment = np.einsum("np,pi->ni", w * (heights - mean_h[:, None]), uv) / safe[:, None]

    tol_c = _DIRECTION_TOL * config.pixel_size
    tol_m = _DIRECTION_TOL * config.pixel_size ** 2
    c_norm = np.linalg.norm(centroid, axis=1)
    # Degenerate covariance: the centroid's direction, else the arbitrary basis.
    flat = gap < _EIGEN_GAP
    use_c = flat & (c_norm > tol_c)
    e1 = np.where(use_c[:, None], centroid / np.where(c_norm > 0, c_norm, 1.0)[:, None], e1)
    e1 = np.where((flat & ~use_c)[:, None], np.array([1.0, 0.0]), e1)

    e2 = np.stack([-e1[:, 1], e1[:, 0]], axis=1)
    sign = np.zeros(n)
    # The centroid decides if it is off the contact, else the height moment; each by its
    # larger component, so that a component at noise level never decides.
    for vec, tol in ((centroid, tol_c), (moment, tol_m)):
        s1, s2 = (vec * e1).sum(axis=1), (vec * e2).sum(axis=1)
        s = np.where(np.abs(s1) >= np.abs(s2), s1, s2)
        decide = (sign == 0) & (np.abs(s) > tol)
        sign[decide] = np.sign(s[decide])
    sign[sign == 0] = 1.0
    return e1 * sign[:, None]


def contact_heightmaps(obj: PreparedObject, points: np.ndarray, directions: np.ndarray,
                       config: HeightmapConfig = HeightmapConfig()) -> np.ndarray:
    """Rotation-invariant heightmaps (N, P), m, at contacts points (N, 3) seen by jaws
    closing along unit directions (N, 3); P = (2 d_h + 1)^2, row-major over (i, j).
    Vectorised over contacts and pixels (two passes of SDF ray marching)."""
    return _heightmaps(obj, points, directions, config, reference=False)


def _heightmaps(obj, points, directions, config, reference):
    c = np.asarray(points, dtype=float).reshape(-1, 3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    n = len(c)
    if n == 0:
        return np.zeros((0, config.pixels))
    ij = _pixel_offsets(config)
    uv = config.pixel_size * ij
    t1, t2 = tangent_frame(d)
    first = c[:, None] + uv[None, :, 0, None] * t1[:, None] + uv[None, :, 1, None] * t2[:, None]
    dirs = np.repeat(d, len(ij), axis=0)
    h0 = _march_heights(obj, first.reshape(-1, 3), dirs, config, reference).reshape(n, -1)
    e = _aligned_axes(uv, h0, config)
    e1 = e[:, :1] * t1 + e[:, 1:] * t2
    e2 = np.cross(d, e1)
    pix = c[:, None] + uv[None, :, 0, None] * e1[:, None] + uv[None, :, 1, None] * e2[:, None]
    return _march_heights(obj, pix.reshape(-1, 3), dirs, config, reference).reshape(n, -1)


def contact_heightmaps_reference(obj: PreparedObject, points: np.ndarray, directions: np.ndarray,
                                 config: HeightmapConfig = HeightmapConfig()) -> np.ndarray:
    """Slow reference for :func:`contact_heightmaps`: one contact and one pixel at a time,
    the dense reference ray marcher, and a per-contact eigen-decomposition."""
    c = np.asarray(points, dtype=float).reshape(-1, 3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    ij = _pixel_offsets(config)
    out = np.zeros((len(c), len(ij)))
    for k in range(len(c)):
        t1, t2 = (b[0] for b in tangent_frame(d[k:k + 1]))
        h0 = np.array([_march_heights(obj, (c[k] + config.pixel_size * (i * t1 + j * t2))[None],
                                      d[k:k + 1], config, True)[0] for i, j in ij])
        e = _aligned_axis_reference(config.pixel_size * ij, h0, config)
        e1 = e[0] * t1 + e[1] * t2
        e2 = np.cross(d[k], e1)
        out[k] = [_march_heights(obj, (c[k] + config.pixel_size * (i * e1 + j * e2))[None],
                                 d[k:k + 1], config, True)[0] for i, j in ij]
    return out


def _aligned_axis_reference(uv: np.ndarray, heights: np.ndarray, config: HeightmapConfig) -> np.ndarray:
    """:func:`_aligned_axes` for one patch, pixel by pixel (the reference)."""
    radius = config.half_width * config.pixel_size
    w = np.zeros(len(uv))
    for p, ((a, b), h) in enumerate(zip(uv, heights)):
        if h < config.max_depth:
            w[p] = max(radius - np.sqrt(a * a + b * b + h * h), 0.0)
    total = w.sum() if w.sum() > 0 else 1.0
    centroid = sum(w[p] * uv[p] for p in range(len(uv))) / total
    cov = sum(w[p] * np.outer(uv[p] - centroid, uv[p] - centroid) for p in range(len(uv))) / total
    mean_h = sum(w[p] * heights[p] for p in range(len(uv))) / total
    moment = sum(w[p] * (heights[p] - mean_h) * uv[p] for p in range(len(uv))) / total
    evals, evecs = np.linalg.eigh(cov)
    e1 = evecs[:, 1]
    tol_c, tol_m = _DIRECTION_TOL * config.pixel_size, _DIRECTION_TOL * config.pixel_size ** 2
    if (evals[1] - evals[0]) / max(evals[1] + evals[0], 1e-300) < _EIGEN_GAP:
        norm = np.linalg.norm(centroid)
        e1 = centroid / norm if norm > tol_c else np.array([1.0, 0.0])
    e2 = np.array([-e1[1], e1[0]])
    for vec, tol in ((centroid, tol_c), (moment, tol_m)):
        s1, s2 = float(vec @ e1), float(vec @ e2)
        s = s1 if abs(s1) >= abs(s2) else s2
        if abs(s) > tol:
            return e1 * np.sign(s)
    return e1


def _canonical_order(arms: np.ndarray, maps: np.ndarray) -> np.ndarray:
    """True (K,) where contact 2 comes first: lexicographic order of (moment arm, pixels)."""
    keys = np.concatenate([arms[:, :, None], maps], axis=2)               # (K, 2, 1 + P)
    diff = keys[:, 0] - keys[:, 1]
    nonzero = diff != 0
    first = np.argmax(nonzero, axis=1)
    decisive = diff[np.arange(len(diff)), first]
    return nonzero.any(axis=1) & (decisive > 0)


def _contacts_and_dirs(obj: PreparedObject, grasps: GraspSet) -> tuple[np.ndarray, np.ndarray]:
    """Nominal contact points (K, 2, 3) (grasp centre where there is none) and the jaws'
    closing directions (K, 2, 3): +v for jaw 1, -v for jaw 2."""
    contacts = find_contacts(obj, grasps.centers, grasps.axes, grasps.width)
    points = contacts.points.copy()
    missing = contacts.status != CONTACT_OK
    points[missing] = np.asarray(grasps.centers, dtype=float)[missing, None, :]
    v = np.asarray(grasps.axes, dtype=float)
    return points, np.stack([v, -v], axis=1)


def _assemble(obj, grasps, points, maps) -> dict[str, np.ndarray]:
    arms = np.linalg.norm(points - obj.mass.com, axis=2)                  # (K, 2)
    swap = _canonical_order(arms, maps)
    arms = np.where(swap[:, None], arms[:, ::-1], arms)
    maps = np.where(swap[:, None, None], maps[:, ::-1], maps)
    return {"center": np.asarray(grasps.centers, dtype=float).copy(),
            "axis": axis_encoding(grasps.axes),
            "moment_arms": arms,
            "heightmaps": maps.reshape(len(grasps), -1)}


def grasp_features(obj: PreparedObject, grasps: GraspSet,
                   config: HeightmapConfig = HeightmapConfig()) -> dict[str, np.ndarray]:
    """Feature maps of K grasps on an object, each a (K, d_m) float array keyed by
    FEATURE_NAMES (widths in :func:`feature_dims`; see the module docstring for units).
    Vectorised over grasps, contacts and pixels."""
    k = len(grasps)
    points, dirs = _contacts_and_dirs(obj, grasps)
    maps = contact_heightmaps(obj, points.reshape(-1, 3), dirs.reshape(-1, 3), config)
    return _assemble(obj, grasps, points, maps.reshape(k, 2, -1))


def grasp_features_reference(obj: PreparedObject, grasps: GraspSet,
                             config: HeightmapConfig = HeightmapConfig()) -> dict[str, np.ndarray]:
    """Slow reference for :func:`grasp_features` (per-pixel heightmaps)."""
    k = len(grasps)
    points, dirs = _contacts_and_dirs(obj, grasps)
    maps = contact_heightmaps_reference(obj, points.reshape(-1, 3), dirs.reshape(-1, 3), config)
    return _assemble(obj, grasps, points, maps.reshape(k, 2, -1))

"""Jaw contacts from the exact mesh: Embree ray casting (trimesh.ray with embreex).

The paper closes the jaws on a signed distance grid (planning.grasp.find_contacts,
planning.sdf); on a coarse mesh the grid's contacts err by up to several
millimetres and its normals are smoothed across facets. Here each jaw is a ray
cast against the triangles themselves: the contact is the first surface the ray
meets and the normal is that triangle's. The same jaw semantics as
planning.grasp hold: jaw 1 starts at x - (w/2) v and closes along +v, jaw 2
starts at x + (w/2) v and closes along -v, each over at most the opening w.

Inside test. On a watertight mesh a ray that starts inside the object first
meets a triangle from behind (its outward normal along the ray), which is
exact and needs no grid. An open mesh has no inside of its own; there the
start test uses the sign of the object's SDF (whose sign was repaired by a
flood fill, see planning.sdf) and the inward normal is the hit triangle's
normal turned against the ray.

Embree works in float32 (trimesh scales the mesh to a 100-unit box first);
it only picks the triangle, and the distance along the ray is then solved
in float64 on that triangle's plane, so contacts are exact to rounding.
"""

from __future__ import annotations

import logging

import numpy as np
from trimesh.ray.ray_pyembree import RayMeshIntersector

from planning.grasp import (CONTACT_OK, RAY_HIT, RAY_NONE, RAY_START_INSIDE, Contacts, close_jaws, find_contacts,
                            jaw_rays)
from planning.mesh import PreparedObject

logger = logging.getLogger(__name__)

# |direction . face normal| below this is a ray grazing the plane of the face it hit.
_GRAZING = 1e-9

def _intersector(obj: PreparedObject) -> RayMeshIntersector:
    """The object's Embree scene: trimesh builds it once per mesh and caches it on the mesh."""
    ray = obj.mesh.ray
    if not isinstance(ray, RayMeshIntersector):
        # trimesh falls back to its pure-numpy intersector when embreex is missing.
        logger.warning("embreex is not available; exact mesh contacts use trimesh's slow ray tracer")
    return ray


def first_hits(obj: PreparedObject, origins: np.ndarray, directions: np.ndarray,
               max_length) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first surface each ray meets on the exact mesh.

    origins, directions: (N, 3), directions unit; max_length: scalar or (N,), m.
    Returns t (N,) the distance to the hit (m, NaN where none; 0 where the ray
    starts inside), status (N,) int8 (RAY_HIT, RAY_NONE, RAY_START_INSIDE) and
    inward (N, 3) the unit inward normal of the hit triangle (NaN where none).
    """
    o = np.asarray(origins, dtype=float).reshape(-1, 3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    n = len(o)
    length = np.broadcast_to(np.asarray(max_length, dtype=float), (n,))
    t = np.full(n, np.nan)
    status = np.full(n, RAY_NONE, dtype=np.int8)
    inward = np.full((n, 3), np.nan)
    if n == 0:
        return t, status, inward
    tri = _intersector(obj).intersects_first(o, d)
    hit = np.flatnonzero(tri >= 0)
    face_normals = obj.mesh.face_normals[tri[hit]]
    v0 = obj.mesh.triangles[tri[hit], 0]
    cos = np.einsum("ni,ni->n", d[hit], face_normals)
    grazing = np.abs(cos) < _GRAZING
    th = np.einsum("ni,ni->n", v0 - o[hit], face_normals) / np.where(grazing, 1.0, cos)
    if obj.watertight:
        # Met from behind (at any distance): the ray started inside.
        back = ~grazing & (cos > 0)
        inside_idx = hit[back]
        front = ~grazing & ~back & (th <= length[hit])
        t[hit[front]] = np.maximum(th[front], 0.0)
        status[hit[front]] = RAY_HIT
        inward[hit[front]] = -face_normals[front]
    else:
        within = ~grazing & (th <= length[hit])
        hit, th, cos, face_normals = hit[within], th[within], cos[within], face_normals[within]
        inside_idx = np.flatnonzero(obj.sdf(o) <= 0)
        outside = ~np.isin(hit, inside_idx)
        t[hit[outside]] = np.maximum(th[outside], 0.0)
        status[hit[outside]] = RAY_HIT
        # The normal that opposes the ray is the one the jaw pushes along.
        sign = np.where(cos[outside] > 0, 1.0, -1.0)
        inward[hit[outside]] = sign[:, None] * face_normals[outside]
    t[inside_idx] = 0.0
    status[inside_idx] = RAY_START_INSIDE
    inward[inside_idx] = np.nan
    return t, status, inward


def first_hits_reference(obj: PreparedObject, origins: np.ndarray, directions: np.ndarray,
                         max_length) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slow reference for :func:`first_hits`: every ray against every triangle
    (Moller-Trumbore in float64, one ray at a time). Same return values."""
    o = np.asarray(origins, dtype=float).reshape(-1, 3)
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    n = len(o)
    length = np.broadcast_to(np.asarray(max_length, dtype=float), (n,))
    tris = obj.mesh.triangles
    normals = obj.mesh.face_normals
    e1 = tris[:, 1] - tris[:, 0]
    e2 = tris[:, 2] - tris[:, 0]
    t = np.full(n, np.nan)
    status = np.full(n, RAY_NONE, dtype=np.int8)
    inward = np.full((n, 3), np.nan)
    sdf_inside = None if obj.watertight else obj.sdf(o) <= 0
    for i in range(n):
        p = np.cross(d[i], e2)
        det = np.einsum("fi,fi->f", e1, p)
        ok = np.abs(det) > 1e-18
        inv = 1.0 / np.where(ok, det, 1.0)
        s = o[i] - tris[:, 0]
        u = np.einsum("fi,fi->f", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d[i]) * inv
        tt = np.einsum("fi,fi->f", e2, q) * inv
        # Barycentric tolerance: a ray through an edge belongs to both of its faces.
        tol = 1e-12
        cand = ok & (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol) & (tt > 0)
        if sdf_inside is not None and sdf_inside[i]:
            t[i], status[i] = 0.0, RAY_START_INSIDE
            continue
        if not cand.any():
            continue
        f = np.flatnonzero(cand)[np.argmin(tt[cand])]
        cos = float(normals[f] @ d[i])
        if obj.watertight and cos > 0:
            t[i], status[i] = 0.0, RAY_START_INSIDE
            continue
        if tt[f] > length[i]:
            continue
        t[i], status[i] = tt[f], RAY_HIT
        inward[i] = normals[f] * (1.0 if cos > 0 else -1.0)
    return t, status, inward


def mesh_contacts(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, width: float,
                  reference: bool = False) -> Contacts:
    """Close the jaws of N grasps (centers (N, 3) m, unit axes (N, 3)) on the exact mesh.

    Same statuses as planning.grasp.find_contacts: missed when either jaw meets
    nothing within the opening, start_inside when either jaw starts inside.
    reference=True uses the brute-force intersector (slow; for tests).
    """
    origins, dirs, n = jaw_rays(centers, axes, width)
    cast = first_hits_reference if reference else first_hits
    t, st, inward = cast(obj, origins, dirs, width)
    status, points = close_jaws(origins, dirs, t, st, n)
    ok = status == CONTACT_OK
    normals = np.full((n, 2, 3), np.nan)
    normals[ok] = inward.reshape(2, n, 3).transpose(1, 0, 2)[ok]
    return Contacts(points, normals, status)


def jaw_contacts(obj: PreparedObject, centers: np.ndarray, axes: np.ndarray, width: float,
                 method: str = "mesh") -> Contacts:
    """Jaw contacts by ``method``: "mesh" (exact, this module) or "sdf" (the paper's
    ray marcher on the signed distance grid, planning.grasp.find_contacts)."""
    if method == "mesh":
        return mesh_contacts(obj, centers, axes, width)
    if method == "sdf":
        return find_contacts(obj, centers, axes, width)
    raise ValueError(f"contact method must be 'mesh' or 'sdf', got {method!r}")


def cast_rays(obj: PreparedObject, origins: np.ndarray, directions: np.ndarray, max_length,
              method: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Distance t (N,) m and status (N,) int8 (RAY_*) of many rays by ``method`` ("mesh" or "sdf")."""
    if method == "mesh":
        t, status, _ = first_hits(obj, origins, directions, max_length)
        return t, status
    if method == "sdf":
        return obj.sdf.first_crossing(origins, directions, max_length)
    raise ValueError(f"contact method must be 'mesh' or 'sdf', got {method!r}")

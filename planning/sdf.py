"""Signed distance fields on a regular grid: build, interpolate, differentiate, ray march.

The grid is computed by mesh2sdf (compiled); this module only samples it.
Values are metres, negative inside the object. Trilinear interpolation and
its gradient are vectorised over any number of points.
"""

from __future__ import annotations

from dataclasses import dataclass

import mesh2sdf.core
import numpy as np
import trimesh
from scipy import ndimage
from scipy.ndimage import map_coordinates


@dataclass(frozen=True)
class SdfConfig:
    """resolution: grid nodes along each side of the (cubic) grid.
    padding: empty cells between the object's bounding box and the grid's edge.
    """

    resolution: int = 64
    padding: int = 3

    def __post_init__(self) -> None:
        if self.resolution < 8:
            raise ValueError(f"SDF resolution must be at least 8, got {self.resolution}")
        if not 0 <= self.padding < self.resolution // 4:
            raise ValueError(f"SDF padding must be in [0, resolution/4), got {self.padding}")


class SignedDistanceField:
    """A signed distance grid: ``values[i, j, k]`` is the distance at ``origin + spacing * (i, j, k)``.

    Outside the grid the field continues as the nearest boundary value plus
    the distance to the grid box, so it stays positive (the grid is padded).
    """

    def __init__(self, values: np.ndarray, origin: np.ndarray, spacing: float):
        values = np.ascontiguousarray(values, dtype=np.float64)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f"SDF values must be a 3-D grid, got shape {values.shape}")
        self.values = values
        self.origin = np.asarray(origin, dtype=float).reshape(3)
        self.spacing = float(spacing)
        self.shape = values.shape
        self._gradient_grids = np.gradient(values, self.spacing)

    def lipschitz(self, above: float = -np.inf) -> float:
        """How fast the field can change (per m) inside the grid box wherever it is at least ``above``:
        the largest gradient norm of the trilinear interpolant over the grid cells with a corner value
        of at least ``above``. In a cell each component of the gradient is bilinear in the other two
        coordinates and does not depend on its own, so the squared norm is convex along every axis and
        largest at a corner, where the gradient is the three differences along the cell's edges from
        that corner (per spacing). The grid's boundary cells always count (the field beyond the grid
        continues from them). 1.3 to 3 on the bundled objects: the grid's values are not exact distances
        everywhere (medial ridges inside, signs repaired by flood fill)."""
        key = float(above)
        cache = self.__dict__.setdefault("_lipschitz", {})
        if key not in cache:
            v = self.values
            dx, dy, dz = (np.diff(v, axis=a) for a in range(3))
            reach = np.zeros(tuple(n - 1 for n in v.shape), dtype=bool)
            norms = np.zeros(reach.shape)
            for a in (0, 1):
                for b in (0, 1):
                    for c in (0, 1):
                        gx = dx[:, b:dx.shape[1] - 1 + b, c:dx.shape[2] - 1 + c]
                        gy = dy[a:dy.shape[0] - 1 + a, :, c:dy.shape[2] - 1 + c]
                        gz = dz[a:dz.shape[0] - 1 + a, b:dz.shape[1] - 1 + b, :]
                        norms = np.maximum(norms, np.sqrt(gx ** 2 + gy ** 2 + gz ** 2))
                        reach |= v[a:v.shape[0] - 1 + a, b:v.shape[1] - 1 + b, c:v.shape[2] - 1 + c] >= above
            # Beyond the grid the field continues from its boundary cells, whatever their values.
            for axis in range(3):
                reach[(slice(None),) * axis + (0,)] = True
                reach[(slice(None),) * axis + (-1,)] = True
            cache[key] = float(norms[reach].max(initial=0.0)) / self.spacing
        return cache[key]

    def outside(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) of points (..., 3) to the grid box, shape (...): the part of the field that is not
        interpolated (0 inside the box)."""
        p = np.asarray(points, dtype=float)
        return self._grid_coords(p)[1].reshape(p.shape[:-1])

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lower and upper corners of the grid box (m)."""
        upper = self.origin + self.spacing * (np.array(self.shape) - 1)
        return np.stack([self.origin, upper])

    def _grid_coords(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid coordinates (3, N) of points (..., 3), clamped to the grid, and each
        point's distance (N,) to the grid box (0 inside)."""
        g = ((np.asarray(points, dtype=float).reshape(-1, 3) - self.origin) / self.spacing).T
        gc = np.clip(g, 0.0, (np.array(self.shape) - 1)[:, None])
        return gc, np.sqrt(((g - gc) ** 2).sum(axis=0)) * self.spacing

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) at points (..., 3), shape (...)."""
        p = np.asarray(points, dtype=float)
        gc, outside = self._grid_coords(p)
        vals = map_coordinates(self.values, gc, order=1, mode="nearest", prefilter=False)
        return (vals + outside).reshape(p.shape[:-1])

    def gradient(self, points: np.ndarray) -> np.ndarray:
        """Gradient (..., 3) of the field at points (..., 3): trilinear interpolation of the
        central-difference gradient grids."""
        p = np.asarray(points, dtype=float)
        gc, _ = self._grid_coords(p)
        grad = np.stack([map_coordinates(g, gc, order=1, mode="nearest", prefilter=False)
                         for g in self._gradient_grids], axis=-1)
        return grad.reshape(p.shape)

    def surface_normals(self, points: np.ndarray) -> np.ndarray:
        """Unit outward normals (..., 3), the normalised gradient; NaN where the gradient vanishes."""
        g = self.gradient(points)
        norm = np.linalg.norm(g, axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(norm > 1e-12, g / norm, np.nan)

    def _box_interval(self, origins: np.ndarray, directions: np.ndarray):
        """Entry and exit parameters (N,) of lines o + t d through the grid box (slab method)."""
        lo, hi = self.bounds
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / directions
            t0 = (lo - origins) * inv
            t1 = (hi - origins) * inv
        tmin = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
        tmax = np.where(np.isnan(t0), np.inf, np.maximum(t0, t1))
        # A zero direction component: inside the slab means unbounded, outside means empty.
        parallel = directions == 0
        inside_slab = (origins >= lo) & (origins <= hi)
        tmin = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), tmin)
        tmax = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), tmax)
        return tmin.max(axis=-1), tmax.min(axis=-1)

    def first_crossing(self, origins: np.ndarray, directions: np.ndarray, max_length,
                       min_step: float | None = None, refine_steps: int = 8):
        """March many lines at once to their first entry into the object.

        origins, directions: (N, 3), directions unit; max_length: scalar or (N,), m.
        Sphere tracing: each step advances by 0.9 of the local distance (at
        least ``min_step``, default a quarter cell), so it skips empty space
        quickly; a sign change is then refined by false position.

        Returns (t, status) with t (N,) the distance along each line to the
        surface (NaN where none) and status (N,) int8: 0 hit, 1 no surface
        within max_length, 2 the line starts inside the object (t = 0).
        """
        o = np.asarray(origins, dtype=float).reshape(-1, 3)
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        n = len(o)
        length = np.broadcast_to(np.asarray(max_length, dtype=float), (n,)).copy()
        step_min = 0.25 * self.spacing if min_step is None else float(min_step)
        t = np.full(n, np.nan)
        status = np.ones(n, dtype=np.int8)

        f0 = self(o)
        inside = f0 <= 0
        status[inside] = 2
        t[inside] = 0.0
        t_in, t_out = self._box_interval(o, d)
        start = np.maximum(t_in, 0.0)
        stop = np.minimum(t_out, length)
        active = np.flatnonzero(~inside & (start <= stop))
        cur = start[active]
        f_cur = self(o[active] + cur[:, None] * d[active])
        lo_t = np.empty(0)
        hi_t = np.empty(0)
        hit_idx = np.empty(0, dtype=np.intp)
        prev = cur
        while active.size:
            crossed = f_cur <= 0
            if crossed.any():
                # Entered the object between the previous sample and this one.
                hit_idx = np.concatenate([hit_idx, active[crossed]])
                lo_t = np.concatenate([lo_t, prev[crossed]])
                hi_t = np.concatenate([hi_t, cur[crossed]])
            keep = ~crossed & (cur < stop[active])
            active, cur, f_cur = active[keep], cur[keep], f_cur[keep]
            if not active.size:
                break
            prev = cur
            cur = np.minimum(cur + np.maximum(0.9 * f_cur, step_min), stop[active])
            f_cur = self(o[active] + cur[:, None] * d[active])
        if hit_idx.size:
            t[hit_idx] = self._refine_root(o[hit_idx], d[hit_idx], lo_t, hi_t, refine_steps)
            status[hit_idx] = 0
        return t, status

    def _refine_root(self, o, d, lo_t, hi_t, steps):
        """Zero of f(o + t d) in brackets [lo_t, hi_t] with f(lo) > 0 >= f(hi), by the
        Illinois variant of false position (superlinear, never leaves the bracket)."""
        f_lo = self(o + lo_t[:, None] * d)
        f_hi = self(o + hi_t[:, None] * d)
        side = np.zeros(len(lo_t), dtype=np.int8)
        for _ in range(steps):
            denom = f_lo - f_hi
            t_new = np.where(denom > 0, lo_t + f_lo / np.where(denom > 0, denom, 1.0) * (hi_t - lo_t),
                             0.5 * (lo_t + hi_t))
            f_new = self(o + t_new[:, None] * d)
            below = f_new <= 0
            # Halve the stale end's value when the same end is kept twice (Illinois).
            f_lo = np.where(below & (side == -1), 0.5 * f_lo, f_lo)
            f_hi = np.where(~below & (side == 1), 0.5 * f_hi, f_hi)
            hi_t, f_hi = np.where(below, t_new, hi_t), np.where(below, f_new, f_hi)
            lo_t, f_lo = np.where(below, lo_t, t_new), np.where(below, f_lo, f_new)
            side = np.where(below, -1, 1).astype(np.int8)
        denom = f_lo - f_hi
        return np.where(denom > 0, lo_t + f_lo / np.where(denom > 0, denom, 1.0) * (hi_t - lo_t),
                        0.5 * (lo_t + hi_t))

    def first_crossing_reference(self, origins: np.ndarray, directions: np.ndarray,
                                 max_length, step: float | None = None):
        """Slow reference for :meth:`first_crossing`: dense fixed steps of ``step``
        (default a twentieth of a cell), then bisection. Same return values."""
        o = np.asarray(origins, dtype=float).reshape(-1, 3)
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        n = len(o)
        length = np.broadcast_to(np.asarray(max_length, dtype=float), (n,))
        h = self.spacing / 20.0 if step is None else float(step)
        t = np.full(n, np.nan)
        status = np.ones(n, dtype=np.int8)
        for i in range(n):
            ts = np.append(np.arange(0.0, length[i], h), length[i])
            f = self(o[i] + ts[:, None] * d[i])
            if f[0] <= 0:
                t[i], status[i] = 0.0, 2
                continue
            below = np.flatnonzero(f <= 0)
            if not below.size:
                continue
            lo, hi = ts[below[0] - 1], ts[below[0]]
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if self(o[i] + mid * d[i]) <= 0:
                    hi = mid
                else:
                    lo = mid
            t[i], status[i] = 0.5 * (lo + hi), 0
        return t, status


def build_sdf(mesh: trimesh.Trimesh, config: SdfConfig = SdfConfig(),
              watertight: bool | None = None) -> tuple[SignedDistanceField, str | None]:
    """Compute the signed distance grid of a mesh (metres) with mesh2sdf.

    The cubic grid has ``config.resolution`` nodes per side, with the mesh's
    longest side spanning all but ``2 * padding`` cells. A watertight mesh's
    field comes straight from mesh2sdf. For a mesh that is not watertight the
    sign of a plain distance computation is unreliable, so the sign comes
    from a flood fill of the unsigned distance instead (see
    :func:`_sign_by_flood_fill`); the second return value then says what the
    repair did (None for a watertight mesh).
    """
    if watertight is None:
        watertight = bool(mesh.is_watertight)
    size = config.resolution
    lo, hi = mesh.bounds
    centre = 0.5 * (lo + hi)
    spacing = float((hi - lo).max()) / (size - 1 - 2 * config.padding)
    # mesh2sdf puts node i at -1 + 2 i / size in its normalised cube.
    origin = centre - 0.5 * (size - 1) * spacing
    to_unit = 2.0 / (size * spacing)
    verts = ((mesh.vertices - origin) * to_unit - 1.0).astype(np.float32)
    values = mesh2sdf.core.compute(verts, np.asarray(mesh.faces, dtype=np.uint32), size)
    values = np.asarray(values, dtype=np.float64) / to_unit
    repair = None
    if not watertight:
        values, sealed = _sign_by_flood_fill(np.abs(values), spacing)
        repair = ("sign by flood fill; the surface's leaks were sealed" if sealed else
                  "sign by flood fill; no enclosed volume, so the surface was thickened by one cell")
    # Rounded to float32, the precision the grid is stored in, so a reloaded field is identical.
    return SignedDistanceField(values.astype(np.float32), origin, spacing), repair


def _sign_by_flood_fill(unsigned: np.ndarray, spacing: float) -> tuple[np.ndarray, bool]:
    """Signed distances from unsigned ones (m) on a grid whose border is outside the object.

    Nodes farther than one cell from the surface and connected to the grid's
    border are outside; the other far nodes are enclosed. With an enclosed
    region, each near node takes the side of the region it is nearer to, so
    leaks narrower than about two cells are sealed and the surface stays
    where it was. With none (an open sheet), the object is the one-cell-thick
    shell around the surface. Returns (signed values, whether anything was enclosed).
    (mesh2sdf's own ``fix`` re-computes a signed field from a marching-cubes
    mesh that need not be watertight either, so its sign can still be wrong.)
    """
    far = unsigned > spacing
    labels, _ = ndimage.label(far)
    border = np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(), labels[:, :, [0, -1]].ravel()])
    outside = np.isin(labels, np.unique(border[border > 0]))
    enclosed = far & ~outside
    if not enclosed.any():
        return unsigned - spacing, False
    to_outside = ndimage.distance_transform_edt(~outside)
    to_enclosed = ndimage.distance_transform_edt(~enclosed)
    inner_side = ~outside & (to_enclosed < to_outside)
    return np.where(inner_side, -unsigned, unsigned), True


def grid_mass_properties(sdf: SignedDistanceField, density: float):
    """Volume (m^3), centre of mass (3,) and inertia (3, 3) about it (kg m^2) of the
    region where the field is negative, by integration over the grid. Each node
    counts for the fraction clip(1/2 - f / h, 0, 1) of its cell, which makes the
    volume smooth in the surface's position to well under a cell."""
    idx = np.indices(sdf.shape).reshape(3, -1).T
    pts = sdf.origin + idx * sdf.spacing
    frac = np.clip(0.5 - sdf.values.reshape(-1) / sdf.spacing, 0.0, 1.0)
    keep = frac > 0
    pts, w = pts[keep], frac[keep] * sdf.spacing ** 3
    volume = float(w.sum())
    com = (w[:, None] * pts).sum(0) / volume
    r = pts - com
    second = np.einsum("n,ni,nj->ij", w, r, r) * density
    inertia = np.trace(second) * np.eye(3) - second
    return volume, com, inertia

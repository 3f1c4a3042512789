"""Flat pads on a free object: seated contact patches and the load they carry.

The jaw-line model (planning.grasp, planning.quality) puts one point contact
where the closing axis meets the surface, with the surface's normal. The
simulated gripper has flat pads (22 x 55 mm on the PR2 profile) and the
object is free while the jaws close, so what the pads touch is different:

1. **Height maps.** Each pad's inner face is sampled by a grid of rays cast
   along its closing direction (planning.contacts: the exact mesh, or the SDF):
   ray g of pad 1 meets the object's near side at x1_g, of pad 2 its far
   side at x2_g (gripper frame: x = closing axis, y, z = approach).
2. **Seating.** A flat pad pressed on a free object turns it until the pad
   lies flat on it: the object's own rotation, (w_y, w_z) about the gripper's
   y and z, changes each height by w . r_g with r_g = (z_g, -y_g), to first
   order, and the squeeze drives the jaw gap
   ``max_g (x2_g + w . r_g) - min_g (x1_g + w . r_g)`` to its minimum (the
   gap is convex in w; at its minimum no small turn closes the jaws further,
   which is the frictionless squeeze's equilibrium). w is a slope (tan of
   the tilt), which makes a planar patch come out exactly flush. Minimised
   by a vectorised ellipsoid method (:func:`seat`), with the LP
   :func:`seat_lp` as the reference; a seating that needs more than
   ``max_slope`` is not modelled (the draw fails).
3. **Patches.** After seating, the object touches pad i at every grid point
   within ``depth`` of the pad's plane (the soft contacts' penetration):
   patch A_i, with the *pad's* normal (a flat pad that has self-aligned
   pushes along its own normal whether it touches a face, an edge or a vertex).
4. **Load.** Each pad carries a normal force N_i <= the grip force, a
   tangential force T_i in the polygon mu N_i Poly (the l-facet friction cone
   of planning.quality around the pad normal), its centre of pressure anywhere
   in conv(A_i) (the moment M_i = N_i cop_i), and a torsion about its normal,
   taken about the patch's centroid, |tau_i| <= kappa_i N_i with kappa_i = mu
   times the patch's mean distance from its centroid (uniform pressure), never
   less than the simulators' point-contact torsion (2/3) mu a. Friction,
   centre of pressure and torsion are bounded separately (a box model of the
   patch's limit surface, exact for each load alone and optimistic by at most
   the sum over the max when loads combine).

Force closure after seating always holds (two parallel patches with opposite
normals and a common squeeze line, see docs/force_closure.md), so the pads'
predictor is about the load: :func:`pads_resist_load` decides, for each draw,
whether forces as above balance the object's load. With the normal forces at
their largest (more squeeze never hurts once the patches overlap along the
axis, which seating guarantees) every bound is a half-plane in T_1, and
:func:`planning.holding.feasible_2d` decides the polygon exactly;
:func:`pads_resist_load_lp` is the reference LP with every force free.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import gcd

import numpy as np
from scipy.optimize import linprog

from planning.approach import JawGeometry
from planning.contacts import cast_rays
from planning.grasp import CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, RAY_HIT, RAY_START_INSIDE
from planning.holding import FEASIBILITY_SLACK, feasible_2d
from planning.mesh import PreparedObject
from planning.quality import tangent_basis

# Ellipsoid-method steps for seating: the best value is within 0.877^steps of the gap's
# spread over the slope disc; 40 steps leave at most 2.1e-5 m against the LP on 1,600 bunny
# and duck draws, a twenty-fourth of the default contact depth.
_SEATING_STEPS = 40


@dataclass(frozen=True)
class PadGrid:
    """The ray grid over each pad's inner face, in the gripper frame: y (G,) and z (G,) m
    (pad width along y, length along z from the pad's near end, pad_offset in front of the palm's
    face, to its tip; never the stem), n_y x n_z points including the pad's edges."""

    y: np.ndarray
    z: np.ndarray
    shape: tuple[int, int]

    @property
    def r(self) -> np.ndarray:
        """(G, 2): how the x of grid point g moves per unit slope (w_y, w_z): (z_g, -y_g)."""
        return np.stack([self.z, -self.y], axis=-1)


def pad_grid(jaws: JawGeometry, shape: tuple[int, int]) -> PadGrid:
    """The grid of ``shape`` = (n_y, n_z) points over a pad of ``jaws``."""
    ny, nz = shape
    ys = np.linspace(-0.5 * jaws.pad_width, 0.5 * jaws.pad_width, ny)
    near = jaws.pad_offset - jaws.palm_clearance
    zs = np.linspace(near, jaws.pad_offset + jaws.pad_length - jaws.palm_clearance, nz)
    yy, zz = np.meshgrid(ys, zs, indexing="ij")
    return PadGrid(yy.reshape(-1), zz.reshape(-1), (ny, nz))


@dataclass(frozen=True)
class PadHits:
    """What the open pads see, per draw: x1, x2 (N, G) the gripper-frame x (m) where each
    grid ray of pad 1 (at -width/2, closing along +x) and pad 2 (at +width/2, along -x)
    meets the object (NaN: no surface within the opening); status (N,) int8 CONTACT_*:
    ok (both pads touch), missed (a pad touches nothing), start_inside (a pad ray starts
    inside the object)."""

    x1: np.ndarray
    x2: np.ndarray
    status: np.ndarray


def cast_pads(obj: PreparedObject, frames: np.ndarray, width: float, grid: PadGrid,
              method: str = "mesh") -> PadHits:
    """Cast each pad's ray grid for N gripper frames (N, 4, 4) given in the object frame."""
    f = np.asarray(frames, dtype=float).reshape(-1, 4, 4)
    n, g = len(f), len(grid.y)
    # Contiguous copies: einsum over the frames' strided blocks is three times slower.
    rot, origin = np.ascontiguousarray(f[:, :3, :3]), f[:, :3, 3]
    half = 0.5 * width
    local = np.stack([np.broadcast_to(-half, grid.y.shape), grid.y, grid.z], axis=-1)     # pad 1 (G, 3)
    out = []
    for sign in (1.0, -1.0):
        pts = local * np.array([sign, 1.0, 1.0])
        o = origin[:, None, :] + np.einsum("nij,gj->ngi", rot, pts)
        d = np.broadcast_to(sign * rot[:, :, 0][:, None, :], o.shape)
        t, st = cast_rays(obj, o.reshape(-1, 3), d.reshape(-1, 3), width, method)
        out.append((t.reshape(n, g), st.reshape(n, g)))
    (t1, s1), (t2, s2) = out
    x1 = np.where(s1 == RAY_HIT, -half + t1, np.nan)
    x2 = np.where(s2 == RAY_HIT, half - t2, np.nan)
    status = np.full(n, CONTACT_OK, dtype=np.int8)
    status[~(s1 == RAY_HIT).any(axis=1) | ~(s2 == RAY_HIT).any(axis=1)] = CONTACT_MISSED
    status[(s1 == RAY_START_INSIDE).any(axis=1) | (s2 == RAY_START_INSIDE).any(axis=1)] = CONTACT_START_INSIDE
    return PadHits(x1, x2, status)


def _gap_and_subgradient(near0, far0, r, slope):
    """The jaw gap (N,) at slopes (N, 2) and a subgradient (N, 2); near0 and far0 (N, G)
    are the heights with +inf and -inf where a ray met nothing."""
    # Written out rather than a matrix product, whose rounding depends on how many rows it has.
    shift = slope[:, 0:1] * r[:, 0] + slope[:, 1:2] * r[:, 1]             # (N, G)
    i2 = (far0 + shift).argmax(axis=1)
    i1 = (near0 + shift).argmin(axis=1)
    at = np.arange(len(slope)) * shift.shape[1]
    j2, j1 = at + i2, at + i1
    gap = far0.ravel()[j2] - near0.ravel()[j1] + shift.ravel()[j2] - shift.ravel()[j1]
    return gap, r[i2] - r[i1]


def seat(x1: np.ndarray, x2: np.ndarray, r: np.ndarray, max_slope: float,
         steps: int = _SEATING_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """The seating slopes (N, 2) and the seated gap (N,) m: the minimum over |w| <= max_slope
    of the jaw gap, by the ellipsoid method vectorised over draws (rows need at least one
    height on each pad). Each step cuts the current ellipse through its centre along a
    subgradient (or, outside the disc, along the centre's direction)."""
    n = len(x1)
    near0 = np.where(np.isnan(x1), np.inf, x1)
    far0 = np.where(np.isnan(x2), -np.inf, x2)
    best = np.zeros((n, 2))
    best_val = np.full(n, np.inf)
    rows = np.arange(n)                       # the draws still moving, and their state:
    c = best.copy()
    # The ellipse {x : x^T P^-1 x <= 1}, P symmetric, as its three entries.
    pxx = np.full(n, max_slope ** 2)
    pyy = pxx.copy()
    pxy = np.zeros(n)
    row_best, row_val = best.copy(), best_val.copy()
    for _ in range(steps):
        if not rows.size:
            break
        val, sub = _gap_and_subgradient(near0, far0, r, c)
        inside = np.einsum("ni,ni->n", c, c) <= max_slope ** 2
        better = inside & (val < row_val)
        row_val = np.where(better, val, row_val)
        row_best = np.where(better[:, None], c, row_best)
        cut = np.where(inside[:, None], sub, c)
        pe_x = pxx * cut[:, 0] + pxy * cut[:, 1]
        pe_y = pxy * cut[:, 0] + pyy * cut[:, 1]
        denom = np.sqrt(np.maximum(cut[:, 0] * pe_x + cut[:, 1] * pe_y, 0.0))
        # A zero subgradient at a feasible centre is the minimum itself; that centre, like
        # one with no cut to make, never moves again, so its draw leaves the loop.
        move = ~(inside & (sub == 0).all(axis=1)) & (denom > 0)
        inv = np.where(move, 1.0 / np.where(move, denom, 1.0), 0.0)
        gx, gy = pe_x * inv, pe_y * inv
        c = c - np.stack([gx, gy], axis=1) / 3.0
        grow = np.where(move, 4.0 / 3.0, 1.0)
        pxx = grow * (pxx - 2.0 / 3.0 * gx * gx)
        pxy = grow * (pxy - 2.0 / 3.0 * gx * gy)
        pyy = grow * (pyy - 2.0 / 3.0 * gy * gy)
        if not move.all():
            best[rows[~move]], best_val[rows[~move]] = row_best[~move], row_val[~move]
            rows, near0, far0, c, pxx, pxy, pyy, row_best, row_val = (
                v[move] for v in (rows, near0, far0, c, pxx, pxy, pyy, row_best, row_val))
    best[rows], best_val[rows] = row_best, row_val
    return best, best_val


def seat_lp(x1: np.ndarray, x2: np.ndarray, r: np.ndarray, max_slope: float) -> tuple[np.ndarray, float]:
    """Reference for :func:`seat`, one draw (x1, x2 (G,)): min u - l over (w, u, l) with
    u >= x2_g + w . r_g, l <= x1_g + w . r_g, and |w| bounded by max_slope in the
    infinity norm (the disc's circumscribed square; compare where the minimum is inside)."""
    h2, h1 = np.flatnonzero(~np.isnan(x2)), np.flatnonzero(~np.isnan(x1))
    a_ub = np.concatenate([np.hstack([r[h2], -np.ones((len(h2), 1)), np.zeros((len(h2), 1))]),
                           np.hstack([-r[h1], np.zeros((len(h1), 1)), np.ones((len(h1), 1))])])
    b_ub = np.concatenate([-x2[h2], x1[h1]])
    res = linprog([0.0, 0.0, 1.0, -1.0], A_ub=a_ub, b_ub=b_ub, method="highs",
                  bounds=[(-max_slope, max_slope)] * 2 + [(None, None)] * 2)
    return res.x[:2], float(res.fun)


@dataclass(frozen=True)
class SeatedPads:
    """Seated patches of N draws: slope (N, 2) the seating (tan of the tilt about the
    gripper's y and z), seated (N,) bool (both pads touch and the seating needs at most
    max_slope), plane1, plane2 (N,) the pads' planes x (m, gripper frame, after the turn),
    active1, active2 (N, G) bool the grid points in contact (the patches)."""

    slope: np.ndarray
    seated: np.ndarray
    plane1: np.ndarray
    plane2: np.ndarray
    active1: np.ndarray
    active2: np.ndarray

    @property
    def tilt(self) -> np.ndarray:
        """(N,) rad: how far seating turns the object (NaN where not seated)."""
        return np.where(self.seated, np.arctan(np.linalg.norm(self.slope, axis=1)), np.nan)

    def take(self, idx) -> "SeatedPads":
        """The draws idx of these."""
        return SeatedPads(self.slope[idx], self.seated[idx], self.plane1[idx], self.plane2[idx],
                          self.active1[idx], self.active2[idx])

    @property
    def rotation(self) -> np.ndarray:
        """(N, 3, 3): the seating turn about the gripper origin, in the gripper frame: it takes
        the normal (1, -w_z, w_y) of a surface the slopes w flatten onto the closing axis."""
        return seating_rotation(self.slope)


def seating_rotation(slope: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) taking (1, -w_z, w_y) / |.| to the x axis, for slopes w (N, 2):
    about (0, w_y, w_z) by atan |w| (Rodrigues)."""
    w = np.asarray(slope, dtype=float)
    norm = np.linalg.norm(w, axis=1)
    angle = np.arctan(norm)
    axis = np.zeros((len(w), 3))
    axis[:, 1:] = w / np.where(norm > 0, norm, 1.0)[:, None]
    k = np.zeros((len(w), 3, 3))
    k[:, 0, 1], k[:, 0, 2] = -axis[:, 2], axis[:, 1]
    k[:, 1, 0], k[:, 2, 0] = axis[:, 2], -axis[:, 1]
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def seat_pads(hits: PadHits, grid: PadGrid, depth: float, max_slope: float) -> SeatedPads:
    """Seat the object on the pads (see the module docstring) and find the patches."""
    n, g = hits.x1.shape
    slope = np.zeros((n, 2))
    plane1 = np.full(n, np.nan)
    plane2 = np.full(n, np.nan)
    active1 = np.zeros((n, g), dtype=bool)
    active2 = np.zeros((n, g), dtype=bool)
    touch = np.flatnonzero(hits.status == CONTACT_OK)
    seated = np.zeros(n, dtype=bool)
    if touch.size:
        r = grid.r
        x1, x2 = hits.x1[touch], hits.x2[touch]
        w, _ = seat(x1, x2, r, max_slope)
        shift = w @ r.T
        near = x1 + shift
        far = x2 + shift
        p1 = np.nanmin(near, axis=1)
        p2 = np.nanmax(far, axis=1)
        # Seatings pinned at the slope bound need a bigger turn than the model allows.
        within = np.linalg.norm(w, axis=1) < max_slope * (1.0 - 1e-3)
        # Flush planes x = p in the slopes' first-order turn lie at p cos(tilt) after the turn itself.
        cos = 1.0 / np.sqrt(1.0 + (w ** 2).sum(axis=1))
        slope[touch], plane1[touch], plane2[touch] = w, p1 * cos, p2 * cos
        active1[touch] = near <= p1[:, None] + depth
        active2[touch] = far >= p2[:, None] - depth
        seated[touch] = within
    return SeatedPads(slope, seated, plane1, plane2, active1, active2)


def lattice_directions(grid: PadGrid) -> np.ndarray:
    """Unit directions (K, 2) in the pad plane (y, z) containing every edge normal of the
    convex hull of any subset of the grid: the normals of all primitive grid steps, both
    senses. Support values along them describe such hulls and their Minkowski sums exactly."""
    ny, nz = grid.shape
    sy = grid.y.reshape(ny, nz)[1, 0] - grid.y.reshape(ny, nz)[0, 0] if ny > 1 else 1.0
    sz = grid.z.reshape(ny, nz)[0, 1] - grid.z.reshape(ny, nz)[0, 0] if nz > 1 else 1.0
    steps = [(0, 1)] + [(i, j) for i in range(1, ny) for j in range(-(nz - 1), nz) if gcd(i, abs(j)) == 1]
    normals = []
    for i, j in steps:
        edge = np.array([i * sy, j * sz])
        nrm = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        normals += [nrm, -nrm]
    return np.array(normals)


# Two grid points tie for a patch's support along a direction within this (m): they share an edge.
_TIE = 1e-9


@dataclass(frozen=True)
class _Patches:
    """The patches of N seated draws, each distinct grid subset worked out once (draws share
    few of them; the same arithmetic per subset, so the same numbers): which (2, N) the subset
    of pad 1 and of pad 2 of each draw; centroid (U, 2) m and spread (U,) m (mean distance
    from it) of each subset; and, on demand, their supports (:meth:`supports`)."""

    subsets: np.ndarray
    which: np.ndarray
    centroid: np.ndarray
    spread: np.ndarray


def _patches(seated: SeatedPads, grid: PadGrid) -> _Patches:
    n = len(seated.active1)
    bits = np.left_shift(1, np.arange(len(grid.y), dtype=np.int64))
    codes = np.concatenate([seated.active1 @ bits, seated.active2 @ bits])
    distinct, which = np.unique(codes, return_inverse=True)
    a = (distinct[:, None] & bits) != 0                                  # (U, G)
    q = np.stack([grid.y, grid.z], axis=-1)                              # (G, 2)
    count = np.maximum(a.sum(axis=1), 1)
    centroid = (a[:, :, None] * q[None]).sum(axis=1) / count[:, None]
    spread = (a * np.linalg.norm(q[None] - centroid[:, None], axis=-1)).sum(axis=1) / count
    return _Patches(a, which.reshape(2, n), centroid, spread)


def _patch_supports(patches: _Patches, rows: np.ndarray, grid: PadGrid, directions: np.ndarray):
    """For draws ``rows`` (R,): support values of each patch along the directions (K, 2; they
    come in pairs d, -d), h1(-d) and h2(d) (R, K) m, and which directions (R, K) bound the
    patches' Minkowski sum (an edge of either hull, or one of the four axis directions,
    which pin a point and cap a segment)."""
    a = patches.subsets
    q = np.stack([grid.y, grid.z], axis=-1)
    proj = q @ directions[0::2].T                                        # (G, K/2): d, and -d after it
    top = np.where(a[:, :, None], proj[None], -np.inf).max(axis=1)       # h(d)
    bottom = np.where(a[:, :, None], proj[None], np.inf).min(axis=1)     # -h(-d)
    near_top = (a[:, :, None] & (proj[None] >= top[:, None] - _TIE)).sum(axis=1) > 1
    near_bottom = (a[:, :, None] & (proj[None] <= bottom[:, None] + _TIE)).sum(axis=1) > 1
    support = np.stack([top, -bottom], axis=-1).reshape(len(a), -1)     # h(d_k) in k order
    tie = np.stack([near_top, near_bottom], axis=-1).reshape(len(a), -1)
    r = len(rows)
    first, second = patches.which[0, rows], patches.which[1, rows]
    # h1(-d_k) is h1 of the paired direction: swap each (d, -d) pair.
    h1_neg = support[first].reshape(r, -1, 2)[:, :, ::-1].reshape(r, -1)
    tie1 = tie[first].reshape(r, -1, 2)[:, :, ::-1].reshape(r, -1)
    edge = tie1 | tie[second] | (np.abs(directions) > 1.0 - 1e-12).any(axis=1)[None]
    return h1_neg, support[second], edge


def _normal_forces(grip_force: np.ndarray, fx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The largest normal forces (N1, N2) with N1 - N2 = fx and both <= the grip force."""
    n1 = np.where(fx >= 0, grip_force, grip_force + fx)
    n2 = np.where(fx >= 0, grip_force - fx, grip_force)
    return n1, n2


def _polygon_mids(facets: int) -> tuple[np.ndarray, np.ndarray]:
    """(y, z) components (l, 2) of the friction polygon's facet normals for the pad normals
    +x (pad 1) and -x (pad 2), in the tangent bases planning.quality uses for them."""
    theta = 2.0 * np.pi * (np.arange(facets) + 0.5) / facets
    mids = []
    for normal in (np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])):
        t1, t2 = tangent_basis(normal)
        e = np.cos(theta)[:, None] * t1 + np.sin(theta)[:, None] * t2
        mids.append(e[:, 1:])
    return mids[0], mids[1]


def pads_resist_load(seated: SeatedPads, grid: PadGrid, mu: np.ndarray, point_torsion: np.ndarray,
                     grip_force, load_force: np.ndarray, load_torque: np.ndarray,
                     facets: int = 8, screen: bool = True) -> np.ndarray:
    """Whether the seated pads carry each draw's load, vectorised (exact for the model).

    mu (N,); point_torsion (N,) m: the least torsion arm of a patch (the simulators'
    (2/3) mu a); grip_force: N per pad, scalar or (N,); load_force (N, 3) N and
    load_torque (N, 3) N m about the gripper origin, in the *seated* gripper frame (see
    the module docstring: the contacts must supply their negatives). False where not seated.

    Most draws are settled before their polygon's exact test: bounds that rule the load
    out (:func:`_screen_pad_loads`) and points found inside the polygon. screen=False
    decides every one by the exact test (the same answers; for tests).
    """
    n = len(mu)
    fg = np.broadcast_to(np.asarray(grip_force, dtype=float), (n,))
    out = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(seated.seated & (mu > 0))
    if not idx.size:
        return out
    patches = _patches(seated.take(idx), grid)
    (c1, c2), (spread1, spread2) = patches.centroid[patches.which], patches.spread[patches.which]
    mu_i, fg_i = mu[idx], fg[idx]
    k1 = np.maximum(mu_i * spread1, point_torsion[idx])
    k2 = np.maximum(mu_i * spread2, point_torsion[idx])
    f_c = -np.asarray(load_force, dtype=float)[idx]                       # what the pads must supply
    t_c = -np.asarray(load_torque, dtype=float)[idx]
    n1, n2 = _normal_forces(fg_i, f_c[:, 0])
    f_perp = f_c[:, 1:]                                                   # (y, z)
    m1, m2 = _polygon_mids(facets)
    cos_half = np.cos(np.pi / facets)
    scale = fg_i + np.linalg.norm(f_c, axis=1)
    # Torsion about x: tau1 + tau2 = K0 - (dc_y T1_z - dc_z T1_y), bounded by k1 N1 + k2 N2.
    dc = c1 - c2
    k0 = t_c[:, 0] - (c2[:, 0] * f_perp[:, 1] - c2[:, 1] * f_perp[:, 0])
    cap = k1 * n1 + k2 * n2
    live = np.abs(f_c[:, 0]) <= fg_i
    if screen:
        live &= ~_screen_pad_loads(f_perp, m1, mu_i, n1, n2, cos_half, dc, k0, cap, scale)
    keep = np.flatnonzero(live)
    if not keep.size:
        return out
    # The polygon only for the draws still in question (row by row the same numbers).
    c1, c2, mu_i, n1, n2, f_perp, t_c, dc, k0, cap, scale = (
        v[keep] for v in (c1, c2, mu_i, n1, n2, f_perp, t_c, dc, k0, cap, scale))
    dirs = lattice_directions(grid)
    h1_neg, h2, edge = _patch_supports(patches, keep, grid, dirs)
    plane2 = seated.plane2[idx[keep]]
    gap = plane2 - seated.plane1[idx[keep]]
    count = len(keep)
    # Friction: T1 in mu N1 Poly1, T2 = F_perp - T1 in mu N2 Poly2.
    a_f1 = np.broadcast_to(m1, (count, facets, 2))
    b_f1 = (mu_i * n1 * cos_half)[:, None] * np.ones(facets)
    a_f2 = np.broadcast_to(-m2, (count, facets, 2))
    b_f2 = (mu_i * n2 * cos_half)[:, None] - f_perp @ m2.T
    # Moments: M2 - M1 = D0 + gap T1 must lie in N2 conv(A2) - N1 conv(A1).
    d0 = np.stack([t_c[:, 2] - plane2 * f_perp[:, 0], -t_c[:, 1] - plane2 * f_perp[:, 1]], axis=-1)
    # Directions that are no edge of the sum bound nothing: a zero row with no limit.
    a_m = np.where(edge[:, :, None], gap[:, None, None] * dirs[None], 0.0)
    b_m = np.where(edge, n2[:, None] * h2 + n1[:, None] * h1_neg - d0 @ dirs.T, np.inf)
    a_t = np.stack([np.stack([dc[:, 1], -dc[:, 0]], -1), np.stack([-dc[:, 1], dc[:, 0]], -1)], axis=1)
    b_t = np.stack([cap - k0, cap + k0], axis=1)
    held = np.zeros(count, dtype=bool)
    if screen:
        # Points that should often be inside: the split of F_perp in proportion to the normal
        # forces, the T1 that puts the moments at the patches' centroids, and halfway. One
        # inside the polygon relaxed by half its slack makes it non-empty beyond any rounding.
        half = 0.5 * FEASIBILITY_SLACK * scale[:, None]
        families = [(lambda x: x @ m1.T, b_f1 + half * np.maximum(1.0, np.abs(m1).sum(axis=1))),
                    (lambda x: x @ -m2.T, b_f2 + half * np.maximum(1.0, np.abs(m2).sum(axis=1))),
                    (lambda x: gap[:, None] * (x @ dirs.T),
                     b_m + half * np.maximum(1.0, gap[:, None] * np.abs(dirs).sum(axis=1))),
                    (lambda x: np.einsum("nkj,nj->nk", a_t, x),
                     b_t + half * np.maximum(1.0, np.abs(dc).sum(axis=1, keepdims=True)))]
        split = f_perp * (n1 / (n1 + n2))[:, None]
        centred = (n2[:, None] * c2 - n1[:, None] * c1 - d0) / gap[:, None]
        for point in (centred, split, 0.5 * (split + centred)):
            held |= np.all([(lhs(point) <= bound).all(axis=1) for lhs, bound in families], axis=0)
    todo = np.flatnonzero(~held)
    rows = np.concatenate([a_f1[todo], a_f2[todo], a_m[todo], a_t[todo]], axis=1)
    rhs = np.concatenate([b_f1[todo], b_f2[todo], b_m[todo], b_t[todo]], axis=1)
    rhs = rhs + (FEASIBILITY_SLACK * scale[todo])[:, None] * np.maximum(1.0, np.abs(rows).sum(axis=-1))
    held[todo] = feasible_2d(rows, rhs)
    out[idx[keep]] = held
    return out


def _screen_pad_loads(f_perp, mids, mu, n1, n2, cos_half, dc, k0, cap, scale) -> np.ndarray:
    """Draws (N,) whose pads certainly drop the load, by two bounds on pads_resist_load's
    polygon (each as loose as its rows' relaxation, FEASIBILITY_SLACK x scale x at most 3):
    friction alone, F_perp in mu (N1 + N2) Poly (the two pads' polygons are the same set,
    so their Minkowski sum is this one), and torsion alone, |K0| at most the patches'
    torsion plus what the tangential force can add, |dc| |T1| with T1 in both polygons'
    reach."""
    relax = 3.0 * FEASIBILITY_SLACK * scale
    friction_short = (f_perp @ mids.T).max(axis=1) > (1.0 + 1e-9) * (mu * (n1 + n2) * cos_half + 2.0 * relax)
    reach = np.minimum(mu * n1 * cos_half + relax,
                       cos_half * np.linalg.norm(f_perp, axis=1) + mu * n2 * cos_half + relax) / cos_half
    torsion_short = np.abs(k0) > (1.0 + 1e-9) * (cap + np.linalg.norm(dc, axis=1) * reach
                                                 + relax * np.maximum(1.0, np.abs(dc).sum(axis=1)))
    return friction_short | torsion_short


def pads_resist_load_lp(seated: SeatedPads, grid: PadGrid, i: int, mu: float, point_torsion: float,
                        grip_force: float, load_force: np.ndarray, load_torque: np.ndarray,
                        facets: int = 8) -> bool:
    """Reference for :func:`pads_resist_load`, draw i, by one LP with every force free:
    N1, N2 in [0, F_g]; T_i = mu sum_j nu_ij e_ij with sum_j nu_ij <= N_i (the friction
    polygon's vertices e_ij); M_i = sum_g lambda_ig q_g with sum_g lambda_ig = N_i (the
    patch's grid points themselves, no hull); |tau_i| <= kappa_i N_i; the equilibrium
    written out from the pads' forces and moments."""
    if not seated.seated[i] or mu <= 0:
        return False
    q = np.stack([grid.y, grid.z], axis=-1)
    act = [np.flatnonzero(seated.active1[i]), np.flatnonzero(seated.active2[i])]
    planes = [seated.plane1[i], seated.plane2[i]]
    theta = 2.0 * np.pi * np.arange(facets) / facets
    edges = []
    for normal in (np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])):
        t1, t2 = tangent_basis(normal)
        edges.append((np.cos(theta)[:, None] * t1 + np.sin(theta)[:, None] * t2)[:, 1:])     # (l, 2) in (y, z)
    kappas = []
    for a in act:
        centroid = q[a].mean(axis=0)
        kappas.append(max(mu * np.linalg.norm(q[a] - centroid, axis=1).mean(), point_torsion))
    # Variable layout: N1, N2, tau1, tau2, nu1 (l), nu2 (l), lambda1 (|A1|), lambda2 (|A2|).
    l = facets
    off_nu = [4, 4 + l]
    off_la = [4 + 2 * l, 4 + 2 * l + len(act[0])]
    nv = off_la[1] + len(act[1])
    f_c = -np.asarray(load_force, dtype=float)
    t_c = -np.asarray(load_torque, dtype=float)
    eq, rhs = [], []

    def row():
        return np.zeros(nv)

    # Force along x: N1 - N2.
    r = row()
    r[0], r[1] = 1.0, -1.0
    eq.append(r), rhs.append(f_c[0])
    # Tangential forces T1 + T2 (T_i = mu sum nu_ij e_ij), y and z.
    for comp in range(2):
        r = row()
        for p in range(2):
            r[off_nu[p]:off_nu[p] + l] = mu * edges[p][:, comp]
        eq.append(r), rhs.append(f_c[1 + comp])
    # Torque about x: sum_p [(c_p x T_p)_x + tau_p], moments of tangential forces about the
    # patches' centroids c_p plus the torsions there.
    r = row()
    for p in range(2):
        c = q[act[p]].mean(axis=0)
        r[off_nu[p]:off_nu[p] + l] = mu * (c[0] * edges[p][:, 1] - c[1] * edges[p][:, 0])
        r[2 + p] = 1.0
    eq.append(r), rhs.append(t_c[0])
    # Torque about y and z: pad p at x = plane_p pushes with sign s_p = +1, -1 along x at
    # its centre of pressure; torque of (s N x_hat) at (plane, q) plus of T at (plane, .):
    # tau_y = -plane T_z + s M_z, tau_z = plane T_y - s M_y (M = sum lambda q).
    ry, rz = row(), row()
    for p, s in ((0, 1.0), (1, -1.0)):
        ry[off_nu[p]:off_nu[p] + l] = -planes[p] * mu * edges[p][:, 1]
        rz[off_nu[p]:off_nu[p] + l] = planes[p] * mu * edges[p][:, 0]
        ry[off_la[p]:off_la[p] + len(act[p])] = s * q[act[p], 1]
        rz[off_la[p]:off_la[p] + len(act[p])] = -s * q[act[p], 0]
    eq += [ry, rz]
    rhs += [t_c[1], t_c[2]]
    # sum_g lambda_pg = N_p.
    for p in range(2):
        r = row()
        r[off_la[p]:off_la[p] + len(act[p])] = 1.0
        r[p] = -1.0
        eq.append(r), rhs.append(0.0)
    ub, ub_rhs = [], []
    for p in range(2):
        r = row()                                    # sum_j nu_pj <= N_p
        r[off_nu[p]:off_nu[p] + l] = 1.0
        r[p] = -1.0
        ub.append(r), ub_rhs.append(0.0)
        for sign in (1.0, -1.0):                     # +-tau_p <= kappa_p N_p
            r = row()
            r[2 + p] = sign
            r[p] = -kappas[p]
            ub.append(r), ub_rhs.append(0.0)
    bounds = [(0, grip_force)] * 2 + [(None, None)] * 2 + [(0, None)] * (nv - 4)
    res = linprog(np.zeros(nv), A_ub=np.array(ub), b_ub=np.array(ub_rhs), A_eq=np.array(eq), b_eq=np.array(rhs),
                  bounds=bounds, method="highs")
    return res.status == 0

"""Pad pressure models and their friction limit surfaces: how much off-centre load two flat pads hold.

A flat pad pressed with normal force N on a flat face touches it over the
**seated patch** (the overlap of the pad face and the face; a rectangle for a
box). How N is spread over the patch is the pressure model:

* ``"uniform"``: p = N / A over the patch. A thin compliant pad layer on a
  rigid face is an elastic (Winkler) foundation, whose pressure is k times the
  local compression; a flat face pressed flat compresses it evenly, so the
  pressure is uniform. (A tilting moment would make it linear; the loads here,
  a force in the pad plane and a torque about the pad normal, tilt nothing.)
  This is the model the simulated pads are calibrated against.
* ``"corners"``: N / 4 at each corner of the patch (what a rigid box-on-box
  contact with four corner points carries at most).
* ``"grid"``: N / (n_y n_z) at each point of a regular n_y x n_z grid of points
  spanning the patch's corners (a discrete pad; ``points``).

Under Coulomb friction mu, a patch that slides on the object turns about some
instantaneous centre c in the pad plane; every patch point then slides
perpendicular to its radius from c, and the friction force and the torque
about the patch's centroid are the integrals of mu p times the unit sliding
direction (and its moment). Scanning c over the plane traces the patch's
**limit surface** (Goyal, Ruina and Papadopoulos 1991) exactly: c at the
centroid is pure torsion, mu N times the patch's mean distance from its
centroid (``torsion_arm``); c far away is pure sliding, mu N. For a uniform
rectangle the integrals have closed forms (:func:`rectangle_wrench`); for point
sets they are sums (:func:`points_wrench`).

**The off-centre load.** Two pads (normals +-x, the closing axis) squeeze an
object of mass m with N each; its weight acts at lever arm d from the jaw line
(perpendicular both to the closing axis and to gravity). The object tends to
turn about the closing axis, which is the pads' common normal: for each pad
this is torsion about its normal combined with a force in its plane. Both
pads are fixed to the palm, so the object slides on both with the same rigid
motion; with the same patch and the same N, each carries half: a force
m g / 2 along gravity and a torque m g d / 2 about its normal through the
patch centroid (the jaw line through the grasp centre). With N = k m g / (2 mu)
(k times the holding force through the centre of mass), the force is a share
1 / k of mu N, and the largest held offset is the torque the limit surface
allows at that force (with no force across it), over the force:

    d_max = T(c*) / F(c*),   c* the centre on the line through the centroid
                             perpendicular to gravity where F(c*) = mu N / k

(:func:`largest_offset`; exact for patches symmetric about that line, as
rectangles and grids are). Scaled by the patch: d_max = rho(k, shape) in
metres, independent of m, mu and N. Two bounds that bracket it:

* ``"ellipse"``: (F / mu N)^2 + (T / mu N r)^2 <= 1 with r the torsion arm
  (a point contact's elliptic cone with torsional friction mu r, MuJoCo's):
  d = r sqrt(k^2 - 1).
* ``"box"``: F <= mu N and T <= mu N r bounded separately (planning.pads'
  model, Bullet's spinning friction): d = k r, the most optimistic.

Lengths in metres; forces per unit mu N (multiply by mu N for newtons).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

PressureModel = Literal["uniform", "corners", "grid"]
PRESSURE_MODELS = ("uniform", "corners", "grid")
# The closed-form bounds (no rotation-centre scan): an elliptic cone, and separate bounds on force and torque.
BOUND_MODELS = ("ellipse", "box")


def _asinh_ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """asinh(a / |b|), with 0 where b = 0 (it is always multiplied by b^2 or b^3, which vanish faster)."""
    safe = np.where(b == 0, 1.0, np.abs(b))
    return np.where(b == 0, 0.0, np.arcsinh(a / safe))


def _i_u(u, v):
    """An antiderivative of u / rho over du dv (rho = sqrt(u^2 + v^2)): (v rho + u^2 asinh(v / |u|)) / 2."""
    rho = np.hypot(u, v)
    return 0.5 * (v * rho + u * u * _asinh_ratio(v, u))


def _i_rho(u, v):
    """An antiderivative of rho over du dv: u v rho / 3 + (u^3 asinh(v / |u|) + v^3 asinh(u / |v|)) / 6."""
    rho = np.hypot(u, v)
    return u * v * rho / 3.0 + (u ** 3 * _asinh_ratio(v, u) + v ** 3 * _asinh_ratio(u, v)) / 6.0


def _box_integral(fn, u0, u1, v0, v1):
    return fn(u1, v1) - fn(u0, v1) - fn(u1, v0) + fn(u0, v0)


def rectangle_wrench(half: tuple[float, float], centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Friction on the object from a uniform-pressure rectangle (half sizes ``half`` = (h_y, h_z) m, centred at
    the origin of the pad plane), per unit mu N, when the object turns positively about +x (the pad normal)
    about each of ``centres`` (K, 2) (y, z) m: forces (K, 2) (y, z) and torques (K,) m about the centroid
    (negative: they resist the turn). Exact (closed-form integrals)."""
    c = np.atleast_2d(np.asarray(centres, dtype=float))
    hy, hz = float(half[0]), float(half[1])
    area = 4.0 * hy * hz
    u0, u1 = -hy - c[:, 0], hy - c[:, 0]
    v0, v1 = -hz - c[:, 1], hz - c[:, 1]
    iu = _box_integral(_i_u, u0, u1, v0, v1)                       # int u / rho
    iv = _box_integral(lambda u, v: _i_u(v, u), u0, u1, v0, v1)    # int v / rho
    irho = _box_integral(_i_rho, u0, u1, v0, v1)                   # int rho
    force = np.stack([iv, -iu], axis=1) / area
    torque = -irho / area + c[:, 0] * force[:, 1] - c[:, 1] * force[:, 0]
    return force, torque


def points_wrench(points: np.ndarray, weights: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same as :func:`rectangle_wrench` for point contacts at ``points`` (P, 2) (y, z) m carrying shares
    ``weights`` (P,) of the normal force (summing to 1), torques about the points' weighted centroid. A point
    at a rotation centre does not slide and carries no friction in this trace (a set of measure zero)."""
    q = np.asarray(points, dtype=float)
    w = np.asarray(weights, dtype=float) / np.sum(weights)
    q = q - w @ q
    c = np.atleast_2d(np.asarray(centres, dtype=float))
    rel = q[None, :, :] - c[:, None, :]                               # (K, P, 2): (u, v)
    rho = np.linalg.norm(rel, axis=-1)
    inv = np.where(rho > 0, 1.0 / np.where(rho > 0, rho, 1.0), 0.0)
    force = np.stack([(w * rel[..., 1] * inv).sum(axis=1), -(w * rel[..., 0] * inv).sum(axis=1)], axis=1)
    torque = -(w * rho).sum(axis=1) + c[:, 0] * force[:, 1] - c[:, 1] * force[:, 0]
    return force, torque


def grid_points(half: tuple[float, float], shape: tuple[int, int]) -> np.ndarray:
    """A regular grid (n_y n_z, 2) of points spanning the rectangle's corners (one point: its centre)."""
    axes = [np.linspace(-h, h, n) if n > 1 else np.zeros(1) for h, n in zip(half, shape)]
    yy, zz = np.meshgrid(*axes, indexing="ij")
    return np.stack([yy.ravel(), zz.ravel()], axis=1)


@dataclass(frozen=True)
class Patch:
    """A seated rectangular patch and its pressure model.

    size: (s_y, s_z) m, the patch's sides in the pad plane (y: across the pad, z: along it).
    model: "uniform", "corners" or "grid"; grid: (n_y, n_z) points for "grid".
    """

    size: tuple[float, float]
    model: PressureModel = "uniform"
    grid: tuple[int, int] = (3, 5)

    def __post_init__(self) -> None:
        if len(self.size) != 2 or min(self.size) < 0:
            raise ValueError(f"patch size must be two non-negative lengths (m), got {self.size}")
        if self.model not in PRESSURE_MODELS:
            raise ValueError(f"pressure model must be one of {', '.join(PRESSURE_MODELS)}, got {self.model!r}")
        if self.model == "grid" and min(self.grid) < 1:
            raise ValueError(f"patch grid must have at least one point per side, got {self.grid}")

    @property
    def half(self) -> tuple[float, float]:
        return 0.5 * float(self.size[0]), 0.5 * float(self.size[1])

    def points(self) -> np.ndarray | None:
        """The contact points (P, 2) of a discrete model, None for uniform pressure."""
        if self.model == "corners":
            return grid_points(self.half, (2, 2))
        if self.model == "grid":
            return grid_points(self.half, self.grid)
        return None

    def wrench(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Friction force (K, 2) and torque (K,) per unit mu N for rotation centres (K, 2) (see rectangle_wrench)."""
        pts = self.points()
        if pts is None:
            if min(self.size) == 0:          # a line or a point: the uniform line is the limit of thin rectangles
                return rectangle_wrench(tuple(max(h, 1e-12) for h in self.half), centres)
            return rectangle_wrench(self.half, centres)
        return points_wrench(pts, np.ones(len(pts)), centres)

    def torsion_arm(self) -> float:
        """The pure-torsion limit per unit mu N (m): the pressure-weighted mean distance from the centroid."""
        return float(-self.wrench(np.zeros((1, 2)))[1][0])


def _centre_for_force(patch: Patch, share: float, across: int) -> float:
    """The rotation centre's coordinate along axis ``across`` (0: y, 1: z; the other at the centroid) at which
    the friction force along the other axis is ``share`` of mu N (0 < share < 1), by bisection on the
    distance (the force grows monotonically with it)."""
    def force(t: float) -> float:
        c = np.zeros((1, 2))
        c[0, across] = t
        return abs(float(patch.wrench(c)[0][0, 1 - across]))
    scale = max(max(patch.size), 1e-6)
    lo, hi = 0.0, scale
    while force(hi) < share:
        hi *= 2.0
        if hi > 1e9 * scale:
            raise ValueError(f"no rotation centre carries a friction share {share}")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if force(mid) < share:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * scale:
            break
    return 0.5 * (lo + hi)


def torque_at_force(patch: Patch, share: float, load_axis: int) -> float:
    """The largest torque about the pad normal (per unit mu N, m) the patch resists together with a friction
    force of ``share`` x mu N along ``load_axis`` (0: the pad's y, across it; 1: its z, along it) and none
    across it. share in [0, 1]."""
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"friction share must be in [0, 1], got {share}")
    if share == 0.0:
        return patch.torsion_arm()
    if share == 1.0:
        return 0.0
    across = 1 - load_axis
    t = _centre_for_force(patch, share, across)
    c = np.zeros((1, 2))
    c[0, across] = t
    return abs(float(patch.wrench(c)[1][0]))


def limit_curve(patch: Patch, load_axis: int, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The limit surface's section (force along ``load_axis``, torque about the normal), per unit mu N: forces
    (n,) from 0 to 1 and the largest torques (n,) m with them."""
    shares = np.linspace(0.0, 1.0, n)
    return shares, np.array([torque_at_force(patch, s, load_axis) for s in shares])


def largest_offset(multiple: float, patch: Patch | tuple[float, float], load_axis: int,
                   model: str = "uniform", grid: tuple[int, int] = (3, 5)) -> float:
    """The largest lever arm d (m) of an object's weight about the jaw line that two pads hold when each
    squeezes with ``multiple`` times the holding force m g / (2 mu) (see the module docstring).

    patch: a Patch, or the seated patch's sides (s_y, s_z) m with ``model`` one of PRESSURE_MODELS or
    BOUND_MODELS ("ellipse", "box": from the uniform patch's torsion arm) and ``grid`` (n_y, n_z) for "grid";
    load_axis: the pad axis gravity acts along (1: z, along the pad: a grasp from above; 0: y, across it:
    a grasp from the side, fingers horizontal). multiple <= 1 holds no offset (0)."""
    if not multiple > 0:
        raise ValueError(f"multiple must be positive, got {multiple}")
    if load_axis not in (0, 1):
        raise ValueError(f"load_axis must be 0 (y) or 1 (z), got {load_axis}")
    if multiple <= 1.0:
        return 0.0
    if not isinstance(patch, Patch):
        if model in BOUND_MODELS:
            arm = Patch(tuple(patch)).torsion_arm()
            return float(arm * (multiple if model == "box" else np.sqrt(multiple ** 2 - 1.0)))
        patch = Patch(tuple(patch), model, grid)
    share = 1.0 / multiple
    return torque_at_force(patch, share, load_axis) / share


def line_contact_offset(multiple: float, radius: float) -> float:
    """The largest offset e (m) of the centre of mass towards one pad that two pads hold on a cylinder of
    ``radius`` m (axis across the closing axis, horizontal; line contacts at +-radius), each squeezing with
    ``multiple`` times m g / (2 mu): the weight's torque about the axis, m g e, is a couple of the two
    pads' vertical friction forces, (f_2 - f_1) radius with f_1 + f_2 = m g and |f_i| <= mu N, so
    e_max = radius (multiple - 1). Independent of the pressure along the lines."""
    if not (multiple > 0 and radius > 0):
        raise ValueError(f"multiple and radius must be positive, got {multiple}, {radius}")
    return float(radius * max(multiple - 1.0, 0.0))

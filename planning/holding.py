"""Holding a load (Dex-Net 2.0's wrench resistance): can two contacts carry the object's weight and the lift?

Force closure asks whether the contacts could resist *some* multiple of every
wrench; a gripper squeezes with a bounded force, so a grasp in force closure
can still drop a heavy object, and a grasp that is not can still carry its
weight (the weight may press the object into the fingers). Wrench resistance
asks the question the lift asks: under this draw, can contact forces

* inside each contact's polyhedral friction cone (the l-facet cone of
  planning.quality: edges n_i + mu e_ij),
* with normal force f_i . n_i at most the grip force (N per finger),
* and torsion about each normal bounded by the coupled soft-finger rule
  |tau_i| <= kappa_i f_i . n_i (kappa = (2/3) mu a, the simulators' rule),

balance the load: the object's weight m g (world -z) plus the inertial force
of the gripper's acceleration, acting at the centre of mass, expressed in the
object frame of the draw's perturbed pose (planning.noise: T_obj)?

Two evaluators give the same answer:

* :func:`resists_load_lp` -- the reference, one HiGHS linear program over the
  cone-edge weights (slow, obviously correct);
* :func:`resists_load` -- exact and vectorised: the six equilibrium equations
  fix six of the eight unknowns (two contact forces, two torsions) as affine
  functions of the other two, the squeeze s along the contact axis and the
  split r of the torsion about it; every bound is then a half-plane in (s, r),
  and a polygon's emptiness is decided exactly by Fourier-Motzkin elimination
  (:func:`feasible_2d`). docs/force_closure.md has the derivation.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.optimize import linprog

from planning.quality import GRAVITY, friction_cone, friction_cone_facet_normals

logger = logging.getLogger(__name__)

# Below this length (m) two contacts coincide and no axis is defined (as planning.quality).
_MIN_CONTACT_SEPARATION = 1e-9
# Half-planes are relaxed by this fraction of the problem's force scale (N): a load exactly
# at the limit counts as carried, and rounding never empties a polygon that is a point.
FEASIBILITY_SLACK = 1e-9
# Systems per Fourier-Motzkin chunk: the (chunk, m, m) pair arrays stay a few MB.
_FM_CHUNK = 256


def load_cases(lift_acceleration: float, disturbance_acceleration: float) -> np.ndarray:
    """World-frame accelerations (C, 3) m/s^2 the gripper gives the object, one per load case.

    The lift (0, 0, lift_acceleration) always; with a disturbance d > 0, also
    a horizontal shake at +-d along world x and world y (without the lift's,
    as the shake protocol shakes after the lift has stopped).
    """
    cases = [[0.0, 0.0, float(lift_acceleration)]]
    d = float(disturbance_acceleration)
    if d > 0:
        cases += [[d, 0.0, 0.0], [-d, 0.0, 0.0], [0.0, d, 0.0], [0.0, -d, 0.0]]
    return np.array(cases)


def object_loads(mass: float, com: np.ndarray, world_to_frame: np.ndarray,
                 accelerations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The external load of each case in a body frame: force (..., C, 3) N and torque
    (..., C, 3) N m about that frame's origin.

    mass: kg; com: (..., 3) the centre of mass in the frame (m); world_to_frame:
    (..., 3, 3) rotation taking world vectors into the frame (R^T for a frame
    whose world orientation is R); accelerations: (C, 3) world m/s^2 (see
    :func:`load_cases`). The load is gravity plus the inertial force,
    m (g - a) with g = (0, 0, -GRAVITY), at the centre of mass; the contacts
    must supply its negative.
    """
    g = np.array([0.0, 0.0, -GRAVITY])
    world = mass * (g - np.asarray(accelerations, dtype=float))                     # (C, 3)
    force = np.einsum("...ij,cj->...ci", world_to_frame, world)
    torque = np.cross(np.asarray(com, dtype=float)[..., None, :], force)
    return force, torque


def feasible_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether {x in R^2 : a_k . x <= b_k for all k} is non-empty, for many systems at once.

    a: (N, m, 2); b: (N, m). Fourier-Motzkin: each row with a_k2 > 0 bounds x_2
    from above and each with a_k2 < 0 from below (divided by |a_k2|); every
    such pair gives a row in x_1 alone, and rows with a_k2 = 0 stay. The
    system in x_1 is feasible iff its largest lower bound does not exceed its
    smallest upper bound and its rows without x_1 hold. Exact up to rounding.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n, m = b.shape
    out = np.empty(n, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for start in range(0, n, _FM_CHUNK):
            sl = slice(start, min(start + _FM_CHUNK, n))
            a1, a2, bb = a[sl, :, 0], a[sl, :, 1], b[sl]
            pos, neg = a2 > 0, a2 < 0
            flat = ~(pos | neg)
            scale = np.where(flat, 1.0, np.abs(a2))
            a1n, bn = a1 / scale, bb / scale
            # Above: x2 <= bn_i - a1n_i x1; below: x2 >= a1n_j x1 - bn_j. Each kind is packed
            # to the front of its own array (padding bounds nothing), so only the
            # above-below pairs are formed, not all m^2.
            up_slope, up_icpt = _packed(pos, -a1n, bn, np.inf)
            lo_slope, lo_icpt = _packed(neg, a1n, -bn, -np.inf)
            # Every pair: lo_slope_j x1 + lo_icpt_j <= up_slope_i x1 + up_icpt_i.
            coef = lo_slope[:, None, :] - up_slope[:, :, None]
            rhs = up_icpt[:, :, None] - lo_icpt[:, None, :]
            k = sl.stop - sl.start
            coef = np.concatenate([coef.reshape(k, -1), np.where(flat, a1, 0.0)], axis=1)
            rhs = np.concatenate([rhs.reshape(k, -1), np.where(flat, bb, np.inf)], axis=1)
            ratio = rhs / coef
            hi = np.where(coef > 0, ratio, np.inf).min(axis=1)
            lo = np.where(coef < 0, ratio, -np.inf).max(axis=1)
            out[sl] = np.where(coef == 0, rhs >= 0, True).all(axis=1) & (lo <= hi)
    return out


def _packed(mask: np.ndarray, slope: np.ndarray, icpt: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    """The rows of each system where mask holds, moved to the front (N, w) with w the most
    any system has; the rest get slope 0 and intercept ``pad`` (+-inf: no bound)."""
    order = np.argsort(~mask, axis=1, kind="stable")
    width = max(int(mask.sum(axis=1).max()), 1)
    order = order[:, :width]
    keep = np.take_along_axis(mask, order, axis=1)
    return (np.where(keep, np.take_along_axis(slope, order, axis=1), 0.0),
            np.where(keep, np.take_along_axis(icpt, order, axis=1), pad))


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", u, v)


def resists_load(contacts: np.ndarray, normals: np.ndarray, mu: np.ndarray, torsion_arm: np.ndarray,
                 grip_force, load_force: np.ndarray, load_torque: np.ndarray, facets: int = 8,
                 screen: bool = True) -> np.ndarray:
    """Fast exact wrench resistance, vectorised over grasps and draws.

    contacts: (..., 2, 3) m; normals: (..., 2, 3) unit inward; mu: (...);
    torsion_arm: kappa (...) m; grip_force: the normal-force bound per contact
    (N), scalar or (...); load_force (..., 3) N and load_torque (..., 3) N m
    (about the coordinate origin): the external load the contacts must balance
    (see :func:`object_loads`). Returns bool (...): a balancing set of contact
    forces exists. Agrees with :func:`resists_load_lp` except within rounding
    of the boundary; the rare pairs whose normals are both orthogonal to the
    contact axis (no torsion about it) are handed to the LP. screen=False builds
    and decides every pair's polygon, without the torsion bound that settles most
    dropped loads first (the same answers; for tests).
    """
    c = np.asarray(contacts, dtype=float)
    shape = c.shape[:-2]
    n = np.asarray(normals, dtype=float)
    mu = np.broadcast_to(np.asarray(mu, dtype=float), shape)
    kappa = np.broadcast_to(np.asarray(torsion_arm, dtype=float), shape)
    fg = np.broadcast_to(np.asarray(grip_force, dtype=float), shape)
    force = np.broadcast_to(np.asarray(load_force, dtype=float), (*shape, 3))
    torque = np.broadcast_to(np.asarray(load_torque, dtype=float), (*shape, 3))
    flat = int(np.prod(shape)) if shape else 1
    c, n = c.reshape(flat, 2, 3), n.reshape(flat, 2, 3)
    mu, kappa, fg = mu.reshape(flat), kappa.reshape(flat), fg.reshape(flat)
    force, torque = force.reshape(flat, 3), torque.reshape(flat, 3)

    finite = (np.isfinite(c).all(axis=(1, 2)) & np.isfinite(n).all(axis=(1, 2)) & np.isfinite(mu)
              & (mu >= 0) & np.isfinite(force).all(axis=1) & np.isfinite(torque).all(axis=1))
    c1, c2 = c[:, 0], c[:, 1]
    n1, n2 = n[:, 0], n[:, 1]
    d = c2 - c1
    length = np.linalg.norm(d, axis=1)
    separated = length > _MIN_CONTACT_SEPARATION
    safe_len = np.where(separated, length, 1.0)
    a = d / safe_len[:, None]
    t1, t2 = _dot(a, n1), _dot(a, n2)
    tt = np.hypot(t1, t2)
    axial = tt > 1e-9
    safe_tt = np.where(axial, tt, 1.0)

    f_c = -force                                             # the contacts' total force
    t_c = -(torque - np.cross(c1, force))                    # and torque about contact 1
    b_a = _dot(t_c, a)
    scale = fg + np.linalg.norm(force, axis=1) + 1e-300
    regular = finite & separated & axial
    out = np.zeros(flat, dtype=bool)
    degenerate = np.flatnonzero(finite & separated & ~axial)
    if degenerate.size:
        logger.debug("%d contact pairs with both normals across the contact axis: solved by LP", degenerate.size)
    for i in degenerate:
        out[i] = resists_load_lp(c[i], n[i], float(mu[i]), float(kappa[i]), float(fg[i]), force[i], torque[i],
                                 facets)
    if screen:
        regular &= ~_torsion_short(b_a, t1, t2, kappa, fg, safe_len, scale)
    live = np.flatnonzero(regular)
    if not live.size:
        return out.reshape(shape)
    # The rest of the polygon only for the pairs still in question.
    c1, n1, n2, a, t1, t2, safe_tt, safe_len, f_c, t_c, b_a, kappa, mu, fg, scale = (
        v[live] for v in (c1, n1, n2, a, t1, t2, safe_tt, safe_len, f_c, t_c, b_a, kappa, mu, fg, scale))
    # Torsions tau_i = tau_p_i + r L w_i: tau_p meets the axial torque, w spans the rest.
    tau_p1, tau_p2 = b_a * t1 / safe_tt ** 2, b_a * t2 / safe_tt ** 2
    w1, w2 = -t2 / safe_tt, t1 / safe_tt

    def perp(v):
        return v - _dot(v, a)[:, None] * a

    x0 = (perp(t_c) - tau_p1[:, None] * perp(n1) - tau_p2[:, None] * perp(n2)) / safe_len[:, None]
    f2_0 = np.cross(x0, a)                                   # f2 = f2_0 + s a + r f2_r, f1 = f_c - f2
    f2_r = np.cross(-(w1[:, None] * perp(n1) + w2[:, None] * perp(n2)), a)
    k = kappa / safe_len                                     # torsion rows are divided by L
    f1_0 = f_c - f2_0

    p1 = friction_cone_facet_normals(n1, mu, facets)        # (N, l, 3)
    p2 = friction_cone_facet_normals(n2, mu, facets)
    n1a, n1r, n1f = _dot(n1, a), _dot(n1, f2_r), _dot(n1, f1_0)
    n2a, n2r, n2f = _dot(n2, a), _dot(n2, f2_r), _dot(n2, f2_0)
    rows_a = [
        np.stack([-np.einsum("nki,ni->nk", p1, a), -np.einsum("nki,ni->nk", p1, f2_r)], axis=-1),
        np.stack([np.einsum("nki,ni->nk", p2, a), np.einsum("nki,ni->nk", p2, f2_r)], axis=-1),
    ]
    rows_b = [-np.einsum("nki,ni->nk", p1, f1_0), -np.einsum("nki,ni->nk", p2, f2_0)]
    extra_a = np.stack([
        np.stack([n1a, n1r], -1),                      # n1 . f1 >= 0
        np.stack([-n1a, -n1r], -1),                    # n1 . f1 <= F_g
        np.stack([-n2a, -n2r], -1),                    # n2 . f2 >= 0
        np.stack([n2a, n2r], -1),                      # n2 . f2 <= F_g
        np.stack([k * n1a, w1 + k * n1r], -1),         # +tau_1 <= kappa n1 . f1
        np.stack([k * n1a, -w1 + k * n1r], -1),        # -tau_1 <= kappa n1 . f1
        np.stack([-k * n2a, w2 - k * n2r], -1),        # +tau_2 <= kappa n2 . f2
        np.stack([-k * n2a, -w2 - k * n2r], -1),       # -tau_2 <= kappa n2 . f2
    ], axis=1)
    extra_b = np.stack([
        n1f, fg - n1f, n2f, fg - n2f,
        -tau_p1 / safe_len + k * n1f, tau_p1 / safe_len + k * n1f,
        -tau_p2 / safe_len + k * n2f, tau_p2 / safe_len + k * n2f,
    ], axis=1)
    rows = np.concatenate(rows_a + [extra_a], axis=1)
    rhs = np.concatenate(rows_b + [extra_b], axis=1)
    rhs = rhs + (FEASIBILITY_SLACK * scale)[:, None] * np.maximum(1.0, np.abs(rows).sum(axis=-1))
    out[live] = feasible_2d(rows, rhs)
    return out.reshape(shape)


def _torsion_short(b_a, t1, t2, kappa, grip_force, length, scale):
    """Pairs (N,) whose torsions cannot meet the torque about the contact axis, b_a (N m):
    the contact forces act on the axis, so b_a = tau_1 t_1 + tau_2 t_2 with |tau_i| at most
    kappa F_g. Bounded as loosely as resists_load's polygon is relaxed (every row by
    FEASIBILITY_SLACK x its scale x at most 3 (1 + kappa / L), and a torsion row is one over L),
    so a pair found short here is infeasible there too."""
    relax = 3.0 * (1.0 + kappa / length) * FEASIBILITY_SLACK * scale
    reach = (np.abs(t1) + np.abs(t2)) * (kappa * (grip_force + relax) + length * relax)
    return np.abs(b_a) > (1.0 + 1e-9) * reach


def resists_load_lp(contacts: np.ndarray, normals: np.ndarray, mu: float, torsion_arm: float,
                    grip_force: float, load_force: np.ndarray, load_torque: np.ndarray,
                    facets: int = 8) -> bool:
    """Reference: wrench resistance of one grasp by linear programming (HiGHS).

    contacts (2, 3) m, normals (2, 3) unit inward, mu, torsion_arm kappa (m),
    grip_force (N per contact), load_force (3,) N and load_torque (3,) N m about
    the coordinate origin. Unknowns: the weights lambda_ij >= 0 of the cone
    edges e_ij (so f_i = sum_j lambda_ij e_ij and f_i . n_i = sum_j lambda_ij)
    and the torsions tau_i; feasible iff the contacts' wrenches sum to minus the load.
    """
    c = np.asarray(contacts, dtype=float)
    n = np.asarray(normals, dtype=float)
    if mu < 0 or np.linalg.norm(c[1] - c[0]) <= _MIN_CONTACT_SEPARATION:
        return False
    edges = friction_cone(n, np.full(2, mu), facets)                     # (2, l, 3)
    l = facets
    nv = 2 * l + 2
    a_eq = np.zeros((6, nv))
    for i in range(2):
        a_eq[:3, i * l:(i + 1) * l] = edges[i].T
        a_eq[3:, i * l:(i + 1) * l] = np.cross(c[i], edges[i]).T
        a_eq[3:, 2 * l + i] = n[i]
    b_eq = -np.concatenate([np.asarray(load_force, dtype=float), np.asarray(load_torque, dtype=float)])
    a_ub = np.zeros((6, nv))
    b_ub = np.zeros(6)
    for i in range(2):
        a_ub[i, i * l:(i + 1) * l] = 1.0                                  # normal force <= F_g
        b_ub[i] = grip_force
        for row, sign in ((2 + 2 * i, 1.0), (3 + 2 * i, -1.0)):          # +-tau_i <= kappa f_n
            a_ub[row, i * l:(i + 1) * l] = -torsion_arm
            a_ub[row, 2 * l + i] = sign
    bounds = [(0, None)] * (2 * l) + [(None, None)] * 2
    res = linprog(np.zeros(nv), A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    return res.status == 0

"""Force closure and the Ferrari-Canny epsilon for two-contact parallel-jaw grasps.

Contact model (Section III-C of the paper): at contact i with position c_i,
unit *inward* normal n_i (the direction the jaw pushes) and friction
coefficient mu, the friction cone is discretised into ``l`` forces

    f_ij = n_i + mu (cos(2 pi j / l) t_i1 + sin(2 pi j / l) t_i2),

each with torque rho_i x f_ij about the reference point (rho_i = c_i - z).
The paper writes the cone around "n_i"; only the inward normal makes the
finger push, so n_i is inward throughout this module.

Four soft-finger models are offered:

* ``"paper"``: each contact adds the pure torque wrench [0, n_i] with the
  inward normal (unbounded by the normal force, one-sided), as this project
  has always read the paper.
* ``"paper_literal"``: the pure torque [0, -n_i]. The paper writes [0, n_i]
  with n_i the *outward* SDF gradient, forces along +n_i and torques f x rho;
  negating the force half of wrench space (an invertible map, so force
  closure is unchanged) turns that set into inward forces, torques rho x f and
  the torsion [0, -n_i]. docs/force_closure.md measures how often the two
  readings disagree.
* ``"two_sided"``: both [0, n_i] and [0, -n_i] (unbounded torsion either way).
* ``"coupled"``: torsion is bounded by the normal force, |tau_n| <= kappa f_n,
  through the wrenches [n_i, rho_i x n_i +- kappa n_i], as the 2017 Dex-Net
  code does; kappa (metres) is ``torsion_arm``, or given per pair.

F = 1 iff the origin lies in the interior of the convex hull of the wrench
set, which for a finite set is the same as the wrenches positively spanning
R^6. Force closure does not depend on the torque reference point or on
torque units (both are invertible linear maps of wrench space), so neither
appears in :func:`force_closure`.

Two evaluators give the same answer:

* :func:`force_closure_lp` -- the exact reference, one HiGHS linear program
  per grasp (slow, obviously correct).
* :func:`force_closure` -- the fast path, vectorised over any number of
  contact pairs. It is exact, not a heuristic: by Farkas' lemma the grasp is
  *not* in force closure iff some nonzero wrench-space direction y has
  y . w <= 0 for every wrench w. For two contacts the torque part of y
  separates along the contact axis, and the search for y collapses to a
  question about a handful of 2-D (paper model) or 3-D (coupled model)
  vectors: do they all lie strictly inside one open half-space (Gordan's
  alternative)? The derivation is in ``docs/force_closure.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError

SoftFingerModel = Literal["paper", "paper_literal", "two_sided", "coupled"]
SOFT_FINGER_MODELS = ("paper", "paper_literal", "two_sided", "coupled")

# Below this length (m) two contacts coincide and no axis is defined.
_MIN_CONTACT_SEPARATION = 1e-9
# Gordan vectors shorter than this (relative to their row's largest) are zero.
_ZERO_VECTOR_TOL = 1e-12
# Grasps per chunk of the vectorised epsilon: its (chunk, 4 l^2) pair arrays stay near the cache (1 MB).
_EPSILON_CHUNK = 512


@dataclass(frozen=True)
class FrictionModel:
    """How a contact's wrench set is built.

    cone_facets: l, the number of forces discretising each friction cone.
    soft_finger: "paper" ([0, n_i]), "paper_literal" ([0, -n_i]), "two_sided"
        ([0, +-n_i]) or "coupled" (torsion <= kappa * f_n); see the module docstring.
    torsion_arm: kappa in metres for the coupled model; the default is the
        (2/3) mu a of a uniformly pressed disc of radius a = 5 mm at mu = 0.5.
    """

    cone_facets: int = 8
    soft_finger: SoftFingerModel = "paper"
    torsion_arm: float = 2.0 / 3.0 * 0.5 * 0.005

    def __post_init__(self) -> None:
        if self.cone_facets < 3:
            raise ValueError(f"cone_facets must be at least 3, got {self.cone_facets}")
        if self.soft_finger not in SOFT_FINGER_MODELS:
            raise ValueError(f"soft_finger must be one of {', '.join(SOFT_FINGER_MODELS)}, "
                             f"got {self.soft_finger!r}")
        if self.torsion_arm <= 0:
            raise ValueError(f"torsion_arm must be positive, got {self.torsion_arm}")


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (..., 3) completing each unit normal (..., 3) to a right-handed frame.

    The first tangent is n x e, with e the coordinate axis least aligned with n,
    so the basis is a deterministic function of n.
    """
    n = np.asarray(normals, dtype=float)
    least = np.argmin(np.abs(n), axis=-1)
    e = np.zeros_like(n)
    np.put_along_axis(e, least[..., None], 1.0, axis=-1)
    t1 = np.cross(n, e)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    return t1, t2


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def friction_cone(normals: np.ndarray, mu: np.ndarray, facets: int) -> np.ndarray:
    """Edge forces (..., l, 3) of the polyhedral friction cone around unit inward normals (..., 3)."""
    n = np.asarray(normals, dtype=float)
    t1, t2 = tangent_basis(n)
    theta = 2.0 * np.pi * np.arange(facets) / facets
    mu = np.asarray(mu, dtype=float)[..., None, None]
    return (n[..., None, :]
            + mu * (np.cos(theta)[:, None] * t1[..., None, :] + np.sin(theta)[:, None] * t2[..., None, :]))


def friction_cone_facet_normals(normals: np.ndarray, mu: np.ndarray, facets: int) -> np.ndarray:
    """Outward facet normals (..., l, 3) of the friction cone: the generators of its polar cone.

    For the cone with edges n + mu e(theta_j), the facet between edges j and
    j+1 has outward normal e(theta_j + pi/l) - mu cos(pi/l) n (orthogonal to
    both edges, negative on n).
    """
    n = np.asarray(normals, dtype=float)
    t1, t2 = tangent_basis(n)
    theta = 2.0 * np.pi * (np.arange(facets) + 0.5) / facets
    mu = np.asarray(mu, dtype=float)[..., None, None]
    e_mid = np.cos(theta)[:, None] * t1[..., None, :] + np.sin(theta)[:, None] * t2[..., None, :]
    return e_mid - mu * np.cos(np.pi / facets) * n[..., None, :]


def wrench_set(contacts: np.ndarray, normals: np.ndarray, mu: np.ndarray,
               reference: np.ndarray, model: FrictionModel = FrictionModel(),
               torque_scale: float = 1.0, torsion_arm=None) -> np.ndarray:
    """The grasp's wrenches (..., m, 6): [force, torque * torque_scale].

    contacts: (..., 2, 3) contact points (m); normals: (..., 2, 3) unit inward
    normals; mu: (...) friction coefficients; reference: (3,) or (..., 3) point
    the torques are taken about (m); torsion_arm: kappa (m), scalar or (...),
    for the coupled model (default ``model.torsion_arm``). With l cone facets,
    m = 2(l + 1) for "paper" and "paper_literal" and 2(l + 2) for "two_sided"
    and "coupled".
    """
    c = np.asarray(contacts, dtype=float)
    n = np.asarray(normals, dtype=float)
    mu = np.broadcast_to(np.asarray(mu, dtype=float), c.shape[:-2])
    rho = c - np.asarray(reference, dtype=float)[..., None, :]
    forces = friction_cone(n, mu[..., None], model.cone_facets)           # (..., 2, l, 3)
    torques = np.cross(rho[..., None, :], forces)
    zero = np.zeros_like(n)
    if model.soft_finger == "paper":
        extra_f = zero[..., None, :]                                       # (..., 2, 1, 3)
        extra_t = n[..., None, :]
    elif model.soft_finger == "paper_literal":
        extra_f = zero[..., None, :]
        extra_t = -n[..., None, :]
    elif model.soft_finger == "two_sided":
        extra_f = np.stack([zero, zero], axis=-2)                          # (..., 2, 2, 3)
        extra_t = np.stack([n, -n], axis=-2)
    else:
        kappa = _torsion_arms(model, torsion_arm, c.shape[:-2])[..., None, None]
        base_t = np.cross(rho, n)
        extra_f = np.stack([n, n], axis=-2)
        extra_t = np.stack([base_t + kappa * n, base_t - kappa * n], axis=-2)
    f_all = np.concatenate([forces, extra_f], axis=-2)
    t_all = np.concatenate([torques, extra_t], axis=-2) * torque_scale
    w = np.concatenate([f_all, t_all], axis=-1)                            # (..., 2, k, 6)
    return w.reshape(*w.shape[:-3], w.shape[-3] * w.shape[-2], 6)


def _torsion_arms(model: FrictionModel, torsion_arm, shape: tuple[int, ...]) -> np.ndarray:
    """kappa (m) broadcast to ``shape``: the given per-pair arms, or the model's."""
    if torsion_arm is None:
        return np.full(shape, model.torsion_arm)
    return np.broadcast_to(np.asarray(torsion_arm, dtype=float), shape)


def origin_interior_lp(wrenches: np.ndarray) -> tuple[bool, float]:
    """Whether the origin is in the interior of conv(wrenches (m, d)), by linear programming.

    Solves max t s.t. sum_j lambda_j w_j = 0, sum_j lambda_j = 1,
    lambda_j >= t. The origin is interior iff the wrenches span R^d and
    t* > 0 (then every wrench carries positive weight in a representation of
    the origin, which is the relative interior). Returns (interior, t*).
    """
    w = np.asarray(wrenches, dtype=float)
    m, d = w.shape
    if np.linalg.matrix_rank(w, tol=1e-10 * max(1.0, np.abs(w).max())) < d:
        return False, 0.0
    # Variables: lambda_1..m, t. Minimise -t.
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    a_eq = np.zeros((d + 1, m + 1))
    a_eq[:d, :m] = w.T
    a_eq[d, :m] = 1.0
    b_eq = np.zeros(d + 1)
    b_eq[d] = 1.0
    a_ub = np.hstack([-np.eye(m), np.ones((m, 1))])                       # t - lambda_j <= 0
    b_ub = np.zeros(m)
    bounds = [(0, None)] * m + [(None, None)]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
    if res.status != 0:
        return False, 0.0
    t_star = float(-res.fun)
    return t_star > 1e-9, t_star


def force_closure_lp(contacts: np.ndarray, normals: np.ndarray, mu: float,
                     model: FrictionModel = FrictionModel(), torsion_arm: float | None = None) -> bool:
    """Exact reference: force closure of one grasp by linear programming.

    contacts: (2, 3) m; normals: (2, 3) unit inward; mu: friction coefficient;
    torsion_arm: kappa (m) for the coupled model (default ``model.torsion_arm``).
    Torques are taken about the contacts' midpoint and divided by half the
    contact separation so that the LP is well conditioned (F is invariant to both).
    """
    c = np.asarray(contacts, dtype=float)
    if mu <= 0:
        return False
    half = 0.5 * np.linalg.norm(c[1] - c[0])
    if half < _MIN_CONTACT_SEPARATION:
        return False
    w = wrench_set(c, normals, mu, c.mean(axis=0), model, torque_scale=1.0 / half, torsion_arm=torsion_arm)
    return origin_interior_lp(w)[0]


def _axis_terms(contacts: np.ndarray, normals: np.ndarray):
    c = np.asarray(contacts, dtype=float)
    n = np.asarray(normals, dtype=float)
    d = c[..., 1, :] - c[..., 0, :]
    length = np.linalg.norm(d, axis=-1)
    ok = length > _MIN_CONTACT_SEPARATION
    a = d / np.where(ok, length, 1.0)[..., None]
    n1, n2 = n[..., 0, :], n[..., 1, :]
    t1 = np.einsum("...i,...i->...", a, n1)
    t2 = np.einsum("...i,...i->...", a, n2)
    safe_len = np.where(ok, length, 1.0)[..., None]
    q1 = np.cross(n1, a) / safe_len
    q2 = np.cross(n2, a) / safe_len
    return ok, a, n1, n2, t1, t2, q1, q2


def _in_open_half_plane(vectors: np.ndarray) -> np.ndarray:
    """Whether all 2-D vectors (..., k, 2) lie strictly inside one open half-plane through 0.

    True iff, sorted by angle, some gap between neighbours exceeds pi. A zero
    vector can never be strictly inside, so any zero vector gives False.
    """
    norms = np.sqrt(vectors[..., 0] * vectors[..., 0] + vectors[..., 1] * vectors[..., 1])
    scale = norms.max(axis=-1, keepdims=True)
    has_zero = (norms <= _ZERO_VECTOR_TOL * np.maximum(scale, 1e-300)).any(axis=-1)
    ang = np.sort(np.arctan2(vectors[..., 1], vectors[..., 0]), axis=-1)
    gaps = np.diff(ang, axis=-1)
    wrap = 2.0 * np.pi - (ang[..., -1] - ang[..., 0])
    max_gap = np.maximum(gaps.max(axis=-1), wrap)
    return (max_gap > np.pi) & ~has_zero


def _in_open_half_space_3d(vectors: np.ndarray, iterations: int = 50, settle: bool = True) -> np.ndarray:
    """Whether all 3-D vectors (..., k, 3) have x . h > 0 for some x with x_2 > 0, x_3 > 0.

    Writes x = (s, r, 1 - r) with r in (0, 1): each vector gives one linear
    inequality in (s, r). For fixed r the feasible s form an interval
    (lo(r), hi(r)) with lo convex and hi concave in r, so feasibility is
    max_r hi(r) - lo(r) > 0, a concave maximisation solved by golden-section
    search over r. Vectors with h_1 = 0 enter as constraints on r alone. A row
    is settled as soon as some r gives a positive margin (the search would only
    raise it) or the concave margin's bound over the bracket falls below the
    threshold (it never could), so only undecided rows keep being searched; the
    answers are those of the full search (settle=False runs it, for tests).
    """
    shape = vectors.shape[:-2]
    v = vectors.reshape(-1, *vectors.shape[-2:])
    h1, h2, h3 = v[..., 0], v[..., 1], v[..., 2]
    scale = np.maximum(np.abs(v).max(axis=(-1, -2)), 1e-300)           # (n,)
    tiny = 1e-14 * scale[:, None]
    pos = h1 > tiny
    neg = h1 < -tiny
    flat = ~(pos | neg)
    safe_h1 = np.where(flat, 1.0, h1)

    def margin(r: np.ndarray, rows: np.ndarray) -> np.ndarray:
        rr = r[:, None]
        rhs = -(rr * h2[rows] + (1.0 - rr) * h3[rows])          # need s * h1 > rhs
        bound = rhs / safe_h1[rows]
        lo = np.where(pos[rows], bound, -np.inf).max(axis=-1)
        hi = np.where(neg[rows], bound, np.inf).min(axis=-1)
        flat_margin = np.where(flat[rows], -rhs, np.inf).min(axis=-1)   # need -rhs > 0
        width = hi - lo
        width = np.where(np.isfinite(width), width, np.where(hi > lo, 1.0, -1.0))
        # Both the interval width and the flat constraints must be positive;
        # the smaller of the two (in consistent units) is the margin.
        return np.minimum(width, flat_margin / scale[rows])

    golden = (np.sqrt(5.0) - 1.0) / 2.0
    n = len(v)
    result = np.zeros(n, dtype=bool)
    rows = np.arange(n)
    a = np.zeros(n)
    b = np.ones(n)
    c = b - golden * (b - a)
    d = a + golden * (b - a)
    fa, fb = margin(a, rows), margin(b, rows)
    fc, fd = margin(c, rows), margin(d, rows)
    for step in range(iterations):
        if settle and step % 5 == 0:
            # Settle rows whose answer can no longer change: a positive margin found, or
            # (concavity) no margin above the threshold anywhere in the bracket.
            found = np.maximum(fc, fd) > 1e-12
            result[rows[found]] = True
            keep = ~found & (_concave_upper_bound(a, c, d, b, fa, fc, fd, fb) > 1e-12)
            rows, a, b, c, d = rows[keep], a[keep], b[keep], c[keep], d[keep]
            fa, fb, fc, fd = fa[keep], fb[keep], fc[keep], fd[keep]
            if not rows.size:
                break
        left = fc >= fd                     # the maximum lies in [a, d]
        fa, fb = np.where(left, fa, fc), np.where(left, fd, fb)
        a, b = np.where(left, a, c), np.where(left, d, b)
        c_new = np.where(left, b - golden * (b - a), d)
        d_new = np.where(left, c, a + golden * (b - a))
        f_new = margin(np.where(left, c_new, d_new), rows)
        fc, fd = np.where(left, f_new, fd), np.where(left, fc, f_new)
        c, d = c_new, d_new
    result[rows[np.maximum(fc, fd) > 1e-12]] = True
    return result.reshape(shape)


def _concave_upper_bound(a, c, d, b, fa, fc, fd, fb):
    """An upper bound on a concave function's maximum over [a, b] from its values at
    a < c < d < b: outside each pair of known points the function stays below the line
    through them."""
    with np.errstate(divide="ignore", invalid="ignore"):
        mid = d - c
        left = fc + np.maximum(fc - fd, 0.0) * (c - a) / mid
        right = fd + np.maximum(fd - fc, 0.0) * (b - d) / mid
        inner = np.minimum(fc + np.maximum(fc - fa, 0.0) * mid / (c - a),
                           fd + np.maximum(fd - fb, 0.0) * mid / (b - d))
        bound = np.maximum(np.maximum(left, right), inner)
    # Degenerate brackets bound nothing: keep searching them.
    return np.where(np.isfinite(bound), bound, np.inf)


def force_closure(contacts: np.ndarray, normals: np.ndarray, mu: np.ndarray,
                  model: FrictionModel = FrictionModel(), torsion_arm=None) -> np.ndarray:
    """Fast exact force closure, vectorised over grasps and draws.

    contacts: (..., 2, 3) contact points (m); normals: (..., 2, 3) unit inward
    normals; mu: (...) friction coefficients; torsion_arm: kappa (m), scalar or
    (...), for the coupled model (default ``model.torsion_arm``). Returns a bool
    array (...). Agrees with :func:`force_closure_lp` except within rounding of
    the boundary.
    """
    arm = model.torsion_arm if torsion_arm is None else torsion_arm
    return force_closures(contacts, normals, mu, (model.soft_finger,), model.cone_facets, arm)[model.soft_finger]


def force_closures(contacts: np.ndarray, normals: np.ndarray, mu: np.ndarray, soft_fingers,
                   facets: int = 8, torsion_arm=FrictionModel().torsion_arm) -> dict[str, np.ndarray]:
    """:func:`force_closure` under several soft-finger models at once (the same answers):
    model name -> bool (...). torsion_arm: kappa (m), scalar or (...), for "coupled".

    The models share the contact axis and the cones' facet normals. The coupled model's
    wrench set lies in the conic hull of "two_sided"'s (its torsion, bounded by a normal
    force, is unbounded torsion of either sign plus a cone edge), so with another model
    asked for too, "coupled" is decided only where "two_sided" holds. (The paper's sets lie
    there too, but with exactly opposed normals their Gordan vectors fall on one line and
    rounding decides; filtering them would change those answers.)
    """
    c = np.asarray(contacts, dtype=float)
    shape = c.shape[:-2]
    c = c.reshape(-1, 2, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 2, 3)
    mu = np.broadcast_to(np.asarray(mu, dtype=float), shape).reshape(-1)
    kappa = np.broadcast_to(np.asarray(torsion_arm, dtype=float), shape).reshape(-1)
    unknown = [m for m in soft_fingers if m not in SOFT_FINGER_MODELS]
    if unknown:
        raise ValueError(f"soft_finger must be one of {', '.join(SOFT_FINGER_MODELS)}, got {unknown[0]!r}")
    ok, a, n1, n2, t1, t2, q1, q2 = _axis_terms(c, n)
    ok &= mu > 0
    safe_mu = np.where(mu > 0, mu, 1.0)
    theta = 2.0 * np.pi * (np.arange(facets) + 0.5) / facets
    cos, sin = np.cos(theta), np.sin(theta)
    tilt = safe_mu[:, None] * np.cos(np.pi / facets)
    # p_k . v for the facet normals p_k = cos theta_k t1 + sin theta_k t2 - mu cos(pi/l) n of
    # each cone (friction_cone_facet_normals) needs only v's coordinates in the cone's frame.
    frames = [np.stack([*tangent_basis(normal), normal], axis=-2) for normal in (n1, n2)]   # (N, 3, 3)

    def facet_products(i, v, rows):
        local = np.einsum("nij,nj->ni", frames[i][rows], v)
        return local[:, 0, None] * cos + local[:, 1, None] * sin - tilt[rows] * local[:, 2, None]

    def decide(model, rows):
        a_p1, a_p2 = facet_products(0, a[rows], rows), facet_products(1, a[rows], rows)
        u1, u2, p1, p2 = t1[rows], t2[rows], q1[rows], q2[rows]
        if model in ("paper", "paper_literal"):
            s1 = np.where(u1 >= 0, 1.0, -1.0)
            safe_t1 = np.where(u1 == 0, 1.0, u1)
            safe_t2 = np.where(u2 == 0, 1.0, u2)
            g = s1[:, None] * (p1 / safe_t1[:, None] - p2 / safe_t2[:, None])
            # [0, -n_i] negates t_i and q_i in the torsion constraints, hence g; reflecting
            # the plane's second axis back leaves the generators' images and flips the slack.
            slack = 1.0 if model == "paper" else -1.0
            h = np.concatenate([
                np.stack([-a_p1, -facet_products(0, g, rows)], axis=-1),
                np.stack([a_p2, facet_products(1, g, rows)], axis=-1),
                np.broadcast_to(np.array([0.0, slack]), (len(rows), 1, 2)),
            ], axis=-2)
            return (u1 * u2 < 0) & _in_open_half_plane(h)
        if model == "two_sided":
            # y_T . n_i = 0 for both contacts: u . (t2 q1 - t1 q2) = 0, an equality, so no slack.
            g2 = u2[:, None] * p1 - u1[:, None] * p2
            h = np.concatenate([np.stack([-a_p1, -facet_products(0, g2, rows)], axis=-1),
                                np.stack([a_p2, facet_products(1, g2, rows)], axis=-1)], axis=-2)
            return ~((u1 == 0) & (u2 == 0)) & _in_open_half_plane(h)
        k = kappa[rows][:, None]
        abs1, abs2 = np.abs(u1), np.abs(u2)
        sg1 = np.where(u1 >= 0, 1.0, -1.0)
        sg2 = np.where(u2 >= 0, 1.0, -1.0)
        big_g = (sg1 * abs2)[:, None] * p1 - (sg2 * abs1)[:, None] * p2
        g_p1, g_p2 = facet_products(0, big_g, rows), facet_products(1, big_g, rows)
        # p_k . n = -mu cos(pi/l) for a unit normal.
        n1_p1 = -tilt[rows] * abs2[:, None]
        n2_p2 = -tilt[rows] * abs1[:, None]
        # Images of the generators (y, 0) and (0, z) of P1 x P2, with delta = z - y.
        h_y = np.stack([-a_p1, -k * g_p1 + n1_p1, k * g_p1 + n1_p1], axis=-1)
        h_z = np.stack([a_p2, k * g_p2 + n2_p2, -k * g_p2 + n2_p2], axis=-1)
        return ~((u1 == 0) & (u2 == 0)) & _in_open_half_space_3d(np.concatenate([h_y, h_z], axis=-2))

    rows = np.flatnonzero(ok)
    results = {}
    if "coupled" in soft_fingers and len(set(soft_fingers)) > 1:
        results["two_sided"] = rows[decide("two_sided", rows)]
    for model in soft_fingers:
        if model not in results:
            candidates = results["two_sided"] if model == "coupled" and "two_sided" in results else rows
            results[model] = candidates[decide(model, candidates)]
    out = {}
    for model in soft_fingers:
        closed = np.zeros(len(mu), dtype=bool)
        closed[results[model]] = True
        out[model] = closed.reshape(shape)
    return out


def ferrari_canny_l1(wrenches: np.ndarray) -> float:
    """Ferrari-Canny epsilon (L1): radius of the largest origin-centred ball in conv(wrenches (m, 6)).

    Zero when the origin is not strictly inside the hull (no force closure).
    Units are those of the wrenches; scale torques before calling to make
    forces and torques comparable.
    """
    w = np.asarray(wrenches, dtype=float)
    try:
        hull = ConvexHull(w)
    except QhullError:
        return 0.0
    offsets = hull.equations[:, -1]        # normal . x + offset <= 0 inside, unit normals
    if (offsets >= 0).any():
        return 0.0
    return float(-offsets.max())


def ferrari_canny_coupled(contacts: np.ndarray, normals: np.ndarray, mu: np.ndarray, reference: np.ndarray,
                          torque_scale: float, torsion_arm, facets: int = 8,
                          closed: np.ndarray | None = None) -> np.ndarray:
    """Fast exact Ferrari-Canny L1 epsilon (N,) of two contacts under the coupled model,
    vectorised: the same number as ``ferrari_canny_l1(wrench_set(..., coupled, torque_scale,
    torsion_arm))``, without a convex hull per grasp.

    contacts (N, 2, 3) m, normals (N, 2, 3) unit inward, mu (N,), reference (3,) the
    torque reference (m), torsion_arm kappa (N,) or scalar (m); closed: the coupled
    model's force closure of these pairs if known (computed otherwise). Zero where
    not in force closure.

    Structure: in local coordinates q = (tangential force, torsion) each contact's
    wrenches are a bipyramid Q (the l-gon of radius mu with apexes at +-kappa) mapped
    affinely into R^6, w = b_i + E_i q. A hyperplane y . w = 1 supports the hull and
    touches face T of contact i's bipyramid iff E_i^T y = lambda N_T with lambda >= 0
    (N_T = (kappa m_j, +-mu cos(pi/l)), offset kappa mu cos(pi/l)). A facet of the hull
    touches two faces: one of each contact's (2l x 2l pairs), or two faces sharing an
    edge of one contact's bipyramid, which it contains whole (3l edges each). For each
    pair, G^T y = r(lambda) with G = [E_1 E_2 b_1 b_2] (6 x 8) is solvable iff
    r(lambda) is orthogonal to the two-dimensional null space of G: a 2 x 2 system for
    the two lambdas, then y = L r with L solving G^T y = r (both in closed form, see
    _coupled_epsilon_rows). epsilon is the least 1 / |y| over pairs with
    both lambdas >= 0 (every such y is a supporting hyperplane, and the facets are among
    them). Checked against qhull in tests/test_quality.py.
    """
    c = np.asarray(contacts, dtype=float)
    n = np.asarray(normals, dtype=float)
    count = len(c)
    mu = np.broadcast_to(np.asarray(mu, dtype=float), (count,))
    kappa = np.broadcast_to(np.asarray(torsion_arm, dtype=float), (count,))
    out = np.zeros(count)
    if closed is None:
        closed = force_closure(c, n, mu, FrictionModel(facets, "coupled"), torsion_arm=kappa)
    rows = np.flatnonzero(closed)
    for start in range(0, len(rows), _EPSILON_CHUNK):
        part = rows[start:start + _EPSILON_CHUNK]
        out[part] = _coupled_epsilon_rows(c[part], n[part], mu[part], kappa[part], reference, torque_scale, facets)
    return out


def _coupled_epsilon_rows(c, n, mu, kappa, reference, torque_scale, facets):
    """:func:`ferrari_canny_coupled` for pairs known to be in force closure, (k,).

    r lives in R^8: entries 3i, 3i+1, 3i+2 are contact i's (tangent, tangent, torsion)
    coordinates (E_i^T y) and entry 6 + i its b_i . y. A face (j, +-) of contact i enters
    r as B_i u_f, with u_f = (cos phi_j, sin phi_j, +-1, 1) and B_i's columns kappa e_3i,
    kappa e_3i+1, mu cos(pi/l) e_3i+2 and -offset e_6+i; so r = c0 + lambda_f B_i u_f +
    lambda_g B_j u_g (c0 = e_6 + e_7), and Z^T r, y = L r and |y|^2 are quadratic forms
    of the u's: a few 2 x 4 and 4 x 4 matrices per grasp, and all 2l x 2l pairs across
    the contacts from one product with constant face tables.

    Z, the null space of G, and L, which solves G^T y = r for consistent r, are in closed
    form. G z = 0 is a pair of contact wrenches that cancel: a squeeze along the contact
    axis d = c_1 - c_2, or opposite torsions (n_2 . d, -n_1 . d) with the force that
    balances their torque. G^T y = r gives y's force part as seen at each contact,
    u_i = y_f + s y_t x rho_i (s the torque scale), whence u_1 - u_2 = s y_t x d fixes
    y_t up to its part along d, which the two torsion entries fix.
    """
    k, l = len(c), facets
    s = torque_scale
    rho = c - np.asarray(reference, dtype=float)
    t1, t2 = tangent_basis(n)                                             # (k, 2, 3)
    frames = np.stack([t1, t2, n], axis=-2)                               # (k, 2, 3, 3): rows t1, t2, n
    d = rho[:, 0] - rho[:, 1]
    dd = np.einsum("ki,ki->k", d, d)
    nd = np.einsum("kij,kj->ki", n, d)                                    # (k, 2): n_i . d

    def balanced(force, torsion):
        """z (k, 8) of the force on contact 1 (minus it on contact 2) and torsions (k, 2)."""
        z = np.empty((k, 8))
        local1 = np.einsum("kaj,kj->ka", frames[:, 0], force)
        local2 = -np.einsum("kaj,kj->ka", frames[:, 1], force)
        z[:, 0:2], z[:, 3:5] = local1[:, :2], local2[:, :2]
        z[:, 6], z[:, 7] = local1[:, 2], local2[:, 2]
        z[:, 2], z[:, 5] = torsion[:, 0], torsion[:, 1]
        return z

    squeeze = balanced(d, np.zeros((k, 2)))
    tau = np.stack([nd[:, 1], -nd[:, 0]], axis=-1)
    m = tau[:, 0, None] * n[:, 0] + tau[:, 1, None] * n[:, 1]
    twist = balanced(np.cross(d, m) / dd[:, None], tau)
    za = squeeze / np.linalg.norm(squeeze, axis=1, keepdims=True)
    zb = twist - np.einsum("ki,ki->k", twist, za)[:, None] * za
    zb /= np.linalg.norm(zb, axis=1, keepdims=True)
    null = np.stack([za, zb], axis=-1)                                    # (k, 8, 2), orthonormal

    # L e_j for the eight unit vectors e_j of R^8 at once: u_i from contact i's entries.
    u1 = np.zeros((k, 8, 3))
    u2 = np.zeros((k, 8, 3))
    u1[:, 0], u1[:, 1], u1[:, 6] = t1[:, 0], t2[:, 0], n[:, 0]
    u2[:, 3], u2[:, 4], u2[:, 7] = t1[:, 1], t2[:, 1], n[:, 1]
    y0 = np.cross(d[:, None], (u1 - u2) / s) / dd[:, None, None]
    target = np.zeros((8, 2))
    target[2, 0] = target[5, 1] = 1.0 / s
    miss = target[None] - np.einsum("kij,kmj->kmi", n, y0)                # (k, 8, 2)
    alpha = np.einsum("ki,kmi->km", nd, miss) / np.einsum("ki,ki->k", nd, nd)[:, None]
    y_t = y0 + alpha[..., None] * d[:, None]
    y_f = 0.5 * (u1 + u2) - s * np.cross(y_t, 0.5 * (rho[:, 0] + rho[:, 1])[:, None])
    solve = np.concatenate([y_f, y_t], axis=-1)                           # (k, 8, 6): row j is L e_j

    r = mu * np.cos(np.pi / l)
    offset = kappa * r
    # B_i's columns, as weights on the unit vectors: kappa e_3i, kappa e_3i+1, r e_3i+2, -offset e_6+i.
    weights = np.stack([kappa, kappa, r, -offset], axis=-1)               # (k, 4)
    blocks = [np.array([3 * i, 3 * i + 1, 3 * i + 2, 6 + i]) for i in range(2)]
    zb_i = [null[:, b] * weights[..., None] for b in blocks]             # (k, 4, 2): Z^T B_i, transposed
    m_i = [solve[:, b] * weights[..., None] for b in blocks]             # (k, 4, 6): L B_i, transposed
    base = solve[:, 6] + solve[:, 7]                                      # L c0
    gamma = null[:, 6] + null[:, 7]                                       # Z^T c0
    faces = _face_vectors(l)                                              # (2l, 4)
    first, second = _edge_face_pairs(l)
    # Quadratic forms u_f^T C u_g of the face vectors as products with constant tables:
    # C (k, 4, 4) flattened against u_f (x) u_g (16, pairs).
    diagonal = (faces[:, :, None] * faces[:, None, :]).reshape(2 * l, 16).T
    outer = (faces[:, None, :, None] * faces[None, :, None, :]).reshape(4 * l * l, 16).T
    along = (faces[first][:, :, None] * faces[second][:, None, :]).reshape(len(first), 16).T
    coef = [(z.transpose(0, 2, 1).reshape(2 * k, 4) @ faces.T).reshape(k, 2, 2 * l).transpose(0, 2, 1)
            for z in zb_i]                                                # (k, 2l, 2): Z^T B_i u_f
    beta2 = [np.einsum("kad,kd->ka", mm, 2.0 * base) @ faces.T for mm in m_i]   # 2 base . vec_f
    gram = {(i, j): np.einsum("kad,kbd->kab", m_i[i], m_i[j]).reshape(k, 16) for i, j in ((0, 0), (0, 1), (1, 1))}
    sq = [gram[(i, i)] @ diagonal for i in range(2)]                      # |vec_f|^2
    scale2 = np.maximum(np.abs(coef[0]).max(axis=(1, 2)), np.abs(coef[1]).max(axis=(1, 2))) ** 2
    base2 = np.einsum("kd,kd->k", base, base)
    # lambda_f = e_g / det and lambda_g = -e_f / det, with e = gamma x a.
    e = [gamma[:, None, 1] * a[..., 0] - gamma[:, None, 0] * a[..., 1] for a in coef]

    def best(a_f, a_g, e_f, e_g, sq_f, sq_g, beta2_f, beta2_g, cross2_fg):
        """The largest |y|^2 (k,) over face pairs with both lambdas >= 0 (beta2, cross2: twice beta, cross)."""
        det = a_f[..., 0] * a_g[..., 1] - a_f[..., 1] * a_g[..., 0]
        solvable = np.abs(det) > 1e-12 * scale2.reshape((-1,) + (1,) * (det.ndim - 1))
        # A singular pair's lambdas are inf or NaN; solvable drops it.
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            lam_f, lam_g = e_g / det, -e_f / det
            norm2 = (lam_f * (lam_f * sq_f + beta2_f) + lam_g * (lam_g * sq_g + beta2_g + lam_f * cross2_fg)
                     + base2.reshape((-1,) + (1,) * (det.ndim - 1)))
        valid = solvable & (np.minimum(lam_f, lam_g) >= -1e-12) & (norm2 > 0)
        return np.where(valid, norm2, -np.inf).reshape(k, -1).max(axis=1)

    # Every face of contact 1 with every face of contact 2.
    cross2 = (gram[(0, 1)] @ (2.0 * outer)).reshape(k, 2 * l, 2 * l)
    top = best(coef[0][:, :, None], coef[1][:, None], e[0][:, :, None], e[1][:, None], sq[0][:, :, None],
               sq[1][:, None], beta2[0][:, :, None], beta2[1][:, None], cross2)
    # Pairs of faces of one contact that share an edge.
    for i in range(2):
        top = np.maximum(top, best(coef[i][:, first], coef[i][:, second], e[i][:, first], e[i][:, second],
                                   sq[i][:, first], sq[i][:, second], beta2[i][:, first], beta2[i][:, second],
                                   gram[(i, i)] @ (2.0 * along)))
    # The nearest supporting hyperplane y . w = 1 is the one with the longest y.
    return 1.0 / np.sqrt(top)


def _face_vectors(facets: int) -> np.ndarray:
    """(2l, 4): face (j, +-) of a contact's bipyramid, index 2 j + (0 | 1), as
    (cos phi_j, sin phi_j, +-1, 1) with phi_j = 2 pi (j + 1/2) / l: its outward normal
    (kappa cos, kappa sin, +-mu cos(pi/l)) and offset -kappa mu cos(pi/l) are B_i times it."""
    phi = 2.0 * np.pi * (np.arange(facets) + 0.5) / facets
    out = np.empty((facets, 2, 4))
    out[..., 0] = np.cos(phi)[:, None]
    out[..., 1] = np.sin(phi)[:, None]
    out[..., 2] = np.array([1.0, -1.0])
    out[..., 3] = 1.0
    return out.reshape(2 * facets, 4)


def _edge_face_pairs(facets: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (3l,) of one bipyramid's faces that share an edge: a polygon edge j, (j, +) and
    (j, -); an apex edge at vertex j, (j - 1, s) and (j, s). Face (j, s) is index 2 j + s."""
    first, second = [], []
    for j in range(facets):
        first.append(2 * j)
        second.append(2 * j + 1)
        for sign in (0, 1):
            first.append(2 * ((j - 1) % facets) + sign)
            second.append(2 * j + sign)
    return np.array(first), np.array(second)


def random_contact_pairs(rng: np.random.Generator, count: int, spread: float = 2.0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random contact pairs near the antipodal configuration, for holding a fast path to its exact
    reference (tests, experiments.bench.pf): contacts (count, 2, 3) m, unit inward normals
    (count, 2, 3) and friction (count,). The normals tilt off the contact axis by up to ``spread``
    friction angles, and half of them within +-10 % of the friction angle, so many sit close to the
    cone's boundary."""
    c1 = rng.normal(size=(count, 3)) * 0.02
    a = rng.normal(size=(count, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    c2 = c1 + a * rng.uniform(0.005, 0.1, count)[:, None]
    mu = rng.uniform(0.05, 1.2, count)

    def tilt(v, angle):
        w = rng.normal(size=v.shape)
        w -= (w * v).sum(1, keepdims=True) * v
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        return np.cos(angle)[:, None] * v + np.sin(angle)[:, None] * w

    limit = np.arctan(mu)
    near = rng.random(count) < 0.5
    angles = [np.where(near, limit * rng.uniform(0.9, 1.1, count), limit * rng.uniform(0, spread, count))
              for _ in range(2)]
    return np.stack([c1, c2], 1), np.stack([tilt(a, angles[0]), tilt(-a, angles[1])], 1), mu


# -- the load a grasp must carry (shared by the load-aware predictor and both simulators) -----------

GRAVITY = 9.81  # m/s^2, world -z

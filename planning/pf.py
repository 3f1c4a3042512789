"""Probability of force closure (P_F) by Monte Carlo over the noise draws, vectorised over grasps and draws,
and every other analytic predictor on the same draws (:func:`evaluate_predictors`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import norm

from planning.approach import JawGeometry, clear_of
from planning.contacts import jaw_contacts
from planning.grasp import CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, GraspSet, find_contacts
from planning.holding import load_cases, object_loads, resists_load
from planning.mesh import PreparedObject
from planning.noise import Draws, NoiseModel, draws_for_grasps, perturbed_grasp_in_object
from planning.pads import cast_pads, pad_grid, pads_resist_load, seat_pads
from planning.quality import (SOFT_FINGER_MODELS, FrictionModel, ferrari_canny_coupled, ferrari_canny_l1,
                              force_closure, force_closure_lp, force_closures, wrench_set)

# Grasp-draw pairs evaluated per vectorised chunk (bounds memory at a few hundred MB).
_CHUNK = 20000


@dataclass(frozen=True)
class DrawOutcomes:
    """Per-draw analytic outcomes (K, M): closure bool, contact status int8 (CONTACT_*),
    the draws' friction coefficients, and (when the gripper's body was checked) whether
    the open gripper starts clear of the object, else None."""

    closure: np.ndarray
    status: np.ndarray
    friction: np.ndarray
    gripper_clear: np.ndarray | None = None


@dataclass(frozen=True)
class PFEstimate:
    """P_F per grasp (K,) with a Wilson score interval at ``confidence``; counts of draws,
    of closings on nothing (missed) and of jaws starting inside the object; and, when the
    gripper's body was checked, pf_clear (K,): the fraction of draws in force closure
    with the open gripper clear of the object, and n_collision (K,)."""

    pf: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    n_draws: int
    n_missed: np.ndarray
    n_start_inside: np.ndarray
    confidence: float
    pf_clear: np.ndarray | None = None
    n_collision: np.ndarray | None = None


def wilson_interval(successes: np.ndarray, n: int, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (lo, hi) for a binomial proportion, vectorised over successes."""
    s = np.asarray(successes, dtype=float)
    if n <= 0:
        return np.zeros_like(s), np.ones_like(s)
    z = norm.ppf(0.5 + confidence / 2.0)
    p = s / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def evaluate_draws(obj: PreparedObject, grasps: GraspSet, draws: Draws,
                   model: FrictionModel = FrictionModel(), reference: bool = False,
                   jaws: JawGeometry | None = None, penetration: float = 0.001) -> DrawOutcomes:
    """Force closure of each grasp under each of its draws.

    grasps: K grasps; draws: shape (K, M). reference=True uses the dense ray
    marcher and one LP per draw (slow; for tests and the benchmark). With jaws,
    also whether the open gripper's pads and palm start no deeper than
    ``penetration`` (m) inside the perturbed object (the paper's contact model
    has no gripper body; the simulators do).
    """
    k, m = draws.shape
    rel = perturbed_grasp_in_object(grasps.poses(), draws)              # (K, M, 4, 4)
    centers = rel[..., :3, 3].reshape(-1, 3)
    axes = rel[..., :3, 0].reshape(-1, 3)
    mu = draws.friction.reshape(-1)
    closure = np.zeros(k * m, dtype=bool)
    status = np.empty(k * m, dtype=np.int8)
    for start in range(0, k * m, _CHUNK):
        sl = slice(start, min(start + _CHUNK, k * m))
        contacts = find_contacts(obj, centers[sl], axes[sl], grasps.width, reference=reference)
        status[sl] = contacts.status
        ok = contacts.status == CONTACT_OK
        if reference:
            fc = np.array([force_closure_lp(p, nrm, f, model) for p, nrm, f in
                           zip(contacts.points[ok], contacts.normals[ok], mu[sl][ok])], dtype=bool)
        else:
            fc = force_closure(contacts.points[ok], contacts.normals[ok], mu[sl][ok], model)
        chunk = np.zeros(sl.stop - sl.start, dtype=bool)
        chunk[ok] = fc
        closure[sl] = chunk
    clear = gripper_clearance(obj, grasps, draws, jaws, penetration) if jaws is not None else None
    return DrawOutcomes(closure.reshape(k, m), status.reshape(k, m), draws.friction, clear)


def gripper_clearance(obj: PreparedObject, grasps: GraspSet, draws: Draws, jaws: JawGeometry,
                      penetration: float = 0.001) -> np.ndarray:
    """Whether the open gripper's pads and palm start no deeper than ``penetration`` (m) inside
    the perturbed object, (K, M) bool, for K grasps under draws of shape (K, M)
    (planning.approach.clear_of on each draw's gripper frame T_obj^-1 G exp(nu))."""
    k, m = draws.shape
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    clear = np.empty(k * m, dtype=bool)
    for start in range(0, k * m, _CHUNK):
        sl = slice(start, min(start + _CHUNK, k * m))
        clear[sl] = clear_of(obj, rel[sl, :3, 3], rel[sl, :3, 0], rel[sl, :3, 2], grasps.width, jaws, -penetration)
    return clear.reshape(k, m)


def estimate_pf(obj: PreparedObject, grasps: GraspSet, noise: NoiseModel, seed: int,
                n_draws: int, model: FrictionModel = FrictionModel(), first_draw: int = 0,
                confidence: float = 0.95, jaws: JawGeometry | None = None) -> tuple[PFEstimate, DrawOutcomes]:
    """P_F of each grasp from draws first_draw .. first_draw + n_draws - 1 (common random numbers).

    A draw whose jaws close on nothing or start inside the object counts as
    no force closure; those draws are also counted separately. With jaws, the
    gripper's body is checked too (see :func:`evaluate_draws`).
    """
    draws = draws_for_grasps(noise, seed, obj.name, np.arange(len(grasps)),
                             np.arange(first_draw, first_draw + n_draws))
    outcomes = evaluate_draws(obj, grasps, draws, model, jaws=jaws)
    return summarise(outcomes, confidence), outcomes


def summarise(outcomes: DrawOutcomes, confidence: float = 0.95) -> PFEstimate:
    """P_F and its interval from per-draw outcomes (K, M)."""
    n = outcomes.closure.shape[1]
    successes = outcomes.closure.sum(axis=1)
    lo, hi = wilson_interval(successes, n, confidence)
    pf = successes / n if n else np.zeros(len(successes))
    pf_clear = n_collision = None
    if outcomes.gripper_clear is not None:
        pf_clear = (outcomes.closure & outcomes.gripper_clear).mean(axis=1)
        n_collision = (~outcomes.gripper_clear).sum(axis=1)
    return PFEstimate(pf=pf, ci_low=lo, ci_high=hi, n_draws=n,
                      n_missed=(outcomes.status == CONTACT_MISSED).sum(axis=1),
                      n_start_inside=(outcomes.status == CONTACT_START_INSIDE).sum(axis=1),
                      confidence=confidence, pf_clear=pf_clear, n_collision=n_collision)


def nominal_epsilon(obj: PreparedObject, grasps: GraspSet, friction: float,
                    model: FrictionModel = FrictionModel()) -> np.ndarray:
    """Ferrari-Canny L1 epsilon (K,) of each grasp at its nominal contacts and the given friction.

    Torques are about the centre of mass and divided by the object's
    characteristic length (largest com-to-surface distance), making epsilon
    unitless; zero where the jaws miss or the grasp is not in force closure.
    """
    contacts = find_contacts(obj, grasps.centers, grasps.axes, grasps.width)
    eps = np.zeros(len(grasps))
    scale = 1.0 / obj.characteristic_length
    for k in np.flatnonzero(contacts.status == CONTACT_OK):
        w = wrench_set(contacts.points[k], contacts.normals[k], friction, obj.mass.com, model, scale)
        eps[k] = ferrari_canny_l1(w)
    return eps


# -- every analytic predictor on the same draws (issue 10) --------------------------------------------

CONTACT_METHODS = ("mesh", "sdf")
# Draws per chunk of the pad predictor (each casts 2 n_y n_z rays).
_PAD_CHUNK = 5000


@dataclass(frozen=True)
class PredictorConfig:
    """Settings of :func:`evaluate_predictors`.

    contacts: "mesh" (exact ray-mesh contacts, planning.contacts; the default) or
        "sdf" (the paper's ray marcher on the SDF grid) -- for the jaw-line
        contacts and the pads' rays alike.
    soft_fingers: which force-closure models to evaluate, each a column
        (planning.quality.SOFT_FINGER_MODELS: "paper", "paper_literal", "two_sided", "coupled").
    cone_facets: l, the facets of every polyhedral friction cone.
    torsion_patch_radius: a (m); torsion is bounded by kappa f_n with
        kappa = (2/3) mu a at each draw's friction (the coupled model, the load
        predictor, the pads' least torsion and epsilon), as in both simulators.
    grip_force: the normal force each finger can press with (N); set it per
        object as the simulators do (planning.grip.GripForce).
    lift_acceleration: the largest upward acceleration of the lift (m/s^2),
        added to gravity (a minimum-jerk lift of height h at peak speed v peaks
        at 5.77 h / T^2 with T = 1.875 h / v).
    disturbance_acceleration: a horizontal shake (m/s^2) the grasp must also
        survive along +-x and +-y of the world (0: lift only).
    load, pads: evaluate the load-aware predictor, the pad predictor.
    jaws: the pads' sizes (planning.approach.JawGeometry).
    pad_grid: (n_y, n_z) rays over each pad's face, edges included.
    pad_contact_depth: how deep (m) a grid point may sit behind a pad's plane
        and still be in its patch after seating (the soft contacts' penetration).
    max_seating_angle: rad; a draw whose seating would turn the object further
        fails the pad predictor (the first-order seating model stops there).
    epsilon_draws: the robust epsilon averages the bounded-torsion epsilon over
        each grasp's first this-many draws (all of the label's 100 by default; 0: none).
    """

    contacts: str = "mesh"
    soft_fingers: tuple[str, ...] = SOFT_FINGER_MODELS
    cone_facets: int = 8
    torsion_patch_radius: float = 0.005
    grip_force: float = 50.0
    lift_acceleration: float = 0.0
    disturbance_acceleration: float = 0.0
    load: bool = True
    pads: bool = True
    jaws: JawGeometry = field(default_factory=JawGeometry)
    pad_grid: tuple[int, int] = (3, 6)
    pad_contact_depth: float = 0.0005
    max_seating_angle: float = float(np.deg2rad(45.0))
    epsilon_draws: int = 100

    def __post_init__(self) -> None:
        if self.contacts not in CONTACT_METHODS:
            raise ValueError(f"predictors.contacts must be 'mesh' or 'sdf', got {self.contacts!r}")
        # TOML gives lists; the config keeps tuples (frozen, hashable).
        object.__setattr__(self, "soft_fingers", tuple(self.soft_fingers))
        object.__setattr__(self, "pad_grid", tuple(self.pad_grid))
        for key in ("cone_facets", "epsilon_draws", "pad_grid"):
            values = getattr(self, key) if key == "pad_grid" else (getattr(self, key),)
            if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
                raise ValueError(f"predictors.{key} must be whole numbers, got {getattr(self, key)!r}")
        for key in ("torsion_patch_radius", "grip_force", "pad_contact_depth", "lift_acceleration",
                    "disturbance_acceleration", "max_seating_angle"):
            if not isinstance(getattr(self, key), (int, float, np.floating, np.integer)):
                raise ValueError(f"predictors.{key} must be a number, got {getattr(self, key)!r}")
        for key in ("load", "pads"):
            if not isinstance(getattr(self, key), (bool, np.bool_)):
                raise ValueError(f"predictors.{key} must be true or false, got {getattr(self, key)!r}")
        unknown = [m for m in self.soft_fingers if m not in SOFT_FINGER_MODELS]
        if unknown or len(set(self.soft_fingers)) != len(self.soft_fingers):
            raise ValueError(f"predictors.soft_fingers must be distinct names from "
                             f"{', '.join(SOFT_FINGER_MODELS)}, got {list(self.soft_fingers)}")
        if self.cone_facets < 3:
            raise ValueError(f"predictors.cone_facets must be at least 3, got {self.cone_facets}")
        for key in ("torsion_patch_radius", "grip_force", "pad_contact_depth"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"predictors.{key} must be positive, got {value}")
        for key in ("lift_acceleration", "disturbance_acceleration"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"predictors.{key} must be non-negative, got {value}")
        if len(self.pad_grid) != 2 or min(self.pad_grid) < 2:
            raise ValueError(f"predictors.pad_grid must be two counts of at least 2, got {self.pad_grid}")
        if not 0 < self.max_seating_angle < np.pi / 2:
            raise ValueError(f"predictors.max_seating_angle must be in (0, pi/2) rad, got {self.max_seating_angle}")
        if self.epsilon_draws < 0:
            raise ValueError(f"predictors.epsilon_draws must be non-negative, got {self.epsilon_draws}")

    def torsion_arm(self, friction: np.ndarray) -> np.ndarray:
        """kappa (m) at friction coefficients (...): (2/3) mu a."""
        return 2.0 / 3.0 * np.asarray(friction, dtype=float) * self.torsion_patch_radius


@dataclass(frozen=True)
class DrawPredictions:
    """Every predictor under each draw, arrays (K, M) unless stated.

    contact_method: "mesh" or "sdf". status: int8 CONTACT_* of the jaw-line
    contacts. friction: the draws' coefficients. closure: soft-finger model ->
    bool force closure at the jaw-line contacts. load_held: bool, the jaw-line
    contacts carry the load with the grip force (None when not evaluated).
    pad_status: int8 CONTACT_* of the pads (ok: both pads touch). pad_seated:
    bool, the object seats on both pads (the pads' force closure). pad_tilt:
    rad, how far seating turns the object (NaN where not seated). pads_held:
    bool, the seated pads carry the load. epsilon: the bounded-torsion
    Ferrari-Canny epsilon (unitless: torques over the object's characteristic
    length), NaN for draws beyond config.epsilon_draws. epsilon_nominal (K,):
    the same at the nominal contacts and nominal friction (NaN if not asked).
    """

    contact_method: str
    status: np.ndarray
    friction: np.ndarray
    closure: dict[str, np.ndarray]
    load_held: np.ndarray | None
    pad_status: np.ndarray | None
    pad_seated: np.ndarray | None
    pad_tilt: np.ndarray | None
    pads_held: np.ndarray | None
    epsilon: np.ndarray
    epsilon_nominal: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The per-draw table columns (K, M), named: ``closure_<model>`` (bool),
        ``load_held`` (bool), ``pad_contact`` (int8 CONTACT_*), ``pad_seated`` (bool),
        ``pad_tilt`` (rad), ``pads_held`` (bool), ``epsilon`` (unitless, NaN: not evaluated)."""
        cols = {f"closure_{m}": v for m, v in self.closure.items()}
        if self.load_held is not None:
            cols["load_held"] = self.load_held
        if self.pad_status is not None:
            cols |= {"pad_contact": self.pad_status, "pad_seated": self.pad_seated,
                     "pad_tilt": self.pad_tilt, "pads_held": self.pads_held}
        cols["epsilon"] = self.epsilon
        return cols


@dataclass(frozen=True)
class PredictorSummary:
    """Per-grasp columns (K,) of :func:`summarise_predictors`, by name (see its docstring)."""

    columns: dict[str, np.ndarray]


def _world_to_object(draws: Draws, object_world: np.ndarray | None = None) -> np.ndarray:
    """(K, M, 3, 3): world vectors into each draw's perturbed object frame, (W_k R_obj)^T with W_k (K, 3, 3)
    the object's nominal orientation in the world for grasp k (None: the identity)."""
    rt = np.swapaxes(draws.object_pose[..., :3, :3], -1, -2)
    return rt if object_world is None else rt @ np.swapaxes(np.asarray(object_world, dtype=float), -1, -2)[:, None]


def evaluate_predictors(obj: PreparedObject, grasps: GraspSet, draws: Draws,
                        config: PredictorConfig = PredictorConfig(),
                        nominal_friction: float | None = None,
                        object_world: np.ndarray | None = None) -> DrawPredictions:
    """Every analytic predictor of each grasp under each of its draws (K, M): force closure
    under each soft-finger model, the load-aware predictor, the pads, epsilon.

    grasps: K grasps; draws: shape (K, M) (planning.noise). All predictors see the
    same perturbed gripper frame T_obj^-1 G exp(nu) and friction; the loads use the
    object's mass and centre of mass with gravity along world -z at the draw's
    object pose, W_k T_obj: object_world (K, 3, 3) is the object's nominal orientation
    in the world for each grasp (how a real trial or a support held it; None: the
    principal frame's z up). nominal_friction: friction for the nominal epsilon (the
    noise model's mean); None leaves it NaN.
    """
    k, m = draws.shape
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    centers, axes = rel[:, :3, 3], rel[:, :3, 0]
    mu = draws.friction.reshape(-1)
    kappa = config.torsion_arm(mu)
    n = k * m
    status = np.empty(n, dtype=np.int8)
    points = np.full((n, 2, 3), np.nan)
    normals = np.full((n, 2, 3), np.nan)
    for start in range(0, n, _CHUNK):
        sl = slice(start, min(start + _CHUNK, n))
        contacts = jaw_contacts(obj, centers[sl], axes[sl], grasps.width, config.contacts)
        status[sl], points[sl], normals[sl] = contacts.status, contacts.points, contacts.normals
    ok = status == CONTACT_OK

    closure = {}
    rows = np.flatnonzero(ok)
    for name, fc_ok in force_closures(points[rows], normals[rows], mu[rows], config.soft_fingers,
                                      config.cone_facets, kappa[rows]).items():
        fc = np.zeros(n, dtype=bool)
        fc[rows] = fc_ok
        closure[name] = fc.reshape(k, m)

    cases = load_cases(config.lift_acceleration, config.disturbance_acceleration)
    load_held = None
    if config.load:
        force, torque = object_loads(obj.mass.mass, obj.mass.com,
                                     _world_to_object(draws, object_world).reshape(-1, 3, 3), cases)
        held = ok.copy()
        for c in range(len(cases)):
            rows = np.flatnonzero(held)
            held[rows] = resists_load(points[rows], normals[rows], mu[rows], kappa[rows], config.grip_force,
                                      force[rows, c], torque[rows, c], config.cone_facets)
        load_held = held.reshape(k, m)

    pad_status = pad_seated = pad_tilt = pads_held = None
    if config.pads:
        pad_status, pad_seated, pad_tilt, pads_held = _evaluate_pads(
            obj, grasps.width, rel, _world_to_object(draws, object_world).reshape(-1, 3, 3), mu, config, cases)
        pad_status, pad_seated = pad_status.reshape(k, m), pad_seated.reshape(k, m)
        pad_tilt, pads_held = pad_tilt.reshape(k, m), pads_held.reshape(k, m)

    epsilon = np.full((k, m), np.nan)
    n_eps = min(config.epsilon_draws, m)
    if n_eps:
        cols = (np.arange(n) % m) < n_eps
        coupled = closure["coupled"].reshape(-1)[cols] if "coupled" in closure else None
        eps = _bounded_epsilon(obj, points[cols], normals[cols], mu[cols], ok[cols], config, coupled)
        epsilon[:, :n_eps] = eps.reshape(k, n_eps)
    epsilon_nominal = np.full(k, np.nan)
    if nominal_friction is not None:
        nominal = jaw_contacts(obj, grasps.centers, grasps.axes, grasps.width, config.contacts)
        epsilon_nominal = _bounded_epsilon(obj, nominal.points, nominal.normals, np.full(k, float(nominal_friction)),
                                           nominal.status == CONTACT_OK, config)
    return DrawPredictions(config.contacts, status.reshape(k, m), draws.friction, closure, load_held,
                           pad_status, pad_seated, pad_tilt, pads_held, epsilon, epsilon_nominal)


def _evaluate_pads(obj: PreparedObject, width: float, rel: np.ndarray, world_to_object: np.ndarray, mu: np.ndarray,
                   config: PredictorConfig, cases: np.ndarray):
    """The pad predictor's per-draw arrays (N,): status, seated, tilt, held; world_to_object (N, 3, 3)."""
    n = len(rel)
    grid = pad_grid(config.jaws, config.pad_grid)
    max_slope = float(np.tan(config.max_seating_angle))
    status = np.empty(n, dtype=np.int8)
    seated = np.zeros(n, dtype=bool)
    tilt = np.full(n, np.nan)
    held = np.zeros(n, dtype=bool)
    for start in range(0, n, _PAD_CHUNK):
        sl = slice(start, min(start + _PAD_CHUNK, n))
        hits = cast_pads(obj, rel[sl], width, grid, config.contacts)
        pads = seat_pads(hits, grid, config.pad_contact_depth, max_slope)
        status[sl], seated[sl], tilt[sl] = hits.status, pads.seated & (mu[sl] > 0), pads.tilt
        rot, origin = rel[sl, :3, :3], rel[sl, :3, 3]
        rot_t = np.swapaxes(rot, -1, -2)
        com = np.einsum("nij,nj->ni", rot_t, obj.mass.com - origin)      # in the gripper frame
        com = np.einsum("nij,nj->ni", pads.rotation, com)                 # seating turns the object
        force, torque = object_loads(obj.mass.mass, com, rot_t @ world_to_object[sl], cases)
        ok = pads.seated.copy()
        for c in range(len(cases)):
            ok &= pads_resist_load(pads, grid, mu[sl], config.torsion_arm(mu[sl]), config.grip_force,
                                   force[:, c], torque[:, c], config.cone_facets)
        held[sl] = ok
    return status, seated, tilt, held


def _bounded_epsilon(obj: PreparedObject, points: np.ndarray, normals: np.ndarray, mu: np.ndarray,
                     ok: np.ndarray, config: PredictorConfig, closed: np.ndarray | None = None) -> np.ndarray:
    """Ferrari-Canny L1 epsilon (N,) with the coupled (bounded) torsion, torques about the
    centre of mass over the characteristic length; zero without contact or closure
    (closed: the coupled model's closure of these draws, if already known)."""
    eps = np.zeros(len(mu))
    rows = np.flatnonzero(ok)
    eps[rows] = ferrari_canny_coupled(points[rows], normals[rows], mu[rows], obj.mass.com,
                                      1.0 / obj.characteristic_length, config.torsion_arm(mu[rows]),
                                      config.cone_facets, None if closed is None else closed[rows])
    return eps


def summarise_predictors(predictions: DrawPredictions, gripper_clear: np.ndarray | None = None) -> PredictorSummary:
    """Per-grasp columns (K,) from per-draw predictions (K, M), by name:

    * ``pf_<model>`` for each soft-finger model evaluated (``pf_paper``,
      ``pf_paper_literal``, ``pf_two_sided``, ``pf_coupled``): the fraction of
      draws in force closure at the jaw-line contacts (a draw whose jaws miss or
      start inside counts as not).
    * ``pf_load``: the fraction of draws whose jaw-line contacts carry the load
      (weight, lift, disturbance) with the grip force.
    * ``pf_pads_closure``: the fraction of draws where both pads touch and the
      object seats on them (the seated pads' force closure).
    * ``pf_pads``: the fraction of draws whose seated pads carry the load.
    * ``epsilon_robust``: the mean bounded-torsion Ferrari-Canny epsilon over the
      evaluated draws (unitless; 0 for draws without closure); NaN if none.
    * ``epsilon_coupled``: the same epsilon at the nominal contacts (NaN if not asked).
    * with gripper_clear (K, M) bool (the open gripper starts clear, e.g.
      DrawOutcomes.gripper_clear), each ``pf_*`` also as ``pf_*_clear``: the
      fraction of draws where it holds *and* the gripper starts clear.
    All pf columns are probabilities in [0, 1].
    """
    per_draw = {f"pf_{m}": v for m, v in predictions.closure.items()}
    if predictions.load_held is not None:
        per_draw["pf_load"] = predictions.load_held
    if predictions.pad_seated is not None:
        per_draw["pf_pads_closure"] = predictions.pad_seated
        per_draw["pf_pads"] = predictions.pads_held
    cols = {name: v.mean(axis=1) for name, v in per_draw.items()}
    if gripper_clear is not None:
        clear = np.asarray(gripper_clear, dtype=bool)
        if clear.shape != predictions.status.shape:
            raise ValueError(f"gripper_clear has shape {clear.shape}, the predictions {predictions.status.shape}")
        cols |= {f"{name}_clear": (v & clear).mean(axis=1) for name, v in per_draw.items()}
    evaluated = np.isfinite(predictions.epsilon)
    with np.errstate(invalid="ignore"):
        cols["epsilon_robust"] = np.where(evaluated.any(axis=1),
                                          np.nansum(predictions.epsilon, axis=1) / evaluated.sum(axis=1), np.nan)
    cols["epsilon_coupled"] = predictions.epsilon_nominal
    return PredictorSummary(cols)

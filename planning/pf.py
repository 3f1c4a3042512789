"""Probability of force closure (P_F) by Monte Carlo over the noise draws, vectorised over grasps and draws."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from planning.approach import JawGeometry, clear_of
from planning.grasp import CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, GraspSet, find_contacts
from planning.mesh import PreparedObject
from planning.noise import Draws, NoiseModel, draws_for_grasps, perturbed_grasp_in_object
from planning.quality import FrictionModel, force_closure, force_closure_lp, wrench_set, ferrari_canny_l1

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
    clear = None
    if jaws is not None:
        clear = np.empty(k * m, dtype=bool)
        approaches = rel[..., :3, 2].reshape(-1, 3)
        for start in range(0, k * m, _CHUNK):
            sl = slice(start, min(start + _CHUNK, k * m))
            clear[sl] = clear_of(obj, centers[sl], axes[sl], approaches[sl], grasps.width, jaws, -penetration)
        clear = clear.reshape(k, m)
    return DrawOutcomes(closure.reshape(k, m), status.reshape(k, m), draws.friction, clear)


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

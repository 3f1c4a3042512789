"""Benchmark: labelling throughput, the analytic predictors' cost, and their accuracy questions.

    .venv/bin/python -m experiments.bench.pf            # speed (default)
    .venv/bin/python -m experiments.bench.pf accuracy   # sign convention, SDF against exact contacts

speed: on the bundled bunny, mug and duck, 250 antipodal grasps x 100 draws, one core, best of 3
(CPU seconds of this process: the machine may be shared):
  * every predictor (planning.pf.evaluate_predictors) against the closure-only path
    (the paper's model at exact mesh contacts) on the same draws, side by side in
    draws/s (issue 18's targets: at least 60,000 and 200,000), and where every
    predictor's time goes, stage by stage;
  * the old label path (``dexsim label`` per object: prepare, sample, P_F with the
    gripper-clearance check, nominal epsilon) against the same plus the full
    predictor set: seconds per object, draws/s of the draw evaluation, and the
    ratio (issue 10's target: at most 2x);
  * each fast path against its slow reference on a subset of the same draws (and the
    shortcuts that settle most draws early against the full computation, on all of them).
accuracy: the paper's torsion sign ("paper" [0, +n] against "paper_literal"
[0, -n], and "two_sided") on random contact pairs and on real draws of the
bunny, mug and duck; and the SDF marcher's contacts (64^3 and 128^3 grids)
against the exact mesh: contact error, status changes and per-grasp P_F shifts.
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import dataclasses  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from experiments.pipeline.label import LabelConfig, label_object  # noqa: E402
from experiments.run.objects import load_manifest  # noqa: E402
from planning.contacts import first_hits, first_hits_reference, jaw_contacts  # noqa: E402
from planning.grasp import CONTACT_OK, AntipodalConfig, sample_antipodal  # noqa: E402
from planning.grip import GripForce  # noqa: E402
from planning.holding import load_cases, object_loads, resists_load, resists_load_lp  # noqa: E402
from planning.mesh import PrepareConfig, prepare_file, prepare_mesh  # noqa: E402
from planning.noise import NoiseModel, draws_for_grasps, perturbed_grasp_in_object, stream_seed  # noqa: E402
from planning.pads import cast_pads, pad_grid, pads_resist_load, pads_resist_load_lp, seat, seat_lp, seat_pads  # noqa: E402
from planning.pf import PredictorConfig, evaluate_draws, evaluate_predictors, summarise_predictors  # noqa: E402
from planning.quality import (SOFT_FINGER_MODELS, FrictionModel, ferrari_canny_coupled, ferrari_canny_l1,  # noqa: E402
                              force_closure, force_closure_lp, force_closures, random_contact_pairs, wrench_set)
from planning.sdf import SdfConfig  # noqa: E402

GRASPS, DRAWS, REFERENCE_DRAWS, EXACT_GRASPS, REPEATS = 250, 100, 300, 10, 3
# Issue 18's targets, draws/s on one core: every predictor, and the closure-only path.
TARGET_EVERY, TARGET_CLOSURE = 60_000, 200_000
# The simulators' grip rule (sim.config defaults): twice the holding force, capped at the PR2's 50 N.
GRIP_MULTIPLE, MAX_GRIP = 2.0, 50.0
# The default lift (0.10 m at 0.25 m/s peak, minimum jerk) peaks at 5.77 h / T^2, T = 1.875 h / v.
LIFT_ACCELERATION = 5.7735 * 0.10 / (1.875 * 0.10 / 0.25) ** 2


def _source(name):
    return next(s for s in load_manifest() if s.name == name)


def _prepared(name, resolution=None):
    source = _source(name)
    sdf = SdfConfig() if resolution is None else SdfConfig(resolution=resolution)
    return prepare_file(source.path, name, PrepareConfig(scale=source.scale, sdf=sdf))


def _grasps_and_draws(obj, noise=NoiseModel()):  # noqa: B008 (frozen, never mutated)
    grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=GRASPS), seed=stream_seed(0, obj.name, "antipodal"))
    draws = draws_for_grasps(noise, 0, obj.name, np.arange(len(grasps)), np.arange(DRAWS))
    return grasps, draws


def _config_for(obj, noise=NoiseModel()):  # noqa: B008 (frozen, never mutated)
    grip = GripForce(multiple=GRIP_MULTIPLE).newtons(obj.mass.mass, noise.friction_mean, MAX_GRIP)
    return PredictorConfig(grip_force=grip, lift_acceleration=LIFT_ACCELERATION)


def _timed(fn, *args, **kwargs):
    """The result and the CPU seconds of one call: on a shared machine the process's own
    time, not the wall clock, is what one core spends."""
    start = time.process_time()
    out = fn(*args, **kwargs)
    return out, time.process_time() - start


def _best_of(repeats, fn, *args, **kwargs):
    """The result and the least CPU time of ``repeats`` runs."""
    runs = [_timed(fn, *args, **kwargs) for _ in range(repeats)]
    return runs[0][0], min(seconds for _, seconds in runs)


def speed() -> None:
    label_config = LabelConfig(gripper_collisions=True)
    for name in ("bunny", "mug", "duck"):
        source = _source(name)
        label_object(source, label_config)                                   # warm-up (imports, caches)
        _, plain_seconds = _best_of(REPEATS, label_object, source, LabelConfig())
        labels, old_seconds = _best_of(REPEATS, label_object, source, label_config)
        obj, grasps = labels.obj, labels.grasps
        draws = draws_for_grasps(label_config.noise, label_config.seed, name, np.arange(len(grasps)),
                                 np.arange(label_config.n_draws))
        n = draws.friction.size
        config = _config_for(obj, label_config.noise)
        closure_only = dataclasses.replace(config, soft_fingers=("paper",), load=False, pads=False, epsilon_draws=0)
        _, old_draw_seconds = _best_of(REPEATS, evaluate_draws, obj, grasps, draws, label_config.friction,
                                       jaws=label_config.sampler.jaws)
        _, new_seconds = _best_of(REPEATS, evaluate_predictors, obj, grasps, draws, config,
                                  nominal_friction=label_config.noise.friction_mean)
        _, closure_seconds = _best_of(REPEATS, evaluate_predictors, obj, grasps, draws, closure_only)
        print(f"{name}: {len(obj.mesh.faces)} faces, {len(grasps)} grasps x {label_config.n_draws} draws, "
              f"grip {config.grip_force:.1f} N, lift {config.lift_acceleration:.2f} m/s^2")
        print(f"  every predictor (evaluate_predictors):       {new_seconds:6.2f} s/object, {n / new_seconds:9,.0f} "
              f"draws/s (target {TARGET_EVERY:,})")
        print(f"  closure only (paper model, mesh contacts):   {closure_seconds:6.2f} s/object, "
              f"{n / closure_seconds:9,.0f} draws/s (target {TARGET_CLOSURE:,}); every predictor takes "
              f"{new_seconds / closure_seconds:.1f}x as long")
        _stages(obj, grasps, draws, config, new_seconds)
        print(f"  old label path (dexsim label, clearance on): {old_seconds:6.2f} s/object; its draw evaluation "
              f"{n / old_draw_seconds:9,.0f} draws/s")
        print(f"  labelling with every predictor / without: {(old_seconds + new_seconds) / old_seconds:.2f}x "
              f"(target <= 2x; against dexsim label's default, clearance off, {plain_seconds:.2f} s: "
              f"{(plain_seconds + new_seconds) / plain_seconds:.2f}x); draw evaluation old / new draws/s: "
              f"{new_seconds / old_draw_seconds:.2f}x")
        sub = grasps.take(np.arange(EXACT_GRASPS))
        sub_draws = draws_for_grasps(label_config.noise, label_config.seed, name, np.arange(EXACT_GRASPS),
                                     np.arange(label_config.n_draws))
        exact, exact_seconds = _timed(evaluate_draws, obj, sub, sub_draws, label_config.friction, reference=True)
        fast = evaluate_draws(obj, sub, sub_draws, label_config.friction)
        print(f"  old path, fast against exact (dense marching + one LP per draw, {sub_draws.friction.size} draws): "
              f"{(n / old_draw_seconds) / (sub_draws.friction.size / exact_seconds):,.0f}x, agreement "
              f"{(fast.closure == exact.closure).mean():.2%}")
        _fast_against_reference(obj, grasps, draws, config)
        _shortcuts_against_full(obj, grasps, draws, config)


def _pad_frames(obj, rel, draws, seated, cases):
    """The load in each seated gripper frame, force and torque (N, C, 3), as planning.pf does."""
    rot_t = np.swapaxes(rel[:, :3, :3], -1, -2)
    com = np.einsum("nij,nj->ni", seated.rotation, np.einsum("nij,nj->ni", rot_t, obj.mass.com - rel[:, :3, 3]))
    to_object = np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)
    return object_loads(obj.mass.mass, com, rot_t @ to_object, cases)


def _stages(obj, grasps, draws, config, total_seconds) -> None:
    """Every predictor's stages timed one by one on all draws (best of REPEATS each), as shares
    of evaluate_predictors' time (the rest: the draws' frames, loads, bookkeeping)."""
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    mu = draws.friction.reshape(-1)
    kappa = config.torsion_arm(mu)
    cases = load_cases(config.lift_acceleration, config.disturbance_acceleration)
    seconds = {}
    contacts, seconds["jaw contacts"] = _best_of(REPEATS, jaw_contacts, obj, rel[:, :3, 3], rel[:, :3, 0],
                                                 grasps.width, config.contacts)
    ok = np.flatnonzero(contacts.status == CONTACT_OK)
    p, nrm = contacts.points[ok], contacts.normals[ok]
    closed, seconds["closure (4 models)"] = _best_of(REPEATS, force_closures, p, nrm, mu[ok], config.soft_fingers,
                                                     config.cone_facets, kappa[ok])
    force, torque = object_loads(obj.mass.mass, obj.mass.com,
                                 np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)[ok], cases)
    _, seconds["jaw-line load"] = _best_of(REPEATS, resists_load, p, nrm, mu[ok], kappa[ok], config.grip_force,
                                           force[:, 0], torque[:, 0], config.cone_facets)
    grid = pad_grid(config.jaws, config.pad_grid)
    hits, seconds["pad rays"] = _best_of(REPEATS, cast_pads, obj, rel, grasps.width, grid, config.contacts)
    seated, seconds["seating"] = _best_of(REPEATS, seat_pads, hits, grid, config.pad_contact_depth,
                                          float(np.tan(config.max_seating_angle)))
    pad_force, pad_torque = _pad_frames(obj, rel, draws, seated, cases)
    _, seconds["pad load"] = _best_of(REPEATS, pads_resist_load, seated, grid, mu, kappa, config.grip_force,
                                      pad_force[:, 0], pad_torque[:, 0], config.cone_facets)
    _, seconds["epsilon"] = _best_of(REPEATS, ferrari_canny_coupled, p, nrm, mu[ok], obj.mass.com,
                                     1.0 / obj.characteristic_length, kappa[ok], config.cone_facets, closed["coupled"])
    rest = max(total_seconds - sum(seconds.values()), 0.0)
    print("  where every predictor's time goes: " + ", ".join(
        f"{k} {v / total_seconds:.0%}" for k, v in (seconds | {"the rest": rest}).items()))


def _shortcuts_against_full(obj, grasps, draws, config) -> None:
    """The shortcuts that settle most draws early against the computation they skip, on every draw."""
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    mu = draws.friction.reshape(-1)
    kappa = config.torsion_arm(mu)
    contacts = jaw_contacts(obj, rel[:, :3, 3], rel[:, :3, 0], grasps.width, config.contacts)
    ok = np.flatnonzero(contacts.status == CONTACT_OK)
    p, nrm = contacts.points[ok], contacts.normals[ok]
    rows = []
    together, together_s = _timed(force_closures, p, nrm, mu[ok], SOFT_FINGER_MODELS, config.cone_facets, kappa[ok])
    alone, alone_s = _timed(lambda: {m: force_closure(p, nrm, mu[ok], FrictionModel(config.cone_facets, m),
                                                      torsion_arm=kappa[ok]) for m in SOFT_FINGER_MODELS})
    rows.append(("closure, 4 models at once / one by one", together_s, alone_s,
                 np.mean([np.array_equal(together[m], alone[m]) for m in SOFT_FINGER_MODELS])))
    cases = load_cases(config.lift_acceleration, config.disturbance_acceleration)
    force, torque = object_loads(obj.mass.mass, obj.mass.com,
                                 np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)[ok], cases)
    args = (p, nrm, mu[ok], kappa[ok], config.grip_force, force[:, 0], torque[:, 0], config.cone_facets)
    screened, screened_s = _timed(resists_load, *args)
    full, full_s = _timed(resists_load, *args, screen=False)
    rows.append(("load, torsion screen / every polygon", screened_s, full_s, (screened == full).mean()))
    grid = pad_grid(config.jaws, config.pad_grid)
    seated = seat_pads(cast_pads(obj, rel, grasps.width, grid, config.contacts), grid, config.pad_contact_depth,
                       float(np.tan(config.max_seating_angle)))
    pad_force, pad_torque = _pad_frames(obj, rel, draws, seated, cases)
    args = (seated, grid, mu, kappa, config.grip_force, pad_force[:, 0], pad_torque[:, 0], config.cone_facets)
    screened, screened_s = _timed(pads_resist_load, *args)
    full, full_s = _timed(pads_resist_load, *args, screen=False)
    rows.append(("pad load, screens / every polygon", screened_s, full_s, (screened == full).mean()))
    print(f"  shortcuts against the full computation on all {len(mu):,} draws:")
    for label, fast_s, ref_s, agree in rows:
        print(f"    {label:40s} fast {fast_s * 1e3:8.1f} ms  full      {ref_s * 1e3:9.1f} ms  "
              f"{ref_s / max(fast_s, 1e-9):8.1f}x  agreement {agree:.2%}")


def _fast_against_reference(obj, grasps, draws, config) -> None:
    """Each new fast path against its slow reference, on the first REFERENCE_DRAWS draws."""
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    mu = draws.friction.reshape(-1)
    kappa = config.torsion_arm(mu)
    sub = slice(0, REFERENCE_DRAWS)
    rows = []

    origins = rel[sub, :3, 3] - 0.5 * grasps.width * rel[sub, :3, 0]          # jaw 1 of each draw
    dirs = rel[sub, :3, 0]
    (_, st, _), fast_s = _timed(first_hits, obj, origins, dirs, grasps.width)
    (_, st_ref, _), ref_s = _timed(first_hits_reference, obj, origins, dirs, grasps.width)
    rows.append(("mesh contacts (rays)", fast_s, ref_s, (st == st_ref).mean()))

    contacts = jaw_contacts(obj, rel[sub, :3, 3], rel[sub, :3, 0], grasps.width, config.contacts)
    ok = np.flatnonzero(contacts.status == CONTACT_OK)
    p, nrm = contacts.points[ok], contacts.normals[ok]
    for model in SOFT_FINGER_MODELS:
        friction = FrictionModel(config.cone_facets, model)
        fast, fast_s = _timed(force_closure, p, nrm, mu[sub][ok], friction, torsion_arm=kappa[sub][ok])
        ref, ref_s = _timed(lambda model=friction: np.array([force_closure_lp(a, b, m, model, k) for a, b, m, k in
                                                             zip(p, nrm, mu[sub][ok], kappa[sub][ok])]))
        rows.append((f"closure {model}", fast_s, ref_s, (fast == ref).mean()))

    to_object = np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)[sub][ok]
    force, torque = object_loads(obj.mass.mass, obj.mass.com, to_object,
                                 load_cases(config.lift_acceleration, config.disturbance_acceleration))
    fast, fast_s = _timed(resists_load, p, nrm, mu[sub][ok], kappa[sub][ok], config.grip_force, force[:, 0],
                          torque[:, 0], config.cone_facets)
    ref, ref_s = _timed(lambda: np.array([resists_load_lp(a, b, m, k, config.grip_force, f, t, config.cone_facets)
                                          for a, b, m, k, f, t in zip(p, nrm, mu[sub][ok], kappa[sub][ok],
                                                                      force[:, 0], torque[:, 0])]))
    rows.append(("load (point contacts)", fast_s, ref_s, (fast == ref).mean()))

    grid = pad_grid(config.jaws, config.pad_grid)
    max_slope = float(np.tan(config.max_seating_angle))
    hits = cast_pads(obj, rel[sub], grasps.width, grid, config.contacts)
    touch = np.flatnonzero(hits.status == CONTACT_OK)
    (_, gap), fast_s = _timed(seat, hits.x1[touch], hits.x2[touch], grid.r, max_slope)
    ref, ref_s = _timed(lambda: [seat_lp(hits.x1[i], hits.x2[i], grid.r, max_slope) for i in touch])
    # The LP bounds the slopes by a square, the ellipsoid by its inscribed disc: compare inside both.
    inside = np.array([np.linalg.norm(w) < 0.95 * max_slope for w, _ in ref])
    ref_gap = np.array([g for _, g in ref])
    rows.append(("pad seating (gap within 0.05 mm)", fast_s, ref_s, (np.abs(gap - ref_gap) < 5e-5)[inside].mean()))

    seated = seat_pads(hits, grid, config.pad_contact_depth, max_slope)
    rot_t = np.swapaxes(rel[sub, :3, :3], -1, -2)
    com = np.einsum("nij,nj->ni", seated.rotation, np.einsum("nij,nj->ni", rot_t, obj.mass.com - rel[sub, :3, 3]))
    pad_to = rot_t @ np.swapaxes(draws.object_pose[..., :3, :3], -1, -2).reshape(-1, 3, 3)[sub]
    pf, pt = object_loads(obj.mass.mass, com, pad_to, load_cases(config.lift_acceleration, 0.0))
    fast, fast_s = _timed(pads_resist_load, seated, grid, mu[sub], kappa[sub], config.grip_force, pf[:, 0], pt[:, 0],
                          config.cone_facets)
    ref, ref_s = _timed(lambda: np.array([pads_resist_load_lp(seated, grid, i, mu[i], kappa[i], config.grip_force,
                                                              pf[i, 0], pt[i, 0], config.cone_facets)
                                          for i in range(REFERENCE_DRAWS)]))
    rows.append(("pads carry the load", fast_s, ref_s, (fast == ref).mean()))

    coupled = FrictionModel(config.cone_facets, "coupled")
    scale = 1.0 / obj.characteristic_length
    fast, fast_s = _timed(ferrari_canny_coupled, p, nrm, mu[sub][ok], obj.mass.com, scale, kappa[sub][ok],
                          config.cone_facets)
    exact, ref_s = _timed(lambda: np.array([ferrari_canny_l1(wrench_set(a, b, m, obj.mass.com, coupled, scale,
                                                                        torsion_arm=k))
                                            for a, b, m, k in zip(p, nrm, mu[sub][ok], kappa[sub][ok])]))
    rows.append(("epsilon (rel. 1e-8; reference: one qhull each)", fast_s, ref_s,
                 np.isclose(fast, exact, rtol=1e-8, atol=1e-15).mean()))

    print(f"  fast path against its reference on {REFERENCE_DRAWS} draws:")
    for label, fast_s, ref_s, agree in rows:
        print(f"    {label:40s} fast {fast_s * 1e3:8.1f} ms  reference {ref_s * 1e3:9.1f} ms  "
              f"{ref_s / max(fast_s, 1e-9):8.0f}x  agreement {agree:.2%}")


def accuracy() -> None:
    rng = np.random.default_rng(2024)
    contacts, normals, mu = random_contact_pairs(rng, 100_000)
    fc = {m: force_closure(contacts, normals, mu, FrictionModel(soft_finger=m))
          for m in ("paper", "paper_literal", "two_sided", "coupled")}
    print("random near-antipodal pairs (100,000; tests/test_quality.py's generator):")
    print("  force closure: " + ", ".join(f"{m} {v.mean():.3f}" for m, v in fc.items()))
    print(f"  paper [0,+n] vs paper_literal [0,-n] disagree on {(fc['paper'] != fc['paper_literal']).mean():.1%}; "
          f"two_sided adds {(fc['two_sided'] & ~fc['paper']).mean():.1%} over paper")
    wide = np.stack([rng.normal(size=(100_000, 3)) * 0.03, rng.normal(size=(100_000, 3)) * 0.03], 1)
    wn = rng.normal(size=(100_000, 2, 3))
    wn /= np.linalg.norm(wn, axis=-1, keepdims=True)
    wmu = rng.uniform(0.1, 1.0, 100_000)
    a, b = (force_closure(wide, wn, wmu, FrictionModel(soft_finger=m)) for m in ("paper", "paper_literal"))
    print(f"  uniformly random pairs (100,000): paper {a.mean():.3f}, paper_literal {b.mean():.3f}, "
          f"disagree {(a != b).mean():.1%}")

    # A 4 cm antipodal grasp across a 40 x 50 x 80 mm box, torques over its characteristic length.
    box = prepare_mesh(trimesh.creation.box((0.05, 0.04, 0.08)), "box")
    points, inward = np.array([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]]), np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    scale = 1.0 / box.characteristic_length
    paper = ferrari_canny_l1(wrench_set(points, inward, 0.5, box.mass.com, FrictionModel(), scale))
    bounded = ferrari_canny_coupled(points[None], inward[None], 0.5, box.mass.com, scale, 2.0 / 3.0 * 0.5 * 0.005)[0]
    print(f"4 cm antipodal box grasp at mu 0.5: epsilon paper {paper:.3f}, bounded torsion (a = 5 mm) {bounded:.3f}")

    for name in ("bunny", "mug", "duck"):
        obj = _prepared(name)
        grasps, draws = _grasps_and_draws(obj)
        config = dataclasses.replace(_config_for(obj), load=False, pads=False, epsilon_draws=0)
        print(f"{name} ({len(obj.mesh.faces)} faces, watertight {obj.watertight}, SDF {obj.sdf.shape[0]}^3 "
              f"at {obj.sdf.spacing * 1e3:.2f} mm), {len(grasps)} grasps x {DRAWS} draws:")
        by_method = {}
        for method in ("mesh", "sdf"):
            pred = evaluate_predictors(obj, grasps, draws, dataclasses.replace(config, contacts=method))
            by_method[method] = pred
            c = pred.closure
            pf = {m: v.mean(axis=1) for m, v in c.items()}
            d_lit = np.abs(pf["paper"] - pf["paper_literal"])
            print(f"  [{method}] sign: draws where paper and paper_literal disagree "
                  f"{(c['paper'] != c['paper_literal']).mean():.1%}; per-grasp |P_F diff| max {d_lit.max():.3f}, "
                  f"mean {d_lit.mean():.4f}; two_sided - paper max {(pf['two_sided'] - pf['paper']).max():.3f}; "
                  f"mean P_F paper {pf['paper'].mean():.3f} literal {pf['paper_literal'].mean():.3f} "
                  f"two_sided {pf['two_sided'].mean():.3f} coupled {pf['coupled'].mean():.3f}")
        _sdf_against_mesh(obj, grasps, draws, by_method["mesh"], by_method["sdf"], f"{obj.sdf.shape[0]}^3")
        full = summarise_predictors(evaluate_predictors(obj, grasps, draws, _config_for(obj), nominal_friction=0.5))
        print("  every predictor, mean over grasps (grip by the simulators' rule, default lift): "
              + ", ".join(f"{k} {np.nanmean(v):.3f}" for k, v in full.columns.items()))
        if name == "bunny":
            fine = _prepared(name, resolution=128)
            pred = evaluate_predictors(fine, grasps, draws, dataclasses.replace(config, contacts="sdf"))
            _sdf_against_mesh(fine, grasps, draws, by_method["mesh"], pred, "128^3")


def _sdf_against_mesh(obj, grasps, draws, mesh, sdf, label) -> None:
    rel = perturbed_grasp_in_object(grasps.poses(), draws).reshape(-1, 4, 4)
    exact = jaw_contacts(obj, rel[:, :3, 3], rel[:, :3, 0], grasps.width, "mesh")
    grid = jaw_contacts(obj, rel[:, :3, 3], rel[:, :3, 0], grasps.width, "sdf")
    both = (exact.status == CONTACT_OK) & (grid.status == CONTACT_OK)
    err = np.linalg.norm(grid.points[both] - exact.points[both], axis=-1).reshape(-1) * 1e3
    angle = np.degrees(np.arccos(np.clip((grid.normals[both] * exact.normals[both]).sum(-1), -1, 1))).reshape(-1)
    shifts = {m: np.abs(mesh.closure[m].mean(axis=1) - sdf.closure[m].mean(axis=1)) for m in ("paper", "coupled")}
    print(f"  [SDF {label} vs mesh] contact error mm: median {np.median(err):.2f}, 99th pct {np.percentile(err, 99):.2f}, "
          f"max {err.max():.2f}; normal error deg median {np.median(angle):.1f}, 99th pct "
          f"{np.percentile(angle, 99):.1f}; status differs on {(exact.status != grid.status).mean():.2%} of draws; "
          f"per-grasp |P_F shift| paper max {shifts['paper'].max():.3f} mean {shifts['paper'].mean():.4f}, "
          f"coupled max {shifts['coupled'].max():.3f} mean {shifts['coupled'].mean():.4f}")


def main() -> None:
    mode = sys.argv[1] if len(sys.argv) > 1 else "speed"
    if mode not in ("speed", "accuracy"):
        raise SystemExit(f"usage: python -m experiments.bench.pf [speed|accuracy], got {mode!r}")
    if mode == "speed":
        speed()
    else:
        accuracy()


if __name__ == "__main__":
    main()

"""Benchmark: from a mesh file to a planned grasp, per stage, on the bundled objects.

For every object of assets/objects.toml (at its manifest's scale, true size, the
database's SDF resolution): prepare the mesh (planning.mesh), sample the database's kind
of antipodal candidates, compute grasp features and the shape feature psi, find the 10
nearest prior objects, build the CCBP priors and the kernel, and run Dex-Net 1.0 for
1,000 iterations on the object's own label draws (force closure evaluated on demand).
One row per object, one column per stage, the total against the 5 s target; the one-off
prior fit of the database (kernel-weight search and strength fit) is timed once,
apart, as the CoACD decomposition of the simulators would be (the planner needs neither
per object). One core: BLAS and torch threads are pinned to 1.

    .venv/bin/python -m experiments.bench.plan [--db results/db] [--iterations 1000]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from experiments.run.objects import load_manifest  # noqa: E402
from planning.database import GraspDatabase  # noqa: E402
from planning.mesh import MeshError, prepare_file  # noqa: E402
from planning.planner import PriorFitConfig, PlanConfig, fit_prior, candidate_grasps, plan_grasps  # noqa: E402

TARGET_SECONDS = 5.0
STAGES = ("prepare", "sample", "features", "shape", "neighbours", "priors", "kernel", "closure", "bandit")


def main() -> None:
    import torch
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="results/db", help="database folder (default results/db)")
    parser.add_argument("--iterations", type=int, default=1000, help="bandit iterations (default 1000)")
    args = parser.parse_args()
    if not Path(args.db).is_dir():
        parser.error(f"{args.db}: no grasp database here; build one (dexsim db build --out {args.db}) or give "
                     "--db (make demo builds results/cache/demo-db)")

    with GraspDatabase.open(args.db) as db:
        start = time.perf_counter()
        cal = fit_prior(db, PriorFitConfig())
        t_cal = time.perf_counter() - start
        config = cal.apply(PlanConfig(n_iterations=args.iterations, budgets=(args.iterations,)))
        # Loading the shape model and torch's first forward pass are one-off costs too.
        start = time.perf_counter()
        model = db.shape_model
        views = model.views
        model.embed(np.zeros((1, len(views.elevations) * views.n_azimuth * len(views.radius_factors),
                              views.image_size, views.image_size), dtype=np.uint8))
        t_model = time.perf_counter() - start
        print(f"database {db.path}: {len(db)} objects; one-off: prior fit {t_cal:.1f} s "
              f"(weights {cal.weights.as_dict()}, cap {cal.fitted_cap:g} pseudo-observations), "
              f"shape model load and warm-up {t_model:.2f} s")
        print(f"{args.iterations} iterations of Dex-Net 1.0 per object, one core; seconds per stage:\n")
        print(f"{'object':14s} {'grasps':>6s} " + " ".join(f"{s:>10s}" for s in STAGES) + f" {'total':>7s} {'/ 5 s':>6s}")
        totals = []
        for source in load_manifest():
            prep = dataclasses.replace(db.config.prepare, scale=source.scale, rescale=False)
            try:
                t0 = time.perf_counter()
                obj = prepare_file(source.path, source.name, prep)
                t1 = time.perf_counter()
                grasps = candidate_grasps(obj, db)
                t2 = time.perf_counter()
            except MeshError as exc:
                print(f"{source.name:14s} skipped: {exc.problem}")
                continue
            result = plan_grasps(obj, grasps, db, config)
            seconds = {"prepare": t1 - t0, "sample": t2 - t1, **result.seconds}
            total = sum(seconds.values())
            totals.append(total)
            print(f"{source.name:14s} {len(grasps):6d} " + " ".join(f"{seconds.get(s, 0.0):10.3f}" for s in STAGES)
                  + f" {total:7.2f} {total / TARGET_SECONDS:6.2f}")
        if totals:
            print(f"\n{len(totals)} objects: median {np.median(totals):.2f} s, max {max(totals):.2f} s per object "
                  f"(target {TARGET_SECONDS:.0f} s; {sum(t < TARGET_SECONDS for t in totals)} of {len(totals)} under it)")


if __name__ == "__main__":
    main()

"""Benchmark: P_F labelling throughput on the bundled bunny, fast path against the exact path.

Labels 250 antipodal grasps x 100 draws (contacts, normals and force closure for
every draw) with the fast path, and a subset of the same draws with the exact
path (dense ray marching and one HiGHS LP per draw), on one core, and prints
draws per second for both and their ratio.

    .venv/bin/python -m experiments.bench.pf
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import time  # noqa: E402

import numpy as np  # noqa: E402

from experiments.objects import load_manifest  # noqa: E402
from planning.grasp import AntipodalConfig, sample_antipodal  # noqa: E402
from planning.mesh import PrepareConfig, prepare_file  # noqa: E402
from planning.noise import NoiseModel, draws_for_grasps  # noqa: E402
from planning.pf import evaluate_draws  # noqa: E402
from planning.quality import FrictionModel  # noqa: E402

GRASPS, DRAWS, EXACT_GRASPS = 250, 100, 10


def main() -> None:
    source = next(s for s in load_manifest() if s.name == "bunny")
    obj = prepare_file(source.path, "bunny", PrepareConfig(scale=source.scale))
    grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=GRASPS), seed=0)
    noise = NoiseModel()
    draws = draws_for_grasps(noise, 0, "bunny", np.arange(len(grasps)), np.arange(DRAWS))
    n = len(grasps) * DRAWS
    print(f"bunny: {len(obj.mesh.faces)} faces, SDF {obj.sdf.shape[0]}^3, {len(grasps)} grasps x {DRAWS} draws")

    for model in (FrictionModel(), FrictionModel(soft_finger="coupled")):
        evaluate_draws(obj, grasps.take(np.arange(5)), draws_for_grasps(noise, 0, "bunny", np.arange(5),
                                                                        np.arange(10)), model)  # warm-up
        best = np.inf
        for _ in range(3):
            start = time.perf_counter()
            fast = evaluate_draws(obj, grasps, draws, model)
            best = min(best, time.perf_counter() - start)
        fast_rate = n / best

        sub = grasps.take(np.arange(EXACT_GRASPS))
        sub_draws = draws_for_grasps(noise, 0, "bunny", np.arange(EXACT_GRASPS), np.arange(DRAWS))
        start = time.perf_counter()
        exact = evaluate_draws(obj, sub, sub_draws, model, reference=True)
        exact_rate = EXACT_GRASPS * DRAWS / (time.perf_counter() - start)
        agree = (exact.closure == fast.closure[:EXACT_GRASPS]).mean()
        print(f"[{model.soft_finger:7s}] fast path : {fast_rate:10,.0f} draws/s  "
              f"({n:,} draws in {best:.3f} s; P_F mean {fast.closure.mean():.3f})")
        print(f"[{model.soft_finger:7s}] exact path: {exact_rate:10,.0f} draws/s  "
              f"({EXACT_GRASPS * DRAWS:,} draws: dense marching + one LP each)")
        print(f"[{model.soft_finger:7s}] ratio fast/exact: {fast_rate / exact_rate:,.0f}x; "
              f"agreement on the shared draws: {agree:.2%}")


if __name__ == "__main__":
    main()

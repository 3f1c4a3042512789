"""Per-object cost of a database build, stage by stage, against the 30-minute / 1,500-object budget.

    .venv/bin/python -m experiments.bench.db [--objects 12] [--resolutions 32 48 64]

Times, on one core, for a sample of corpus and random_urdfs objects: mesh
generation / loading, preparation without and with the SDF (so the SDF's
share shows), antipodal sampling, P_F labelling, grasp features, renders
(Embree, and the pure-numpy reference for the ratio), D2, the MV-CNN
forward pass for psi, and writing the part file. It prints the mean seconds
of each stage, the core-seconds per object, and the projected build time on
this machine's cores (CNN training and assembly come on top: see build.json
of a real build).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments.studies.database import ObjectSelection, select_objects
from planning.corpus import generate
from planning.database import DatabaseConfig, build_entry, write_part
from planning.files.load import load_mesh
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from planning.shape.mvcnn import MVCNN, pooled_features
from planning.shape.views import dequantise, render_views, render_views_reference

BUDGET_SECONDS, BUDGET_OBJECTS = 30 * 60, 1500


def _sample(n: int):
    specs = select_objects(ObjectSelection(per_category=1, n_random=1000))
    corpus = [s for s in specs if s.generated]
    random = [s for s in specs if not s.generated]
    rng = np.random.default_rng(0)
    # The default database is one third corpus, two thirds random_urdfs.
    n_corpus = max(1, n // 3)
    return ([corpus[i] for i in rng.choice(len(corpus), min(n_corpus, len(corpus)), replace=False)]
            + [random[i] for i in rng.choice(len(random), n - n_corpus, replace=False)])


def _mesh(spec):
    return generate(spec.category, spec.corpus_index, spec.corpus_seed) if spec.generated else load_mesh(spec.path)


def bench(n_objects: int, resolutions: list[int]) -> None:
    import torch
    torch.set_num_threads(1)
    specs = _sample(n_objects)
    base = DatabaseConfig()
    net = MVCNN(22, base.views.image_size, base.net).eval()
    # torch initialises lazily on the first forward pass; keep that out of the timings.
    pooled_features(net, np.zeros((1, base.views.n_views, base.views.image_size, base.views.image_size), np.float32))
    print(f"{len(specs)} objects ({sum(s.generated for s in specs)} corpus, {sum(not s.generated for s in specs)} "
          f"random_urdfs), 250 grasps, {base.n_draws} draws, {base.views.n_views} views of "
          f"{base.views.image_size} px; one core; cores here: {os.cpu_count()}")
    header = ["stage"] + [f"res {r}" for r in resolutions]
    rows: dict[str, list[float]] = {}
    for col, res in enumerate(resolutions):
        config = dataclasses.replace(base, prepare=PrepareConfig(sdf=SdfConfig(resolution=res)))
        times: dict[str, list[float]] = {}
        for spec in specs:
            t = time.perf_counter()
            mesh = _mesh(spec)
            times.setdefault("mesh", []).append(time.perf_counter() - t)
            scale = spec.scale
            coarse = PrepareConfig(scale=scale, sdf=SdfConfig(resolution=8, padding=1))
            t = time.perf_counter()
            prepare_mesh(mesh, spec.name, coarse)
            times.setdefault("prepare (no SDF)", []).append(time.perf_counter() - t)
            t = time.perf_counter()
            obj = prepare_mesh(mesh, spec.name, dataclasses.replace(config.prepare, scale=scale))
            times.setdefault("prepare + SDF", []).append(time.perf_counter() - t)
            entry = build_entry(obj, spec.category, config)
            for stage in ("sampling", "labelling", "features", "renders", "d2"):
                times.setdefault(stage, []).append(entry.seconds[stage])
            t = time.perf_counter()
            pooled_features(net, dequantise(entry.views)[None])
            times.setdefault("psi (CNN forward)", []).append(time.perf_counter() - t)
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                write_part(Path(tmp) / "part.h5", entry)
                times.setdefault("write part", []).append(time.perf_counter() - t)
        for stage, values in times.items():
            rows.setdefault(stage, [np.nan] * len(resolutions))[col] = float(np.mean(values))
    per_object = [sum(rows[s][c] for s in rows if s != "prepare (no SDF)") for c in range(len(resolutions))]
    width = max(len(s) for s in rows) + 2
    print("".join(h.ljust(width if i == 0 else 12) for i, h in enumerate(header)))
    for stage, values in rows.items():
        print(stage.ljust(width) + "".join(f"{v:10.3f} s" for v in values))
    print("per object".ljust(width) + "".join(f"{v:10.3f} s" for v in per_object))
    cores = os.cpu_count() or 1
    budget = BUDGET_SECONDS * cores / BUDGET_OBJECTS
    print(f"budget per object: {budget:.2f} core-s ({BUDGET_OBJECTS} objects in {BUDGET_SECONDS // 60} min "
          f"on {cores} cores)")
    for res, v in zip(resolutions, per_object):
        print(f"res {res}: {v:.2f} core-s per object = {v / budget:.0%} of budget; projected "
              f"{BUDGET_OBJECTS} objects on {cores} cores: {BUDGET_OBJECTS * v / cores / 60:.1f} min "
              f"(+ MV-CNN training and assembly)")

    mesh = prepare_mesh(_mesh(specs[0]), "x", PrepareConfig(sdf=SdfConfig(resolution=16, padding=2))).mesh
    small = dataclasses.replace(base.views, n_azimuth=2)
    t = time.perf_counter()
    render_views(mesh, small)
    fast = time.perf_counter() - t
    t = time.perf_counter()
    render_views_reference(mesh, small)
    slow = time.perf_counter() - t
    print(f"renders ({small.n_views} views): Embree {fast * 1e3:.1f} ms, pure-numpy reference {slow * 1e3:.0f} ms, "
          f"ratio {slow / fast:.0f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=12, help="objects to time (default 12)")
    parser.add_argument("--resolutions", type=int, nargs="+", default=[32, 48, 64], help="SDF resolutions")
    args = parser.parse_args()
    bench(args.objects, args.resolutions)


if __name__ == "__main__":
    main()

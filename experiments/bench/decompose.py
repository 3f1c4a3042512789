"""Convex decomposition: time and fit side by side for each setting tried, on every bundled object.

    .venv/bin/python -m experiments.bench.decompose [--objects bunny mug ...] [--settings default vhacd ...]
                                                    [--procedural] [--csv FILE]

--procedural measures generated objects (planning.corpus: the concave categories, and two of them with
a hole cut in their surface so that they take the open-mesh path) instead of the bundled ones: the
default is chosen on those and only reported on the bundled objects, which are a study's.

Each (object, setting) is made cold, one after the other (decompositions are heavy), in a fresh cache
folder, and measured with the fit the assets record (sim.decompose.measure_fit: the pieces' volume
outside the true surface as a share of the object's, the farthest vertex outside it, the deepest point
outside it). Times are wall seconds and CPU seconds (this process and the decomposer's child process);
on a shared machine the CPU time is the one to compare. The settings: the default (convex components as
they are, CoACD on the rest, an open mesh decomposed as its SDF's level set, one refinement round while
over 10 % is outside), variants of it, and V-HACD: pybullet's (V-HACD 2, on the mesh file) and, where
the vhacdx package is installed, trimesh's (V-HACD 4).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from experiments.run.objects import load_manifest
from planning.corpus import generate, object_name
from planning.mesh import PrepareConfig, PreparedObject, prepare_file, prepare_mesh
from sim.assets import collision_assets
from sim.config import DecompositionConfig
from sim.decompose import convex_piece, measure_fit

DEFAULT = DecompositionConfig()
# Variants of the default: what each of its parts buys.
COACD_SETTINGS = {
    "default": DEFAULT,
    "first pass only": dataclasses.replace(DEFAULT, refinements=0),
    "fine first pass": dataclasses.replace(DEFAULT, threshold=0.02, max_hulls=64, refinements=0),
    "middle first pass": dataclasses.replace(DEFAULT, threshold=0.04, max_hulls=48, refinements=0),
}
# Issue 18's bounds on a cold decomposition: CPU seconds and the share of the volume outside the surface
# (the settings' own max_outside_fraction, 5 %, is stricter: it decides refinement and the flag).
TARGET_SECONDS, TARGET_OUTSIDE = 30.0, 0.10
# What the pieces are capped to whatever made them (sim.assets does the same to CoACD's).
MAX_VERTICES = DEFAULT.max_hull_vertices


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


@contextlib.contextmanager
def _quiet_stdout():
    """Send file descriptor 1 to /dev/null: pybullet's V-HACD prints its usage and progress from C++."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "wb") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def _vhacd2(obj: PreparedObject, resolution: int) -> list[np.ndarray]:
    """pybullet's V-HACD (2.x) on the mesh, as an OBJ file: the vertices (n, 3) of each hull it returns."""
    import pybullet
    with tempfile.TemporaryDirectory(prefix="dexsim-vhacd-") as tmp:
        src, dst, log = (str(Path(tmp) / n) for n in ("in.obj", "out.obj", "log.txt"))
        obj.mesh.export(src)
        with _quiet_stdout():
            pybullet.vhacd(src, dst, log, resolution=resolution, maxNumVerticesPerCH=MAX_VERTICES)
        hulls: list[list[list[float]]] = []
        for line in Path(dst).read_text().splitlines():
            if line.startswith("o ") or not hulls:
                hulls.append([])
            if line.startswith("v "):
                hulls[-1].append([float(x) for x in line.split()[1:4]])
    return [np.asarray(h) for h in hulls if len(h) >= 4]


def _vhacd4(obj: PreparedObject, max_hulls: int) -> list[np.ndarray]:
    """trimesh's convex decomposition (V-HACD 4 through vhacdx): the vertices of each hull."""
    parts = trimesh.decomposition.convex_decomposition(obj.mesh, maxConvexHulls=max_hulls,
                                                       maxNumVerticesPerCH=MAX_VERTICES)
    return [np.asarray(p["vertices"]) for p in parts]


@functools.cache
def external_settings() -> dict[str, Callable[[PreparedObject], list[np.ndarray]]]:
    out = {"vhacd (pybullet, 100k voxels)": lambda o: _vhacd2(o, 100_000),
           "vhacd (pybullet, 1M voxels)": lambda o: _vhacd2(o, 1_000_000)}
    try:
        import vhacdx  # noqa: F401  (optional: trimesh's decomposer needs it)
        out["vhacd4 (trimesh, 32 hulls)"] = lambda o: _vhacd4(o, 32)
    except ImportError:
        print("vhacdx is not installed: trimesh's V-HACD 4 is left out", file=sys.stderr)
    return out


# Generated objects with concavities (handles, cavities, thin walls, plates), kept apart from the bundled
# objects; the last two are also measured opened (not watertight), as scanned meshes often are.
PROCEDURAL = ("mug", "bowl", "flower_pot", "tube", "u_channel", "l_bracket", "torus", "dumbbell", "hammer",
              "drill", "spray_bottle")
OPENED = ("mug", "bowl")
# The corpus seed of the validation objects: not the database's (0), as in docs/sim.md's validation table.
VALIDATION_SEED = 2026


def _opened(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with its two largest faces removed: a hole, so that it is no longer watertight."""
    return trimesh.Trimesh(mesh.vertices, np.delete(mesh.faces, np.argsort(mesh.area_faces)[-2:], axis=0),
                           process=False)


def procedural_objects() -> list[PreparedObject]:
    """Object 0 (VALIDATION_SEED) of each PROCEDURAL category, then the OPENED ones with a hole cut in them."""
    objects = [prepare_mesh(generate(c, 0, VALIDATION_SEED), object_name(c, 0)) for c in PROCEDURAL]
    objects += [prepare_mesh(_opened(generate(c, 0, VALIDATION_SEED)), object_name(c, 0) + "_open") for c in OPENED]
    return objects


def measure(obj: PreparedObject, setting: str, cache: Path) -> dict:
    """One cold decomposition of obj with the named setting and its fit."""
    start, cpu = time.perf_counter(), _cpu()
    if setting in COACD_SETTINGS:
        a = collision_assets(obj, cache, COACD_SETTINGS[setting])
        row = {"pieces": len(a.pieces), "outside": a.outside_fraction, "vertex_out": a.max_outside_distance,
               "depth_out": a.max_outside_depth, "refinements": a.refinements,
               "note": a.reason if a.fell_back else ("flagged" if a.flagged else "")}
    else:
        pieces = [p for p in (convex_piece(v, MAX_VERTICES) for v in external_settings()[setting](obj))
                  if p is not None]
        fit = measure_fit(obj, pieces)
        row = {"pieces": len(pieces), "outside": fit.outside_fraction, "vertex_out": fit.max_outside_distance,
               "depth_out": fit.max_outside_depth, "refinements": 0,
               "note": "" if fit.within(DEFAULT) else "outside the bounds"}
    return {"object": obj.name, "setting": setting, "seconds": time.perf_counter() - start,
            "cpu_seconds": _cpu() - cpu, **row}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="*", default=None, help="bundled object names (default: all)")
    parser.add_argument("--settings", nargs="*", default=None, help="setting names (default: all)")
    parser.add_argument("--procedural", action="store_true", help="generated objects instead of the bundled ones")
    parser.add_argument("--csv", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args()
    settings = list(COACD_SETTINGS) + list(external_settings())
    chosen = args.settings or settings
    unknown = sorted(set(chosen) - set(settings))
    if unknown:
        parser.error(f"unknown setting {unknown[0]!r}; known: {', '.join(settings)}")
    if args.procedural:
        objects = [o for o in procedural_objects() if args.objects is None or o.name in args.objects]
    else:
        objects = [prepare_file(s.path, s.name, PrepareConfig(scale=s.scale)) for s in load_manifest()
                   if args.objects is None or s.name in args.objects]
    print(f"default: {DEFAULT}")
    print(f"{'object':20s} {'setting':30s} {'wall s':>7s} {'cpu s':>6s} {'pieces':>6s} {'outside':>8s} "
          f"{'vertex out':>10s} {'depth out':>9s} {'refine':>6s}  note")
    rows = []
    with tempfile.TemporaryDirectory(prefix="dexsim-bench-decompose-") as tmp:
        for obj in objects:
            for k, setting in enumerate(chosen):
                r = measure(obj, setting, Path(tmp) / str(k))
                rows.append(r)
                print(f"{r['object']:20s} {setting:30s} {r['seconds']:7.1f} {r['cpu_seconds']:6.1f} {r['pieces']:6d} "
                      f"{100 * r['outside']:7.1f}% {1e3 * r['vertex_out']:8.1f}mm {1e3 * r['depth_out']:7.1f}mm "
                      f"{r['refinements']:6d}  {r['note']}", flush=True)
    print()
    print(f"per setting, over {len(objects)} objects: the slowest, the worst fit, objects over {TARGET_SECONDS:.0f} CPU s "
          f"or over {100 * TARGET_OUTSIDE:.0f} % outside, pieces in all")
    print(f"{'setting':30s} {'max wall s':>10s} {'max cpu s':>9s} {'max outside':>11s} {'> time':>6s} "
          f"{'> fit':>7s} {'pieces':>6s}")
    for setting in chosen:
        mine = [r for r in rows if r["setting"] == setting]
        print(f"{setting:30s} {max(r['seconds'] for r in mine):10.1f} {max(r['cpu_seconds'] for r in mine):9.1f} "
              f"{100 * max(r['outside'] for r in mine):10.1f}% {sum(r['cpu_seconds'] > TARGET_SECONDS for r in mine):6d} "
              f"{sum(r['outside'] > TARGET_OUTSIDE for r in mine):7d} {sum(r['pieces'] for r in mine):6d}")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()

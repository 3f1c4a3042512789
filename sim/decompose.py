"""Convex decomposition with CoACD, in a child process with a time limit, and the convex-hull fallback.

What CoACD is given (:func:`solid_mesh`, :func:`split_solid`): a closed surface, split into its
connected components. A mesh that is not watertight is replaced by the zero level set of the planner's
SDF (the object the planner grasps and the fit is measured against), so CoACD never needs its own
manifold pre-pass, whose coarse grid thickened thin walls (the mug's and the lego's volume outside the
surface was 51 % and 301 %). A component that is already convex (a mesh that is a union of hulls, as
pybullet's teddy and random objects are) is one piece as it is; CoACD decomposes the others, each
with its share of the piece budget.

CoACD is C++ that cannot be interrupted from Python and aborts the whole
process on some inputs, so it runs in a child process (sim.coacd_worker): a
time limit kills it, a crash is an exit code, and either way the caller falls
back to the object's convex hull and records why. A plain subprocess, not
multiprocessing: spawning would re-import the caller's main script.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import dataclasses
import logging

import manifold3d
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError
from skimage import measure

from planning.mesh import PreparedObject
from sim.config import DecompositionConfig

log = logging.getLogger(__name__)

# Pieces smaller than this (m^3) are slivers CoACD leaves at cuts; they add contacts, not shape.
MIN_PIECE_VOLUME = 1e-9
# The worker is run as `python -m sim.coacd_worker` from the project root (sim/ is importable there).
_PROJECT_ROOT = Path(__file__).resolve().parent.parent
# CoACD's documented log level names are off, debug, info, warn, error, critical.
COACD_LOG_LEVEL = "off"


@dataclass(frozen=True)
class Fit:
    """How far a decomposition strays outside the true object (see :func:`measure_fit`).

    outside_fraction: volume of the pieces outside the true surface / the object's volume.
    max_outside_distance: the largest distance (m) of a piece vertex outside the true surface (0 if none).
    max_outside_depth: the largest distance (m) from the true surface of any point of the pieces
        outside it: how thick the added material gets, which vertices alone miss when a hull
        bridges a concavity (a mug's cavity) between vertices on the surface.
    """

    outside_fraction: float
    max_outside_distance: float
    max_outside_depth: float

    def within(self, config: DecompositionConfig) -> bool:
        return (self.outside_fraction <= config.max_outside_fraction
                and self.max_outside_distance <= config.max_outside_distance)


@dataclass(frozen=True)
class Decomposition:
    """Convex pieces (each a closed trimesh in the object frame, m) and how they were made.

    method: "coacd" (the convex components as they are and CoACD's pieces of the others) or
    "convex-hull"; fell_back: CoACD failed or timed out; reason: why (empty when CoACD succeeded);
    params: what was decomposed ("solid": the mesh or its SDF level set, "components",
    "convex_components") and the CoACD arguments of each concave component ("coacd", empty when every
    component was convex); seconds: wall time. fit: measured against the true object;
    refinements: CoACD reruns at finer settings because the first fit exceeded the
    bounds; flagged: the kept pieces still exceed them.
    """

    pieces: tuple[trimesh.Trimesh, ...]
    method: str
    fell_back: bool
    reason: str
    params: dict
    seconds: float
    fit: Fit
    refinements: int
    flagged: bool


def coacd_params(watertight: bool, config: DecompositionConfig, threshold: float | None = None,
                 max_hulls: int | None = None) -> dict:
    """CoACD arguments for one mesh, chosen by whether it is watertight.

    A watertight mesh skips the manifold pre-pass ("off"): on the bundled
    meshes that pass costs 10-15x the decomposition and turns every piece into
    hundreds of vertices. A mesh that is not watertight needs it ("on") at a
    coarse grid. decimate + max_ch_vertex caps the vertices of each piece.
    threshold and max_hulls override the config's (a component's share, :func:`_component_params`).
    """
    return {"threshold": config.threshold if threshold is None else threshold,
            "max_convex_hull": config.max_hulls if max_hulls is None else max_hulls,
            "preprocess_mode": "off" if watertight else "on",
            "preprocess_resolution": config.preprocess_resolution, "resolution": config.resolution,
            "mcts_nodes": config.mcts_nodes, "mcts_iterations": config.mcts_iterations,
            "mcts_max_depth": config.mcts_depth, "merge": True, "decimate": True,
            "max_ch_vertex": config.max_hull_vertices, "seed": config.seed}


Parts = list[tuple[np.ndarray, np.ndarray]]


def run_coacd_limited(meshes: list[tuple[np.ndarray, np.ndarray, dict]],
                      time_limit: float) -> tuple[list[Parts] | None, str]:
    """Run CoACD on each (vertices (V, 3), faces (F, 3), params) in one child process for at most
    time_limit s in all.

    Returns (one list of (vertices, faces) pieces per mesh, "") on success, else (None, reason): timed
    out, crashed (with its exit code and last line of output) or returned no pieces for a mesh.
    """
    with tempfile.TemporaryDirectory(prefix="dexsim-coacd-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        arrays = {}
        for k, (vertices, faces, params) in enumerate(meshes):
            arrays |= {f"vertices{k}": np.ascontiguousarray(vertices, dtype=np.float64),
                       f"faces{k}": np.ascontiguousarray(faces, dtype=np.int32), f"params{k}": json.dumps(params)}
        np.savez(src, **arrays)
        try:
            # One thread: CoACD's OpenMP threads make its pieces differ from run to run.
            env = os.environ | {"OMP_NUM_THREADS": "1"}
            proc = subprocess.run([sys.executable, "-m", "sim.coacd_worker", str(src), str(dst)],
                                  capture_output=True, text=True, timeout=time_limit, cwd=_PROJECT_ROOT, env=env)
        except subprocess.TimeoutExpired:
            return None, f"CoACD ran past the {time_limit:g} s time limit"
        if proc.returncode != 0 or not dst.exists():
            last = (proc.stderr.strip().splitlines() or [""])[-1][:200]
            return None, f"CoACD crashed (exit code {proc.returncode}{': ' + last if last else ''})"
        with np.load(dst) as data:
            found = {tuple(int(i) for i in name[1:].split("_")) for name in data.files if name.startswith("v")}
            out = [[(data[f"v{k}_{j}"], data[f"f{k}_{j}"]) for j in range(sum(1 for kk, _ in found if kk == k))]
                   for k in range(len(meshes))]
    return (out, "") if all(out) else (None, "CoACD returned no pieces")


def farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Indices (count,) of a farthest-point subset of points (N, 3), starting from the point farthest
    from the centroid (deterministic)."""
    n = len(points)
    if n <= count:
        return np.arange(n)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for i in range(1, count):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def convex_piece(points: np.ndarray, max_vertices: int) -> trimesh.Trimesh | None:
    """The convex hull of points (N, 3) with at most max_vertices vertices, or None if it is flat or tiny.

    Past the cap the hull is rebuilt from a farthest-point subset of its
    vertices (a slightly smaller hull inside the true one).
    """
    pts = np.asarray(points, dtype=float)
    try:
        pts = pts[ConvexHull(pts).vertices]
        if len(pts) > max_vertices:
            pts = pts[farthest_points(pts, max_vertices)]
        hull = ConvexHull(pts)
    except (QhullError, ValueError):
        return None
    if hull.volume < MIN_PIECE_VOLUME:
        return None
    piece = trimesh.Trimesh(pts, hull.simplices, process=True)
    trimesh.repair.fix_normals(piece)
    return piece


# Grid points the grid estimate of the outside volume tests (about), over the pieces' bounding box.
FIT_POINTS = 200_000
# Points sampled on the outside region's surface (and the points of the grid estimate rechecked exactly)
# for its largest distance from the object.
DEPTH_SAMPLES = 4000


def _inside_true(obj: PreparedObject, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) inside the true object: inside any of the closed components of a watertight mesh (a
    parity test over the whole mesh calls the overlap of two components outside: pybullet's teddy is 15
    overlapping hulls), else the sign of its SDF (the planner's repair of an open mesh)."""
    if obj.watertight:
        return np.any([c.contains(points) for c in _closed_components(obj.mesh)], axis=0)
    return obj.sdf(points) < 0


def _closed_components(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """A watertight mesh's connected components if each encloses a positive volume (bodies side by side
    or overlapping), else the mesh itself (an inner shell bounds a cavity: the whole is one solid)."""
    parts = mesh.split(only_watertight=False)
    return parts if len(parts) > 1 and all(p.volume > 0 for p in parts) else [mesh]


def _distance_to_surface(obj: PreparedObject, points: np.ndarray) -> float:
    """The largest exact distance (m) from points (N, 3) to the object's mesh (0 for none)."""
    if not len(points):
        return 0.0
    _, dist, _ = trimesh.proximity.closest_point(obj.mesh, points)
    return float(np.max(dist))


def outside_grid(obj: PreparedObject, pieces, points: int = FIT_POINTS) -> tuple[float, float]:
    """The pieces' volume outside the true object as a fraction of its volume, and the largest distance (m)
    of that outside region from the surface, from a grid of about ``points`` points over the pieces'
    bounding box (the inside test: _inside_true). Accurate to a fraction of a grid cell; it works on
    meshes that are not watertight, where the exact boolean cannot."""
    planes = [ConvexHull(p.vertices).equations for p in pieces]         # a x + b <= 0 inside
    lo = np.min([p.bounds[0] for p in pieces], axis=0)
    hi = np.max([p.bounds[1] for p in pieces], axis=0)
    step = float(np.prod(hi - lo) / points) ** (1.0 / 3.0)
    axes = [np.arange(a + 0.5 * step, b, step) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    in_pieces = np.zeros(len(grid), dtype=bool)
    for piece, eq in zip(pieces, planes):
        near = np.flatnonzero((grid >= piece.bounds[0]).all(axis=1) & (grid <= piece.bounds[1]).all(axis=1))
        inside = np.ones(len(near), dtype=bool)
        for a, b in zip(eq[:, :3], eq[:, 3]):       # plane by plane: no (points x planes) temporary
            inside &= grid[near] @ a + b <= 0.0
        in_pieces[near[inside]] = True
    candidates = grid[in_pieces]
    out = candidates[~_inside_true(obj, candidates)] if len(candidates) else candidates
    fraction = len(out) * step ** 3 / float(obj.mass.volume)
    # The SDF ranks the outside points; the deepest few are measured exactly.
    deepest = out[np.argsort(obj.sdf(out))[-DEPTH_SAMPLES:]] if len(out) else out
    return float(fraction), _distance_to_surface(obj, deepest)


def outside_exact(obj: PreparedObject, pieces) -> tuple[float, float]:
    """As :func:`outside_grid`, exactly, for a watertight mesh: the boolean difference (pieces' union minus
    the object, manifold3d through trimesh), its volume, and its largest distance from the surface over
    its vertices and DEPTH_SAMPLES points on its faces (seeded)."""
    union = pieces[0] if len(pieces) == 1 else trimesh.boolean.union(list(pieces), engine="manifold")
    diff = trimesh.boolean.difference([union, *_closed_components(obj.mesh)], engine="manifold")
    if diff.is_empty or not len(diff.faces):
        return 0.0, 0.0
    samples, _ = trimesh.sample.sample_surface(diff, DEPTH_SAMPLES, seed=0)
    depth = _distance_to_surface(obj, np.concatenate([diff.vertices, samples]))
    return float(diff.volume / obj.mass.volume), depth


def measure_fit(obj: PreparedObject, pieces: tuple[trimesh.Trimesh, ...] | list[trimesh.Trimesh]) -> Fit:
    """How far the pieces stray outside the true object: the outside volume and depth (exact for a
    watertight mesh, else from a grid against the SDF's inside), and the largest exact distance of a
    piece vertex outside the surface."""
    fraction = depth = None
    if obj.watertight:
        try:
            fraction, depth = outside_exact(obj, pieces)
        except (ValueError, RuntimeError) as exc:      # manifold3d refuses a mesh it cannot repair
            log.info("%s: exact outside volume failed (%s); using the grid estimate", obj.name, exc)
    if fraction is None:
        fraction, depth = outside_grid(obj, pieces)
    vertices = np.unique(np.concatenate([p.vertices for p in pieces]), axis=0)
    distance = _distance_to_surface(obj, vertices[~_inside_true(obj, vertices)])
    return Fit(fraction, distance, depth)


# Each refinement round divides the threshold and multiplies the piece budget by this: one round of a
# quarter (0.02, 64 pieces) brings the procedural bowl, flower pot and tube under 10 % outside in 13-27 CPU s
# in all, where a halving needs a second round, one CoACD run more (bench.decompose --procedural).
REFINEMENT_FACTOR = 4


def refined(config: DecompositionConfig, round_: int) -> DecompositionConfig:
    """The settings of refinement round ``round_`` (1, 2, ...): each round divides the concavity threshold
    by REFINEMENT_FACTOR (down to 0.01, CoACD's lower limit) and multiplies the piece budget and the
    manifold pre-pass grid (used only when CoACD must repair a mesh itself) by it."""
    scale = REFINEMENT_FACTOR ** round_
    return dataclasses.replace(config, threshold=max(0.01, config.threshold / scale),
                               max_hulls=config.max_hulls * scale,
                               preprocess_resolution=min(1000, config.preprocess_resolution * scale))


def solid_mesh(obj: PreparedObject, config: DecompositionConfig) -> tuple[trimesh.Trimesh, str]:
    """The closed surface to decompose and what it is: the prepared mesh if it is watertight, else the
    zero level set of its SDF (marching cubes; the object the planner grasps and the fit is measured
    against), simplified by manifold3d to within config.level_set_tolerance grid cells (a 64^3 grid's
    level set has 30,000 triangles, and CoACD's time grows with them)."""
    if obj.watertight:
        return obj.mesh, "mesh"
    sdf = obj.sdf
    vertices, faces, _, _ = measure.marching_cubes(sdf.values, 0.0, spacing=(sdf.spacing,) * 3)
    level = trimesh.Trimesh(vertices + sdf.origin, faces, process=True)
    if level.volume < 0:
        level.invert()
    mesh = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(level.vertices, dtype=np.float32),
                                               tri_verts=np.asarray(level.faces, dtype=np.uint32)))
    simple = mesh.simplify(config.level_set_tolerance * sdf.spacing).to_mesh()
    solid = trimesh.Trimesh(np.asarray(simple.vert_properties[:, :3], dtype=float), simple.tri_verts, process=True)
    if not (solid.is_watertight and solid.volume > 0):      # manifold3d could not take the level set as it is
        return level, f"SDF level set ({len(level.faces)} triangles)"
    return solid, f"SDF level set ({len(solid.faces)} triangles)"


def split_solid(mesh: trimesh.Trimesh, config: DecompositionConfig) -> tuple[list[trimesh.Trimesh], list[trimesh.Trimesh]]:
    """(convex, concave) components of a closed surface: a component whose volume is within
    config.convex_tolerance of its hull's and that has at most config.max_hull_vertices vertices is
    convex (one piece exactly as it is); the others go to CoACD. A convex component with more vertices
    goes to CoACD too: its decimation to the cap fits a round shape (a capsule, a ball) better than a
    subset of the vertices, and keeps such objects' pieces what they were. A mesh with a cavity (an inner
    shell) stays whole: its components are not solids of their own."""
    parts = _closed_components(mesh) if mesh.is_watertight else [mesh]
    convex, concave = [], []
    for part in parts:
        hull = ConvexHull(part.vertices)
        closed = part.is_watertight and part.volume > 0
        exact = closed and len(part.vertices) <= config.max_hull_vertices
        (convex if exact and part.volume >= (1.0 - config.convex_tolerance) * hull.volume else concave).append(part)
    return convex, concave


def _component_params(concave: list[trimesh.Trimesh], whole: trimesh.Trimesh,
                      config: DecompositionConfig) -> list[dict]:
    """CoACD's arguments for each concave component: CoACD scales a mesh to a unit box before it measures
    concavity, so a component's threshold is scaled by the whole's size over its own (the same tolerance
    in metres); the piece budget is shared by concave volume (hull minus volume), at least one each."""
    size = float(np.linalg.norm(whole.extents))
    excess = np.array([max(ConvexHull(c.vertices).volume - abs(c.volume), 0.0) for c in concave]) + 1e-12
    budget = np.maximum(1, np.floor(config.max_hulls * excess / excess.sum())).astype(int)
    return [coacd_params(c.is_watertight, config, min(1.0, config.threshold * size / float(np.linalg.norm(c.extents))),
                         int(n)) for c, n in zip(concave, budget)]


def _coacd_pieces(concave: list[trimesh.Trimesh], whole: trimesh.Trimesh, config: DecompositionConfig,
                  time_limit: float) -> tuple[list[trimesh.Trimesh], list[dict], str]:
    """CoACD's pieces of the concave components (vertex-capped, slivers dropped) within time_limit s, the
    parameters used, and why there are none ("" if there are)."""
    start = time.perf_counter()
    params = _component_params(concave, whole, config)
    parts, reason = run_coacd_limited([(c.vertices, c.faces, p) for c, p in zip(concave, params)], time_limit)
    if parts is None and "crashed" in reason and any(p["preprocess_mode"] == "off" for p in params):
        # Watertight to trimesh is not always 2-manifold to CoACD: try once more with its repair pass.
        params = [p | {"preprocess_mode": "on"} for p in params]
        remaining = time_limit - (time.perf_counter() - start)
        if remaining > 0:
            parts, retry_reason = run_coacd_limited([(c.vertices, c.faces, p) for c, p in zip(concave, params)],
                                                    remaining)
            reason = f"{reason}; with the repair pass: {retry_reason}" if parts is None else ""
    pieces: list[trimesh.Trimesh] = []
    if parts is not None:
        pieces = [p for mesh_parts in parts for p in (convex_piece(v, config.max_hull_vertices) for v, _ in mesh_parts)
                  if p is not None]
        if not pieces:
            reason = "CoACD pieces were all degenerate"
    return pieces, params, reason


def decompose(obj: PreparedObject, config: DecompositionConfig,
              progress: Callable[[str], None] | None = None) -> Decomposition:
    """Convex pieces of a prepared object: its convex components as they are and CoACD's pieces of the
    others (each run within config.time_limit), measured against the true object and run again at finer
    settings while the fit exceeds the bounds (at most config.refinements rounds; the best fit is kept,
    and flagged if still outside them); else the convex hull (recorded). progress(text) is told each
    step as it starts ("CoACD", "measuring the fit", ...)."""
    say = progress or (lambda text: None)
    start = time.perf_counter()
    solid, made_from = solid_mesh(obj, config)
    convex, concave = split_solid(solid, config)
    kept = [p for p in (convex_piece(c.vertices, config.max_hull_vertices) for c in convex) if p is not None]
    about = {"solid": made_from, "components": len(convex) + len(concave), "convex_components": len(convex)}
    if not concave:
        pieces, params, reason = [], [], ""
    else:
        say("CoACD")
        pieces, params, reason = _coacd_pieces(concave, solid, config, config.time_limit)
    if kept + pieces:
        say(f"measuring the fit of {len(kept + pieces)} pieces")
        fit = measure_fit(obj, kept + pieces)
        best, rounds = (fit, pieces, params), 0
        while concave and not best[0].within(config) and rounds < config.refinements:
            rounds += 1
            say(f"CoACD, refinement {rounds} of at most {config.refinements} "
                f"({100 * best[0].outside_fraction:.1f} % of the volume outside)")
            finer, finer_params, why = _coacd_pieces(concave, solid, refined(config, rounds), config.time_limit)
            if not finer:
                log.info("%s: refinement %d of the decomposition failed (%s)", obj.name, rounds, why)
                break
            say(f"measuring the fit of refinement {rounds}")
            finer_fit = measure_fit(obj, kept + finer)
            if finer_fit.outside_fraction < best[0].outside_fraction:
                best = (finer_fit, finer, finer_params)
        fit, pieces, params = best
        flagged = not fit.within(config)
        if flagged:
            log.warning("%s: convex pieces exceed the fit bounds after %d refinements: %.1f %% of the volume "
                        "outside the surface, a vertex %.1f mm out", obj.name, rounds,
                        100 * fit.outside_fraction, 1e3 * fit.max_outside_distance)
        return Decomposition(tuple(kept + pieces), "coacd", False, "", about | {"coacd": params},
                             time.perf_counter() - start, fit, rounds, flagged)
    log.info("%s: convex hull instead of CoACD (%s)", obj.name, reason)
    say("convex hull (CoACD failed)")
    hull = convex_piece(obj.mesh.vertices, config.max_hull_vertices)
    if hull is None:
        raise ValueError("the mesh's convex hull is degenerate")
    fit = measure_fit(obj, [hull])
    return Decomposition((hull,), "convex-hull", True, reason, about | {"coacd": params},
                         time.perf_counter() - start, fit, 0, not fit.within(config))

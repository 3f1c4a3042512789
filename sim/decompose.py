"""Convex decomposition with CoACD, in a child process with a time limit, and the convex-hull fallback.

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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from sim.config import DecompositionConfig

# Pieces smaller than this (m^3) are slivers CoACD leaves at cuts; they add contacts, not shape.
MIN_PIECE_VOLUME = 1e-9
# The worker is run as `python -m sim.coacd_worker` from the project root (sim/ is importable there).
_PROJECT_ROOT = Path(__file__).resolve().parent.parent
# CoACD's documented log level names are off, debug, info, warn, error, critical.
COACD_LOG_LEVEL = "off"


@dataclass(frozen=True)
class Decomposition:
    """Convex pieces (each a closed trimesh in the object frame, m) and how they were made.

    method: "coacd" or "convex-hull"; fell_back: CoACD failed or timed out;
    reason: why (empty when CoACD succeeded); params: the CoACD arguments
    used; seconds: wall time.
    """

    pieces: tuple[trimesh.Trimesh, ...]
    method: str
    fell_back: bool
    reason: str
    params: dict
    seconds: float


def coacd_params(watertight: bool, config: DecompositionConfig) -> dict:
    """CoACD arguments for one mesh, chosen by whether it is watertight.

    A watertight mesh skips the manifold pre-pass ("off"): on the bundled
    meshes that pass costs 10-15x the decomposition and turns every piece into
    hundreds of vertices. A mesh that is not watertight needs it ("on") at a
    coarse grid. decimate + max_ch_vertex caps the vertices of each piece.
    """
    return {"threshold": config.threshold, "max_convex_hull": config.max_hulls,
            "preprocess_mode": "off" if watertight else "on",
            "preprocess_resolution": config.preprocess_resolution, "resolution": config.resolution,
            "mcts_nodes": config.mcts_nodes, "mcts_iterations": config.mcts_iterations,
            "mcts_max_depth": config.mcts_depth, "merge": True, "decimate": True,
            "max_ch_vertex": config.max_hull_vertices, "seed": config.seed}


def run_coacd_limited(vertices: np.ndarray, faces: np.ndarray, params: dict,
                      time_limit: float) -> tuple[list[tuple[np.ndarray, np.ndarray]] | None, str]:
    """Run CoACD on (V, 3) vertices and (F, 3) faces in a child process for at most time_limit s.

    Returns (parts, "") on success, else (None, reason): timed out, crashed
    (with its exit code and last line of output) or returned no pieces.
    """
    with tempfile.TemporaryDirectory(prefix="dexsim-coacd-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(src, vertices=np.ascontiguousarray(vertices, dtype=np.float64),
                 faces=np.ascontiguousarray(faces, dtype=np.int32), params=json.dumps(params))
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
            parts = [(data[f"v{k}"], data[f"f{k}"]) for k in range(len(data.files) // 2)]
    return (parts, "") if parts else (None, "CoACD returned no pieces")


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


def decompose(mesh: trimesh.Trimesh, watertight: bool, config: DecompositionConfig) -> Decomposition:
    """Convex pieces of a mesh: CoACD within config.time_limit, else the convex hull (recorded)."""
    start = time.perf_counter()
    params = coacd_params(watertight, config)
    parts, reason = run_coacd_limited(mesh.vertices, mesh.faces, params, config.time_limit)
    if parts is None and params["preprocess_mode"] == "off" and "crashed" in reason:
        # Watertight to trimesh is not always 2-manifold to CoACD: try once more with its repair pass.
        params = params | {"preprocess_mode": "on"}
        remaining = config.time_limit - (time.perf_counter() - start)
        if remaining > 0:
            parts, retry_reason = run_coacd_limited(mesh.vertices, mesh.faces, params, remaining)
            reason = f"{reason}; with the repair pass: {retry_reason}" if parts is None else ""
    pieces: list[trimesh.Trimesh] = []
    if parts is not None:
        pieces = [p for p in (convex_piece(v, config.max_hull_vertices) for v, _ in parts) if p is not None]
        if not pieces:
            reason = "CoACD pieces were all degenerate"
    if pieces:
        return Decomposition(tuple(pieces), "coacd", False, "", params, time.perf_counter() - start)
    hull = convex_piece(mesh.vertices, config.max_hull_vertices)
    if hull is None:
        raise ValueError("the mesh's convex hull is degenerate")
    return Decomposition((hull,), "convex-hull", True, reason, params, time.perf_counter() - start)

"""Collision assets of a prepared object: convex pieces (cached on disk), a URDF and an MJCF from the same pieces.

The cache key (:func:`cache_key`) is a content hash: of the prepared mesh
(principal frame, float32), its watertightness, its mass properties, the SDF
when the mesh is not watertight (its level set is what is decomposed), the
decomposition settings, the versions of the libraries that make the pieces
and ASSET_VERSION; never of a path, a name or a time. So a second run over the
same objects does no decomposition, on this machine or on any other that
shares the cache folder, whatever the objects are called. Each entry is a
folder written under a temporary name and renamed into place, so parallel
workers and interrupted runs never see half an entry.

Mass and inertia always come from the PreparedObject (the mesh, or its SDF
repair), never from the pieces: the hulls of a hollow or open mesh enclose
far less (or more) volume than the object.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np
import trimesh

from planning.mesh import PreparedObject
from sim.config import DecompositionConfig
from sim.decompose import decompose

# Bump when the files written here change meaning, so old cache entries are not reused
# (3: convex components kept as they are, open meshes decomposed as their SDF's level set).
ASSET_VERSION = 3
# The libraries whose versions change the pieces (CoACD's cuts, the level set's simplification).
DECOMPOSERS = ("coacd", "manifold3d", "scikit-image")
DEFAULT_CACHE_DIR = Path("results") / "cache" / "collision"
OBJECT_RGBA = (0.85, 0.55, 0.3, 1.0)


@dataclass(frozen=True)
class CollisionAssets:
    """One object's collision assets in a cache folder.

    pieces: convex trimeshes (object frame, m); piece_paths: their OBJ files;
    visual_path: the prepared mesh as OBJ (for rendering); urdf_path,
    mjcf_path: standalone models of the object (free body, mass and inertia
    from planning); method "coacd" or "convex-hull"; fell_back and reason:
    whether and why CoACD was replaced by the convex hull; seconds: the
    decomposition's wall time when it was made; cached: this call found it on
    disk; key: the cache key. outside_fraction: the pieces' volume outside the
    true surface / the object's volume; max_outside_distance: their vertices'
    largest distance outside it (m); max_outside_depth: the deepest point of
    the pieces outside it (m); refinements: finer CoACD reruns made to
    bring those within the decomposition config's bounds; flagged: still outside
    them (sim.decompose.measure_fit).
    """

    folder: Path
    pieces: tuple[trimesh.Trimesh, ...]
    piece_paths: tuple[Path, ...]
    visual_path: Path
    urdf_path: Path
    mjcf_path: Path
    method: str
    fell_back: bool
    reason: str
    seconds: float
    cached: bool
    key: str
    outside_fraction: float
    max_outside_distance: float
    max_outside_depth: float
    refinements: int
    flagged: bool

    @property
    def n_vertices(self) -> int:
        return int(sum(len(p.vertices) for p in self.pieces))


def cache_key(obj: PreparedObject, config: DecompositionConfig) -> str:
    """Hex sha256 of what determines the assets: the mesh (float32, so a last-bit difference in its
    preparation does not matter), watertightness, mass properties, the SDF of a mesh that is not
    watertight, the settings, the decomposers' versions and ASSET_VERSION. No path, name or time."""
    h = hashlib.sha256()
    h.update(f"v{ASSET_VERSION}".encode())
    h.update(np.ascontiguousarray(obj.mesh.vertices, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(obj.mesh.faces, dtype=np.int64).tobytes())
    h.update(str(bool(obj.watertight)).encode())
    m = obj.mass
    h.update(np.asarray([m.mass, *m.com, *np.asarray(m.inertia).ravel()], dtype=np.float32).tobytes())
    if not obj.watertight:
        sdf = obj.sdf
        h.update(np.ascontiguousarray(sdf.values, dtype=np.float32).tobytes())
        h.update(np.asarray([*sdf.origin, sdf.spacing, *sdf.shape], dtype=np.float64).tobytes())
    h.update(json.dumps(dataclasses.asdict(config), sort_keys=True).encode())
    h.update(json.dumps({name: importlib.metadata.version(name) for name in DECOMPOSERS}).encode())
    return h.hexdigest()


def collision_assets(obj: PreparedObject, cache_dir: str | Path = DEFAULT_CACHE_DIR,
                     config: DecompositionConfig = DecompositionConfig(),
                     progress: Callable[[str], None] | None = None) -> CollisionAssets:
    """The object's collision assets, from the cache or made now (CoACD, or the convex hull on failure;
    progress: told each step of the decomposition, sim.decompose.decompose)."""
    cache_dir = Path(cache_dir)
    key = cache_key(obj, config)
    # The name only makes the folder readable: an entry made for the same mesh under another name is reused.
    found = sorted(cache_dir.glob(f"*-{key[:16]}/assets.json"))
    if found:
        return _read(found[0].parent, cached=True)
    folder = cache_dir / f"{obj.name}-{key[:16]}"
    dec = decompose(obj, config, progress)
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=cache_dir, prefix=f".{folder.name}."))
    try:
        names = [f"piece_{i:03d}.obj" for i in range(len(dec.pieces))]
        for name, piece in zip(names, dec.pieces):
            piece.export(tmp / name)
        obj.mesh.export(tmp / "visual.obj")
        (tmp / "object.urdf").write_text(object_urdf(obj, names, "visual.obj"))
        (tmp / "object.xml").write_text(object_mjcf(obj, tmp, names, "visual.obj"))
        meta = {"key": key, "object": obj.name, "method": dec.method, "fell_back": dec.fell_back,
                "reason": dec.reason, "seconds": dec.seconds, "coacd_params": dec.params,
                "pieces": names, "piece_vertices": [len(p.vertices) for p in dec.pieces],
                "outside_fraction": dec.fit.outside_fraction, "max_outside_distance": dec.fit.max_outside_distance,
                "max_outside_depth": dec.fit.max_outside_depth,
                "refinements": dec.refinements, "flagged": dec.flagged,
                "config": dataclasses.asdict(config), "asset_version": ASSET_VERSION}
        (tmp / "assets.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
        try:
            os.rename(tmp, folder)
        except OSError:
            # Another worker finished the same entry first; theirs is identical.
            if not (folder / "assets.json").exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return _read(folder, cached=False)


def _read(folder: Path, cached: bool) -> CollisionAssets:
    meta = json.loads((folder / "assets.json").read_text())
    paths = tuple(folder / n for n in meta["pieces"])
    pieces = tuple(trimesh.load(p, force="mesh", process=False) for p in paths)
    return CollisionAssets(folder=folder, pieces=pieces, piece_paths=paths, visual_path=folder / "visual.obj",
                           urdf_path=folder / "object.urdf", mjcf_path=folder / "object.xml",
                           method=meta["method"], fell_back=meta["fell_back"], reason=meta["reason"],
                           seconds=meta["seconds"], cached=cached, key=meta["key"],
                           outside_fraction=meta["outside_fraction"],
                           max_outside_distance=meta["max_outside_distance"],
                           max_outside_depth=meta["max_outside_depth"], refinements=meta["refinements"],
                           flagged=meta["flagged"])


def _vec(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def object_urdf(obj: PreparedObject, piece_files: list[str], visual_file: str | None) -> str:
    """A one-link URDF: every piece a <collision>, the prepared mesh the <visual>, the inertial from planning.

    Load it with pybullet's URDF_USE_INERTIA_FROM_FILE, or Bullet recomputes
    the inertia from the collision shapes.
    """
    m = obj.mass
    i = np.asarray(m.inertia)
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(obj.name)}>", '  <link name="object">',
             "    <inertial>", f'      <origin xyz="{_vec(m.com)}" rpy="0 0 0"/>',
             f'      <mass value="{m.mass:.9g}"/>',
             f'      <inertia ixx="{i[0, 0]:.9g}" ixy="{i[0, 1]:.9g}" ixz="{i[0, 2]:.9g}" '
             f'iyy="{i[1, 1]:.9g}" iyz="{i[1, 2]:.9g}" izz="{i[2, 2]:.9g}"/>', "    </inertial>"]
    if visual_file:
        lines += ["    <visual>", f"      <geometry><mesh filename={quoteattr(visual_file)}/></geometry>",
                  '      <material name="object"><color rgba="0.85 0.55 0.3 1"/></material>', "    </visual>"]
    for name in piece_files:
        lines += ["    <collision>", f"      <geometry><mesh filename={quoteattr(name)}/></geometry>",
                  "    </collision>"]
    lines += ["  </link>", "</robot>", ""]
    return "\n".join(lines)


def add_object_body(spec: "mujoco.MjSpec", obj: PreparedObject, piece_files: list[str], visual_file: str | None,
                    default: "mujoco.MjsDefault | None" = None, prefix: str = "object",
                    visual_mesh: trimesh.Trimesh | None = None) -> "mujoco.MjsBody":
    """Add the object to an MjSpec: a free body ``prefix`` whose collision geoms (class ``default``) are the
    convex pieces (meshes ``<prefix>_piece_<k>`` read from piece_files) and returns its handle.

    The visual mesh, if given (a file, or ``visual_mesh``'s vertices and faces), gets shell inertia and no
    collisions; the body's inertial is explicit (planning's mass properties), so no geom's volume is used.
    """
    m = obj.mass
    i = np.asarray(m.inertia)
    body = spec.worldbody.add_body(name=prefix)
    body.add_freejoint(name=f"{prefix}_free")
    body.explicitinertial = True
    body.mass = float(m.mass)
    body.ipos = np.asarray(m.com, dtype=float)
    body.fullinertia = [i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]
    for k, path in enumerate(piece_files):
        spec.add_mesh(name=f"{prefix}_piece_{k}", file=str(path))
        body.add_geom(default, name=f"{prefix}_piece_{k}", type=mujoco.mjtGeom.mjGEOM_MESH,
                      meshname=f"{prefix}_piece_{k}")
    if visual_mesh is not None:
        spec.add_mesh(name=f"{prefix}_visual", uservert=np.asarray(visual_mesh.vertices, dtype=float).ravel().tolist(),
                      userface=np.asarray(visual_mesh.faces, dtype=np.int32).ravel().tolist(),
                      inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    elif visual_file:
        spec.add_mesh(name=f"{prefix}_visual", file=str(visual_file),
                      inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    if visual_mesh is not None or visual_file:
        body.add_geom(name=f"{prefix}_visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{prefix}_visual",
                      contype=0, conaffinity=0, group=1, rgba=OBJECT_RGBA)
    return body


def object_mjcf(obj: PreparedObject, folder: Path, piece_files: list[str], visual_file: str | None) -> str:
    """A standalone MJCF model of the object, for inspection: mesh paths relative to ``folder``, where the
    mesh files already are (MjSpec compiles the model to write it)."""
    spec = mujoco.MjSpec()
    spec.modelname = obj.name
    spec.modelfiledir = str(folder)
    spec.compiler.degree = False
    spec.meshdir = "."
    default = spec.add_default("object", spec.default)
    default.geom.rgba = [0.4, 0.6, 0.9, 0.5]
    add_object_body(spec, obj, piece_files, visual_file, default)
    return spec.to_xml()

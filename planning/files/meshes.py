"""Mesh files (OBJ, STL, PLY, OFF, GLB/GLTF) read as one triangle mesh, and what every
object format shares: the file checks, the digests, the loaded-object record.

``LOADERS`` maps each mesh suffix to its loader (planning.files.load collects it).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from planning.errors import MeshError

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
# Formats whose specification states the unit: glTF 2.0 is metres.
DECLARED_UNITS = {".glb": "m", ".gltf": "m"}
GEOMETRY_KINDS = ("visual", "collision")


@dataclass(frozen=True)
class DeclaredMass:
    """What a file says the object weighs: a total mass (kg) or a uniform density (kg/m^3), exactly
    one of them, and where in the file it was found (for the user's note)."""

    mass: float | None = None
    density: float | None = None
    where: str = ""

    def __post_init__(self) -> None:
        if (self.mass is None) == (self.density is None):
            raise ValueError("a declared mass is a mass or a density, one of them")
        value = self.mass if self.mass is not None else self.density
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"a declared mass or density must be positive, got {value}")


@dataclass(frozen=True)
class LoadedObject:
    """A file read as one triangle mesh, unprocessed: mesh (file coordinates),
    declared_unit ("m" for formats that state it, else None), notes, files
    (every file read: the robot file and its meshes), and declared_mass (the
    mass or density the file gives, None when it gives none)."""

    mesh: trimesh.Trimesh
    declared_unit: str | None = None
    notes: tuple[str, ...] = ()
    files: tuple[Path, ...] = ()
    declared_mass: DeclaredMass | None = None


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def files_sha256(paths) -> str:
    """sha256 of one file, or of the list of several files' sha256 (a robot file and its meshes)."""
    paths = list(paths)
    if len(paths) == 1:
        return file_sha256(paths[0])
    return hashlib.sha256("\n".join(file_sha256(p) for p in paths).encode()).hexdigest()


def check_file(path: Path, folder_problem=None) -> None:
    """Raise MeshError unless ``path`` is a readable, non-empty regular file; folder_problem(path)
    says what a folder given in its place holds (planning.files.load.folder_problem)."""
    if path.is_dir():
        raise MeshError(path, folder_problem(path) if folder_problem else "a folder, not a mesh file")
    if not path.exists():
        raise MeshError(path, "no such file")
    if not path.is_file():
        raise MeshError(path, "not a regular file")
    try:
        with open(path, "rb") as fh:
            empty = not fh.read(1)
    except OSError as exc:
        raise MeshError(path, f"cannot be read ({exc.strerror or type(exc).__name__})") from None
    if empty:
        raise MeshError(path, "empty file")


def concatenate(pieces: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Several meshes as one (float64 vertices, faces renumbered), unprocessed: nothing
    merged or dropped here, cleaning does that."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in pieces])[:-1]
    return trimesh.Trimesh(np.vstack([np.asarray(p.vertices, dtype=float) for p in pieces]),
                           np.vstack([np.asarray(p.faces, dtype=np.int64) + o for p, o in zip(pieces, offsets)]),
                           process=False)


def read_mesh_file(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file (OBJ, STL, PLY, OFF, GLB/GLTF) as one triangle mesh in the file's
    coordinates, unprocessed. A glTF scene is flattened: every triangle mesh placed by its
    node transforms; points and lines are dropped.

    Raises MeshError for a missing, empty or unreadable file, or one without triangles.
    """
    path = Path(path)
    check_file(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(path, f"unsupported mesh format {suffix!r} (expected one of {', '.join(MESH_SUFFIXES)})")
    try:
        if suffix in (".glb", ".gltf"):
            scene = trimesh.load_scene(str(path), process=False)
            parts = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
            loaded = concatenate(parts) if parts else None
        else:
            loaded = trimesh.load(str(path), force="mesh", process=False)
    except (ValueError, TypeError, KeyError, IndexError, OSError, UnicodeDecodeError, AttributeError,
            NotImplementedError, EOFError) as exc:
        raise MeshError(path, f"not a readable {suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(path, "not a mesh: no triangles found")
    return loaded


def _load(path: Path, geometry: str) -> LoadedObject:
    return LoadedObject(read_mesh_file(path), DECLARED_UNITS.get(path.suffix.lower()), (), (path,))


LOADERS = {suffix: _load for suffix in MESH_SUFFIXES}

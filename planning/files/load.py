"""Any supported object file by its suffix: the loader tables of planning.files.meshes and
planning.files.robots, collected here (the formats never import this module)."""

from __future__ import annotations

from pathlib import Path

import trimesh

from planning.errors import MeshError
from planning.files import meshes, robots
from planning.files.meshes import LoadedObject, check_file

LOADERS = {**meshes.LOADERS, **robots.LOADERS}
SUPPORTED_SUFFIXES = tuple(LOADERS)


def folder_problem(path: Path) -> str:
    """What a folder given where one object file was expected holds, as the one-line reason."""
    files = [f for f in path.rglob("*") if f.is_file()]
    found = [f for f in files if f.suffix.lower() in SUPPORTED_SUFFIXES]
    if not files:
        return "an empty folder, not a mesh file"
    if not found:
        return (f"a folder with no mesh or robot files in it ({len(files)} other file(s); "
                f"looked for {', '.join(SUPPORTED_SUFFIXES)})")
    return (f"a folder of {len(found)} mesh or robot file(s), not one mesh file; give it as a list of "
            "objects (experiments.run.objects.sources_from_paths) or name a file in it")


def load_object(path: str | Path, geometry: str = "visual") -> LoadedObject:
    """Read a mesh, glTF scene, URDF or MJCF file as one triangle mesh, unprocessed.

    geometry: for robot files, "visual" or "collision" (planning.files.robots).
    Raises MeshError (one line naming the file) for folders, missing, empty,
    unreadable or unsupported files, and robot files that reference missing
    meshes or hold no geometry.
    """
    path = Path(path)
    check_file(path, folder_problem)
    loader = LOADERS.get(path.suffix.lower())
    if loader is None:
        raise MeshError(path, f"unsupported format {path.suffix.lower()!r} "
                              f"(expected one of {', '.join(SUPPORTED_SUFFIXES)})")
    return loader(path, geometry)


def load_mesh(path: str | Path, geometry: str = "visual") -> trimesh.Trimesh:
    """The triangle mesh of any supported file (see :func:`load_object`), unprocessed."""
    return load_object(path, geometry).mesh

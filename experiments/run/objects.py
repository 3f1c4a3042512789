"""Where objects come from: files and folders on the command line, TOML manifests such as
assets/objects.toml, or the procedural corpus (planning.corpus); and how each becomes a prepared object.

A source is a mesh file (OBJ, STL, PLY, OFF), a glTF scene (GLB, GLTF) or a
robot file (URDF, MJCF .xml/.mjcf). A folder contributes every such file in
it (sorted), except the meshes its robot files reference (a URDF and its
meshes are one object); an empty folder, or one without any, is kept as a
source of its own so that it fails with a clear reason in its row instead
of vanishing. A ``.toml`` path is read as a manifest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.run.config import ConfigError, load_toml
from planning.corpus import CATEGORY_NAMES, generate, mesh_sha256, object_name
from planning.files.meshes import GEOMETRY_KINDS, MESH_SUFFIXES, file_sha256, files_sha256
from planning.files.robots import is_mjcf, referenced_files
from planning.mesh import PrepareConfig, PreparedObject, prepare_file, prepare_mesh
from planning.units import UNIT_CHOICES

PROJECT_ROOT = Path(__file__).resolve().parents[2]
BUNDLED_MANIFEST = PROJECT_ROOT / "assets" / "objects.toml"
MANIFEST_KEYS = ("name", "path", "scale", "units", "geometry", "category", "grasps", "density", "mass")


@dataclass(frozen=True)
class ObjectSource:
    """An object to prepare (the one record for runs, the database build and the convergence study)."""

    name: str
    """Unique in its run."""
    path: Path | None = None
    """Its file; None for a procedural corpus object (corpus_index, corpus_seed)."""
    scale: float = 1.0
    """The factor from file units to metres."""
    category: str = ""
    """A category (for a corpus object, its corpus category)."""
    units: str = ""
    """Its unit ("" = the run's prepare.units)."""
    geometry: str = ""
    """Robot-file geometry ("" = the run's prepare.geometry)."""
    grasps: str = ""
    """A grasps file (planning.grasp_io) whose grasps are labelled instead of sampled ("" = sample
    antipodal candidates)."""
    corpus_index: int = -1
    """A corpus object's index in its category (planning.corpus.generate)."""
    corpus_seed: int = 0
    """A corpus object's corpus seed."""
    density: float = 0.0
    """Its density in kg/m^3 as the user gave it (0 = its file's, else the run's prepare.density)."""
    mass: float = 0.0
    """Its mass in kg as the user gave it (0 = from its density)."""
    manifest: str = ""
    """The manifest it was listed in ("" = given on the command line); for messages, not a setting."""

    def __post_init__(self) -> None:
        if self.path is None and (self.category not in CATEGORY_NAMES or self.corpus_index < 0):
            raise ConfigError(f"{self.name}: an object without a file must be a corpus object (a category of "
                              f"{', '.join(CATEGORY_NAMES)} and an index >= 0)")
        if not (isinstance(self.scale, (int, float)) and np.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(f"{self.path}: scale must be a positive number (file units to metres), "
                              f"got {self.scale!r}")
        if self.units and self.units not in UNIT_CHOICES:
            raise ConfigError(f"{self.path}: units must be one of {', '.join(UNIT_CHOICES)}, got {self.units!r}")
        if self.geometry and self.geometry not in GEOMETRY_KINDS:
            raise ConfigError(f"{self.path}: geometry must be one of {', '.join(GEOMETRY_KINDS)}, "
                              f"got {self.geometry!r}")
        for key in ("density", "mass"):
            value = getattr(self, key)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ConfigError(f"{self.path}: {key} must be a positive number, got {value!r}")
        if self.density and self.mass:
            raise ConfigError(f"{self.path}: give its density or its mass, not both")

    @property
    def generated(self) -> bool:
        """A procedural corpus object (no file)."""
        return self.path is None

    @property
    def location(self) -> str:
        """Where it comes from, as the tables say it: the file, or corpus:<category>/<index>?seed=<seed>."""
        return str(self.path) if self.path is not None else \
            f"corpus:{self.category}/{self.corpus_index}?seed={self.corpus_seed}"


def corpus_source(category: str, index: int, seed: int = 0, name: str = "") -> ObjectSource:
    """Corpus object ``index`` of ``category`` at corpus ``seed`` (named as planning.corpus names it)."""
    return ObjectSource(name or object_name(category, index), None, category=category, corpus_index=index,
                        corpus_seed=seed)


def source_digest(source: ObjectSource) -> str:
    """sha256 of what an object is made from: its file ("" for a missing file; for a robot file, of it
    and every mesh file it names), or the generated corpus mesh."""
    if source.generated:
        return mesh_sha256(generate(source.category, source.corpus_index, source.corpus_seed))
    path = Path(source.path)
    if not path.is_file():
        return ""
    referenced = sorted(f for f in referenced_files(path) if f.is_file()) if _is_robot_file(path) else []
    return files_sha256([path, *referenced])


def grasps_digest(source: ObjectSource) -> str:
    """sha256 of a source's grasps file ("" when it has none, or the file is missing)."""
    return file_sha256(source.grasps) if source.grasps and Path(source.grasps).is_file() else ""


def prepare_source(source: ObjectSource, base: PrepareConfig) -> PreparedObject:
    """The prepared object of a source: its file read and prepared with the source's scale, units and
    geometry (planning.mesh.prepare_file), or its corpus mesh generated and prepared. Raises MeshError."""
    config = prepare_config_for(source, base)
    if source.generated:
        mesh = generate(source.category, source.corpus_index, source.corpus_seed)
        return prepare_mesh(mesh, source.name, config, source=source.location, source_sha256=mesh_sha256(mesh))
    return prepare_file(source.path, source.name, config)


def prepare_config_for(source: ObjectSource, base: PrepareConfig) -> PrepareConfig:
    """The run's PrepareConfig with a source's own scale (multiplied in), units and geometry."""
    changes: dict = {"scale": base.scale * source.scale}
    if source.units:
        changes["units"] = source.units
    if source.geometry:
        changes["geometry"] = source.geometry
    if source.density or source.mass:
        changes |= {"given_density": float(source.density), "given_mass": float(source.mass)}
    return dataclasses.replace(base, **changes)


def pybullet_data_path() -> Path:
    import pybullet_data
    return Path(pybullet_data.getDataPath())


def resolve_path(text: str, relative_to: Path) -> Path:
    """A manifest path: "pybullet_data:<rel>" inside pybullet's data, else relative to the manifest."""
    if text.startswith("pybullet_data:"):
        return pybullet_data_path() / text.split(":", 1)[1]
    p = Path(text)
    return p if p.is_absolute() else relative_to / p


def load_manifest(path: str | Path = BUNDLED_MANIFEST) -> list[ObjectSource]:
    """Objects listed in a manifest: [[object]] tables with path and optionally name,
    scale, units ("auto", "m", "cm", "mm", "inch"), geometry ("visual", "collision",
    for robot files), category and grasps (a grasps file to label instead of sampling;
    relative to the manifest), density (kg/m^3) or mass (kg). Raises ConfigError naming the
    manifest and entry."""
    path = Path(path)
    data = load_toml(path)
    entries = data.get("object", [])
    if not entries:
        raise ConfigError(f"{path}: no [[object]] entries")
    sources = []
    for i, entry in enumerate(entries):
        unknown = set(entry) - set(MANIFEST_KEYS)
        if unknown or "path" not in entry:
            raise ConfigError(f"{path}: object {i + 1} needs 'path' and allows {', '.join(MANIFEST_KEYS[2:])}, name "
                              f"(found {', '.join(sorted(entry))})")
        p = resolve_path(entry["path"], path.parent)
        grasps = str(resolve_path(entry["grasps"], path.parent)) if entry.get("grasps") else ""
        numbers = {}
        for key, default in (("scale", 1.0), ("density", 0.0), ("mass", 0.0)):
            value = entry.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{path}: object {i + 1} ({p.name}): {key} must be a number, got {value!r}")
            numbers[key] = float(value)
        try:
            sources.append(ObjectSource(entry.get("name", p.stem), p, numbers["scale"], entry.get("category", ""),
                                        entry.get("units", ""), entry.get("geometry", ""), grasps,
                                        density=numbers["density"], mass=numbers["mass"], manifest=str(path)))
        except ConfigError as exc:
            raise ConfigError(f"{path}: object {i + 1}: {exc}") from None
    return unique_names(sources)


def _is_robot_file(f: Path) -> bool:
    return f.suffix.lower() in (".urdf", ".mjcf") or (f.suffix.lower() == ".xml" and is_mjcf(f))


def _is_object_file(f: Path) -> bool:
    suffix = f.suffix.lower()
    return suffix in MESH_SUFFIXES or _is_robot_file(f)


def folder_sources(folder: Path, scale: float = 1.0, units: str = "", geometry: str = "",
                   density: float = 0.0, mass: float = 0.0) -> list[ObjectSource]:
    """Every object file in a folder (recursively, sorted), robot files' own meshes left out;
    the folder itself when it holds none (it then fails with a clear reason)."""
    files = sorted(f for f in folder.rglob("*") if f.is_file() and _is_object_file(f))
    robots = [f for f in files if f.suffix.lower() not in MESH_SUFFIXES]
    referenced = set()
    if robots:
        referenced = set().union(*(referenced_files(r) for r in robots))
    files = [f for f in files if f.resolve() not in referenced]
    given = {"density": density, "mass": mass}
    if not files:
        return [ObjectSource(folder.name or str(folder), folder, scale, "", units, geometry, **given)]
    return [ObjectSource(f.stem, f, scale, "", units, geometry, **given) for f in files]


def sources_from_paths(paths: list[str | Path], scale: float = 1.0, units: str = "",
                       geometry: str = "", density: float = 0.0, mass: float = 0.0) -> list[ObjectSource]:
    """One source per file; a folder contributes its object files (see folder_sources);
    a .toml file is a manifest. scale, units, geometry, density and mass apply to every file
    and folder given here (a manifest's entries keep their own). Raises ConfigError for a
    non-positive scale or an unknown unit."""
    _check_options(scale, units, geometry)
    sources = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            sources.extend(folder_sources(p, scale, units, geometry, density, mass))
        elif p.suffix.lower() == ".toml":
            sources.extend(load_manifest(p))
        else:
            sources.append(ObjectSource(p.stem, p, scale, "", units, geometry, density=density, mass=mass))
    return unique_names(sources)


def _check_options(scale: float, units: str, geometry: str) -> None:
    if isinstance(scale, bool) or not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise ConfigError(f"--scale must be a positive number (file units to metres), got {scale!r}")
    if units and units not in UNIT_CHOICES:
        raise ConfigError(f"--units must be one of {', '.join(UNIT_CHOICES)}, got {units!r}")
    if geometry and geometry not in GEOMETRY_KINDS:
        raise ConfigError(f"--geometry must be one of {', '.join(GEOMETRY_KINDS)}, got {geometry!r}")


def unique_names(sources: list[ObjectSource]) -> list[ObjectSource]:
    """Rename repeated names to name-2, name-3, ... in the order given."""
    seen: dict[str, int] = {}
    out = []
    for s in sources:
        count = seen.get(s.name, 0) + 1
        seen[s.name] = count
        out.append(s if count == 1 else dataclasses.replace(s, name=f"{s.name}-{count}"))
    return out

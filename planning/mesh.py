"""Prepared objects: load, clean, align to the principal frame, rescale, mass properties.

Preprocessing follows Section VI of the paper: drop unreferenced vertices and
illegal (degenerate, duplicate) triangles, rotate so the first principal axis
is z and the second is y, put the origin at the bounding-box centre, and
rescale when the smallest bounding-box side does not fit the gripper.

Departures from the paper, on purpose:

* The principal axes come from the area-weighted covariance of the surface,
  not of the raw vertices, so the frame does not depend on tessellation.
* Signs: each principal axis points towards the side where the surface has
  positive third moment (skew); x = y cross z keeps the frame right-handed.
  For an object symmetric about a principal plane the skew vanishes and the
  sign is that of the eigen-solver; such objects look the same either way.
* The centre of mass is computed (uniform density) and kept beside the
  frame origin; grasp moment arms use the true centre of mass.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from planning.sdf import SdfConfig, SignedDistanceField, build_sdf, grid_mass_properties

SUPPORTED_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")

# Skew below this fraction of the axis' spread (cubed) counts as symmetric.
_SKEW_TOL = 1e-6


class MeshError(ValueError):
    """A mesh that cannot be prepared. ``str(err)`` is one line: "<file>: <problem>"."""

    def __init__(self, source: str, problem: str):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


@dataclass(frozen=True)
class PrepareConfig:
    """How a mesh becomes a prepared object.

    scale: factor applied to the file's coordinates first (e.g. 0.001 for mm).
    gripper_width: maximum jaw opening w (m); the default is the PR2 gripper's.
    rescale: shrink objects whose smallest bounding-box side exceeds
        fit_fraction * gripper_width down to exactly that size.
    density: kg/m^3, for mass and inertia.
    min_faces: fewer triangles than this cannot enclose a volume.
    max_faces: more triangles than this are refused (decimate the mesh first).
    max_extent: a longest side beyond this (m) is not a graspable object: most
        likely the file is in millimetres. It is refused when rescale is off,
        and rescaled with a warning note when it is on.
    """

    scale: float = 1.0
    gripper_width: float = 0.10
    rescale: bool = True
    fit_fraction: float = 0.8
    density: float = 1000.0
    sdf: SdfConfig = field(default_factory=SdfConfig)
    min_faces: int = 4
    max_faces: int = 500_000
    max_extent: float = 2.0

    def __post_init__(self) -> None:
        if not (self.scale > 0 and np.isfinite(self.scale)):
            raise ValueError(f"scale must be positive, got {self.scale}")
        if not self.gripper_width > 0:
            raise ValueError(f"gripper_width must be positive, got {self.gripper_width}")
        if not 0 < self.fit_fraction <= 1:
            raise ValueError(f"fit_fraction must be in (0, 1], got {self.fit_fraction}")
        if not self.density > 0:
            raise ValueError(f"density must be positive, got {self.density}")


@dataclass(frozen=True)
class MassProperties:
    """Uniform-density mass properties in the principal frame.

    volume m^3, mass kg, com (3,) m, inertia (3, 3) kg m^2 about the com.
    method: "mesh" (closed mesh, exact) or "sdf-grid" (not watertight:
    integrated over the SDF grid, whose sign came from a flood fill).
    """

    volume: float
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    method: str


@dataclass
class PreparedObject:
    """An object ready for grasp planning, in its principal frame (metres).

    transform: (4, 4) maps the file's coordinates (after ``config.scale``) to
    the principal frame, including any rescale; scale: total factor from file
    units to metres. notes: what preprocessing did that a user should know.
    """

    name: str
    source: str
    source_sha256: str
    mesh: trimesh.Trimesh
    transform: np.ndarray
    scale: float
    watertight: bool
    mass: MassProperties
    sdf: SignedDistanceField
    gripper_width: float
    notes: tuple[str, ...] = ()

    @property
    def extents(self) -> np.ndarray:
        """Bounding-box side lengths (3,) in the principal frame (m)."""
        return self.mesh.extents

    @property
    def characteristic_length(self) -> float:
        """Largest distance from the centre of mass to the surface (m), the torque scale."""
        return float(np.linalg.norm(self.mesh.vertices - self.mass.com, axis=1).max())


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file (OBJ, STL, PLY, OFF, GLB/GLTF) as one triangle mesh, unprocessed.

    Raises MeshError for a missing, empty or unreadable file, or one without triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "no such file")
    if path.stat().st_size == 0:
        raise MeshError(path, "empty file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(path, f"unsupported format {suffix!r} (expected one of {', '.join(SUPPORTED_SUFFIXES)})")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except (ValueError, TypeError, KeyError, IndexError, OSError, UnicodeDecodeError, AttributeError) as exc:
        raise MeshError(path, f"not a readable {suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(path, "not a mesh: no triangles found")
    return loaded


def clean_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Merge coincident vertices (ignoring texture seams), drop degenerate and
    duplicate triangles and unreferenced vertices. Returns a new mesh."""
    m = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces), process=False)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    return m


def _surface_moments(mesh: trimesh.Trimesh):
    """Area-weighted mean (3,) and covariance (3, 3) of the surface, exactly (closed form per triangle)."""
    tri = mesh.triangles
    area = mesh.area_faces
    total = area.sum()
    s = tri.sum(axis=1)
    mean = (area[:, None] * s / 3.0).sum(axis=0) / total
    # E[p p^T] over a triangle = (sum_i v_i v_i^T + s s^T) / 12.
    second = (np.einsum("fvi,fvj->fij", tri, tri) + np.einsum("fi,fj->fij", s, s)) / 12.0
    cov = np.einsum("f,fij->ij", area, second) / total - np.outer(mean, mean)
    return mean, cov


def _surface_third_moment(mesh: trimesh.Trimesh, centre: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Area-weighted E[((p - centre) . a)^3] for each row a of axes (k, 3).

    A degree-3 exact triangle rule (Strang-Fix): centroid weight -27/48,
    points (3/5, 1/5, 1/5) weight 25/48 each.
    """
    tri = mesh.triangles - centre
    area = mesh.area_faces
    bary = np.array([[1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2], [0.2, 0.6, 0.2], [0.2, 0.2, 0.6]])
    weights = np.array([-27 / 48, 25 / 48, 25 / 48, 25 / 48])
    pts = np.einsum("qv,fvi->fqi", bary, tri)                         # (F, 4, 3)
    proj = np.einsum("fqi,ki->fqk", pts, axes) ** 3
    return np.einsum("f,q,fqk->k", area, weights, proj) / area.sum()


def principal_frame(mesh: trimesh.Trimesh) -> np.ndarray:
    """Rigid transform (4, 4) taking the mesh to its principal frame.

    z is the first principal axis (largest surface variance), y the second,
    x = y cross z; signs by the skew rule (see the module docstring); the
    origin is the centre of the bounding box in the rotated frame.
    """
    mean, cov = _surface_moments(mesh)
    evals, evecs = np.linalg.eigh(cov)            # ascending
    z_axis, y_axis = evecs[:, 2], evecs[:, 1]
    skew = _surface_third_moment(mesh, mean, np.stack([z_axis, y_axis]))
    spread = np.sqrt(np.maximum(evals[[2, 1]], 0.0)) ** 3
    for k, axis in enumerate((z_axis, y_axis)):
        if skew[k] < -_SKEW_TOL * spread[k]:
            axis *= -1.0
    x_axis = np.cross(y_axis, z_axis)
    rot = np.stack([x_axis, y_axis, z_axis])      # rows: new axes in old coordinates
    rotated = (mesh.vertices - mean) @ rot.T
    centre = 0.5 * (rotated.min(axis=0) + rotated.max(axis=0))
    transform = np.eye(4)
    transform[:3, :3] = rot
    transform[:3, 3] = -rot @ mean - centre
    return transform


def _mass_properties(mesh: trimesh.Trimesh, density: float, method: str) -> MassProperties:
    props = mesh.mass_properties
    volume = float(props["volume"])
    return MassProperties(volume=volume, mass=volume * density,
                          com=np.asarray(props["center_mass"], dtype=float),
                          inertia=np.asarray(props["inertia"], dtype=float) * density,
                          method=method)


def prepare_mesh(mesh: trimesh.Trimesh, name: str, config: PrepareConfig = PrepareConfig(),
                 source: str = "<memory>", source_sha256: str = "") -> PreparedObject:
    """Clean, align, rescale and measure a mesh; build its SDF.

    Raises MeshError (naming ``source``) for meshes that cannot be grasp-planned:
    non-finite vertices, too few triangles, or no enclosed volume.
    """
    verts = np.asarray(mesh.vertices, dtype=float)
    if verts.size == 0 or len(mesh.faces) == 0:
        raise MeshError(source, "not a mesh: no triangles found")
    if not np.isfinite(verts).all():
        bad = int((~np.isfinite(verts)).any(axis=1).sum())
        raise MeshError(source, f"{bad} vertices have NaN or infinite coordinates")
    if len(mesh.faces) < config.min_faces:
        raise MeshError(source, f"only {len(mesh.faces)} triangle(s): a closed surface needs at least {config.min_faces}")
    if len(mesh.faces) > config.max_faces:
        raise MeshError(source, f"{len(mesh.faces)} triangles exceed the limit of {config.max_faces} "
                                "(prepare.max_faces); decimate the mesh first")
    m = clean_mesh(trimesh.Trimesh(verts * config.scale, mesh.faces, process=False))
    if len(m.faces) < config.min_faces:
        raise MeshError(source, f"only {len(m.faces)} valid triangle(s) after removing degenerate and duplicate ones")
    notes: list[str] = []

    transform = principal_frame(m)
    m.apply_transform(transform)
    ext = m.extents
    if ext.min() <= 1e-6 * ext.max():
        raise MeshError(source, f"zero volume: the mesh is flat (bounding box {_fmt_extents(ext)})")
    scale = config.scale
    if ext.max() > config.max_extent:
        hint = (f"longest side {ext.max():.3g} m is not a graspable object; if the file is in millimetres "
                "use scale 0.001")
        if not config.rescale:
            raise MeshError(source, hint)
        notes.append(hint)
    if config.rescale and ext.min() > config.fit_fraction * config.gripper_width:
        factor = config.fit_fraction * config.gripper_width / ext.min()
        m.apply_scale(factor)
        rescale = np.diag([factor, factor, factor, 1.0])
        transform = rescale @ transform
        scale *= factor
        notes.append(f"rescaled by {factor:.4g}: smallest side {ext.min() * 1e3:.1f} mm exceeded "
                     f"{config.fit_fraction:.0%} of the {config.gripper_width * 1e3:.0f} mm opening")

    watertight = bool(m.is_watertight)
    if watertight:
        trimesh.repair.fix_normals(m)
        if m.volume < 0:
            m.invert()
    sdf, repair = build_sdf(m, config.sdf, watertight=watertight)
    if watertight:
        mass = _mass_properties(m, config.density, "mesh")
    else:
        volume, com, inertia = grid_mass_properties(sdf, config.density)
        mass = MassProperties(volume, volume * config.density, com, inertia, "sdf-grid")
        notes.append(f"not watertight: {repair}; mass properties integrated over the SDF grid "
                     f"({sdf.spacing * 1e3:.1f} mm cells)")
    if not mass.volume > 0:
        raise MeshError(source, "zero volume: the surface encloses nothing")
    return PreparedObject(name=name, source=source, source_sha256=source_sha256, mesh=m,
                          transform=transform, scale=scale, watertight=watertight, mass=mass,
                          sdf=sdf, gripper_width=config.gripper_width, notes=tuple(notes))


def prepare_file(path: str | Path, name: str | None = None,
                 config: PrepareConfig = PrepareConfig()) -> PreparedObject:
    """Load a mesh file and prepare it (see :func:`prepare_mesh`). Raises MeshError."""
    path = Path(path)
    mesh = load_mesh(path)
    return prepare_mesh(mesh, name or path.stem, config, source=str(path), source_sha256=file_sha256(path))


def _fmt_extents(ext: np.ndarray) -> str:
    return " x ".join(f"{e * 1e3:.3g}" for e in ext) + " mm"


def save_prepared(obj: PreparedObject, folder: str | Path) -> None:
    """Write a prepared object to a folder: vertices.npy (V, 3) float64 m and faces.npy
    (F, 3) of the principal-frame mesh, sdf.npy (float32 grid, m) and object.json
    (everything else). Exact round trip; byte-for-byte deterministic."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / "vertices.npy", np.asarray(obj.mesh.vertices, dtype=np.float64))
    np.save(folder / "faces.npy", np.asarray(obj.mesh.faces, dtype=np.int64))
    np.save(folder / "sdf.npy", obj.sdf.values.astype(np.float32))
    meta = {
        "name": obj.name, "source": obj.source, "source_sha256": obj.source_sha256,
        "transform": obj.transform.tolist(), "scale": obj.scale, "watertight": obj.watertight,
        "gripper_width": obj.gripper_width, "notes": list(obj.notes),
        "mass": {"volume": obj.mass.volume, "mass": obj.mass.mass, "com": obj.mass.com.tolist(),
                 "inertia": obj.mass.inertia.tolist(), "method": obj.mass.method},
        "sdf": {"origin": obj.sdf.origin.tolist(), "spacing": obj.sdf.spacing},
    }
    (folder / "object.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


def load_prepared(folder: str | Path) -> PreparedObject:
    """Read a prepared object written by :func:`save_prepared`."""
    folder = Path(folder)
    meta = json.loads((folder / "object.json").read_text())
    mesh = trimesh.Trimesh(np.load(folder / "vertices.npy"), np.load(folder / "faces.npy"), process=False)
    m = meta["mass"]
    mass = MassProperties(m["volume"], m["mass"], np.array(m["com"]), np.array(m["inertia"]), m["method"])
    sdf = SignedDistanceField(np.load(folder / "sdf.npy"), np.array(meta["sdf"]["origin"]), meta["sdf"]["spacing"])
    return PreparedObject(name=meta["name"], source=meta["source"], source_sha256=meta["source_sha256"],
                          mesh=mesh, transform=np.array(meta["transform"]), scale=meta["scale"],
                          watertight=meta["watertight"], mass=mass, sdf=sdf,
                          gripper_width=meta["gripper_width"], notes=tuple(meta["notes"]))

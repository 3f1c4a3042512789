"""Prepared objects: load, clean, judge units and size, align to the principal frame, measure.

Preprocessing follows Section VI of the paper: drop unreferenced vertices and
illegal (degenerate, duplicate) triangles, rotate so the first principal axis
is z and the second is y, put the origin at the bounding-box centre.

Objects keep their true size. The unit of a file is detected from its size
and applied only when unambiguous, or given by the caller (planning.units
has the rule; docs/formats.md states it for users). Rescaling to fit the
gripper, the paper's database practice, is an explicit option
(``PrepareConfig.rescale``; the database build turns it on) and is noted
on the object when applied. An object too small to grasp is refused with its
size in the message; one wider than the opening keeps its size with a note
naming both (the grasp sampler refuses it when nothing on it fits).

Inputs: mesh files (OBJ, STL, PLY, OFF), glTF scenes (GLB/GLTF, flattened
with their node transforms) and robot files (URDF, MJCF), read by planning.files.

Departures from the paper, on purpose:

* The principal axes come from the area-weighted covariance of the surface,
  not of the raw vertices, so the frame does not depend on tessellation.
* Signs: each principal axis points towards the side where the surface has
  positive third moment (skew); x = y cross z keeps the frame right-handed.
  For an object symmetric about a principal plane the skew vanishes and the
  sign is that of the eigen-solver; such objects look the same either way.
* The centre of mass is computed (uniform density) and kept beside the
  frame origin; grasp moment arms use the true centre of mass.
* Zero-area triangles are removed without opening holes: a sliver whose
  vertex lies on its longest edge is removed by splitting the triangle on
  the other side of that edge at the vertex, so a watertight mesh stays
  watertight (the paper's "remove illegal triangles" would open a slit).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from planning.errors import MeshError
from planning.files.load import load_object
from planning.files.meshes import GEOMETRY_KINDS, DeclaredMass, files_sha256
from planning.sdf import SdfConfig, SignedDistanceField, build_sdf, grid_mass_properties
from planning.units import UNIT_CHOICES, UnitReport, check_extent, resolve_units, width_note

__all__ = ["MeshError", "PrepareConfig", "MassProperties", "PreparedObject", "CleanReport", "clean", "clean_mesh",
           "principal_frame", "prepare_mesh", "prepare_file", "save_prepared", "load_prepared"]

log = logging.getLogger(__name__)


# Skew below this fraction of the axis' spread (cubed) counts as symmetric.
_SKEW_TOL = 1e-6
# A soup of fragments: open pieces each under this fraction of the surface area, or of at
# most _FRAGMENT_FACES triangles (a few loose triangles are no surface whatever their size) ...
_FRAGMENT_AREA = 0.01
_FRAGMENT_FACES = 4
# ... that together make more than this fraction of it.
_FRAGMENTED_SURFACE = 0.5
# Closed pieces overlapping by more than this fraction of their union's volume are united.
_OVERLAP = 1e-3
# Passes of the sliver repair (each removes every sliver whose neighbour is free).
_SLIVER_PASSES = 20


@dataclass(frozen=True)
class PrepareConfig:
    """How a mesh becomes a prepared object.

    scale: factor applied to the file's coordinates first (a manifest's or
        ``--scale``; 1 unless given).
    units: the unit of the (scaled) coordinates: "auto" (detect from the
        size, convert only when unambiguous, else refuse naming the
        plausible units), or "m", "cm", "mm", "inch" (as given).
    gripper_width: maximum jaw opening w (m); the default is the PR2 gripper's.
    rescale: shrink objects whose smallest bounding-box side exceeds
        fit_fraction * gripper_width down to exactly that size (the paper's
        database practice; off by default, on in the database build). When
        off, an object wider than the opening keeps its size, with a note.
    density: kg/m^3 of a solid, uniform object whose file gives no mass or density (a
        MJCF density or mass, a URDF's <inertial> mass): the default, 1000 (water,
        about a solid plastic part), is said in the objects table and on the terminal.
    given_mass, given_density: this object's mass (kg) or density (kg/m^3) as the user
        gave it (a manifest entry, --mass, --density), over what its file says; 0:
        not given. Mass and inertia are always those of a uniform solid of the
        object's shape: a given mass sets its density.
    min_faces: fewer triangles than this cannot enclose a volume.
    max_faces: more triangles than this are refused (decimate the mesh first).
    min_extent: a longest side under this (m) is too small to grasp: under
        twice the planner's default 5 mm pose noise, the jaws miss it in most
        draws. Also the smallest size unit detection considers plausible.
    max_extent: a longest side beyond this (m) is not a graspable object.
    guess_max_extent: the largest longest side (m) a guessed unit other than
        metres may produce (a guess must land on a hand-held object).
    geometry: for robot files, "visual" or "collision" geometry.
    """

    scale: float = 1.0
    units: str = "auto"
    gripper_width: float = 0.10
    rescale: bool = False
    fit_fraction: float = 0.8
    density: float = 1000.0
    given_mass: float = 0.0
    given_density: float = 0.0
    sdf: SdfConfig = field(default_factory=SdfConfig)
    min_faces: int = 4
    max_faces: int = 500_000
    min_extent: float = 0.01
    max_extent: float = 2.0
    guess_max_extent: float = 0.5
    geometry: str = "visual"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be a positive number (file units to metres), got {self.scale}")
        if self.units not in UNIT_CHOICES:
            raise ValueError(f"units must be one of {', '.join(UNIT_CHOICES)}, got {self.units!r}")
        if not (np.isfinite(self.gripper_width) and self.gripper_width > 0):
            raise ValueError(f"gripper_width must be positive, got {self.gripper_width}")
        if not 0 < self.fit_fraction <= 1:
            raise ValueError(f"fit_fraction must be in (0, 1], got {self.fit_fraction}")
        if not self.density > 0:
            raise ValueError(f"density must be positive, got {self.density}")
        if not (self.given_mass >= 0 and self.given_density >= 0) or (self.given_mass and self.given_density):
            raise ValueError("give an object's mass or its density (positive), not both")
        if not 0 < self.min_extent < self.guess_max_extent <= self.max_extent:
            raise ValueError("need 0 < min_extent < guess_max_extent <= max_extent, got "
                             f"{self.min_extent}, {self.guess_max_extent}, {self.max_extent}")
        if self.geometry not in GEOMETRY_KINDS:
            raise ValueError(f"geometry must be one of {', '.join(GEOMETRY_KINDS)}, got {self.geometry!r}")


# Where an object's mass comes from (MassProperties.mass_from).
MASS_SOURCES = ("default", "file", "given")


@dataclass(frozen=True)
class MassProperties:
    """Uniform-density mass properties in the principal frame.

    volume m^3, mass kg, com (3,) m, inertia (3, 3) kg m^2 about the com.
    method: "mesh" (closed mesh, exact) or "sdf-grid" (not watertight:
    integrated over the SDF grid, whose sign came from a flood fill).
    density: kg/m^3, mass / volume. mass_from: "default" (prepare.density),
    "file" (the robot file's density or mass) or "given" (by the user).
    """

    volume: float
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    method: str
    density: float = 1000.0
    mass_from: str = "default"

    def with_mass(self, mass: float) -> "MassProperties":
        """The same geometry at another mass (kg): a uniform density of mass / volume, inertia scaled alike."""
        if not (np.isfinite(mass) and mass > 0):
            raise ValueError(f"mass must be a positive number of kg, got {mass!r}")
        factor = float(mass) / self.mass
        return MassProperties(self.volume, float(mass), self.com.copy(), self.inertia * factor, self.method)


@dataclass
class PreparedObject:
    """An object ready for grasp planning, in its principal frame (metres).

    transform: (4, 4) maps the object file's frame in metres (the file's
    coordinates times ``unit_scale``: after ``PrepareConfig.scale`` and the
    unit) to the principal frame, including any rescale (then a uniform
    scale inside it). scale: total factor from file units to metres
    (unit_scale times rescale). notes: what preprocessing did that a user
    should know. units: how the unit was decided (None for objects read
    from stores that predate it).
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
    units: UnitReport | None = None

    @property
    def extents(self) -> np.ndarray:
        """Bounding-box side lengths (3,) in the principal frame (m)."""
        return self.mesh.extents

    @property
    def characteristic_length(self) -> float:
        """Largest distance from the centre of mass to the surface (m), the torque scale."""
        return float(np.linalg.norm(self.mesh.vertices - self.mass.com, axis=1).max())

    @property
    def rescale(self) -> float:
        """The fit-to-gripper factor applied (1 when none): the transform's uniform scale
        (a rotation's determinant is 1 to rounding; that rounding is not a rescale)."""
        factor = float(np.cbrt(np.linalg.det(self.transform[:3, :3])))
        return 1.0 if abs(factor - 1.0) < 1e-9 else factor

    @property
    def unit_scale(self) -> float:
        """File units to metres at the object's true size (scale without the rescale)."""
        return self.scale / self.rescale


@dataclass(frozen=True)
class CleanReport:
    """What cleaning did: vertices merged, triangles dropped (repeated vertex or
    duplicate), zero-area slivers removed by splitting their neighbour, and
    zero-area triangles kept because removing them would have opened a hole."""

    merged_vertices: int = 0
    dropped_faces: int = 0
    split_slivers: int = 0
    kept_slivers: int = 0


def _split_slivers(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Remove zero-area triangles without opening holes. Returns (faces (F', 3), slivers removed).

    A zero-area triangle (a, b, m) with three distinct vertices has m on its
    longest edge ab. The triangle (b, a, c) across ab is replaced by (b, m, c)
    and (m, a, c) and the sliver dropped: the edges a-m and m-b that the sliver
    closed are now closed by the split neighbour. A sliver whose m coincides
    with a or b is a duplicated vertex: m is merged into it. A per-sliver
    loop: slivers are few (a handful in the meshes that have any).
    """
    faces = np.asarray(faces, dtype=np.int64).copy()
    removed = 0
    n_vertices = len(vertices)
    for _ in range(_SLIVER_PASSES):
        tri = vertices[faces]
        degenerate = ~trimesh.triangles.nondegenerate(tri, height=trimesh.tol.merge)
        distinct = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
        slivers = np.flatnonzero(degenerate & distinct)
        if len(slivers) == 0:
            break
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        keys = edges[:, 0] * n_vertices + edges[:, 1]
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        claimed = np.zeros(len(faces), dtype=bool)
        claimed[slivers] = True
        drop, new_faces, progress = [], [], False
        for s in slivers:
            f = faces[s]
            lengths = np.linalg.norm(vertices[f[[1, 2, 0]]] - vertices[f], axis=1)   # edges (0,1), (1,2), (2,0)
            k = int(np.argmax(lengths))
            a, b, m = f[k], f[(k + 1) % 3], f[(k + 2) % 3]
            span = max(lengths[k], 1e-300)
            if min(np.linalg.norm(vertices[m] - vertices[a]), np.linalg.norm(vertices[m] - vertices[b]))                     <= trimesh.tol.merge * max(1.0, span):
                near = a if np.linalg.norm(vertices[m] - vertices[a]) <= np.linalg.norm(vertices[m] - vertices[b]) else b
                faces[faces == m] = near
                progress = True
                continue
            key = min(a, b) * n_vertices + max(a, b)
            lo, hi = np.searchsorted(sorted_keys, [key, key + 1])
            others = [int(order[i]) // 3 for i in range(lo, hi) if int(order[i]) // 3 != s]
            if len(others) != 1 or claimed[others[0]]:
                continue
            n = others[0]
            nf = faces[n]
            # Rotate the neighbour so that its first two vertices are the shared edge.
            for r in range(3):
                p, q, c = nf[r], nf[(r + 1) % 3], nf[(r + 2) % 3]
                if {p, q} == {a, b}:
                    break
            faces[n] = (p, m, c)
            new_faces.append((m, q, c))
            claimed[n] = True
            drop.append(s)
            progress = True
        keep = np.ones(len(faces), dtype=bool)
        keep[drop] = False
        faces = np.vstack([faces[keep], np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)])
        removed += len(drop)
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        if not progress:
            break
    return faces, removed


def clean(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, CleanReport]:
    """Merge coincident vertices (ignoring texture seams), drop triangles with a repeated
    vertex and duplicate triangles, remove zero-area slivers without opening holes
    (see :func:`_split_slivers`), and drop unreferenced vertices. A zero-area triangle
    that cannot be removed without opening a watertight mesh is kept (it adds no area
    or volume). Returns a new mesh and a CleanReport."""
    m = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces), process=False)
    n_vertices, n_faces = len(m.vertices), len(m.faces)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    faces = m.faces
    m.update_faces((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2]))
    m.update_faces(m.unique_faces())
    dropped = n_faces - len(m.faces)
    was_watertight = m.is_watertight
    faces, split = _split_slivers(np.asarray(m.vertices), np.asarray(m.faces))
    repaired = trimesh.Trimesh(np.asarray(m.vertices), faces, process=False)
    repaired.update_faces(repaired.unique_faces())
    nondegenerate = repaired.nondegenerate_faces()
    kept = 0
    if not nondegenerate.all():
        candidate = repaired.copy()
        candidate.update_faces(nondegenerate)
        if candidate.is_watertight or not repaired.is_watertight:
            repaired = candidate
        else:
            kept = int((~nondegenerate).sum())
            log.info("kept %d zero-area triangle(s): removing them would open the watertight mesh", kept)
    if was_watertight and not repaired.is_watertight:
        # The repair must never open a closed mesh; fall back to the merged mesh as it was.
        log.warning("sliver repair opened the mesh; keeping its %d zero-area triangle(s)",
                    int((~m.nondegenerate_faces()).sum()))
        repaired, split, kept = m, 0, int((~m.nondegenerate_faces()).sum())
    repaired.remove_unreferenced_vertices()
    return repaired, CleanReport(merged_vertices=n_vertices - len(repaired.vertices), dropped_faces=dropped,
                                 split_slivers=split, kept_slivers=kept)


def clean_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The cleaned mesh of :func:`clean` (without its report). Returns a new mesh."""
    return clean(mesh)[0]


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


def _unit_mass_properties(mesh: trimesh.Trimesh) -> MassProperties:
    """A closed mesh's exact mass properties at density 1."""
    props = mesh.mass_properties
    volume = float(props["volume"])
    return MassProperties(volume=volume, mass=volume, com=np.asarray(props["center_mass"], dtype=float),
                          inertia=np.asarray(props["inertia"], dtype=float), method="mesh", density=1.0)


def _density(config: PrepareConfig, declared: DeclaredMass | None, volume: float) -> tuple[float, str, str]:
    """(density kg/m^3, where it comes from, a note) for an object of ``volume`` m^3: the user's mass
    or density, else its file's, else the default."""
    if config.given_mass:
        density, where, how = config.given_mass / volume, "given", "the mass as given"
    elif config.given_density:
        density, where, how = config.given_density, "given", "the density as given"
    elif declared is not None and declared.mass is not None:
        density, where, how = declared.mass / volume, "file", declared.where
    elif declared is not None:
        density, where, how = declared.density, "file", declared.where
    else:
        return config.density, "default", ""
    return density, where, (f"mass {density * volume * 1e3:.4g} g from {how} (a uniform solid of "
                            f"{density:.4g} kg/m^3; centre of mass and inertia from the shape)")


def _unite_overlapping(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, str]:
    """A watertight mesh of several closed pieces that overlap (several meshes of a URDF
    link, a decomposition into hulls) as their union, so that the overlap is not counted
    twice in the volume; unchanged (and "") when the pieces overlap by less than 0.1 % of
    the union's volume or the union fails. manifold3d does the boolean (float32: 1e-7
    relative), so near-disjoint pieces are left exact."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    count = int(labels.max()) + 1 if len(labels) else 0
    if count < 2:
        return mesh, ""
    pieces = [mesh.submesh([np.flatnonzero(labels == k)], append=True) for k in range(count)]
    for piece in pieces:
        if piece.volume < 0:
            piece.invert()
    total = float(sum(p.volume for p in pieces))
    try:
        union = trimesh.boolean.union(pieces, engine="manifold")
    except (ValueError, RuntimeError) as exc:
        log.info("union of %d closed pieces failed (%s); kept as they are", count, exc)
        return mesh, ""
    if not (union.is_watertight and union.volume > 0) or total - union.volume <= _OVERLAP * union.volume:
        return mesh, ""
    united = trimesh.Trimesh(np.asarray(union.vertices, dtype=float), np.asarray(union.faces), process=False)
    return clean(united)[0], (f"united {count} overlapping closed pieces: their overlap, "
                              f"{(total - union.volume) / union.volume:.1%} of the volume, would have counted twice")


def _fragments(mesh: trimesh.Trimesh) -> tuple[int, int, float]:
    """(pieces, small open pieces, their share of the surface area): the connected pieces
    of the surface, and those that are open (an edge not shared by exactly two triangles)
    and each under 1 % of the area or of at most four triangles. A triangle soup is almost all
    small open pieces."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    area = np.bincount(labels, weights=mesh.area_faces)
    counts = np.bincount(mesh.edges_unique_inverse, minlength=len(mesh.edges_unique))
    bad_edges = counts[mesh.edges_unique_inverse] != 2
    open_piece = np.zeros(len(area), dtype=bool)
    open_piece[labels[mesh.edges_face[bad_edges]]] = True
    faces = np.bincount(labels, minlength=len(area))
    small = open_piece & ((area < _FRAGMENT_AREA * area.sum()) | (faces <= _FRAGMENT_FACES))
    return len(area), int(small.sum()), float(area[small].sum() / area.sum())


def prepare_mesh(mesh: trimesh.Trimesh, name: str, config: PrepareConfig = PrepareConfig(),
                 source: str = "<memory>", source_sha256: str = "", *,
                 declared_unit: str | None = None, notes: tuple[str, ...] = (),
                 declared_mass: DeclaredMass | None = None) -> PreparedObject:
    """Clean a mesh, decide its unit, check its size, align it, measure it; build its SDF.

    mesh: the file's coordinates (multiplied by ``config.scale`` first).
    declared_unit: the unit the file's format states ("m" for URDF, MJCF,
    glTF; see planning.units). notes: the loader's notes, kept first.
    declared_mass: the mass or density the file gives (used unless the user
    gave one, ``config.given_mass`` / ``given_density``; else ``config.density``).

    Raises MeshError (naming ``source``, one line) for meshes that cannot be
    grasp-planned: non-finite vertices, too few or too many triangles, a
    flat mesh, a unit "auto" cannot decide, an object too small or too large,
    a soup of disconnected fragments, or no enclosed volume. An object wider
    than the gripper's opening is kept at its size with a note naming both
    (the grasp sampler refuses it if nothing on it fits).
    """
    verts = np.asarray(mesh.vertices, dtype=float)
    if verts.size == 0 or len(mesh.faces) == 0:
        raise MeshError(source, "not a mesh: no triangles found")
    faces = np.asarray(mesh.faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(source, f"triangles have shape {faces.shape}, expected (F, 3)")
    outside = ((faces < 0) | (faces >= len(verts))).any(axis=1)
    if outside.any():
        raise MeshError(source, f"{int(outside.sum())} triangle(s) refer to vertices that do not exist "
                                f"(the file has {len(verts)} vertices): a corrupt file")
    if not np.isfinite(verts).all():
        bad = int((~np.isfinite(verts)).any(axis=1).sum())
        raise MeshError(source, f"{bad} vertices have NaN or infinite coordinates")
    if len(mesh.faces) < config.min_faces:
        raise MeshError(source, f"only {len(mesh.faces)} triangle(s): a closed surface needs at least {config.min_faces}")
    if len(mesh.faces) > config.max_faces:
        raise MeshError(source, f"{len(mesh.faces)} triangles exceed the limit of {config.max_faces} "
                                "(prepare.max_faces); decimate the mesh first")
    m, cleaning = clean(trimesh.Trimesh(verts * config.scale, faces, process=False))
    if len(m.faces) < config.min_faces:
        raise MeshError(source, f"only {len(m.faces)} valid triangle(s) after removing degenerate and duplicate ones")
    notes = list(notes)
    if cleaning.kept_slivers:
        notes.append(f"kept {cleaning.kept_slivers} zero-area triangle(s): removing them would open the mesh")
    if m.is_watertight:
        m, united = _unite_overlapping(m)
        if united:
            notes.append(united)

    transform = principal_frame(m)
    m.apply_transform(transform)
    ext = m.extents
    if ext.min() <= 1e-6 * ext.max():
        raise MeshError(source, f"zero volume: the mesh is flat (bounding box {_fmt_extents(ext)})")
    units = resolve_units(float(ext.max()), config.units, source, declared_unit,
                          config.min_extent, config.max_extent, config.guess_max_extent, config.scale)
    if units.factor != 1.0:
        m.apply_scale(units.factor)
        transform[:3, 3] *= units.factor       # the transform takes metres in, so only its offset scales
        if units.how == "detected":
            notes.append(f"{units.describe()}; converted to metres")
    if units.how == "given" and units.detected not in (None, units.unit):
        notes.append(f"units: {units.unit} as given, though its size suggests {units.detected}")
    ext = m.extents
    check_extent(float(ext.max()), source, config.min_extent, config.max_extent, units.unit)
    if not m.is_watertight:
        pieces, small, share = _fragments(m)
        if share > _FRAGMENTED_SURFACE:
            raise MeshError(source, f"a soup of disconnected fragments, not a surface: {small} of its {pieces} "
                                    f"pieces are open and tiny (under {_FRAGMENT_AREA:.0%} of the area or "
                                    f"{_FRAGMENT_FACES} triangles), together "
                                    f"{share:.0%} of it; nothing encloses a volume to grasp")
    scale = config.scale * units.factor
    if config.rescale and ext.min() > config.fit_fraction * config.gripper_width:
        factor = config.fit_fraction * config.gripper_width / ext.min()
        m.apply_scale(factor)
        transform = np.diag([factor, factor, factor, 1.0]) @ transform
        scale *= factor
        notes.append(f"rescaled by {factor:.4g} (prepare.rescale): smallest side {ext.min() * 1e3:.1f} mm "
                     f"exceeded {config.fit_fraction:.0%} of the {config.gripper_width * 1e3:.0f} mm opening")

    watertight = bool(m.is_watertight)
    if watertight:
        trimesh.repair.fix_normals(m)
        if m.volume < 0:
            m.invert()
    sdf, repair = build_sdf(m, config.sdf, watertight=watertight)
    if watertight:
        unit_mass = _unit_mass_properties(m)
    else:
        volume, com, inertia = grid_mass_properties(sdf, 1.0)
        unit_mass = MassProperties(volume, volume, com, inertia, "sdf-grid", 1.0)
        notes.append(f"not watertight: {repair}; mass properties integrated over the SDF grid "
                     f"({sdf.spacing * 1e3:.1f} mm cells)")
    if not unit_mass.volume > 0:
        raise MeshError(source, "zero volume: the surface encloses nothing")
    density, mass_from, mass_note = _density(config, declared_mass, unit_mass.volume)
    mass = MassProperties(unit_mass.volume, unit_mass.volume * density, unit_mass.com, unit_mass.inertia * density,
                          unit_mass.method, density, mass_from)
    if mass_note:
        notes.append(mass_note)
    wide = width_note(m, config.gripper_width)
    if wide:
        notes.append(wide)
    return PreparedObject(name=name, source=source, source_sha256=source_sha256, mesh=m,
                          transform=transform, scale=scale, watertight=watertight, mass=mass,
                          sdf=sdf, gripper_width=config.gripper_width, notes=tuple(notes), units=units)


def prepare_file(path: str | Path, name: str | None = None,
                 config: PrepareConfig = PrepareConfig()) -> PreparedObject:
    """Load a mesh, glTF or robot file and prepare it (see :func:`prepare_mesh`).

    The source digest is the file's sha256, or for a robot file the sha256 of
    its own and its meshes' digests. Raises MeshError.
    """
    path = Path(path)
    loaded = load_object(path, config.geometry)
    return prepare_mesh(loaded.mesh, name or path.stem, config, source=str(path),
                        source_sha256=files_sha256(loaded.files or (path,)),
                        declared_unit=loaded.declared_unit, notes=loaded.notes,
                        declared_mass=loaded.declared_mass)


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
                 "inertia": obj.mass.inertia.tolist(), "method": obj.mass.method, "density": obj.mass.density,
                 "mass_from": obj.mass.mass_from},
        "sdf": {"origin": obj.sdf.origin.tolist(), "spacing": obj.sdf.spacing},
        "units": obj.units.to_dict() if obj.units is not None else None,
    }
    (folder / "object.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


def load_prepared(folder: str | Path) -> PreparedObject:
    """Read a prepared object written by :func:`save_prepared`."""
    folder = Path(folder)
    meta = json.loads((folder / "object.json").read_text())
    mesh = trimesh.Trimesh(np.load(folder / "vertices.npy"), np.load(folder / "faces.npy"), process=False)
    m = meta["mass"]
    # Objects saved before densities were recorded had the default density.
    mass = MassProperties(m["volume"], m["mass"], np.array(m["com"]), np.array(m["inertia"]), m["method"],
                          m.get("density", m["mass"] / m["volume"]), m.get("mass_from", "default"))
    sdf = SignedDistanceField(np.load(folder / "sdf.npy"), np.array(meta["sdf"]["origin"]), meta["sdf"]["spacing"])
    return PreparedObject(name=meta["name"], source=meta["source"], source_sha256=meta["source_sha256"],
                          mesh=mesh, transform=np.array(meta["transform"]), scale=meta["scale"],
                          watertight=meta["watertight"], mass=mass, sdf=sdf,
                          gripper_width=meta["gripper_width"], notes=tuple(meta["notes"]),
                          units=UnitReport.from_dict(meta["units"]) if meta.get("units") else None)

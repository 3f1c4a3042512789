"""Objects from robot files: the geometry of a URDF or MJCF object as one triangle mesh.

The mesh is expressed in the object's own frame, in metres (both formats
are metres by specification):

* URDF: the root link's frame, every link placed by its joints at zero
  position. Each link's ``<visual>`` (or ``<collision>``) elements
  contribute their mesh, with its ``scale`` and ``<origin>``, or their
  primitive (box, cylinder along z, sphere; capsule as pybullet reads it).
* MJCF: the frame of the body that holds the first selected geom, at the
  model's reference configuration (qpos0). Geoms with ``contype`` and
  ``conaffinity`` both 0 are visual, the others collision (the MuJoCo and
  robosuite convention). The model is compiled by MuJoCo itself, so
  defaults, classes, ``fromto``, ``euler`` with the compiler's angle unit and
  ``meshdir`` all mean what MuJoCo says; mesh files are then re-read in double
  precision (MuJoCo keeps float32 vertices) and checked against the compiled ones.

``geometry`` chooses "visual" (the object's surface as it looks, the
default) or "collision"; when a file has none of the chosen kind the other
is used, with a note. Several pieces are concatenated in the object frame;
planning.mesh then cleans them and unites overlapping closed pieces.
Primitives are tessellated: spheres as level-4 icospheres (5,120 triangles,
volume 0.22 % under the sphere's), cylinders and capsules with 64 sides.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from planning.errors import MeshError
from planning.files.meshes import GEOMETRY_KINDS, DeclaredMass, LoadedObject, concatenate, read_mesh_file

log = logging.getLogger(__name__)

_SPHERE_SUBDIVISIONS = 4
_SECTIONS = 64
# Compiled (float32) and re-read (float64) mesh vertices must agree to this, relative to the mesh size.
_MJCF_VERTEX_TOLERANCE = 1e-5


@dataclass(frozen=True)
class RobotGeometry:
    """An object's geometry from a robot file: mesh (metres, the object frame),
    pieces (how many meshes and primitives were merged), notes for the user,
    files (the mesh files read), and the mass or density the file gives (None: none)."""

    mesh: trimesh.Trimesh
    pieces: int
    notes: tuple[str, ...] = ()
    files: tuple[Path, ...] = ()
    declared_mass: DeclaredMass | None = None


def is_mjcf(path: str | Path) -> bool:
    """Whether an .xml file is an MJCF model (its root element is <mujoco>)."""
    try:
        for _, elem in ET.iterparse(str(path), events=("start",)):
            return elem.tag == "mujoco"
    except (ET.ParseError, OSError):
        return False
    return False


def referenced_files(path: str | Path) -> set[Path]:
    """The mesh files a URDF or MJCF file names, resolved (absolute); empty for files that
    cannot be parsed (they fail with a clear reason when loaded)."""
    path = Path(path)
    if path.suffix.lower() == ".urdf":
        try:
            root = ET.parse(path).getroot()
        except (ET.ParseError, OSError):
            return set()
        return {_resolve_urdf_file(m.get("filename"), path).resolve() for m in root.iter("mesh") if m.get("filename")}
    import mujoco
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except ValueError:
        return set()
    return {_resolve_mjcf_file(m.file, spec).resolve() for m in spec.meshes if m.file}


def _check_kind(geometry: str) -> None:
    if geometry not in GEOMETRY_KINDS:
        raise ValueError(f"geometry must be one of {', '.join(GEOMETRY_KINDS)}, got {geometry!r}")


def _concatenate(path: Path, pieces: list[trimesh.Trimesh], what: str) -> trimesh.Trimesh:
    pieces = [p for p in pieces if len(p.faces)]
    if not pieces:
        raise MeshError(path, f"no geometry: {what}")
    return concatenate(pieces)


# ---------------------------------------------------------------- URDF

def _floats(text: str | None, count: int, default: float, where: str, path: Path,
            broadcast: bool = False) -> np.ndarray:
    """count numbers from an attribute (default when absent); broadcast: one number
    stands for all (a uniform mesh scale)."""
    if text is None:
        return np.full(count, default, dtype=float)
    try:
        values = np.array([float(t) for t in text.split()], dtype=float)
    except ValueError:
        raise MeshError(path, f"{where}: {text!r} is not a list of numbers") from None
    if broadcast and len(values) == 1:
        values = np.repeat(values, count)
    if len(values) != count or not np.isfinite(values).all():
        raise MeshError(path, f"{where}: expected {count} finite numbers, got {text!r}")
    return values


def urdf_origin(elem: ET.Element | None, where: str, path: Path) -> np.ndarray:
    """The (4, 4) pose of a URDF <origin> (xyz m, rpy rad: fixed-axis roll, pitch, yaw)."""
    pose = np.eye(4)
    if elem is None:
        return pose
    pose[:3, 3] = _floats(elem.get("xyz"), 3, 0.0, f"{where} origin xyz", path)
    rpy = _floats(elem.get("rpy"), 3, 0.0, f"{where} origin rpy", path)
    pose[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()     # extrinsic x, y, z = Rz Ry Rx
    return pose


def _resolve_urdf_file(filename: str, urdf: Path) -> Path:
    """A URDF mesh filename: "package://pkg/rel" (pkg searched upwards from the URDF's
    folder, else rel beside the URDF), "file://abs", absolute, or relative to the URDF."""
    if filename.startswith("file://"):
        return Path(filename[len("file://"):])
    if filename.startswith("package://"):
        package, _, rel = filename[len("package://"):].partition("/")
        for folder in [urdf.parent, *urdf.parent.parents]:
            if folder.name == package:
                return folder / rel
            if (folder / package).is_dir():
                return folder / package / rel
        return urdf.parent / rel
    p = Path(filename)
    return p if p.is_absolute() else urdf.parent / p


def urdf_piece(geom: ET.Element, where: str, path: Path, files: list[Path]) -> trimesh.Trimesh:
    """One <geometry> element as a mesh in its element's frame; mesh files read are appended to files."""
    shapes = [c for c in geom if c.tag in ("mesh", "box", "cylinder", "sphere", "capsule")]
    if len(shapes) != 1:
        raise MeshError(path, f"{where}: <geometry> needs one of mesh, box, cylinder, sphere")
    shape = shapes[0]

    def attr(name):
        value = shape.get(name)
        if value is None:
            raise MeshError(path, f"{where}: <{shape.tag}> has no {name!r}")
        return _floats(value, 1, 0.0, f"{where} {shape.tag} {name}", path)[0]

    if shape.tag == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise MeshError(path, f"{where}: <mesh> has no filename")
        file = _resolve_urdf_file(filename, path)
        if not file.is_file():
            raise MeshError(path, f"{where}: mesh {filename!r} not found (looked for {file})")
        try:
            mesh = read_mesh_file(file)
        except MeshError as exc:
            raise MeshError(path, f"{where}: mesh {filename!r}: {exc.problem}") from None
        files.append(file)
        scale = _floats(shape.get("scale"), 3, 1.0, f"{where} mesh scale", path, broadcast=True)
        if not (scale > 0).all():
            raise MeshError(path, f"{where}: mesh scale must be positive, got {shape.get('scale')!r}")
        return trimesh.Trimesh(np.asarray(mesh.vertices, dtype=float) * scale, mesh.faces, process=False)
    if shape.tag == "box":
        size = _floats(shape.get("size"), 3, 0.0, f"{where} box size", path)
        if not (size > 0).all():
            raise MeshError(path, f"{where}: box size must be three positive lengths, got {shape.get('size')!r}")
        return trimesh.creation.box(extents=size)
    if shape.tag == "sphere":
        return _sphere(attr("radius"), path, where)
    if shape.tag == "cylinder":
        return _cylinder(attr("radius"), attr("length"), path, where)
    return _capsule(attr("radius"), attr("length"), path, where)


def _positive(values, path: Path, where: str) -> None:
    if not all(v > 0 and np.isfinite(v) for v in values):
        raise MeshError(path, f"{where}: sizes must be positive, got {', '.join(f'{v:g}' for v in values)}")


def _sphere(radius: float, path: Path, where: str) -> trimesh.Trimesh:
    _positive([radius], path, where)
    return trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=radius)


def _cylinder(radius: float, length: float, path: Path, where: str) -> trimesh.Trimesh:
    """A cylinder along z, centred, ``length`` long."""
    _positive([radius, length], path, where)
    return trimesh.creation.cylinder(radius=radius, height=length, sections=_SECTIONS)


def _capsule(radius: float, length: float, path: Path, where: str) -> trimesh.Trimesh:
    """A capsule along z whose cylindrical part is ``length`` long (as pybullet and MuJoCo)."""
    _positive([radius, length], path, where)
    return trimesh.creation.capsule(height=length, radius=radius, count=[_SECTIONS, _SECTIONS // 2])


def load_urdf(path: str | Path, geometry: str = "visual") -> RobotGeometry:
    """A URDF object's geometry in its root link's frame (metres), joints at zero.

    geometry: "visual" or "collision" elements (the other when none of the
    chosen kind exists). Raises MeshError for invalid XML, a robot without
    links, several root links, a missing or unreadable mesh, or bad sizes.
    """
    _check_kind(geometry)
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MeshError(path, f"not valid URDF XML ({exc})") from None
    if root.tag != "robot":
        raise MeshError(path, f"not a URDF file: the root element is <{root.tag}>, not <robot>")
    links = {link.get("name", f"#{i}"): link for i, link in enumerate(root.findall("link"))}
    if not links:
        raise MeshError(path, "no <link> in the URDF")
    children: dict[str, list[tuple[str, np.ndarray]]] = {}
    child_names = set()
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise MeshError(path, f"joint {joint.get('name', '?')!r} needs <parent> and <child>")
        name = f"joint {joint.get('name', '?')!r}"
        children.setdefault(parent.get("link"), []).append((child.get("link"), urdf_origin(joint.find("origin"), name, path)))
        child_names.add(child.get("link"))
    roots = [name for name in links if name not in child_names]
    if len(roots) != 1:
        raise MeshError(path, f"expected one root link, found {len(roots)} ({', '.join(roots) or 'a loop'})")
    # Link poses at zero joint positions, by a walk from the root.
    poses = {roots[0]: np.eye(4)}
    todo = [roots[0]]
    while todo:
        parent = todo.pop()
        for child, origin in children.get(parent, []):
            if child in poses or child not in links:
                continue
            poses[child] = poses[parent] @ origin
            todo.append(child)

    kind = geometry
    if not any(link.find(kind) is not None for link in links.values()):
        other = GEOMETRY_KINDS[1 - GEOMETRY_KINDS.index(kind)]
        if any(link.find(other) is not None for link in links.values()):
            kind = other
    notes = [] if kind == geometry else [f"the URDF has no {geometry} geometry; its {kind} geometry is used"]
    pieces: list[trimesh.Trimesh] = []
    files: list[Path] = []
    for name, link in links.items():
        if name not in poses:
            continue
        for i, elem in enumerate(link.findall(kind)):
            where = f"link {name!r} {kind} {i + 1}"
            geom = elem.find("geometry")
            if geom is None:
                raise MeshError(path, f"{where}: no <geometry>")
            piece = urdf_piece(geom, where, path, files)
            piece.apply_transform(poses[name] @ urdf_origin(elem.find("origin"), where, path))
            pieces.append(piece)
    mass = sum(_floats(m.get("value"), 1, 0.0, f"link {name!r} inertial mass", path)[0]
               for name, link in links.items() if name in poses for m in link.findall("inertial/mass"))
    declared = DeclaredMass(mass=mass, where="the URDF's <inertial> mass") if mass > 0 else None
    mesh = _concatenate(path, pieces, "no link has visual or collision elements")
    return RobotGeometry(mesh, len(pieces), tuple(notes), tuple(dict.fromkeys(files)), declared)


# ---------------------------------------------------------------- MJCF

def _mjcf_piece(model, data, g: int, spec, path: Path, files: list[Path]):
    """Geom g as a mesh in world coordinates (None for planes, height fields, SDFs)."""
    import mujoco

    gtype = int(model.geom_type[g])
    size = model.geom_size[g]
    name = model.geom(g).name or f"#{g}"
    where = f"geom {name!r}"
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        piece = _mjcf_mesh(model, int(model.geom_dataid[g]), spec, path, where, files)
    elif gtype == mujoco.mjtGeom.mjGEOM_BOX:
        piece = trimesh.creation.box(extents=2.0 * size)
    elif gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        piece = _sphere(size[0], path, where)
    elif gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        piece = _sphere(1.0, path, where)
        piece.apply_scale(size)
    elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        piece = _cylinder(size[0], 2.0 * size[1], path, where)
    elif gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        piece = _capsule(size[0], 2.0 * size[1], path, where)
    else:
        return None
    pose = np.eye(4)
    pose[:3, :3] = data.geom_xmat[g].reshape(3, 3)
    pose[:3, 3] = data.geom_xpos[g]
    piece.apply_transform(pose)
    return piece


def _mjcf_mesh(model, mesh_id: int, spec, path: Path, where: str, files: list[Path]) -> trimesh.Trimesh:
    """Mesh asset mesh_id in its geom's frame: the file re-read in float64, moved as MuJoCo
    moved it (vertices v -> R(mesh_quat)^T (scale v - mesh_pos)); the compiled float32
    vertices when the file cannot be matched (inline meshes)."""
    import mujoco

    start, count = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    compiled = model.mesh_vert[start:start + count].astype(float)
    fstart, fcount = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    compiled_faces = model.mesh_face[fstart:fstart + fcount].astype(np.int64)
    name = model.mesh(mesh_id).name
    spec_mesh = spec.mesh(name) if name else spec.meshes[mesh_id]
    file = _resolve_mjcf_file(spec_mesh.file, spec) if spec_mesh.file else None
    if file is not None and file.is_file():
        try:
            m = read_mesh_file(file)
        except MeshError:
            m = None
        if m is not None:
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.mesh_quat[mesh_id])
            local = (np.asarray(m.vertices, dtype=float) * model.mesh_scale[mesh_id] - model.mesh_pos[mesh_id]) \
                @ rot.reshape(3, 3)
            size = float(np.ptp(compiled, axis=0).max())
            lo, hi = local.min(axis=0), local.max(axis=0)
            if (np.abs(lo - compiled.min(axis=0)).max() <= _MJCF_VERTEX_TOLERANCE * size
                    and np.abs(hi - compiled.max(axis=0)).max() <= _MJCF_VERTEX_TOLERANCE * size):
                files.append(file)
                return trimesh.Trimesh(local, m.faces, process=False)
            log.warning("%s: %s: %s does not match MuJoCo's compiled mesh; using MuJoCo's float32 vertices",
                        path, where, file)
    return trimesh.Trimesh(compiled, compiled_faces, process=False)


def _resolve_mjcf_file(file: str, spec) -> Path:
    """A mesh asset's file as MuJoCo finds it: absolute, or in the compiler's meshdir
    (itself relative to the model file's folder)."""
    p = Path(file)
    if p.is_absolute():
        return p
    meshdir = Path(spec.meshdir or "")
    base = meshdir if meshdir.is_absolute() else Path(spec.modelfiledir or ".") / meshdir
    return base / p


def load_mjcf(path: str | Path, geometry: str = "visual") -> RobotGeometry:
    """An MJCF object's geometry in the frame of the body holding its first selected geom
    (metres), at qpos0. geometry: "visual" (contype = conaffinity = 0) or "collision".
    Planes, height fields and SDF geoms are skipped. Raises MeshError for files MuJoCo
    cannot load or compile, and for models without geoms."""
    import mujoco

    _check_kind(geometry)
    path = Path(path)
    notes = []
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        # Shell inertia: the compiler's volume inertia refuses open or thin meshes that
        # planning.mesh can still prepare; the inertia is not used here.
        for mesh in spec.meshes:
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        textures = _drop_textures(spec)
        model = spec.compile()
    except ValueError as exc:
        raise MeshError(path, f"MuJoCo cannot load this MJCF file ({' '.join(str(exc).split())})") from None
    if textures:
        notes.append(f"{textures} texture(s) not read: only the geometry is needed")
    if model.ngeom == 0:
        raise MeshError(path, "no geoms in the MJCF model: nothing to grasp")
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    collision = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    chosen = collision if geometry == "collision" else ~collision
    if not chosen.any():
        chosen = ~chosen
        notes.append(f"the MJCF has no {geometry} geoms; its "
                     f"{'visual' if geometry == 'collision' else 'collision'} geoms are used")
    pieces, skipped, files, geoms = [], 0, [], []
    for g in np.flatnonzero(chosen):
        piece = _mjcf_piece(model, data, int(g), spec, path, files)
        if piece is None:
            skipped += 1
        else:
            pieces.append((int(model.geom_bodyid[g]), piece))
            geoms.append(int(g))
    if not pieces:
        raise MeshError(path, f"no graspable geoms in the MJCF model ({skipped} planes, height fields or SDFs)")
    if skipped:
        notes.append(f"{skipped} plane, height-field or SDF geom(s) skipped")
    body = pieces[0][0]
    to_body = np.eye(4)
    to_body[:3, :3] = data.xmat[body].reshape(3, 3).T
    to_body[:3, 3] = -to_body[:3, :3] @ data.xpos[body]
    mesh = _concatenate(path, [p for _, p in pieces], "no geoms")
    mesh.apply_transform(to_body)
    bodies = {b for b, _ in pieces}
    if len(bodies) > 1:
        notes.append(f"geoms of {len(bodies)} bodies merged in the frame of body {model.body(body).name!r}")
    declared = _mjcf_mass(spec, model, geoms, [p for _, p in pieces])
    return RobotGeometry(mesh, len(pieces), tuple(notes), tuple(dict.fromkeys(files)), declared)


def _drop_textures(spec) -> int:
    """Remove an MJCF model's textures (and the materials' references to them) before it is compiled:
    only the geometry is read here, and a texture file that is missing must not stop that. Returns
    how many there were."""
    textures = list(spec.textures)
    for material in spec.materials:
        material.textures = [""] * len(material.textures)
    for texture in textures:
        spec.delete(texture)
    return len(textures)


# MuJoCo's default geom density (kg/m^3), the same as planning.mesh's default: a model that sets none
# declares nothing.
_MJCF_DEFAULT_DENSITY = 1000.0


def _mjcf_mass(spec, model, geoms: list[int], pieces: list[trimesh.Trimesh]) -> DeclaredMass | None:
    """What an MJCF model says the chosen geoms (compiled indices, their meshes ``pieces``) weigh: the
    bodies' explicit <inertial> masses when every body holding them has one; else one density when
    every geom has the same and no mass; else the sum of each geom's mass (its ``mass``, or its
    density times its volume). None when the model gives nothing but MuJoCo's default density."""
    specs = list(spec.geoms)
    if len(specs) != model.ngeom:
        return None
    chosen = [specs[g] for g in geoms]
    bodies = {id(g.parent): g.parent for g in chosen}.values()
    if all(b.explicitinertial for b in bodies):
        total = float(sum(b.mass for b in bodies))
        return DeclaredMass(mass=total, where="the MJCF's <inertial> mass") if total > 0 else None
    given = [g.mass for g in chosen if np.isfinite(g.mass)]
    densities = {float(g.density) for g in chosen}
    if not given and len(densities) == 1:
        density = densities.pop()
        if density == _MJCF_DEFAULT_DENSITY or density <= 0:
            return None
        return DeclaredMass(density=density, where="the MJCF's geom density")
    total = float(sum(g.mass if np.isfinite(g.mass) else g.density * abs(p.volume) for g, p in zip(chosen, pieces)))
    return DeclaredMass(mass=total, where="the MJCF's geom masses and densities") if total > 0 else None


def _load_urdf(path: Path, geometry: str) -> LoadedObject:
    geom = load_urdf(path, geometry)
    return LoadedObject(geom.mesh, "m", geom.notes, (path, *geom.files), geom.declared_mass)


def _load_mjcf(path: Path, geometry: str) -> LoadedObject:
    geom = load_mjcf(path, geometry)
    return LoadedObject(geom.mesh, "m", geom.notes, (path, *geom.files), geom.declared_mass)


def _load_xml(path: Path, geometry: str) -> LoadedObject:
    if not is_mjcf(path):
        raise MeshError(path, "an .xml file that is not MJCF (its root element is not <mujoco>)")
    return _load_mjcf(path, geometry)


# Both formats are metres by specification.
LOADERS = {".urdf": _load_urdf, ".xml": _load_xml, ".mjcf": _load_mjcf}

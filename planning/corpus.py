"""A seeded procedural corpus of household-sized objects in labelled categories.

It stands in for the paper's 10,000 categorised models (Section VI). Every
object is a pure function of (category, index, seed): the category's
builder draws its dimensions from a random stream keyed by those three, then
mild surface noise is applied. Meshes are in metres in an arbitrary frame
(``planning.mesh.prepare_mesh`` moves them to the principal frame) and are
watertight by construction: lathed profiles closed on the axis or as annuli,
trimesh primitives, convex hulls, and unions / differences computed by
manifold3d (through ``trimesh.boolean``), which returns manifold solids.

Surface noise is a smooth displacement field p -> p + d(p), a sum of a few
random plane waves. Its Jacobian norm is kept below 1/2, so the map is a
diffeomorphism of space and cannot fold the surface onto itself: the noisy
mesh stays watertight and free of self-intersections even for thin walls.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

from planning.mesh import clean_mesh
from planning.noise import stream_seed


@dataclass(frozen=True)
class Category:
    """A family of shapes: builder(rng) -> mesh (m), and the range (m) its longest
    bounding-box side is drawn from (before surface noise)."""

    name: str
    builder: Callable[[np.random.Generator], trimesh.Trimesh]
    longest: tuple[float, float]
    description: str


@dataclass(frozen=True)
class SurfaceNoise:
    """Smooth surface noise, relative to the object's longest side L.

    waves: plane waves summed; amplitude: each wave's displacement as a
    fraction of L; wavelength: range of wavelengths as fractions of L;
    max_edge: the mesh is subdivided to edges below this fraction of L first,
    so the field has vertices to move.
    """

    waves: int = 8
    amplitude: float = 0.0012
    wavelength: tuple[float, float] = (0.15, 0.5)
    max_edge: float = 0.1

    def __post_init__(self) -> None:
        jacobian = self.waves * self.amplitude * 2.0 * np.pi / self.wavelength[0]
        if jacobian >= 0.5:
            raise ValueError(f"surface noise too strong: Jacobian bound {jacobian:.2f} must stay below 0.5")


def _densify(profile: np.ndarray, step: float) -> np.ndarray:
    """The profile (N, 2) with points inserted so that no segment is longer than step (m)."""
    out = [profile[:1]]
    for a, b in zip(profile[:-1], profile[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


def _lathe(profile, sections: int = 40, step: float = 0.008) -> trimesh.Trimesh:
    """Solid of revolution about z of a closed (r, z) profile (N, 2) in metres.

    The profile is densified first: revolve's long, thin side triangles would
    otherwise be split into hundreds by the noise's subdivision.
    """
    mesh = trimesh.creation.revolve(_densify(np.asarray(profile, dtype=float), step), sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _cylinder(radius: float, start, end, sections: int = 40) -> trimesh.Trimesh:
    """A solid cylinder (m) from point start to point end, built by _lathe."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.linalg.norm(end - start))
    mesh = _lathe([[0, 0], [radius, 0], [radius, length], [0, length]], sections=sections)
    t = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], (end - start) / length)
    t[:3, 3] = start
    return mesh.apply_transform(t)


def _union(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _difference(a: trimesh.Trimesh, *b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *b], engine="manifold")


def _box(extents, centre=(0.0, 0.0, 0.0), rotation=None) -> trimesh.Trimesh:
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    t[:3, 3] = centre
    return trimesh.creation.box(extents, transform=t)


def _cylinder_x(radius: float, length: float, x0: float, z: float = 0.0, sections: int = 40) -> trimesh.Trimesh:
    """A cylinder along +x from x0 to x0 + length at height z."""
    return _cylinder(radius, [x0, 0.0, z], [x0 + length, 0.0, z], sections)


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _box_category(rng):
    a, b, c = rng.uniform(0.03, 0.075), rng.uniform(0.10, 0.20), rng.uniform(0.15, 0.30)
    return trimesh.creation.box((a, b, c))


def _can(rng):
    r, h = rng.uniform(0.025, 0.04), rng.uniform(0.06, 0.16)
    c = rng.uniform(0.002, 0.005)
    return _lathe([[0, 0], [r - c, 0], [r, c], [r, h - c], [r - c, h], [0, h]])


def _shoulder(r0: float, r1: float, z0: float, z1: float, n: int = 6) -> list[list[float]]:
    """Profile points of a smooth (half-cosine) shoulder from radius r0 at z0 to r1 at z1."""
    s = np.linspace(0.0, 1.0, n)[1:-1]
    w = 0.5 - 0.5 * np.cos(np.pi * s)
    return [[r0 + (r1 - r0) * wi, z0 + (z1 - z0) * si] for wi, si in zip(w, s)]


def _bottle(rng):
    r, body = rng.uniform(0.025, 0.04), rng.uniform(0.10, 0.18)
    shoulder, rn, neck = rng.uniform(0.02, 0.05), rng.uniform(0.010, 0.016), rng.uniform(0.02, 0.045)
    cap = rng.uniform(0.012, 0.02)
    z1, z2 = body + shoulder, body + shoulder + neck
    profile = [[0, 0], [r - 0.003, 0], [r, 0.003], [r, body], *_shoulder(r, rn, body, z1), [rn, z1],
               [rn, z2], [rn + 0.002, z2], [rn + 0.002, z2 + cap], [0, z2 + cap]]
    return _lathe(profile)


def _spray_bottle(rng):
    r, body = rng.uniform(0.028, 0.038), rng.uniform(0.12, 0.19)
    rn, neck = rng.uniform(0.012, 0.018), rng.uniform(0.015, 0.03)
    z1 = body + 0.02
    bottle = _lathe([[0, 0], [r, 0], [r, body], *_shoulder(r, rn, body, z1), [rn, z1], [rn, z1 + neck],
                     [0, z1 + neck]])
    hl, hw, hh = rng.uniform(0.06, 0.085), rng.uniform(0.025, 0.035), rng.uniform(0.03, 0.045)
    top = z1 + neck
    head = _box((hl, hw, hh), centre=(0.5 * hl - rn, 0.0, top + 0.5 * hh - 0.005))
    nozzle = _cylinder_x(0.006, 0.012, hl - rn - 0.002, top + 0.6 * hh, sections=16)
    trigger = _box((0.012, 0.012, rng.uniform(0.025, 0.04)), centre=(0.7 * hl - rn, 0.0, top - 0.005),
                   rotation=_rot_y(0.3))
    return _union(bottle, head, nozzle, trigger)


def _mug(rng):
    r, h = rng.uniform(0.03, 0.04), rng.uniform(0.08, 0.12)
    wall, bottom = rng.uniform(0.004, 0.007), rng.uniform(0.005, 0.008)
    body = _lathe([[0, 0], [r, 0], [r, h], [0, h]])
    major, minor = rng.uniform(0.025, 0.035), rng.uniform(0.005, 0.008)
    # The handle is a torus standing in the x-z plane, centred on the outer wall; the cavity is cut
    # after the union so that no two input surfaces are coplanar (booleans degenerate there).
    t = np.eye(4)
    t[:3, :3] = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    t[:3, 3] = (r, 0.0, 0.5 * h)
    handle = trimesh.creation.torus(major, minor, major_sections=32, minor_sections=12, transform=t)
    cavity = _cylinder(r - wall, [0, 0, bottom], [0, 0, h + 0.01])
    return _difference(_union(body, handle), cavity)


def _bowl(rng):
    radius, depth = rng.uniform(0.045, 0.07), rng.uniform(0.035, 0.06)
    # Walls of 7 mm and more: the rim is the grasp of a bowl wider than the gripper, and the
    # sampler needs the jaws two SDF cells apart.
    wall, foot = rng.uniform(0.007, 0.011), rng.uniform(0.5, 0.7) * radius
    s = np.linspace(0.0, 0.5 * np.pi, 10)
    outer = [[foot + (radius - foot) * np.sin(a), depth * (1.0 - np.cos(a))] for a in s]
    inner = [[(foot + (radius - foot) * np.sin(a)) - wall, wall + (depth - wall) * (1.0 - np.cos(a))]
             for a in s[::-1]]
    return _lathe([[0, 0], *outer, *inner, [0, wall]])


def _flower_pot(rng):
    rb, h = rng.uniform(0.025, 0.04), rng.uniform(0.06, 0.11)
    rt = rb * rng.uniform(1.2, 1.45)
    wall, lip = rng.uniform(0.004, 0.007), rng.uniform(0.01, 0.02)
    return _lathe([[0, 0], [rb, 0], [rt, h - lip], [rt + 0.004, h - lip], [rt + 0.004, h],
                   [rt - wall, h], [rb - wall, wall], [0, wall]])


def _cone(rng):
    r, h = rng.uniform(0.025, 0.05), rng.uniform(0.06, 0.15)
    return _lathe([[0, 0], [r, 0], [0, h]])


def _sphere(rng):
    return trimesh.creation.icosphere(subdivisions=3, radius=rng.uniform(0.02, 0.045))


def _ellipsoid(rng):
    a = rng.uniform(0.018, 0.035)
    b = a * rng.uniform(1.2, 1.6)
    c = b * rng.uniform(1.2, 1.6)
    mesh = trimesh.creation.icosphere(subdivisions=3)
    mesh.apply_scale([a, b, c])
    return mesh


def _torus(rng):
    return trimesh.creation.torus(rng.uniform(0.03, 0.055), rng.uniform(0.008, 0.018),
                                  major_sections=48, minor_sections=20)


def _capsule(rng):
    return trimesh.creation.capsule(height=rng.uniform(0.04, 0.12), radius=rng.uniform(0.015, 0.035),
                                    count=[24, 24])


def _l_bracket(rng):
    l1, l2 = rng.uniform(0.07, 0.15), rng.uniform(0.04, 0.10)
    w, t = rng.uniform(0.02, 0.05), rng.uniform(0.006, 0.012)
    return _union(_box((l1, w, t), centre=(0.5 * l1, 0, 0.5 * t)),
                  _box((t, w, l2), centre=(0.5 * t, 0, 0.5 * l2)))


def _t_bracket(rng):
    l1, l2 = rng.uniform(0.08, 0.15), rng.uniform(0.05, 0.11)
    w, t = rng.uniform(0.02, 0.05), rng.uniform(0.006, 0.012)
    return _union(_box((l1, w, t), centre=(0, 0, l2 - 0.5 * t)), _box((t, w, l2), centre=(0, 0, 0.5 * l2)))


def _u_channel(rng):
    base, legs = rng.uniform(0.04, 0.08), rng.uniform(0.03, 0.07)
    length, t = rng.uniform(0.06, 0.15), rng.uniform(0.005, 0.01)
    return _union(_box((base, length, t), centre=(0, 0, 0.5 * t)),
                  _box((t, length, legs), centre=(0.5 * (base - t), 0, 0.5 * legs)),
                  _box((t, length, legs), centre=(-0.5 * (base - t), 0, 0.5 * legs)))


def _wedge(rng):
    b, h, w = rng.uniform(0.06, 0.14), rng.uniform(0.03, 0.07), rng.uniform(0.03, 0.07)
    top = rng.uniform(0.0, 0.3) * b
    pts = [[0, 0, 0], [b, 0, 0], [top, 0, h]]
    pts = np.array([[x, y, z] for x, _, z in pts for y in (0.0, w)])
    return trimesh.convex.convex_hull(pts)


def _hex_prism(rng):
    r, h = rng.uniform(0.012, 0.035), rng.uniform(0.04, 0.18)
    return _lathe([[0, 0], [r, 0], [r, h], [0, h]], sections=6)


def _tube(rng):
    r, wall, length = rng.uniform(0.02, 0.04), rng.uniform(0.003, 0.007), rng.uniform(0.05, 0.18)
    return _lathe([[r - wall, 0], [r, 0], [r, length], [r - wall, length], [r - wall, 0]])


def _dumbbell(rng):
    rw, lw = rng.uniform(0.025, 0.04), rng.uniform(0.02, 0.04)
    rb, lb = rng.uniform(0.01, 0.015), rng.uniform(0.08, 0.13)
    bar = _cylinder(rb, [0, 0, -0.5 * lb - 0.005], [0, 0, 0.5 * lb + 0.005], sections=24)
    ends = [_cylinder(rw, [0, 0, s * 0.5 * lb], [0, 0, s * (0.5 * lb + lw)]) for s in (-1.0, 1.0)]
    return _union(bar, *ends)


def _hammer(rng):
    rh, lh = rng.uniform(0.01, 0.016), rng.uniform(0.18, 0.28)
    hx, hy, hz = rng.uniform(0.08, 0.12), rng.uniform(0.02, 0.03), rng.uniform(0.025, 0.035)
    handle = _cylinder(rh, [0, 0, 0], [0, 0, lh], sections=24)
    head = _box((hx, hy, hz), centre=(rng.uniform(-0.2, 0.2) * hx, 0, lh - 0.5 * hz))
    return _union(handle, head)


def _drill(rng):
    rb, lb = rng.uniform(0.022, 0.03), rng.uniform(0.13, 0.19)
    gx, gz = rng.uniform(0.035, 0.045), rng.uniform(0.10, 0.13)
    body = _cylinder_x(rb, lb, 0.0)
    chuck = _cylinder_x(0.6 * rb, rng.uniform(0.03, 0.05), lb - 0.005, sections=24)
    grip = _box((gx, 0.03, gz), centre=(0.3 * lb, 0, -0.5 * gz), rotation=_rot_y(-0.25))
    battery = _box((rng.uniform(0.07, 0.09), rng.uniform(0.05, 0.065), 0.03),
                   centre=(0.3 * lb - 0.5 * gz * np.sin(0.25), 0, -gz * np.cos(0.25)))
    return _union(body, chuck, grip, battery)


CATEGORIES: dict[str, Category] = {c.name: c for c in (
    Category("box", _box_category, (0.15, 0.30), "cereal-box-like cuboid"),
    Category("can", _can, (0.06, 0.16), "chamfered cylinder"),
    Category("bottle", _bottle, (0.155, 0.30), "lathed bottle with shoulder, neck and cap"),
    Category("spray_bottle", _spray_bottle, (0.18, 0.28), "lathed bottle with a trigger head"),
    Category("mug", _mug, (0.08, 0.14), "cylindrical cup with a torus handle"),
    Category("bowl", _bowl, (0.09, 0.14), "lathed bowl on a foot"),
    Category("flower_pot", _flower_pot, (0.06, 0.13), "open frustum with a lip"),
    Category("cone", _cone, (0.06, 0.15), "solid cone"),
    Category("sphere", _sphere, (0.04, 0.09), "sphere"),
    Category("ellipsoid", _ellipsoid, (0.05, 0.18), "ellipsoid with three distinct axes"),
    Category("torus", _torus, (0.076, 0.146), "ring torus"),
    Category("capsule", _capsule, (0.07, 0.19), "capsule"),
    Category("l_bracket", _l_bracket, (0.07, 0.15), "L-shaped bracket of two plates"),
    Category("t_bracket", _t_bracket, (0.08, 0.15), "T-shaped bracket of two plates"),
    Category("u_channel", _u_channel, (0.06, 0.15), "U-channel of three plates"),
    Category("wedge", _wedge, (0.06, 0.14), "triangular prism"),
    Category("hex_prism", _hex_prism, (0.04, 0.18), "hexagonal prism (nut, pencil)"),
    Category("tube", _tube, (0.05, 0.18), "open thin-walled pipe"),
    Category("dumbbell", _dumbbell, (0.12, 0.21), "two discs on a bar"),
    Category("hammer", _hammer, (0.18, 0.28), "handle with a box head"),
    Category("drill", _drill, (0.15, 0.25), "pistol-grip power drill"),
)}
CATEGORY_NAMES: tuple[str, ...] = tuple(CATEGORIES)


def mesh_sha256(mesh: trimesh.Trimesh) -> str:
    """A digest of a mesh's vertices (float64) and faces (int64): what identifies a generated object."""
    h = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def object_name(category: str, index: int) -> str:
    """The corpus name of one object, e.g. "bottle_0007"."""
    return f"{category}_{index:04d}"


def apply_surface_noise(mesh: trimesh.Trimesh, noise: SurfaceNoise, rng: np.random.Generator) -> trimesh.Trimesh:
    """Subdivide a mesh (m) and move its vertices by a smooth random displacement field (see module doc)."""
    length = float(mesh.extents.max())
    verts, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, noise.max_edge * length,
                                                    max_iter=12)
    directions = rng.normal(size=(noise.waves, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    wavenumber = 2.0 * np.pi / (rng.uniform(*noise.wavelength, noise.waves) * length)
    phase = rng.uniform(0.0, 2.0 * np.pi, noise.waves)
    displacement = rng.normal(size=(noise.waves, 3))
    displacement *= noise.amplitude * length / np.linalg.norm(displacement, axis=1, keepdims=True)
    waves = np.sin((verts @ directions.T) * wavenumber + phase)          # (V, waves)
    return trimesh.Trimesh(verts + waves @ displacement, faces, process=False)


def generate(category: str, index: int, seed: int = 0,
             noise: SurfaceNoise | None = SurfaceNoise()) -> trimesh.Trimesh:
    """Object ``index`` of a category: a watertight mesh in metres, a pure function of the arguments.

    noise=None gives the clean shape. Raises KeyError for an unknown category.
    """
    if category not in CATEGORIES:
        raise KeyError(f"unknown corpus category {category!r} (known: {', '.join(CATEGORY_NAMES)})")
    rng = np.random.default_rng(stream_seed(seed, "corpus", category, int(index)))
    mesh = CATEGORIES[category].builder(rng)
    if noise is not None:
        mesh = apply_surface_noise(mesh, noise, rng)
    # Checked after the cleaning prepare_mesh applies, so that what is watertight here stays so there.
    mesh = clean_mesh(mesh)
    if not mesh.is_watertight or not mesh.volume > 0:
        raise RuntimeError(f"corpus bug: {object_name(category, index)} (seed {seed}) is not a closed solid")
    return mesh

"""Units and size: which unit a mesh file is in, and whether the object is graspable at that size.

A mesh file has no units; its numbers are metres, centimetres, millimetres
or inches depending on the tool that wrote it. The rule (documented in
docs/formats.md) is:

* The file's coordinates are first multiplied by ``PrepareConfig.scale``
  (1 unless the caller or a manifest gives one); the unit is then judged on
  the longest side of the object's principal-frame bounding box.
* Given units (``PrepareConfig.units`` = "m", "cm", "mm" or "inch", the
  command line's ``--units``) are applied as said, never second-guessed.
* "auto": metres are kept whenever they give a plausible object, a longest
  side between ``min_extent`` (10 mm) and ``max_extent`` (2 m). Keeping the
  file's numbers is never a resize, so it wins any tie (a 0.45 m object in
  metres could also be an 11 mm object in inches; metres it is).
* Otherwise "auto" converts only when exactly one other unit gives a
  hand-held object, a longest side between ``min_extent`` and
  ``guess_max_extent`` (0.5 m): a guess multiplies the size by 10 to 1,000,
  so it must land where graspable objects are. With several such units (a
  10.3-unit butter pack is 103 mm in cm, 10.3 mm in mm or 262 mm in inches)
  or none, the file is refused with a message that names the plausible units
  and the flag ``--units``. Centimetres and inches are therefore never
  guessed (wherever one is plausible, so is the other or mm): say which. A
  centimetre file more than 50 units long reads as millimetres, and the
  object's note says so.
* Formats that state their unit (URDF, MJCF and glTF are metres by
  specification) are read as metres; if that gives an implausible size and
  another unit would not, the file is refused naming those units, not
  converted (else the size checks below refuse it).

After the unit, the size (:func:`check_extent`, :func:`width_note`):
an object whose longest side is under ``min_extent`` is too small to grasp
(smaller than twice the planner's default 5 mm pose noise: the jaws miss it
in most draws), one beyond ``max_extent`` is not an object; both are
refused. An object whose narrowest width exceeds the gripper's opening is
reported in a note with both sizes: only its narrower features (edges,
rims, handles) can be grasped, and the grasp sampler refuses it if none
fits. None of these is ever resized unless the caller asks
(``PrepareConfig.rescale``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from planning.errors import MeshError

# File units to metres.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
UNIT_CHOICES = ("auto", *UNITS)

# Sizes within this relative margin of a limit count as at the limit (a 1 cm sphere whose
# tessellated principal-frame box is a hair under 10 mm is 10 mm).
_EDGE = 1e-6
# Directions sampled (beside the hull's face normals) for the narrowest width.
_WIDTH_DIRECTIONS = 2000


@dataclass(frozen=True)
class UnitReport:
    """What a file's size says about its unit, and the unit applied.

    longest_side: longest side of the principal-frame bounding box, in file
        units (after ``PrepareConfig.scale``).
    declared: the unit the format states ("m" for URDF, MJCF, glTF), or None.
    plausible: units under which the object is plausibly sized, in UNITS order.
    detected: the unit "auto" picks, or None when ambiguous or none fits.
    unit: the unit applied. how: "detected", "given" (by the caller) or "declared".
    """

    longest_side: float
    declared: str | None
    plausible: tuple[str, ...]
    detected: str | None
    unit: str
    how: str

    @property
    def factor(self) -> float:
        """File units (after scale) to metres."""
        return UNITS[self.unit]

    def size(self, unit: str) -> float:
        """The longest side in metres if the file were in ``unit``."""
        return self.longest_side * UNITS[unit]

    @property
    def sizes(self) -> dict[str, float]:
        """The longest side in metres under each unit, {unit: m}."""
        return {u: self.size(u) for u in UNITS}

    def describe(self) -> str:
        """One line for the terminal, e.g. "units: mm (detected): longest side 70 mm; as m 70 m, ..."."""
        others = ", ".join(f"{_fmt_length(self.size(u))} in {u}" for u in UNITS if u != self.unit)
        return (f"units: {self.unit} ({self.how}): longest side {_fmt_length(self.size(self.unit))} "
                f"({self.longest_side:.4g} file units; {others})")

    def to_dict(self) -> dict:
        return {"longest_side": self.longest_side, "declared": self.declared, "plausible": list(self.plausible),
                "detected": self.detected, "unit": self.unit, "how": self.how}

    @classmethod
    def from_dict(cls, d: dict) -> "UnitReport":
        return cls(float(d["longest_side"]), d["declared"], tuple(d["plausible"]), d["detected"], d["unit"], d["how"])


def plausible_units(longest_side: float, min_extent: float = 0.01, max_extent: float = 2.0,
                    guess_max_extent: float = 0.5) -> tuple[str, ...]:
    """Units under which a longest side (file units) is a plausible object: metres within
    [min_extent, max_extent] m, any other unit within [min_extent, guess_max_extent] m."""
    out = []
    for unit, factor in UNITS.items():
        upper = max_extent if unit == "m" else guess_max_extent
        if min_extent * (1 - _EDGE) <= longest_side * factor <= upper * (1 + _EDGE):
            out.append(unit)
    return tuple(out)


def detect_unit(longest_side: float, declared: str | None = None, min_extent: float = 0.01,
                max_extent: float = 2.0, guess_max_extent: float = 0.5) -> str | None:
    """The unit "auto" picks (see the module docstring), or None when it cannot say."""
    plausible = plausible_units(longest_side, min_extent, max_extent, guess_max_extent)
    if declared is not None:
        return declared if declared in plausible else None
    if "m" in plausible:
        return "m"
    return plausible[0] if len(plausible) == 1 else None


def resolve_units(longest_side: float, units: str, source: str, declared: str | None = None,
                  min_extent: float = 0.01, max_extent: float = 2.0,
                  guess_max_extent: float = 0.5, scale: float = 1.0) -> UnitReport:
    """The unit to apply to a file whose longest side is ``longest_side`` file units.

    units: "auto" or one of UNITS (given by the caller). Raises MeshError
    (naming ``source``, the plausible units and ``--units``) when "auto"
    cannot decide. scale: the factor already applied (only named in messages). The size checks against the gripper come after, in
    :func:`check_graspable_size`.
    """
    if units not in UNIT_CHOICES:
        raise ValueError(f"units must be one of {', '.join(UNIT_CHOICES)}, got {units!r}")
    plausible = plausible_units(longest_side, min_extent, max_extent, guess_max_extent)
    detected = detect_unit(longest_side, declared, min_extent, max_extent, guess_max_extent)
    if units != "auto":
        return UnitReport(longest_side, declared, plausible, detected, units, "given")
    if detected is not None:
        return UnitReport(longest_side, declared, plausible, detected, detected,
                          "declared" if declared is not None else "detected")
    sizes = ", ".join(f"{_fmt_length(longest_side * f)} in {u}" for u, f in UNITS.items())
    candidates = [u for u in plausible if u != declared]
    if declared is not None:
        if not candidates:
            # The format's unit stands; the size checks say what is wrong with the object.
            return UnitReport(longest_side, declared, plausible, None, declared, "declared")
        where = (f"the file states {declared}, which makes its longest side "
                 f"{_fmt_length(longest_side * UNITS[declared])}")
    else:
        scaled = f" after scale {scale:g}" if scale != 1.0 else ""
        where = f"its longest side is {longest_side:.4g} file units{scaled} ({sizes})"
    if candidates:
        options = " or ".join(f"{u} ({_fmt_length(longest_side * UNITS[u])})" for u in candidates)
        raise MeshError(source, f"unit unclear: {where}; a plausible object in {options}; "
                                f"say which with --units {'|'.join(candidates)} (prepare.units)")
    raise MeshError(source, f"no unit gives a graspable size: {where}; objects must be "
                            f"{_fmt_length(min_extent)} to {_fmt_length(max_extent)} long; "
                            "check the file, or give --units / --scale (prepare.units, prepare.scale)")


def narrowest_width(hull: trimesh.Trimesh) -> float:
    """Narrowest width (m) of a convex hull: the smallest distance between two
    parallel planes enclosing it.

    The minimum over the hull's face normals, the coordinate axes and 2,000
    near-uniform directions: an upper bound within about 0.3 % of the
    diameter (the exact minimum may lie perpendicular to two hull edges).
    """
    dirs = np.vstack([hull.face_normals, np.eye(3), _fibonacci_sphere(_WIDTH_DIRECTIONS)])
    proj = np.asarray(hull.vertices) @ dirs.T              # (V, D)
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n near-uniform unit vectors on the upper half sphere (n, 3): a width is the same
    along d and -d."""
    i = np.arange(n) + 0.5
    z = i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def check_extent(longest_side: float, source: str, min_extent: float = 0.01, max_extent: float = 2.0,
                 unit: str = "m") -> None:
    """Refuse (MeshError) an object too small to grasp (longest side, m, under
    min_extent) or too large to be an object (beyond max_extent)."""
    in_unit = f" (in {unit})" if unit != "m" else ""
    if longest_side < min_extent * (1 - _EDGE):
        raise MeshError(source, f"too small to grasp: its longest side is {_fmt_length(longest_side)}{in_unit}, "
                                f"under prepare.min_extent = {_fmt_length(min_extent)}; check --units / --scale")
    if longest_side > max_extent * (1 + _EDGE):
        raise MeshError(source, f"not a graspable object: its longest side is {_fmt_length(longest_side)}{in_unit}, "
                                f"beyond prepare.max_extent = {_fmt_length(max_extent)}; check --units / --scale")


def width_note(mesh: trimesh.Trimesh, gripper_width: float) -> str:
    """A note when an object (mesh in metres, any frame) is wider than the jaws' opening
    (m) in every direction, naming both; "" when it fits.

    A note, not a refusal: even a convex body wider than the opening in every
    direction can have features the jaws close on in force closure (a wedge's
    sharp edge, a cone's tip: two faces within the friction cones meet at a
    small chord), and a non-convex one its rims and handles. Whether any fits
    is the grasp sampler's answer (planning.grasp raises NoGraspError).
    """
    if float(np.min(mesh.extents)) <= gripper_width:
        return ""                          # a box side fits, so the narrowest width does too
    width = narrowest_width(trimesh.convex.convex_hull(np.asarray(mesh.vertices, dtype=float)))
    if width <= gripper_width:
        return ""
    return (f"narrowest width {_fmt_length(width)} exceeds the {_fmt_length(gripper_width)} opening: only "
            "narrower features (edges, rims, handles) can be grasped at its true size (prepare.rescale=true "
            "shrinks it to fit)")


def _fmt_length(metres: float) -> str:
    """A length for a message: mm below 1 m, else m, three significant figures."""
    if abs(metres) < 1e-3:
        return f"{metres * 1e3:.2g} mm"
    if abs(metres) < 1.0:
        return f"{metres * 1e3:.3g} mm"
    return f"{metres:.3g} m"

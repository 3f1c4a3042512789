"""One parallel-jaw gripper spec, read from assets/grippers/*.toml, for both engines and the planner.

The gripper frame is the grasp frame of planning.grasp: x is the closing
axis, z the approach (the fingers point along +z), origin the grasp centre.
Each finger is one box pad; when the gripper is fully open the inner faces
of the pads sit at x = -/+ max_opening / 2. The palm's front face is
``palm_clearance`` behind the grasp centre (z = -palm_clearance); the pads
run from there to their tips at z = pad_length - palm_clearance, so a
grasp's contacts fall on the pads, ``pad_length - palm_clearance`` short of
the tips. The palm is a box behind the fingers, spanning both of them.

The fingers are coupled (as on the PR2, the Franka hand and the Robotiq 2F-85
in parallel mode): both move by the same amount. Each is driven by a
velocity servo at ``closing_speed`` whose force saturates at ``grip_force``,
so a closed grasp squeezes with ``grip_force`` per finger.

The planning side must use the same jaw opening: ``PrepareConfig.gripper_width``
and ``GraspSet.width`` equal ``max_opening`` (see :func:`check_width`).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planning.approach import DEFAULT_APPROACH_STANDOFF, JawGeometry

GRIPPER_DIR = Path(__file__).resolve().parent.parent / "assets" / "grippers"
DEFAULT_GRIPPER = "pr2"
# Openings that differ by less than this (m) are the same gripper.
WIDTH_TOLERANCE = 1e-6


class GripperError(ValueError):
    """A gripper profile that cannot be used; the message names the file or profile."""


@dataclass(frozen=True)
class GripperSpec:
    """A parallel-jaw gripper (SI units).

    max_opening: gap between the pad faces when fully open (m).
    pad_size: (thickness along x, width along y, length along z) of each pad box (m).
    finger_mass, palm_mass: kg. palm_thickness: depth of the palm box along z (m).
    palm_clearance: from the grasp centre back to the palm's face (m), less than the pad length.
    closing_speed: speed of each finger while closing (m/s).
    grip_force: the most each finger presses with (N).
    """

    name: str
    max_opening: float
    pad_size: tuple[float, float, float]
    finger_mass: float
    palm_thickness: float
    palm_mass: float
    closing_speed: float
    grip_force: float
    palm_clearance: float
    description: str = ""

    def __post_init__(self) -> None:
        if len(self.pad_size) != 3 or min(self.pad_size) <= 0:
            raise GripperError(f"gripper {self.name!r}: pad_size must be three positive lengths, got {self.pad_size}")
        for key in ("max_opening", "finger_mass", "palm_thickness", "palm_mass", "closing_speed", "grip_force",
                    "palm_clearance"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise GripperError(f"gripper {self.name!r}: {key} must be positive, got {value}")
        if self.palm_clearance >= self.pad_size[2]:
            raise GripperError(f"gripper {self.name!r}: palm_clearance {self.palm_clearance} must be shorter "
                               f"than the pads ({self.pad_size[2]})")

    def jaw_geometry(self, approach_standoff: float = DEFAULT_APPROACH_STANDOFF) -> JawGeometry:
        """The boxes as the planner sees them (collision-free approaches, gripper-body checks), swept
        over the simulators' approach from ``approach_standoff`` (m; sim.config.ProtocolConfig's)."""
        return JawGeometry(pad_thickness=self.pad_size[0], pad_width=self.pad_size[1],
                           pad_length=self.pad_size[2], palm_clearance=self.palm_clearance,
                           palm_thickness=self.palm_thickness, approach_standoff=approach_standoff)

    @property
    def half_travel(self) -> float:
        """How far each finger moves from fully open to fully closed (m)."""
        return 0.5 * self.max_opening

    @property
    def palm_size(self) -> tuple[float, float, float]:
        """Palm box side lengths (x, y, z) in m: spans both open pads."""
        return (self.max_opening + 2.0 * self.pad_size[0], self.pad_size[1], self.palm_thickness)

    @property
    def palm_center(self) -> np.ndarray:
        """Palm box centre (3,) in the gripper frame (m)."""
        return np.array([0.0, 0.0, -self.palm_clearance - 0.5 * self.palm_thickness])

    def pad_center(self, finger: int, opening: float | None = None) -> np.ndarray:
        """Centre (3,) of pad ``finger`` (0: the -x jaw, 1: the +x jaw) at a pad-face gap ``opening`` (m)."""
        gap = self.max_opening if opening is None else opening
        sign = -1.0 if finger == 0 else 1.0
        return np.array([sign * (0.5 * gap + 0.5 * self.pad_size[0]), 0.0,
                         0.5 * self.pad_size[2] - self.palm_clearance])


def available_grippers(folder: Path = GRIPPER_DIR) -> list[str]:
    """Names of the bundled gripper profiles."""
    return sorted(p.stem for p in Path(folder).glob("*.toml"))


def load_gripper(name_or_path: str | Path = DEFAULT_GRIPPER, folder: Path = GRIPPER_DIR) -> GripperSpec:
    """A gripper spec by profile name (assets/grippers/<name>.toml) or from a TOML file path.

    Raises GripperError naming the file for a missing profile, bad TOML, an
    unknown key or a bad value.
    """
    text = str(name_or_path)
    path = Path(text) if text.endswith(".toml") else Path(folder) / f"{text}.toml"
    if not path.is_file():
        raise GripperError(f"{path}: no such gripper profile (bundled: {', '.join(available_grippers(folder))})")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise GripperError(f"{path}: not valid TOML ({exc})") from None
    known = set(GripperSpec.__dataclass_fields__)
    unknown = sorted(set(data) - known)
    if unknown:
        raise GripperError(f"{path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    missing = sorted(k for k in known - {"description"} - set(data))
    if missing:
        raise GripperError(f"{path}: missing key {missing[0]!r}")
    try:
        data["pad_size"] = tuple(float(v) for v in data["pad_size"])
        for key in ("max_opening", "finger_mass", "palm_thickness", "palm_mass", "closing_speed", "grip_force",
                    "palm_clearance"):
            data[key] = float(data[key])
    except (TypeError, ValueError) as exc:
        raise GripperError(f"{path}: {exc}") from None
    try:
        return GripperSpec(**data)
    except GripperError as exc:
        raise GripperError(f"{path}: {exc}") from None


def check_width(spec: GripperSpec, width: float, what: str) -> None:
    """Raise GripperError unless ``width`` (m; the planning side's jaw opening) equals the spec's."""
    if abs(float(width) - spec.max_opening) > WIDTH_TOLERANCE:
        raise GripperError(f"{what} was planned for a {float(width) * 1e3:.1f} mm opening but gripper "
                           f"{spec.name!r} opens {spec.max_opening * 1e3:.1f} mm; label it again with "
                           f"--gripper {spec.name} or simulate the gripper it was planned for")

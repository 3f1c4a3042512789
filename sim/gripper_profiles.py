"""Gripper profiles by name or path: the bundled ones in assets/grippers, TOML files (box grippers,
sim.gripper, or robot-file profiles, sim.robot_gripper) and bare URDF files.

The one place that knows both kinds of gripper; neither imports it back.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from sim.gripper import GripperError, GripperSpec, box_gripper
from sim.robot_gripper import gripper_from_urdf, load_robot_profile, resolve_urdf

GRIPPER_DIR = Path(__file__).resolve().parent.parent / "assets" / "grippers"
DEFAULT_GRIPPER = "pr2"


def available_grippers(folder: Path = GRIPPER_DIR) -> list[str]:
    """Names of the bundled gripper profiles."""
    return sorted(p.stem for p in Path(folder).glob("*.toml"))


def load_gripper(name_or_path: str | Path = DEFAULT_GRIPPER, folder: Path = GRIPPER_DIR) -> GripperSpec:
    """A gripper spec by profile name (assets/grippers/<name>.toml), from a TOML file path, or from a
    URDF file path (its hand and finger links: sim.robot_gripper). A TOML profile with a ``urdf`` key
    is a robot-file profile (sim.robot_gripper.load_robot_profile).

    Raises GripperError naming the file for a missing profile, bad TOML, an
    unknown key or a bad value.
    """
    text = str(name_or_path)
    if text.lower().endswith(".urdf"):
        return gripper_from_urdf(Path(text))
    path = Path(text) if text.endswith(".toml") else Path(folder) / f"{text}.toml"
    if not path.is_file():
        raise GripperError(f"{path}: no such gripper profile (bundled: {', '.join(available_grippers(folder))})")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise GripperError(f"{path}: not valid TOML ({exc})") from None
    if "urdf" in data:
        return load_robot_profile(path, data)
    return box_gripper(path, data)


def gripper_files(name_or_path: str | Path = DEFAULT_GRIPPER, folder: Path = GRIPPER_DIR) -> list[Path]:
    """The files a gripper profile is read from (its TOML, and for a robot-file profile its URDF and the
    meshes that names), so that a run can tell when one has changed. Files that do not exist are left
    out (load_gripper says what is missing)."""
    from planning.files.robots import referenced_files
    text = str(name_or_path)
    if text.lower().endswith(".urdf"):
        files = [Path(text)]
    else:
        path = Path(text) if text.endswith(".toml") else Path(folder) / f"{text}.toml"
        files = [path]
        try:
            with open(path, "rb") as fh:
                urdf = tomllib.load(fh).get("urdf")
        except (OSError, tomllib.TOMLDecodeError):
            urdf = None
        if isinstance(urdf, str):
            files.append(resolve_urdf(urdf, path.parent))
    if files[-1].suffix.lower() == ".urdf" and files[-1].is_file():
        files += sorted(referenced_files(files[-1]))
    return [f for f in files if f.is_file()]

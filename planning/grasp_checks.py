"""Sanity checks of grasps brought from elsewhere: grasps that close on nothing are a frame or unit mistake.

planning.grasp_io refuses grasps whose centres lie far from the object. Grasps in the wrong
gripper frame (ACRONYM's franka_hand read as dexsim's center: 103.4 mm along the approach) or
with an offset origin can still have their centres near the object and yet close on nothing:
labelled and simulated they give "missed" for every draw, and an analytic and a simulated
label that agree on every miss. So grasps whose jaws, at their nominal pose, mostly close on
nothing or start inside the object are refused in one line naming the offset (how far the
grasps' mean centre lies from the object's centre, in the mesh file's frame) and, when another
gripper frame would make them touch, that frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planning.contacts import jaw_contacts
from planning.errors import GraspFileError
from planning.grasp import CONTACT_MISSED, CONTACT_OK, CONTACT_START_INSIDE, GraspSet
from planning.grasp_io import FRAMES, import_grasps
from planning.mesh import PreparedObject

# More than this fraction of grasps closing on nothing is a mistake, not a planner's bad grasps.
MAX_UNTOUCHED = 0.5


def touching(obj: PreparedObject, grasps: GraspSet, method: str = "mesh") -> np.ndarray:
    """Contact status (K,) of each grasp's jaws at its nominal pose (planning.grasp CONTACT_*)."""
    return jaw_contacts(obj, grasps.centers, grasps.axes, grasps.width, method).status


def check_contacts(path: str | Path, obj: PreparedObject, grasps: GraspSet, frame: str | None,
                   width_policy: str, method: str = "mesh") -> tuple[str, ...]:
    """Refuse (GraspFileError naming ``path``) grasps of which more than half close on nothing or start
    inside ``obj`` at their nominal pose; return a note when some do. frame, width_policy: how the
    file was read (frame None: its own or its format's), to try the other gripper frames."""
    status = touching(obj, grasps, method)
    bad = status != CONTACT_OK
    n = len(status)
    if not bad.any():
        return ()
    counts = f"{int((status == CONTACT_MISSED).sum())} miss it, {int((status == CONTACT_START_INSIDE).sum())} " \
             "start with a jaw inside it"
    if bad.mean() <= MAX_UNTOUCHED:
        return (f"{int(bad.sum())} of {n} grasps close on nothing at their nominal pose ({counts})",)
    # The offset, in the mesh file's frame: the grasps' mean centre against the object's centre (the
    # principal frame's origin, the bounding-box centre).
    to_principal = np.asarray(obj.transform, dtype=float)
    offset = np.linalg.solve(to_principal[:3, :3], grasps.centers.mean(axis=0))
    surface = np.median(np.abs(obj.sdf(grasps.centers)))
    message = (f"{int(bad.sum())} of {n} grasps close on nothing at their nominal pose ({counts}): their mean "
               f"centre lies {np.linalg.norm(offset) * 1e3:.0f} mm from the object's centre "
               f"({', '.join(f'{v * 1e3:+.0f}' for v in offset)} mm in the mesh file's frame), a median "
               f"{surface * 1e3:.0f} mm from its surface; the grasps look to be in another frame or unit")
    for name in FRAMES:
        if name == frame:
            continue
        try:
            other = import_grasps(path, obj, name, width_policy).grasps
        except GraspFileError:
            continue
        ok = int((touching(obj, other, method) == CONTACT_OK).sum())
        if ok > n * MAX_UNTOUCHED and ok > n - int(bad.sum()):
            message += f" (read in the {name} gripper frame, {ok} of {n} touch it: --grasp-frame {name})"
            break
    raise GraspFileError(path, message)

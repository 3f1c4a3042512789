"""The errors bad input raises: one line, "<file>: <problem>", never a traceback for the user.

They live in their own module because the loaders (planning.mesh,
planning.files, planning.units, planning.grasp_io) all raise them and
import one another's work.
"""

from __future__ import annotations


class InputError(ValueError):
    """An input file that cannot be used. ``str(err)`` is one line: "<file>: <problem>"."""

    def __init__(self, source: str, problem: str):
        self.source = str(source)
        self.problem = " ".join(str(problem).split())      # one line, whatever the cause printed
        super().__init__(f"{self.source}: {self.problem}")


class MeshError(InputError):
    """A mesh (or robot file, or folder) that cannot be prepared as a graspable object."""


class GraspFileError(InputError):
    """A grasps file that cannot be read, or whose grasps do not fit the object or gripper."""

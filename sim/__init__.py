"""The physics half: collision assets, one gripper spec, the trial protocol, MuJoCo and PyBullet engines.

MuJoCo picks its OpenGL backend when it is first imported; off-screen
rendering here needs EGL, so any import of sim sets MUJOCO_GL=egl first
(unless the environment already chose one).

PyBullet writes a banner ("pybullet build time: ...") straight to the process's
stderr when it is first imported, in every worker process, through the middle of
the progress bars; it is imported here once with that descriptor pointed at
/dev/null, so the later imports find it loaded and say nothing.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")


def _import_pybullet_quietly() -> None:
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            import pybullet  # noqa: F401  (loaded for its side effect: the banner goes nowhere)
    finally:
        os.dup2(saved, 2)
        os.close(saved)


_import_pybullet_quietly()

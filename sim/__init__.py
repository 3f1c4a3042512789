"""The physics half: collision assets, one gripper spec, the trial protocol, MuJoCo and PyBullet engines.

MuJoCo picks its OpenGL backend when it is first imported; off-screen
rendering here needs EGL, so any import of sim sets MUJOCO_GL=egl first
(unless the environment already chose one).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

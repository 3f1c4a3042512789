"""What holds the object before the grasp: nothing (Dex-Net 1.0's floating object), or a table."""

from __future__ import annotations

# "none": the object floats, gravity off until the load (the paper's protocol).
SUPPORTS = ("none",)

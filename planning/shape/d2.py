"""The D2 shape distribution (Osada et al. 2002): a simple, non-learned global shape descriptor.

The histogram of distances between random pairs of surface points, with
distances divided by the object's largest bounding-box side R (the same
normalisation as the views), so the descriptor ignores scale like psi does.
It is kept beside the learned psi as a baseline for nearest-neighbour retrieval.
"""

from __future__ import annotations

import numpy as np
import trimesh


def d2_descriptor(mesh: trimesh.Trimesh, bins: int = 32, pairs: int = 20000, seed: int = 0) -> np.ndarray:
    """Normalised histogram (bins,) of surface point-pair distances / R over [0, sqrt 3]; sums to 1.

    Points are uniform by area (``trimesh.sample``), deterministic by seed.
    """
    rng = np.random.default_rng(seed)
    points, _ = trimesh.sample.sample_surface(mesh, 2 * pairs, seed=rng)
    points = np.asarray(points, dtype=float).reshape(2, pairs, 3)
    dist = np.linalg.norm(points[0] - points[1], axis=1) / float(mesh.extents.max())
    hist, _ = np.histogram(dist, bins=bins, range=(0.0, np.sqrt(3.0)))
    return hist / hist.sum()

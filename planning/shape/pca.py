"""Principal component analysis by SVD, with a deterministic sign per component.

Written here (a few lines of numpy) rather than pulling in scikit-learn for
one estimator. Signs are fixed so that each component's largest-magnitude
loading is positive: refitting on the same data gives the same projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PCA:
    """mean (d,), components (k, d) orthonormal rows, explained_variance (k,); n_output >= k:
    projections are zero-padded to n_output dimensions when fewer samples than that were fitted."""

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    n_output: int

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Projections (N, n_output) of features x (N, d)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        out = np.zeros((len(x), self.n_output))
        out[:, :len(self.components)] = (x - self.mean) @ self.components.T
        return out


def fit_pca(x: np.ndarray, n_components: int) -> PCA:
    """PCA of samples x (N, d) keeping min(n_components, N - 1, d) components (zero-padded on output)."""
    x = np.asarray(x, dtype=float)
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    k = max(1, min(n_components, len(x) - 1, x.shape[1]))
    vt = vt[:k]
    flip = np.sign(vt[np.arange(k), np.abs(vt).argmax(axis=1)])
    return PCA(mean, vt * flip[:, None], s[:k] ** 2 / max(len(x) - 1, 1), n_components)

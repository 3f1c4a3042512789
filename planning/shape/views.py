"""Multi-view depth renders of an object on a viewing sphere (Section IV-B.3).

Cameras look at the origin of the principal frame (the bounding-box centre)
from azimuths theta_i = 2 pi i / n_azimuth and the given elevations, at
radii r = f R for each factor f (default R and 2R), R the largest
bounding-box side. Each camera's field of view just holds the bounding
sphere, so an object fills its images whatever its size; the radius only
changes the perspective. A pixel stores nearness in [0, 1]: 1 at the front
of the bounding sphere, falling linearly to 0 at its back; background is 0.

Rays are cast with Embree (``trimesh.ray.ray_pyembree``), about 5 million
rays per second on one core, so 36 views of 32 x 32 pixels take a few
milliseconds. ``render_views_reference`` casts the same rays with trimesh's
pure-numpy triangle intersector, for tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector
from trimesh.ray.ray_triangle import RayMeshIntersector as ReferenceIntersector


@dataclass(frozen=True)
class ViewConfig:
    """n_azimuth cameras around z per elevation (degrees) per radius factor; square images of
    image_size pixels."""

    n_azimuth: int = 6
    elevations: tuple[float, ...] = (-45.0, 0.0, 45.0)
    radius_factors: tuple[float, ...] = (1.0, 2.0)
    image_size: int = 32

    def __post_init__(self) -> None:
        if self.n_azimuth < 1 or self.image_size < 8:
            raise ValueError("views need n_azimuth >= 1 and image_size >= 8")
        if not self.elevations or any(abs(e) >= 90.0 for e in self.elevations):
            raise ValueError(f"elevations must lie strictly between -90 and 90 degrees, got {self.elevations}")
        if not self.radius_factors or min(self.radius_factors) < 0.9:
            # Below ~0.87 R a camera can sit inside the bounding sphere.
            raise ValueError(f"radius factors must be at least 0.9, got {self.radius_factors}")

    @property
    def n_views(self) -> int:
        return self.n_azimuth * len(self.elevations) * len(self.radius_factors)


def camera_directions(config: ViewConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (V, 3) from the object centre to each camera and each camera's radius
    factor (V,), ordered radius-major, then elevation, then azimuth."""
    theta = 2.0 * np.pi * np.arange(config.n_azimuth) / config.n_azimuth
    phi = np.deg2rad(np.asarray(config.elevations, dtype=float))
    t, p = np.meshgrid(theta, phi)
    dirs = np.stack([np.cos(p) * np.cos(t), np.cos(p) * np.sin(t), np.sin(p)], axis=-1).reshape(-1, 3)
    factors = np.repeat(np.asarray(config.radius_factors, dtype=float), len(dirs))
    return np.tile(dirs, (len(config.radius_factors), 1)), factors


def view_rays(mesh: trimesh.Trimesh, config: ViewConfig):
    """Rays of every pixel of every view: origins (V*H*W, 3), unit directions (V*H*W, 3), and
    per ray the near and far distances (V*H*W,) of the bounding sphere, in metres."""
    lo, hi = mesh.bounds
    centre = 0.5 * (lo + hi)
    big_r = float((hi - lo).max())
    sphere = 0.5 * float(np.linalg.norm(hi - lo))
    dirs, factors = camera_directions(config)
    dist = factors * big_r                                          # (V,)
    half = np.arcsin(np.minimum(sphere / dist, 0.999))
    forward = -dirs
    up_hint = np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    up = np.cross(right, forward)
    n = config.image_size
    s = (np.arange(n) + 0.5) / n * 2.0 - 1.0                       # pixel centres in (-1, 1)
    u, v = np.meshgrid(s, -s)                                       # row 0 is the top of the image
    tan = np.tan(half)[:, None, None, None]
    ray = (forward[:, None, None, :] + tan * (u[None, ..., None] * right[:, None, None, :]
                                              + v[None, ..., None] * up[:, None, None, :]))
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    origins = np.broadcast_to((centre + dirs * dist[:, None])[:, None, None, :], ray.shape)
    near = np.broadcast_to((dist - sphere)[:, None, None], ray.shape[:-1])
    return (origins.reshape(-1, 3), ray.reshape(-1, 3), near.reshape(-1), 2.0 * sphere)


def _render(mesh: trimesh.Trimesh, config: ViewConfig, intersector) -> np.ndarray:
    origins, dirs, near, depth_range = view_rays(mesh, config)
    locations, index_ray, _ = intersector.intersects_location(origins, dirs, multiple_hits=False)
    t = np.full(len(origins), np.inf)
    np.minimum.at(t, index_ray, np.einsum("ij,ij->i", locations - origins[index_ray], dirs[index_ray]))
    image = np.where(np.isfinite(t), 1.0 - (t - near) / depth_range, 0.0)
    n = config.image_size
    return np.clip(image, 0.0, 1.0).reshape(config.n_views, n, n).astype(np.float32)


def render_views(mesh: trimesh.Trimesh, config: ViewConfig = ViewConfig()) -> np.ndarray:
    """Depth images (V, S, S) float32 in [0, 1] of a mesh (m, principal frame), S = image_size."""
    return _render(mesh, config, RayMeshIntersector(mesh))


def render_views_reference(mesh: trimesh.Trimesh, config: ViewConfig = ViewConfig()) -> np.ndarray:
    """The same images as :func:`render_views` with trimesh's pure-numpy intersector (slow)."""
    return _render(mesh, config, ReferenceIntersector(mesh))


def quantise(images: np.ndarray) -> np.ndarray:
    """Images in [0, 1] as uint8 (the stored form); :func:`dequantise` inverts it to 1/255."""
    return np.round(np.clip(images, 0.0, 1.0) * 255.0).astype(np.uint8)


def dequantise(images: np.ndarray) -> np.ndarray:
    return images.astype(np.float32) / 255.0

"""Shared fixtures: small prepared objects (built once per session)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from experiments.run.objects import pybullet_data_path
from planning.mesh import PrepareConfig, prepare_file, prepare_mesh
from planning.sdf import SdfConfig

COARSE = PrepareConfig(sdf=SdfConfig(resolution=40))


@pytest.fixture(scope="session")
def box():
    """A 40 x 50 x 80 mm box; in its principal frame x is the 40 mm side, z the 80 mm side."""
    return prepare_mesh(trimesh.creation.box((0.05, 0.04, 0.08)), "box", COARSE)


@pytest.fixture(scope="session")
def sphere():
    """A sphere of radius 30 mm."""
    return prepare_mesh(trimesh.creation.icosphere(subdivisions=4, radius=0.03), "sphere", COARSE)


@pytest.fixture(scope="session")
def bunny():
    """The Stanford bunny from pybullet_data, scaled to 143 mm tall, at the default SDF resolution."""
    return prepare_file(pybullet_data_path() / "bunny.obj", "bunny", PrepareConfig(scale=0.075))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

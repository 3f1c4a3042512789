"""Friction calibration: in both engines a block on a tilted finger pad slips at atan(mu), within 3 degrees.

Each engine combines two bodies' coefficients its own way (MuJoCo: the
higher-priority geom's, Bullet: the product); the engines set them so that
the object-finger coefficient is the draw's. A wrong rule (e.g. MuJoCo's
default max with a finger friction of 1, or Bullet's product with an
object friction left at its default) moves the slip angle by far more.
"""

from __future__ import annotations

import math

import pytest

from sim.assets import collision_assets
from sim.calibration import calibration_block, slide_distance
from sim.config import SimConfig
from sim.gripper_profiles import load_gripper
from sim.session import make_engine

TOLERANCE_DEG = 3.0


@pytest.fixture(scope="module")
def block_setup(tmp_path_factory):
    spec = load_gripper("pr2")
    block = calibration_block(spec)
    return spec, block, collision_assets(block, tmp_path_factory.mktemp("collision"))


@pytest.mark.parametrize("engine_name", ["mujoco", "pybullet"])
@pytest.mark.parametrize("mu", [0.2, 0.5, 0.8])
def test_block_slips_at_atan_mu(block_setup, engine_name, mu):
    spec, block, assets = block_setup
    engine = make_engine(engine_name, block, assets, spec, SimConfig())
    try:
        critical = math.degrees(math.atan(mu))
        below = slide_distance(engine, spec, block, mu, math.radians(critical - TOLERANCE_DEG))
        above = slide_distance(engine, spec, block, mu, math.radians(critical + TOLERANCE_DEG))
    finally:
        engine.close()
    assert below < 0.002, f"slid {below * 1e3:.2f} mm at {critical - TOLERANCE_DEG:.1f} deg"
    assert above > 0.010, f"slid only {above * 1e3:.2f} mm at {critical + TOLERANCE_DEG:.1f} deg"

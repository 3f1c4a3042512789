"""Every contact-settings variant a config declares changes what the engine simulates (its compiled model
and options after the same reset), and condim 6 comes with a real rolling friction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from experiments.run.config import apply_overrides, build, load_toml
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.gripper_profiles import load_gripper
from sim.session import ENGINES, make_engine

CONFIG = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "contact_settings.toml"


def _variants():
    sim = load_toml(CONFIG)["simulation"]
    base = dict(sim.get("settings", {}))
    out = []
    for variant in sim.get("variants", []):
        for engine in variant.get("engines") or ENGINES:
            changed = build(SimConfig, apply_overrides(base, variant["set"]))
            out.append(pytest.param(engine, build(SimConfig, base), changed, id=f"{variant['name']}-{engine}"))
    return out


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    obj = prepare_mesh(trimesh.creation.box((0.04, 0.04, 0.04)), "cube", PrepareConfig(sdf=SdfConfig(resolution=24)))
    return obj, collision_assets(obj, tmp_path_factory.mktemp("collision"))


def _fingerprint(engine: str, config: SimConfig, cube) -> str:
    obj, assets = cube
    e = make_engine(engine, obj, assets, load_gripper(config.gripper), config)
    try:
        e.reset(np.eye(4), np.eye(4), 0.5, 20.0)
        return e.fingerprint()
    finally:
        e.close()


def test_the_config_declares_variants():
    assert len(_variants()) >= 8


@pytest.mark.parametrize("engine, default, variant", _variants())
def test_each_declared_variant_changes_the_model(engine, default, variant, cube):
    assert variant != default
    assert _fingerprint(engine, variant, cube) != _fingerprint(engine, default, cube)


@pytest.mark.parametrize("engine", ENGINES)
def test_the_fingerprint_sees_friction_and_grip_force_and_nothing_else(engine, cube):
    obj, assets = cube
    e = make_engine(engine, obj, assets, load_gripper("pr2"), SimConfig())
    try:
        prints = []
        for mu, force in ((0.5, 20.0), (0.5, 20.0), (0.6, 20.0), (0.5, 30.0)):
            e.reset(np.eye(4), np.eye(4), mu, force)
            prints.append(e.fingerprint())
    finally:
        e.close()
    assert prints[0] == prints[1] and len(set(prints)) == 3


def test_condim_6_has_rolling_friction(cube):
    obj, assets = cube
    config = build(SimConfig, {"pads": {"model": "box"}, "mujoco": {"condim": 6}})
    e = make_engine("mujoco", obj, assets, load_gripper("pr2"), config)
    try:
        e.reset(np.eye(4), np.eye(4), 0.5, 20.0)
        friction = e.model.geom_friction[e._object_geoms]
        assert (e.model.geom_condim[e._object_geoms] == 6).all()
        # Rolling friction a / 4 = 1.25 mm at the 5 mm patch; torsional (2/3) mu a.
        np.testing.assert_allclose(friction[:, 2], 0.00125)
        np.testing.assert_allclose(friction[:, 1], 2 / 3 * 0.5 * 0.005)
    finally:
        e.close()


def test_grid_cells_carry_torsion_and_rolling_through_every_pair(cube):
    obj, assets = cube
    spec = load_gripper("pr2")
    for torsion, rolling, condim in (("none", "none", 3), ("cell", "none", 4), ("cell", "cell", 6)):
        config = build(SimConfig, {"pads": {"model": "grid", "torsion": torsion, "rolling": rolling}})
        e = make_engine("mujoco", obj, assets, spec, config)
        try:
            e.reset(np.eye(4), np.eye(4), 0.5, 20.0)
            m = e.model
            # One pair per sphere and piece (27 spheres a pad), and no dynamic sphere contacts beside them.
            assert m.npair == 54 * len(assets.piece_paths) and (m.pair_dim == condim).all()
            spheres = [m.geom(f"pad{k}_g{i}").id for k in (0, 1) for i in range(27)]
            assert (m.geom_contype[spheres] == 0).all() and (m.geom_conaffinity[spheres] == 0).all()
            arm = 0.5 * spec.grid_cell_arm(config.pads) if torsion == "cell" else 0.0
            roll = min(0.022 / 3, 0.0055) / 6 if rolling == "cell" else 0.0
            np.testing.assert_allclose(m.pair_friction, [[0.5, 0.5, arm, roll, roll]] * m.npair)
            np.testing.assert_allclose(m.pair_solreffriction, [[0.008, 1.0]] * m.npair)
        finally:
            e.close()

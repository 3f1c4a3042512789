"""The simulator's fingertip option: rigid spheres on the jaw line give one point contact per finger (the
analytic model's contacts), hold by friction like the pads, and leave the default pads untouched."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from experiments.pipeline.simulate import SimulationConfig, variant_configs
from experiments.run.config import ConfigError
from planning.grasp import GraspSet
from planning.grip import GripForce
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.gripper import GripperError
from sim.gripper_profiles import load_gripper
from sim.session import open_session
from sim.trial import DROPPED, HELD

ENGINES = ["mujoco", "pybullet"]
I4 = np.eye(4)
SPHERES = SimConfig(fingertips="spheres")
# Top-down across the box's 40 mm faces (x), the jaw line 10 mm below its top (z = 0.03 in its frame).
GRASP = GraspSet(np.array([[0.0, 0.0, 0.03]]), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, -1.0]]), 0.10)[0]


@pytest.fixture(scope="module")
def steel_box():
    """40 x 50 x 80 mm at 8000 kg/m^3: 1.28 kg, m (g + a) = 13.9 N with the lift's acceleration."""
    return prepare_mesh(trimesh.creation.box((0.05, 0.04, 0.08)), "steel_box",
                        PrepareConfig(density=8000.0, sdf=SdfConfig(resolution=24)))


@pytest.fixture(scope="module")
def assets(steel_box, tmp_path_factory):
    return collision_assets(steel_box, tmp_path_factory.mktemp("collision"))


def _contacts_while_held(session, friction):
    """The trial's outcome and the contacts (object-frame points (n, 3), finger (n,)) at the end of the hold."""
    seen = {}

    def hook(engine, t, phase, state):
        if phase == "hold":
            points, finger = engine.contacts()
            local = (points - state.object_pose[:3, 3]) @ state.object_pose[:3, :3]
            seen["last"] = (local, finger)

    outcome = session.run(GRASP, I4, I4, friction, on_tick=hook)
    return outcome, seen.get("last")


@pytest.mark.parametrize("engine", ENGINES)
def test_spheres_touch_the_box_at_one_point_per_finger_on_the_jaw_line(engine, steel_box, assets):
    with open_session(engine, steel_box, assets, SPHERES, friction_mean=0.5) as s:
        outcome, (points, finger) = _contacts_while_held(s, 0.5)
    assert outcome.outcome == HELD, outcome
    assert sorted(finger.tolist()) == [0, 1]                      # exactly one point per finger, none on the palm
    # On the box's faces x = -/+ 20 mm (Bullet's hulls touch 1 mm out), at the jaw line: y = 0, z = 30 mm.
    for k, side in ((0, -1.0), (1, 1.0)):
        p = points[finger == k][0]
        assert side * p[0] == pytest.approx(0.020, abs=0.0015)
        assert p[1] == pytest.approx(0.0, abs=5e-4) and p[2] == pytest.approx(0.03, abs=1e-3)
    # The pads, for contrast, touch the face over a patch: several points per finger spread over it.
    with open_session(engine, steel_box, assets, SimConfig(), friction_mean=0.5) as s:
        outcome, (points, finger) = _contacts_while_held(s, 0.5)
    assert outcome.outcome == HELD
    for k in (0, 1):
        assert (finger == k).sum() >= 2 and np.ptp(points[finger == k][:, 1]) > 0.01


@pytest.mark.parametrize("engine", ENGINES)
def test_spheres_hold_by_friction_with_enough_grip_and_drop_without(engine, steel_box, assets):
    # Relative grip: 1.5 m g / (2 * 0.5) = 18.8 N per finger; held when 2 * 18.8 * mu > 13.9 N, mu > 0.37.
    with open_session(engine, steel_box, assets, SPHERES, friction_mean=0.5) as s:
        held = s.run(GRASP, I4, I4, 0.5)
        slipped = s.run(GRASP, I4, I4, 0.3)
    assert held.outcome == HELD and held.slip_max < 0.005 and held.rotation_max < math.radians(2), held
    assert held.closed_gap == pytest.approx(0.040, abs=0.003)
    assert slipped.outcome == DROPPED, slipped
    # Absolute grip at mu = 0.5: 2 F mu against 13.9 N, so 10 N per finger drops it and 20 N holds it.
    for force, expected in ((10.0, DROPPED), (20.0, HELD)):
        with open_session(engine, steel_box, assets, SPHERES, grip=GripForce(mode="absolute", force=force)) as s:
            assert s.run(GRASP, I4, I4, 0.5).outcome == expected, force


@pytest.mark.parametrize("engine", ENGINES)
def test_pads_are_the_default_and_the_radius_does_not_touch_them(engine, steel_box, assets):
    outcomes, prints = [], []
    for config in (SimConfig(), SimConfig(fingertips="pads", fingertip_radius=0.002), SPHERES):
        with open_session(engine, steel_box, assets, config, friction_mean=0.5) as s:
            outcomes.append(s.run(GRASP, I4, I4, 0.45))
            prints.append(s.engine.fingerprint())
    assert SimConfig().fingertips == "pads"
    assert prints[0] == prints[1] != prints[2]
    assert outcomes[0] == outcomes[1]                                # bit for bit: every field of the trial


def test_bad_fingertip_settings_are_refused_with_the_key(steel_box, assets):
    with pytest.raises(ValueError, match="fingertips must be one of 'pads', 'spheres', got 'knife'"):
        SimConfig(fingertips="knife")
    with pytest.raises(ValueError, match="fingertip_radius must be positive"):
        SimConfig(fingertips="spheres", fingertip_radius=0.0)
    # The PR2 pads are 8 mm thick: a sphere of radius 5 mm does not fit in the box the planner checks.
    with pytest.raises(GripperError, match=r"radius 5 mm does not fit in its pad's box \(at most 4 mm"):
        load_gripper("pr2").finger_parts(0, "spheres", 0.005)
    with pytest.raises(GripperError, match="does not fit"):
        with open_session("mujoco", steel_box, assets, SimConfig(fingertips="spheres", fingertip_radius=0.005),
                          friction_mean=0.5):
            pass
    with pytest.raises(ConfigError, match="fingertip_radius: gripper 'pr2': a fingertip sphere of radius 5 mm"):
        variant_configs(SimulationConfig(settings=SimConfig(fingertips="spheres", fingertip_radius=0.005)))
    assert len(variant_configs(SimulationConfig(settings=SimConfig(fingertips="spheres")))) == 2

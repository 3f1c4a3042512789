"""Grippers from robot files: the Franka hand from pybullet_data's panda.urdf as a profile for the planner and
both engines; URDFs that are not parallel grippers are refused with the reason."""

from __future__ import annotations

import math

import numpy as np
import pybullet_data
import pytest
import trimesh

from planning.approach import gripper_boxes
from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.gripper import GripperError
from sim.gripper_profiles import load_gripper
from sim.robot_gripper import inset_convex
from sim.session import open_session
from sim.trial import DROPPED, HELD

ENGINES = ["mujoco", "pybullet"]
I4 = np.eye(4)
FRANKA = "franka_panda_urdf"
PANDA = f"{pybullet_data.getDataPath()}/franka_panda"


@pytest.fixture(scope="module")
def franka():
    return load_gripper(FRANKA)


def test_the_franka_profile_reads_the_hand_from_the_urdf(franka):
    # The joints' limits (0 to 40 mm each) less the fingers' collision meshes: the Franka hand's 80 mm.
    assert franka.max_opening == pytest.approx(0.080, abs=5e-4)
    assert franka.robot.links == ("panda_hand", "panda_rightfinger", "panda_leftfinger")
    assert (franka.palm_mass, franka.finger_mass) == (0.81, 0.1)                 # the links' <inertial><mass>
    assert (franka.grip_force, franka.closing_speed) == (70.0, 0.05)             # the profile's, not the URDF's
    # The fingertip pads: about 17 x 18 x 23 mm (the finger's rubber pad), the grasp centre on them.
    assert franka.pad_size == pytest.approx((0.0168, 0.0181, 0.0231), abs=1e-3)
    assert 0 < franka.palm_clearance < franka.pad_size[2]
    # A .urdf path by itself finds the same hand (its first prismatic joint opens +x; no tcp: the pads' middle).
    plain = load_gripper(f"{PANDA}/panda.urdf")
    assert plain.max_opening == pytest.approx(franka.max_opening)
    assert (plain.grip_force, plain.closing_speed) == (20.0, 0.2)               # the URDF's effort and velocity


def _franka_meshes_in_the_gripper_frame(opening_per_finger: float) -> list[np.ndarray]:
    """The URDF's collision meshes (hand, both fingers open) placed by hand from panda.urdf, in the gripper
    frame: x along the left finger's opening (hand +y), z the hand's z, the origin at panda_grasptarget
    (105 mm along z). An independent reading of the file, to check the profile's boxes against."""
    to_gripper = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # rows: gripper x, y, z in hand
    tcp = np.array([0.0, 0.0, 0.105])
    hand = trimesh.load(f"{PANDA}/meshes/collision/hand.obj", force="mesh").vertices
    finger = trimesh.load(f"{PANDA}/meshes/collision/finger.obj", force="mesh").vertices
    left = finger + [0.0, opening_per_finger, 0.0584]
    right = finger * [-1.0, -1.0, 1.0] + [0.0, -opening_per_finger, 0.0584]           # rpy 0 0 pi
    return [(v - tcp) @ to_gripper.T for v in (hand, left, right)]


def _inside(points, centres, halves, tol=1e-6):
    lo, hi = centres - halves - tol, centres + halves + tol
    return ((points[:, None, :] >= lo[None]) & (points[:, None, :] <= hi[None])).all(axis=2).any(axis=1)


def test_the_planners_boxes_contain_the_hand_the_engines_simulate(franka):
    centres, halves = gripper_boxes(franka.max_opening, franka.jaw_geometry().at_pose())
    hand, left, right = _franka_meshes_in_the_gripper_frame(0.04)
    for name, v in (("hand", hand), ("left finger", left), ("right finger", right)):
        assert _inside(v, centres, halves).all(), name
    # Every engine piece, palm and fingers at their open positions.
    pieces = list(franka.robot.palm_pieces) + [p + franka.pad_center(k) for k in (0, 1)
                                                 for p in franka.robot.finger_pieces[k]]
    for p in pieces:
        assert _inside(p, centres, halves).all()
    # The fingers' boxes start at the opening: nothing of them between x = -40 and +40 mm near the jaw line.
    near_jaws = np.abs(centres[:, 2]) < halves[:, 2]
    inner = np.min(np.abs(centres[near_jaws, 0]) - halves[near_jaws, 0])
    assert inner == pytest.approx(0.5 * franka.max_opening, abs=1e-4)
    # The left finger (x > 0) opens along +x: its mesh's innermost point is the pad face at half the opening.
    assert left[:, 0].min() == pytest.approx(0.5 * franka.max_opening, abs=1e-6)
    assert right[:, 0].max() == pytest.approx(-0.5 * franka.max_opening, abs=1e-6)


def test_an_inset_piece_grown_by_the_margin_is_the_piece():
    box = trimesh.creation.box((0.04, 0.02, 0.01)).vertices
    inset, depth = inset_convex(box, 0.001)
    assert depth == pytest.approx(0.001)
    np.testing.assert_allclose(np.ptp(inset, axis=0), [0.038, 0.018, 0.008], atol=1e-9)
    # A slab 1.2 mm thick along z keeps 0.45 of its thickness on each z face; across it moves the full depth.
    thin, depth = inset_convex(trimesh.creation.box((0.04, 0.02, 0.0012)).vertices, 0.001)
    np.testing.assert_allclose(np.ptp(thin, axis=0), [0.038, 0.018, 0.0012 * 0.1], atol=1e-9)
    assert depth == pytest.approx(0.00054)
    # A wall 1.5 mm thick across (an object's convex piece of a thin-walled tube) cannot move 1 mm in from both
    # sides: every face moves half its inradius, 0.375 mm, instead of the program failing.
    wall, depth = inset_convex(trimesh.creation.box((0.0015, 0.03, 0.02)).vertices, 0.001)
    assert depth == pytest.approx(0.000375)
    np.testing.assert_allclose(np.ptp(wall, axis=0), [0.00075, 0.02925, 0.01925], atol=1e-9)


@pytest.fixture(scope="module")
def objects(franka, tmp_path_factory):
    """A 40 x 50 x 80 mm box and a 50 mm cylinder, 100 mm tall, of 1000 kg/m^3, for the Franka's 80 mm opening."""
    config = PrepareConfig(density=1000.0, gripper_width=franka.max_opening, sdf=SdfConfig(resolution=24))
    cache = tmp_path_factory.mktemp("collision")
    out = {}
    for name, mesh in (("box", trimesh.creation.box((0.05, 0.04, 0.08))),
                       ("cylinder", trimesh.creation.cylinder(radius=0.025, height=0.10, sections=48))):
        obj = prepare_mesh(mesh, name, config)
        out[name] = (obj, collision_assets(obj, cache))
    return out


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("name, across", [("box", 0.040), ("cylinder", 0.050)])
def test_the_franka_holds_a_box_and_a_cylinder_in_both_engines(engine, name, across, franka, objects):
    obj, assets = objects[name]
    # Top-down across x, the jaw line 20 mm below the top; relative grip 1.5 m g / (2 * 0.5) = 2.4 to 2.9 N.
    grasp = GraspSet(np.array([[0.0, 0.0, 0.5 * obj.extents[2] - 0.02]]), np.array([[1.0, 0.0, 0.0]]),
                     np.array([[0.0, 0.0, -1.0]]), franka.max_opening)[0]
    with open_session(engine, obj, assets, SimConfig(gripper=FRANKA), friction_mean=0.5) as s:
        held = s.run(grasp, I4, I4, 0.5)
        dropped = s.run(grasp, I4, I4, 0.1)                    # 2 F mu = 0.2 m g x 1.5: it cannot carry it
    assert held.outcome == HELD and held.slip_max < 0.005 and held.rotation_max < math.radians(3), held
    assert held.start_overlap == 0.0 and not held.approach_contact
    # The pads close on the object's width (Bullet's object hulls touch 1 mm out on each side).
    assert across - 5e-4 < held.closed_gap < across + 2.5e-3
    assert dropped.outcome == DROPPED, dropped


def _write_urdf(path, joints: str):
    path.write_text(f"""<robot name="claw">
  <link name="hand"><inertial><mass value="0.5"/></inertial>
    <collision><geometry><box size="0.1 0.03 0.03"/></geometry></collision></link>
  <link name="a"><inertial><mass value="0.05"/></inertial>
    <collision><origin xyz="0 0 0.04"/><geometry><box size="0.01 0.02 0.05"/></geometry></collision></link>
  <link name="b"><inertial><mass value="0.05"/></inertial>
    <collision><origin xyz="0 0 0.04"/><geometry><box size="0.01 0.02 0.05"/></geometry></collision></link>
  {joints}
</robot>""")
    return path


def test_a_urdf_without_prismatic_finger_joints_is_refused(tmp_path):
    revolute = "".join(f"""<joint name="j{k}" type="revolute"><parent link="hand"/><child link="{k}"/>
        <origin xyz="{x} 0 0.015"/><axis xyz="0 1 0"/><limit lower="0" upper="0.5" effort="10" velocity="1"/></joint>"""
                       for k, x in (("a", -0.03), ("b", 0.03)))
    path = _write_urdf(tmp_path / "claw.urdf", revolute)
    with pytest.raises(GripperError, match=r"claw.urdf: expected one link with two prismatic finger joints, found 0"):
        load_gripper(path)
    with pytest.raises(GripperError, match="no such URDF file"):
        load_gripper(tmp_path / "missing.urdf")
    profile = tmp_path / "claw.toml"
    profile.write_text('urdf = "claw.urdf"\nfinger_links = ["a", "b"]\n')
    with pytest.raises(GripperError, match=r"claw.toml: .*finger link 'a' is not the child of a prismatic joint"):
        load_gripper(profile)


def test_a_simple_prismatic_urdf_gives_its_opening(tmp_path):
    # Fingers 10 mm thick at x = -/+ 35 mm open by 10 mm each, closing to touch: an opening of 60 + 20 = 80 mm.
    prismatic = "".join(f"""<joint name="j{k}" type="prismatic"><parent link="hand"/><child link="{k}"/>
        <origin xyz="{x} 0 0.015"/><axis xyz="{s} 0 0"/><limit lower="-0.03" upper="0.01" effort="30" velocity="0.1"/>
        </joint>""" for k, x, s in (("a", 0.035, 1), ("b", -0.035, -1)))
    spec = load_gripper(_write_urdf(tmp_path / "slide.urdf", prismatic))
    assert spec.max_opening == pytest.approx(0.080)
    assert spec.pad_size == pytest.approx((0.010, 0.020, 0.050))
    assert (spec.grip_force, spec.closing_speed, spec.palm_mass, spec.finger_mass) == (30.0, 0.1, 0.5, 0.05)
    # Fingers that cannot close fully are refused.
    short = prismatic.replace('lower="-0.03"', 'lower="-0.02"')
    with pytest.raises(GripperError, match="close to a gap of 20 mm, not to 0"):
        load_gripper(_write_urdf(tmp_path / "short.urdf", short))

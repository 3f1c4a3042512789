"""Pads shorter than the finger (a pad_offset from the palm, a stem behind it) and rounded pads: the spec's
parts, the planner's boxes, both engines' contacts, bad values, and a run end to end with the bundled
franka_tip_pads profile."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import trimesh

from experiments.cli import main
from planning.approach import JawGeometry, clear_of, gripper_boxes
from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.pads import pad_grid
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import PadSettings, SimConfig
from sim.gripper import GripperError
from sim.gripper_profiles import GRIPPER_DIR, load_gripper
from sim.session import open_session
from sim.trial import HELD

ENGINES = ["mujoco", "pybullet"]
I4 = np.eye(4)
# franka_tip_pads: 8 x 18 x 27.5 mm pads 39.5 mm in front of the palm's face, the grasp centre 53 mm in front
# of it, so the pad spans z = -13.5 mm to +14 mm of the gripper frame and the stem z = -53 mm to -13.5 mm.
TIP_PADS = "franka_tip_pads"
PAD_SPAN = (-0.0135, 0.014)


def _profile(tmp_path, extra: str, base: str = "pr2", name: str = "p.toml"):
    path = tmp_path / name
    path.write_text((GRIPPER_DIR / f"{base}.toml").read_text() + extra)
    return path


def test_the_tip_pads_profile_puts_the_pad_at_the_tip_and_the_stem_behind_it():
    spec = load_gripper(TIP_PADS)
    assert spec.pad_span == pytest.approx(PAD_SPAN)
    assert spec.pad_offset + spec.pad_size[2] == pytest.approx(0.067)          # the finger's length
    pad, stem = spec.finger_parts(0)
    centre = spec.pad_center(0)
    assert pad.kind == "box" and centre[2] == pytest.approx(0.00025)          # the pad's middle, (-13.5 + 14) / 2
    # The stem in the gripper frame: z from the palm's face (-53 mm) to the pad (-13.5 mm), x from the pad's
    # back (-48 mm) to 2 mm behind its face (-42 mm; the face is at -40 mm).
    lo, hi = centre + stem.pos - stem.size, centre + stem.pos + stem.size
    assert lo == pytest.approx([-0.048, -0.009, -0.053]) and hi == pytest.approx([-0.042, 0.009, -0.0135])
    mirrored = spec.finger_parts(1)[1]
    assert spec.pad_center(1) + mirrored.pos + mirrored.size == pytest.approx([0.048, 0.009, -0.0135])
    # The finger's mass at one density over pad (3.96 cm^3) and stem (4.266 cm^3): its centre of mass
    # lies between them, nearer the bigger stem.
    inertial = spec.finger_inertial(0)
    share = 4.266 / (3.96 + 4.266)
    assert inertial.mass == pytest.approx(0.015)
    assert inertial.com == pytest.approx((share * stem.pos[0], 0.0, share * stem.pos[2]))


def test_the_planner_boxes_include_the_stem_and_the_pad_boxes_are_the_pad():
    spec = load_gripper(TIP_PADS)
    centres, halves = gripper_boxes(spec.max_opening, spec.jaw_geometry().at_pose())
    assert len(centres) == 5
    assert centres[0] - halves[0] == pytest.approx([-0.048, -0.009, PAD_SPAN[0]])
    assert centres[0] + halves[0] == pytest.approx([-0.040, 0.009, PAD_SPAN[1]])
    assert centres[3] - halves[3] == pytest.approx([-0.048, -0.009, -0.053])
    assert centres[4] + halves[4] == pytest.approx([0.048, 0.009, -0.0135])
    # Swept over the approach, a pad passes in front of its stem: its box reaches back to the palm's face.
    centres, halves = gripper_boxes(spec.max_opening, spec.jaw_geometry(0.06))
    assert centres[0][2] - halves[0][2] == pytest.approx(-0.053)
    # The seated-pad predictor samples the pad face only.
    grid = pad_grid(spec.jaw_geometry(), (3, 5))
    assert grid.z.min() == pytest.approx(PAD_SPAN[0]) and grid.z.max() == pytest.approx(PAD_SPAN[1])
    # A grid pad's spheres lie on the pad, never on the stem.
    points = spec.grid_points(PadSettings(model="grid"))
    assert len(points) and points[:, 1].min() >= PAD_SPAN[0] and points[:, 1].max() <= PAD_SPAN[1]


def test_an_object_where_the_stem_is_is_not_clear():
    spec = load_gripper(TIP_PADS)
    jaws = spec.jaw_geometry().at_pose()
    cube = prepare_mesh(trimesh.creation.box((0.01, 0.01, 0.01)), "cube",
                        PrepareConfig(gripper_width=spec.max_opening, sdf=SdfConfig(resolution=32)))
    axis, approach = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])

    def clear(at):
        # The grasp centre that puts the cube's centre at ``at`` (gripper frame; its axes are the object's).
        return bool(clear_of(cube, -np.asarray(at), axis, approach, spec.max_opening, jaws, 0.0))

    # Centred on the -x stem (x -48 to -42 mm, z -53 to -13.5 mm): 19.5 mm short of the pad, 10 mm off the palm.
    assert not clear([-0.045, 0.0, -0.038])
    # The same cube beyond the finger tips (z 14 mm) or between the fingers is clear.
    assert clear([-0.045, 0.0, 0.025])
    assert clear([0.0, 0.0, -0.038])
    # Without the stem the boxes would miss it: the pads, the palm and the mirrored stem all clear it.
    centres, halves = gripper_boxes(spec.max_opening, jaws)
    lo, hi = np.array([-0.050, -0.005, -0.043]), np.array([-0.040, 0.005, -0.033])
    overlaps = [bool(np.all(c - h < hi) and np.all(c + h > lo)) for c, h in zip(centres, halves)]
    assert overlaps == [False, False, False, True, False]


def test_no_offset_is_the_finger_as_it_always_was(tmp_path):
    spec = load_gripper("pr2")
    explicit = load_gripper(_profile(tmp_path, "pad_offset = 0.0\nstem_recess = 0.003\n"))
    assert spec.box_fingers and explicit.box_fingers
    for k in (0, 1):
        (a,), (b,) = spec.finger_parts(k), explicit.finger_parts(k)
        assert a.kind == b.kind == "box" and np.array_equal(a.pos, b.pos) and np.array_equal(a.size, b.size)
        assert np.array_equal(a.size, [0.004, 0.011, 0.0275])
        assert np.array_equal(spec.pad_center(k), explicit.pad_center(k))
        assert spec.pad_center(k)[2] == 0.055 / 2 - 0.035
        assert spec.finger_inertial(k) == explicit.finger_inertial(k)
    for standoff in (0.0, 0.06):
        for a, b in zip(gripper_boxes(0.1, spec.jaw_geometry(standoff)), gripper_boxes(0.1, JawGeometry(
                approach_standoff=standoff))):
            assert a.shape == (3, 3) and np.array_equal(a, b)
    assert explicit.jaw_geometry() == spec.jaw_geometry()


@pytest.mark.parametrize("extra, problem", [
    ("pad_offset = -0.01\n", "pad_offset must be zero or positive"),
    ("pad_offset = 0.04\n", "palm_clearance 0.035 must put the grasp centre on the pad"),
    ("pad_offset = 0.035\n", "must put the grasp centre on the pad"),
    ("pad_offset = 0.01\nstem_recess = 0.008\n", "stem_recess must be positive and less than the pad's thickness"),
    ("pad_offset = 0.01\nstem_recess = 0.0\n", "stem_recess must be positive"),
    ("pad_radius = 0.01\n", "pad_radius must be at least half the pad's width"),
    ("pad_radius = 0.0115\n", "sets the pad's edges back by"),
    ("pad_offset = 'far'\n", "could not convert"),
])
def test_bad_offsets_and_radii_are_refused_in_one_line(tmp_path, extra, problem):
    path = _profile(tmp_path, extra)
    with pytest.raises(GripperError, match=problem) as err:
        load_gripper(path)
    assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value)


def test_palm_clearance_beyond_the_pad_is_refused(tmp_path):
    path = tmp_path / "long.toml"
    path.write_text((GRIPPER_DIR / f"{TIP_PADS}.toml").read_text().replace("palm_clearance = 0.053",
                                                                             "palm_clearance = 0.07"))
    with pytest.raises(GripperError, match=r"between pad_offset 0.0395 and pad_offset \+ pad length 0.067"):
        load_gripper(path)


@pytest.fixture(scope="module")
def tall_box(tmp_path_factory):
    """30 (x) x 40 x 70 mm: grasped 30 mm below its top, its faces run along the stem for 16.5 mm."""
    obj = prepare_mesh(trimesh.creation.box((0.04, 0.03, 0.07)), "tall_box",
                       PrepareConfig(gripper_width=0.08, sdf=SdfConfig(resolution=24)))
    return obj, collision_assets(obj, tmp_path_factory.mktemp("tall"))


def _held_contacts(engine, obj, assets, gripper, grasp):
    """The trial and the gripper-frame contacts (n, 3) and their fingers (n,) at the end of the hold."""
    seen = {}

    def hook(e, t, phase, state):
        if phase == "hold":
            points, finger = e.contacts()
            seen["last"] = ((points - state.palm_pose[:3, 3]) @ state.palm_pose[:3, :3], finger)

    with open_session(engine, obj, assets, SimConfig(gripper=str(gripper)), friction_mean=0.5) as s:
        outcome = s.run(grasp, I4, I4, 0.5, on_tick=hook)
    return outcome, *seen["last"]


@pytest.mark.parametrize("engine", ENGINES)
def test_an_offset_pad_holds_the_box_on_the_pad_and_the_stem_never_touches(engine, tall_box):
    obj, assets = tall_box
    assert obj.extents == pytest.approx([0.03, 0.04, 0.07])
    grasp = GraspSet(np.array([[0.0, 0.0, 0.005]]), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, -1.0]]),
                     0.08)[0]
    outcome, points, finger = _held_contacts(engine, obj, assets, TIP_PADS, grasp)
    assert outcome.outcome == HELD, outcome
    assert sorted(set(finger.tolist())) == [0, 1]                       # both fingers, never the palm
    # On the box's faces (x = -/+ 15 mm; Bullet's hulls touch 1 mm out), on the pad's span, none on the stem
    # (which the box's faces pass for 16.5 mm, 2 mm away).
    assert np.abs(np.abs(points[:, 0]) - 0.015).max() < 0.0015
    assert points[:, 2].min() >= PAD_SPAN[0] - 1e-4 and points[:, 2].max() <= PAD_SPAN[1] + 1e-4


@pytest.mark.parametrize("engine", ENGINES)
def test_a_grid_pad_on_an_offset_pad_holds_on_the_pad(engine, tall_box):
    obj, assets = tall_box
    pads = PadSettings(model="grid")
    spec = load_gripper(TIP_PADS)
    stem = [p for p in spec.grid_parts(0, pads) if p.name == "stem0"]
    assert len(stem) == 1 and stem[0].collides                      # the stem stays solid beside the grid
    grasp = GraspSet(np.array([[0.0, 0.0, 0.005]]), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, -1.0]]),
                     0.08)[0]
    seen = {}

    def hook(e, t, phase, state):
        if phase == "hold":
            points, _ = e.contacts()
            seen["z"] = ((points - state.palm_pose[:3, 3]) @ state.palm_pose[:3, :3])[:, 2]

    with open_session(engine, obj, assets, SimConfig(gripper=TIP_PADS, pads=pads), friction_mean=0.5) as s:
        outcome = s.run(grasp, I4, I4, 0.5, on_tick=hook)
    assert outcome.outcome == HELD, outcome
    # Every contact is a sphere's, on one of the rows that fit on the pad (z = -5.5, 0, 5.5 and 11 mm: the
    # 2.75 mm spheres every 5.5 mm from the jaw line inside -13.5 to 14 mm), none on the stem.
    rows = np.unique(np.round(spec.grid_points(pads)[:, 1], 6))
    assert rows == pytest.approx([-0.0055, 0.0, 0.0055, 0.011])
    assert np.abs(seen["z"][:, None] - rows[None]).min(axis=1).max() < 1e-4


@pytest.mark.parametrize("engine", ENGINES)
def test_a_rounded_pad_holds_a_box_on_its_crown_line(engine, tmp_path):
    # pr2 pads rounded with a 22 mm radius across their 22 mm width: the edges 2.95 mm behind the crown.
    gripper = _profile(tmp_path, "pad_radius = 0.022\n", name="rounded.toml")
    spec = load_gripper(gripper)
    assert spec.pad_sagitta == pytest.approx(0.022 - np.sqrt(0.022 ** 2 - 0.011 ** 2))
    (pad,) = spec.finger_parts(0)
    assert pad.kind == "mesh" and pad.file.is_file()
    # The planner's pad box bounds the mesh exactly: the crown on the box's inner face, the back on its back.
    assert pad.vertices.min(axis=0) == pytest.approx(-np.asarray(spec.pad_size) / 2)
    assert pad.vertices.max(axis=0) == pytest.approx(np.asarray(spec.pad_size) / 2)
    obj = prepare_mesh(trimesh.creation.box((0.05, 0.04, 0.08)), "box",
                       PrepareConfig(sdf=SdfConfig(resolution=24)))
    assets = collision_assets(obj, tmp_path / "collision")
    # Across the box's 40 mm faces, 10 mm below its top (z = 40 mm in its frame).
    grasp = GraspSet(np.array([[0.0, 0.0, 0.03]]), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, -1.0]]),
                     0.10)[0]
    outcome, points, finger = _held_contacts(engine, obj, assets, gripper, grasp)
    assert outcome.outcome == HELD, outcome
    # The crown line meets each face along x = -/+ 20 mm, y = 0, from the box's top (z = -10 mm) to the
    # pad's tip (z = 55 - 35 = 20 mm); Bullet's contacts lie up to 1 mm out and short of the tip.
    for k, side in ((0, -1.0), (1, 1.0)):
        p = points[finger == k]
        assert len(p) >= 2
        assert np.abs(side * p[:, 0] - 0.020).max() < 0.0015
        assert np.abs(p[:, 1]).max() < 5e-4
        assert p[:, 2].min() == pytest.approx(-0.010, abs=5e-4) and p[:, 2].max() == pytest.approx(0.020, abs=0.0015)
    # The flat pads, for contrast, touch the face across their width.
    _, points, _ = _held_contacts(engine, obj, assets, "pr2", grasp)
    assert np.abs(points[:, 1]).max() > 0.003


def test_label_and_simulate_run_end_to_end_with_the_tip_pads(tmp_path, capsys):
    mesh = tmp_path / "block.stl"
    trimesh.creation.box((0.05, 0.04, 0.07)).export(mesh)
    run = tmp_path / "run"
    assert main(["label", str(mesh), "--out", str(run), "--gripper", TIP_PADS, "--grasps", "3", "--draws", "2",
                 "--set", "prepare.sdf.resolution=24", "--executor", "serial", "--quiet"]) == 0
    assert main(["simulate", str(run), "--engine", "both", "--draws", "2", "--cache", str(tmp_path / "cache"),
                 "--executor", "serial", "--quiet"]) == 0
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["pinned"]["simulation"]["settings"]["gripper"] == TIP_PADS
    assert np.allclose(pd.read_parquet(run / "grasps.parquet").width, 0.08)
    trials = pd.read_parquet(run / "trials.parquet")
    assert len(trials) == 3 * 2 * 2 and set(trials.engine) == {"mujoco", "pybullet"}
    # The draws the label calls clear of the stems, pads and palm start clear in both engines.
    assert "start_in_collision" not in set(trials.outcome)
    assert (trials[trials.gripper_clear].start_overlap == 0).all()
    # A held block sits between the pads across one of its widths, 40 or 50 mm (Bullet's hulls 1 mm out each).
    held = trials[trials.held]
    assert len(held) and all(min(abs(g - 0.040), abs(g - 0.050)) < 0.003 for g in held.closed_gap)

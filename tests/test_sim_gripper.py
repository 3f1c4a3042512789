"""Gripper profiles: the bundled specs, bad profiles, and the width contract with the planner."""

from __future__ import annotations

import pytest

from sim.gripper import GripperError, check_width
from sim.gripper_profiles import available_grippers, load_gripper


def test_bundled_profiles_have_their_openings():
    assert {"pr2", "franka", "robotiq_2f85"} <= set(available_grippers())
    assert load_gripper("pr2").max_opening == pytest.approx(0.10)
    assert load_gripper("franka").max_opening == pytest.approx(0.08)
    assert load_gripper("robotiq_2f85").max_opening == pytest.approx(0.085)


def test_geometry_pads_meet_the_grasp_frame():
    spec = load_gripper("pr2")
    # Open: inner pad faces at -/+ w/2; the palm spans both pads and sits behind them.
    inner0 = spec.pad_center(0)[0] + spec.pad_size[0] / 2
    inner1 = spec.pad_center(1)[0] - spec.pad_size[0] / 2
    assert inner0 == pytest.approx(-0.05) and inner1 == pytest.approx(0.05)
    assert spec.palm_size[0] == pytest.approx(0.10 + 2 * spec.pad_size[0])
    assert spec.palm_center[2] + spec.palm_thickness / 2 == pytest.approx(-spec.palm_clearance)
    # The pads start at the palm's face and reach past the grasp centre.
    assert spec.pad_center(0)[2] - spec.pad_size[2] / 2 == pytest.approx(-spec.palm_clearance)
    assert spec.pad_center(0)[2] + spec.pad_size[2] / 2 > 0.01


@pytest.mark.parametrize("text, problem", [
    ("name = 'x'\nmax_opening = 0.1\n", "missing key"),
    ("name = 'x'\nbogus = 1\n", "unknown key 'bogus'"),
    ("name = [", "not valid TOML"),
])
def test_bad_profiles_name_the_file(tmp_path, text, problem):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(GripperError, match=problem) as err:
        load_gripper(path)
    assert str(path) in str(err.value)


def test_negative_force_is_refused(tmp_path):
    text = (load_gripper.__globals__["GRIPPER_DIR"] / "pr2.toml").read_text().replace("grip_force = 50.0", "grip_force = -1")
    path = tmp_path / "neg.toml"
    path.write_text(text)
    with pytest.raises(GripperError, match="grip_force must be positive"):
        load_gripper(path)


def test_missing_profile_lists_the_bundled_ones():
    with pytest.raises(GripperError, match="pr2"):
        load_gripper("no_such_gripper")


def test_width_mismatch_is_refused():
    spec = load_gripper("franka")
    check_width(spec, 0.08, "labels")
    with pytest.raises(GripperError, match="100.0 mm opening but gripper 'franka' opens 80.0 mm"):
        check_width(spec, 0.10, "labels")

"""Grid pads (sim.config.PadSettings): the lattice's geometry, the contacts each engine makes with it, the
off-centre load a grasp holds against the pads' closed form (planning.limit_surface), light objects at full
force, and the deepest penetration every trial records."""

from __future__ import annotations

import numpy as np
import pytest

from planning.limit_surface import largest_offset
from sim.calibration import TORQUE_BOX, _axes_pose, _Shifted, box_grasp, box_patch, static_hold
from sim.config import PadSettings, SimConfig
from sim.gripper import GripperError
from sim.gripper_profiles import load_gripper
from sim.session import open_session
from sim.trial import HELD

GRID = SimConfig(pads=PadSettings(model="grid"))
ENGINES = ("mujoco", "pybullet")


def test_the_lattice_lies_inside_the_pad_box_on_the_jaw_line():
    spec = load_gripper("pr2")
    pads = PadSettings()
    r = spec.grid_radius(pads)
    points = spec.grid_points(pads)
    assert len(points) == 27 and r == pytest.approx(0.00275)
    _, width, length = spec.pad_size
    assert np.all(np.abs(points[:, 0]) <= 0.5 * width - r + 1e-12)
    assert np.all(points[:, 1] >= -spec.palm_clearance + r - 1e-12)
    assert np.all(points[:, 1] <= length - spec.palm_clearance - r + 1e-12)
    assert any(np.allclose(p, 0.0) for p in points)                      # a sphere on the jaw line
    for finger, sign in ((0, -1.0), (1, 1.0)):
        parts = spec.grid_parts(finger, pads)
        spheres = [p for p in parts if p.kind == "sphere"]
        assert len(spheres) == 27 and all(p.collides for p in spheres)
        assert [p.collides for p in parts if p.kind == "box"] == [False]  # the pad box is drawn only
        # Innermost points on the open pad face, x = -/+ opening / 2 in the gripper frame.
        inner = np.array([spec.pad_center(finger) + p.pos for p in spheres])[:, 0] - sign * r
        np.testing.assert_allclose(inner, sign * 0.5 * spec.max_opening, atol=1e-12)
    with pytest.raises(GripperError, match="stick out"):
        spec.grid_parts(0, PadSettings(radius=0.005))
    with pytest.raises(ValueError, match="pads.model"):
        PadSettings(model="flex")
    with pytest.raises(ValueError, match="pads.columns"):
        PadSettings(columns=0)


@pytest.fixture(scope="module")
def torque_box(tmp_path_factory):
    """The torque test's box, its collision assets and centre-of-mass variants (sim.calibration)."""
    import trimesh
    from planning.mesh import PrepareConfig, prepare_mesh
    from planning.sdf import SdfConfig
    from sim.assets import collision_assets
    folder = tmp_path_factory.mktemp("torque")
    mesh = trimesh.creation.box(TORQUE_BOX)
    box = prepare_mesh(mesh, "torque_box", PrepareConfig(gripper_width=0.10, density=0.4 / mesh.volume,
                                                         sdf=SdfConfig(resolution=32)))
    assets = collision_assets(box, folder / "collision")
    return box, _Shifted(box, assets, folder / "variants")


@pytest.mark.parametrize("engine", ENGINES)
def test_each_sphere_on_the_box_face_makes_one_contact_and_the_box_keeps_its_width(engine, torque_box):
    box, shifted = torque_box
    obj, assets = shifted.at(np.zeros(3), 0.4)
    pose = _axes_pose(box, TORQUE_BOX)
    contacts = {}

    def hook(e, t, phase, s):
        if phase == "close":
            contacts["points"] = e.contacts()

    with open_session(engine, obj, assets, static_hold(GRID), friction_mean=0.5) as s:
        out = s.run(box_grasp("top", 0.10), pose, np.eye(4), 0.5, grip_force=10.0, on_tick=hook)
    assert out.outcome == HELD, out
    points, finger = contacts["points"]
    # The face covers the pad's width and z in [-20, 20] mm: rows -16.5 ... 16.5, three columns, per pad.
    assert np.bincount(finger[finger >= 0], minlength=2).tolist() == [21, 21]
    assert out.closed_gap == pytest.approx(TORQUE_BOX[0], abs=5e-4)          # Bullet's margin is inset away
    assert 0.0 < out.max_penetration < 1e-3


@pytest.mark.parametrize("engine", ENGINES)
def test_clearances_see_the_grid_spheres(engine, torque_box):
    # The open gripper at the identity, fingers up, around the 50 x 200 x 40 mm box laid along world x, y, z:
    # the pad faces (the spheres' innermost points) are 50 - 25 mm from its sides, the palm's face 35 - 20 mm
    # below it. The free travel moves the gripper by these gaps (sim.trial), so a sphere it missed would be
    # driven into the box.
    box, shifted = torque_box
    obj, assets = shifted.at(np.zeros(3), 0.4)
    with open_session(engine, obj, assets, GRID, friction_mean=0.5) as s:
        s.engine.reset(_axes_pose(box, TORQUE_BOX), np.eye(4), 0.5, 5.0)
        got = s.engine.clearances(0.05)
    slack = 2e-3 if engine == "pybullet" else 2e-4           # Bullet reads short by its margins
    assert (got <= np.array([0.025, 0.025, 0.015]) + 1e-4).all(), got
    assert (got >= np.array([0.025, 0.025, 0.015]) - slack).all(), got


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("direction", ["top", "side"])
def test_the_grid_holds_an_off_centre_box_up_to_the_uniform_pressure_limit(engine, direction, torque_box):
    # 3x the holding force: held at 0.85 of the closed form's largest offset, dropped at 1.2 of it (the
    # box pads held 1.9-2.1 of it in MuJoCo).
    box, shifted = torque_box
    spec = load_gripper("pr2")
    patch = box_patch(spec, direction)
    reference = largest_offset(3.0, patch, 1 if direction == "top" else 0)
    centre = 0.0 if direction == "top" else 0.5 * TORQUE_BOX[1] - 0.5 * patch[1]
    pose = _axes_pose(box, TORQUE_BOX, (0.0, centre, 0.0))
    grasp = box_grasp(direction, 0.10)
    force = 3.0 * 0.4 * 9.81 / (2 * 0.5)
    outcomes = []
    for fraction in (0.85, 1.2):
        com = pose[:3, :3].T @ (np.array([0.0, fraction * reference, 0.0]) - pose[:3, 3])
        obj, assets = shifted.at(com, 0.4)
        with open_session(engine, obj, assets, static_hold(GRID), friction_mean=0.5) as s:
            outcomes.append(s.run(grasp, pose, np.eye(4), 0.5, grip_force=force).outcome)
    assert outcomes == [HELD, "dropped"], outcomes


@pytest.mark.parametrize("engine", ENGINES)
def test_from_the_side_at_1_5x_both_engines_drop_the_box_just_past_the_closed_form(engine, torque_box):
    # The tightest row of the torque test: MuJoCo's sliding soft contacts push normal force onto a turning
    # pad's outer spheres, and with the friction directions damped as the normal ones (solref) it still held
    # at 1.1 of the closed form while PyBullet dropped at 0.95 of it.
    box, shifted = torque_box
    patch = box_patch(load_gripper("pr2"), "side")
    reference = largest_offset(1.5, patch, 0)
    pose = _axes_pose(box, TORQUE_BOX, (0.0, 0.5 * TORQUE_BOX[1] - 0.5 * patch[1], 0.0))
    outcomes = []
    for fraction in (0.85, 1.1):
        obj, assets = shifted.at(pose[:3, :3].T @ (np.array([0.0, fraction * reference, 0.0]) - pose[:3, 3]), 0.4)
        with open_session(engine, obj, assets, static_hold(GRID), friction_mean=0.5) as s:
            outcomes.append(s.run(box_grasp("side", 0.10), pose, np.eye(4), 0.5, grip_force=1.5 * 0.4 * 9.81).outcome)
    assert outcomes == [HELD, "dropped"], outcomes


def test_light_objects_take_shorter_bullet_steps():
    from sim.config import BulletSettings
    from sim.pybullet_engine import grid_substeps
    settings = BulletSettings()
    assert [grid_substeps(settings, m) for m in (1.0, 0.010, 0.0099, 0.003, 0.0025, 0.001)] == [1, 1, 2, 2, 2, 4]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("mass", [0.003, 0.010, 0.030])
def test_a_light_cube_at_full_force_is_held_without_sinking_a_millimetre(engine, mass, tmp_path):
    import trimesh
    from planning.mesh import PrepareConfig, prepare_mesh
    from planning.sdf import SdfConfig
    from sim.assets import collision_assets
    side = 0.7 * 0.022
    mesh = trimesh.creation.box((side, side, 1.02 * side))
    cube = prepare_mesh(mesh, "light", PrepareConfig(gripper_width=0.10, density=mass / mesh.volume,
                                                     sdf=SdfConfig(resolution=24)))
    with open_session(engine, cube, collision_assets(cube, tmp_path), static_hold(GRID), friction_mean=0.5) as s:
        out = s.run(box_grasp("top", 0.10), np.eye(4), np.eye(4), 0.5, grip_force=50.0)
    assert out.outcome == HELD, out
    assert out.max_penetration < 1e-3 and out.closed_gap > side - 2e-3, out


def test_max_penetration_is_the_deepest_of_the_trial(torque_box):
    box, shifted = torque_box
    obj, assets = shifted.at(np.zeros(3), 0.4)
    seen = []
    with open_session("mujoco", obj, assets, static_hold(SimConfig()), friction_mean=0.5) as s:
        out = s.run(box_grasp("top", 0.10), _axes_pose(box, TORQUE_BOX), np.eye(4), 0.5, grip_force=20.0,
                    on_tick=lambda e, t, phase, state: seen.append(state.penetration))
    assert out.outcome == HELD
    assert out.max_penetration == pytest.approx(max(seen[1:])) and out.max_penetration > 0


def test_held_offsets_rows_compare_with_the_closed_form(tmp_path):
    from sim.calibration import held_offsets
    rows = held_offsets(("mujoco",), multiples=(3.0,), rated=False, config=GRID, cache_dir=tmp_path,
                            cases=("box top", "light"), resolution=1e-3)
    box, *light = rows
    assert (box.engine, box.case, box.multiple, box.rated) == ("mujoco", "box top", 3.0, False)
    assert box.patch == pytest.approx((0.022, 0.040))
    assert box.reference == pytest.approx(largest_offset(3.0, (0.022, 0.040), 1))
    assert 0.85 <= box.ratio <= 1.15 and box.trials >= 5 and not box.detail, box
    assert [r.mass for r in light] == [0.003, 0.010, 0.030]
    assert all(r.case == "light" and r.rated and r.grip_force == 50.0 and r.outcome == HELD
               and not r.pass_through and r.max_penetration < 1e-3 for r in light), light


def test_calibrate_torque_prints_every_row_with_its_ratio_and_verdict(capsys, tmp_path):
    from experiments.cli import main
    assert main(["calibrate", "--engines", "mujoco", "--directions", "top", "--multiples", "3", "--torque",
                 "--torque-cases", "box top", "twist top", "light",
                 "--set", "pads.model=grid", "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    table = out[out.index("torque test (pads: grid)"):].splitlines()
    lines = {" ".join(line.split()[:3]): line for line in table}
    for key in ("box top 1.5x", "box top 3x", "box top rated", "twist top 1.5x", "twist top 3x"):
        assert key in lines, key
    assert not any(key.startswith(("box side", "cylinder roll")) for key in lines)
    # The twisted cylinder's closed form: uniform pressure along the pads' 22 mm line contact (planning.limit_surface).
    assert float(lines["twist top 1.5x"].split()[5]) == pytest.approx(largest_offset(1.5, (0.022, 0.0), 1) * 1e3,
                                                                     abs=0.01)
    ratio = float(lines["box top 3x"].split()[8])                    # box top 3x force N closed mm mujoco ratio
    assert 0.85 <= ratio <= 1.15 and lines["box top 3x"].rstrip().endswith("yes")
    light = [line for line in table if " g " in line and " mujoco " in line]
    assert len(light) == 3 and all(" held " in line for line in light)

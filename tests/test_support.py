"""The table support: the stable pose, the table under the object, the gripper kept above it, and a box
resting on the table grasped in both engines."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from planning.approach import JawGeometry
from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig
from planning.support import hull_vertices, stable_pose, table_clear, table_heights
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.session import open_session
from sim.trial import DROPPED, HELD, START_IN_COLLISION

I4 = np.eye(4)


@pytest.fixture(scope="module")
def box():
    """40 x 50 x 80 mm, 80 g: on a table it lies on a 50 x 80 face, principal x (40 mm) up."""
    return prepare_mesh(trimesh.creation.box((0.04, 0.05, 0.08)), "box",
                        PrepareConfig(density=500.0, sdf=SdfConfig(resolution=24)))


def test_a_box_rests_on_its_largest_face(box):
    pose = stable_pose(box)
    assert np.allclose(np.abs(pose.rotation[2]), [1.0, 0.0, 0.0], atol=1e-9)        # principal x is world z
    assert np.isclose(np.linalg.det(pose.rotation), 1.0)
    # Either 50 x 80 face: the two most probable of six (trimesh's drop model), 0.246 each.
    assert pose.probability == pytest.approx(0.246, abs=0.001)


def test_the_table_is_under_the_lowest_point_and_the_gripper_above_it(box):
    hull = hull_vertices(box)
    lifted = np.eye(4)
    lifted[:3, 3] = [0.0, 0.0, 0.3]
    turned = lifted.copy()
    turned[:3, :3] = trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])[:3, :3]
    assert np.allclose(table_heights(hull, np.stack([lifted, turned])), [0.3 - 0.04, 0.3 - 0.025])
    jaws = JawGeometry().at_pose()                     # PR2 pads: 55 mm long, their tips 20 mm past the centre
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])          # fingers pointing down
    heights = np.array([0.0, 0.0])
    poses = np.stack([down, down])
    poses[0, 2, 3], poses[1, 2, 3] = 0.022, 0.018      # the pad tips 2 mm above the table, 2 mm into it
    assert table_clear(0.10, jaws, poses, heights, clearance=0.001).tolist() == [True, False]


@pytest.mark.parametrize("engine", ["mujoco", "pybullet"])
def test_a_box_resting_on_a_table_is_grasped_from_above(engine, box, tmp_path):
    # In the stable pose world z is principal x: fingers down along -x, closing across the 50 mm (y).
    top = GraspSet(np.array([[0.005, 0.0, 0.0], [-0.015, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]] * 2),
                   np.array([[-1.0, 0.0, 0.0]] * 2), 0.10)
    with open_session(engine, box, collision_assets(box, tmp_path), SimConfig(), friction_mean=0.5) as s:
        held = s.run(top[0], I4, I4, 0.8, support="table")
        dropped = s.run(top[0], I4, I4, 0.05, support="table")
        low = s.run(top[1], I4, I4, 0.8, support="table")
        floating = s.run(top[1], I4, I4, 0.8)
    assert held.outcome == HELD and held.push_distance < 1e-4 and not held.approach_contact, held
    assert dropped.outcome == DROPPED and dropped.phase == "lift", dropped
    # 25 mm below the top, the pads' tips would reach 5 mm under the table's top: refused; floating, held.
    assert low.outcome == START_IN_COLLISION and "table" in low.detail, low
    assert floating.outcome == HELD, floating


def test_a_run_labels_and_simulates_both_supports_side_by_side(tmp_path, box):
    import pandas as pd

    from experiments.cli import main
    mesh = tmp_path / "box.stl"
    trimesh.creation.box((0.04, 0.05, 0.08)).export(mesh)
    run = tmp_path / "run"
    assert main(["label", str(mesh), "--out", str(run), "--grasps", "16", "--draws", "8", "--executor", "serial",
                 "--quiet", "--set", 'supports=["none", "table"]']) == 0
    predictions = pd.read_parquet(run / "predictions.parquet")
    assert set(predictions.support) == {"none", "table"}
    by = predictions.set_index(["support", "grasp_id"]).sort_index()
    # The table can only take clearance away: grasps low on the box cannot be reached from above it.
    assert (by.loc["table"].p_clear <= by.loc["none"].p_clear + 1e-12).all()
    assert (by.loc["table"].p_clear < by.loc["none"].p_clear).any()
    objects = pd.read_parquet(run / "objects.parquet")
    assert objects.stable_probability.iloc[0] == pytest.approx(0.246, abs=0.001)
    assert main(["simulate", str(run), "--engine", "mujoco", "--draws", "2", "--executor", "serial", "--quiet",
                 "--cache", str(tmp_path / "cache")]) == 0
    trials = pd.read_parquet(run / "trials.parquet")
    assert set(trials.support) == {"none", "table"} and len(trials) == 2 * 16 * 2
    table = trials[trials.support == "table"]
    assert (table.outcome[~table.gripper_clear.astype(bool)] == "start_in_collision").mean() > 0.5

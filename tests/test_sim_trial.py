"""Known-answer trials in both engines: held, dropped, missed, start_in_collision, unstable; determinism."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.noise import NoiseModel, draws_for_grasps
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import ProtocolConfig, SimConfig
from sim.engine import Engine, EngineState
from sim.gripper import GripperError, load_gripper
from sim.session import SimTask, open_session, run_task
from sim.trial import DROPPED, HELD, MISSED, START_IN_COLLISION, UNSTABLE, run_trial

ENGINES = ["mujoco", "pybullet"]
I4 = np.eye(4)


@pytest.fixture(scope="module")
def steel_box():
    """A 40 x 50 x 80 mm box at 8000 kg/m^3 (1.28 kg, 12.6 N): the pr2's 2 x 50 N squeeze holds it
    when 2 * 50 * mu > 12.6 N, i.e. mu > 0.126."""
    mesh = trimesh.creation.box((0.05, 0.04, 0.08))
    return prepare_mesh(mesh, "steel_box", PrepareConfig(density=8000.0, sdf=SdfConfig(resolution=24)))


@pytest.fixture(scope="module")
def box_assets(steel_box, tmp_path_factory):
    return collision_assets(steel_box, tmp_path_factory.mktemp("collision"))


# Top-down grasps across the 40 mm faces (x), fingers pointing down: one on the box, one beside it,
# one whose jaw starts inside it.
GRASPS = GraspSet(np.array([[0.0, 0.0, 0.03], [0.0, 0.08, 0.03], [0.03, 0.0, 0.0]]),
                  np.array([[1.0, 0.0, 0.0]] * 3), np.array([[0.0, 0.0, -1.0]] * 3), 0.10)


@pytest.fixture(scope="module", params=ENGINES)
def session(request, steel_box, box_assets):
    with open_session(request.param, steel_box, box_assets, SimConfig()) as s:
        yield s


def test_box_held_at_high_friction_and_dropped_at_low(session):
    held = session.run(GRASPS[0], I4, I4, 0.8)
    assert held.outcome == HELD, held
    assert held.slip < 0.005 and np.isnan(held.time_of_loss)
    assert held.closed_gap == pytest.approx(0.040, abs=0.003)
    dropped = session.run(GRASPS[0], I4, I4, 0.05)
    assert dropped.outcome == DROPPED, dropped
    assert 0.0 < dropped.time_of_loss < 1.0 and dropped.phase == "lift"


def test_grasp_beside_the_object_is_missed(session):
    out = session.run(GRASPS[1], I4, I4, 0.5)
    assert out.outcome == MISSED and out.phase == "close"
    assert out.closed_gap < 0.002


def test_gripper_starting_inside_is_start_in_collision(session):
    out = session.run(GRASPS[2], I4, I4, 0.5)
    assert out.outcome == START_IN_COLLISION and out.sim_time == 0.0


@pytest.mark.parametrize("depth, expected", [(0.0005, False), (0.003, True)])
def test_start_penetration_is_measured_against_the_true_surface(session, depth, expected):
    # Jaw 1's pad face starts `depth` inside the box's -x face (the box is 40 mm across x).
    grasp = GraspSet(np.array([[-0.02 + 0.05 + depth, 0.0, 0.03]]), np.array([[1.0, 0, 0]]),
                     np.array([[0, 0, -1.0]]), 0.10)[0]
    out = session.run(grasp, I4, I4, 0.5)
    assert (out.outcome == START_IN_COLLISION) == expected, out


def test_pull_and_shake_protocols(steel_box, box_assets):
    for engine in ENGINES:
        for protocol in ("pull", "shake"):
            with open_session(engine, steel_box, box_assets, SimConfig(protocol=protocol)) as s:
                strong = s.run(GRASPS[0], I4, I4, 0.8)
                weak = s.run(GRASPS[0], I4, I4, 0.05)
            assert strong.outcome == HELD, (engine, protocol, strong)
            assert weak.outcome == DROPPED, (engine, protocol, weak)
            assert weak.phase.startswith("pull" if protocol == "pull" else "lift"), weak


def test_same_draw_same_outcome_in_process(session, steel_box):
    noise = NoiseModel()
    draws = draws_for_grasps(noise, 7, steel_box.name, [0], np.arange(4))
    runs = [session.run(GRASPS[0], draws.object_pose[0, i], draws.gripper_offset[0, i], draws.friction[0, i])
            for i in range(4)]
    again = session.run(GRASPS[0], draws.object_pose[0, 2], draws.gripper_offset[0, 2], draws.friction[0, 2])
    np.testing.assert_equal(dataclasses.astuple(again), dataclasses.astuple(runs[2]))


_FRESH = """
import json, sys
import numpy as np, trimesh
from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.noise import NoiseModel, draws_for_grasps
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.session import open_session
engine, cache = sys.argv[1], sys.argv[2]
obj = prepare_mesh(trimesh.creation.box((0.05, 0.04, 0.08)), "steel_box",
                   PrepareConfig(density=8000.0, sdf=SdfConfig(resolution=24)))
g = GraspSet(np.array([[0.0, 0.0, 0.03]]), np.array([[1.0, 0, 0]]), np.array([[0, 0, -1.0]]), 0.10)
d = draws_for_grasps(NoiseModel(), 7, obj.name, [0], [2])
with open_session(engine, obj, collision_assets(obj, cache), SimConfig()) as s:
    o = s.run(g[0], d.object_pose[0, 0], d.gripper_offset[0, 0], d.friction[0, 0])
print(json.dumps([o.outcome, o.slip, o.sim_time]))
"""


@pytest.mark.parametrize("engine", ENGINES)
def test_same_draw_same_outcome_in_a_fresh_process(engine, steel_box, box_assets):
    draws = draws_for_grasps(NoiseModel(), 7, steel_box.name, [0], [2])
    with open_session(engine, steel_box, box_assets, SimConfig()) as s:
        s.run(GRASPS[0], I4, I4, 0.3)           # another trial first: state must not leak
        here = s.run(GRASPS[0], draws.object_pose[0, 0], draws.gripper_offset[0, 0], draws.friction[0, 0])
    cache = box_assets.folder.parent
    out = subprocess.run([sys.executable, "-c", _FRESH, engine, str(cache)], capture_output=True, text=True,
                         check=True)
    outcome, slip, sim_time = json.loads(out.stdout.strip().splitlines()[-1])
    assert outcome == here.outcome and slip == pytest.approx(here.slip, abs=1e-9)
    assert sim_time == pytest.approx(here.sim_time)


def test_blow_up_is_unstable_not_held(steel_box, box_assets, tmp_path):
    # A grip force of 10 MN on 1 g fingers sends MuJoCo's fingers through each other.
    text = (load_gripper.__globals__["GRIPPER_DIR"] / "pr2.toml").read_text()
    text = text.replace("grip_force = 50.0", "grip_force = 1.0e7").replace("finger_mass = 0.05", "finger_mass = 0.001")
    (tmp_path / "brute.toml").write_text(text)
    with open_session("mujoco", steel_box, box_assets, SimConfig(gripper=str(tmp_path / "brute.toml"))) as s:
        out = s.run(GRASPS[0], I4, I4, 0.8)
    assert out.outcome == UNSTABLE and "travel" in out.detail


class _ExplodingEngine(Engine):
    """Holds the object perfectly, then (after ``after`` steps) reports a non-finite or runaway state."""

    name = "fake"
    timestep = 0.01

    def __init__(self, after: int, how: str):
        self.after, self.how, self.steps = after, how, 0
        self.palm = np.eye(4)

    def reset(self, object_pose, gripper_pose, friction):
        self.steps, self.palm = 0, gripper_pose.copy()

    def set_gravity(self, on): pass

    def set_palm_target(self, pose):
        self.palm = pose.copy()

    def set_fingers(self, closing): pass

    def set_object_force(self, force): pass

    def step(self, n):
        self.steps += n

    def state(self):
        velocity = np.zeros(6)
        obj = self.palm.copy()
        if self.steps > self.after:
            if self.how == "nan":
                obj[0, 3] = np.nan
            else:
                velocity[0] = 1e3
        return EngineState(obj, velocity, self.palm.copy(), 0.04, np.array([True, True]), True, 0.0)

    def render(self, *args): raise NotImplementedError

    def close(self): pass


@pytest.mark.parametrize("how", ["nan", "speed"])
def test_protocol_reports_runaway_states_as_unstable(how):
    spec = load_gripper("pr2")
    config = SimConfig(timing=ProtocolConfig(control_period=0.01))
    calm = run_trial(_ExplodingEngine(10 ** 9, how), I4, I4, 0.5, spec, config, 1.0)
    assert calm.outcome == HELD
    out = run_trial(_ExplodingEngine(30, how), I4, I4, 0.5, spec, config, 1.0)
    assert out.outcome == UNSTABLE and out.phase in ("lift", "hold")


def test_width_mismatch_is_refused(steel_box, box_assets):
    with pytest.raises(GripperError, match="franka"):
        open_session("mujoco", steel_box, box_assets, SimConfig(gripper="franka")).__enter__()


def test_run_task_matches_the_session(steel_box, box_assets, tmp_path):
    from planning.mesh import save_prepared
    save_prepared(steel_box, tmp_path / "prepared")
    task = SimTask("mujoco", tmp_path / "prepared", box_assets.folder.parent, SimConfig(), steel_box.name,
                   GRASPS.centers[:1], GRASPS.axes[:1], GRASPS.approaches[:1], 0.10,
                   np.array([0]), np.array([0, 1]), NoiseModel(), 3)
    batch = run_task(task)
    assert batch.outcome.shape == (1, 2)
    draws = draws_for_grasps(NoiseModel(), 3, steel_box.name, [0], [0, 1])
    with open_session("mujoco", steel_box, box_assets, SimConfig()) as s:
        ref = s.run_draws(GRASPS.take([0]), draws)
    np.testing.assert_array_equal(batch.outcome, ref.outcome)
    np.testing.assert_allclose(batch.slip, ref.slip, atol=1e-6, equal_nan=True)

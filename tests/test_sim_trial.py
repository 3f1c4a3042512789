"""Known-answer trials in both engines: held, dropped, missed, start_in_collision, unstable; the approach
phase, the stages, the success bounds, the grip force; determinism."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from planning.grasp import GraspSet
from planning.mesh import PrepareConfig, prepare_mesh
from planning.noise import NoiseModel, draws_for_grasps
from planning.grip import GripForce
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import ProtocolConfig, SimConfig
from sim.engine import Engine, EngineState
from sim.gripper import GripperError
from sim.gripper_profiles import load_gripper
from sim.session import SimTask, TrialBatch, open_session, run_task
from sim.trial import DROPPED, HELD, MISSED, OUTCOMES, STAGES, START_IN_COLLISION, UNSTABLE, Rig, run_trial

ENGINES = ["mujoco", "pybullet"]
I4 = np.eye(4)
MU_MEAN = 0.5
TELEPORT = SimConfig(timing=ProtocolConfig(approach=False))


@pytest.fixture(scope="module")
def steel_box():
    """A 40 x 50 x 80 mm box at 8000 kg/m^3 (1.28 kg, 12.6 N). At the default relative grip force,
    1.5 m g / (2 * 0.5) = 18.8 N per finger, it is held when 2 * 18.8 * mu > 1.28 (9.81 + 1.03) N,
    i.e. mu > 0.37."""
    mesh = trimesh.creation.box((0.05, 0.04, 0.08))
    return prepare_mesh(mesh, "steel_box", PrepareConfig(density=8000.0, sdf=SdfConfig(resolution=24)))


@pytest.fixture(scope="module")
def box_assets(steel_box, tmp_path_factory):
    return collision_assets(steel_box, tmp_path_factory.mktemp("collision"))


# Top-down grasps across the 40 mm faces (x), fingers pointing down: one on the box (10 mm below its top),
# one beside it, one whose -x jaw comes down onto the box's top face during the approach (its pregrasp
# pose, 60 mm up, is clear), and one whose pregrasp pose is inside the box (the grasp is 100 mm below
# the box's centre, so 60 mm back the palm sits in it).
GRASPS = GraspSet(np.array([[0.0, 0.0, 0.03], [0.0, 0.08, 0.03], [0.045, 0.0, 0.0], [0.0, 0.0, -0.10]]),
                  np.array([[1.0, 0.0, 0.0]] * 4), np.array([[0.0, 0.0, -1.0]] * 4), 0.10)


@pytest.fixture(scope="module", params=ENGINES)
def session(request, steel_box, box_assets):
    with open_session(request.param, steel_box, box_assets, SimConfig(), friction_mean=MU_MEAN) as s:
        yield s


def test_box_held_at_high_friction_and_dropped_at_low(session, steel_box):
    held = session.run(GRASPS[0], I4, I4, 0.8)
    assert held.outcome == HELD and held.stage == "held", held
    assert held.slip_max < 0.005 and held.rotation_max < math.radians(2) and np.isnan(held.time_of_loss)
    assert held.closed_gap == pytest.approx(0.040, abs=0.003)
    assert not held.approach_contact and held.push_distance < 1e-4 and held.start_overlap == 0.0
    assert held.grip_force == pytest.approx(GripForce(multiple=1.5).newtons(steel_box.mass.mass, MU_MEAN, 50.0))
    dropped = session.run(GRASPS[0], I4, I4, 0.05)
    assert dropped.outcome == DROPPED and dropped.stage == "closed", dropped
    assert 0.0 < dropped.time_of_loss < 1.0 and dropped.phase == "lift"


def test_a_box_turned_to_rest_on_the_lower_finger_is_carried_at_low_friction(session):
    # The top-down grasp, the whole scene turned 90 degrees about world y: the closing axis is vertical and
    # the box sits on the lower pad, so the lift carries it at a friction that drops it upright.
    x_up = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    assert session.run(GRASPS[0], I4, I4, 0.05).outcome == DROPPED
    turned = session.run(GRASPS[0], I4, I4, 0.05, world=x_up)
    assert turned.outcome == HELD and turned.slip_max < 0.005, turned


def test_holding_depends_on_the_draws_friction(session):
    # The threshold is mu = 1.105 * 0.5 / 1.5 = 0.37 (the lift's acceleration included): 15 % on either side.
    assert session.run(GRASPS[0], I4, I4, 0.31).outcome == DROPPED
    assert session.run(GRASPS[0], I4, I4, 0.43).outcome == HELD


def test_grasp_beside_the_object_is_missed(session):
    out = session.run(GRASPS[1], I4, I4, 0.5)
    assert out.outcome == MISSED and out.phase == "close" and out.stage == "reached"
    assert out.closed_gap < 0.002
    assert not out.approach_contact


def test_pregrasp_inside_the_object_is_start_in_collision(session):
    out = session.run(GRASPS[3], I4, I4, 0.5)
    assert out.outcome == START_IN_COLLISION and out.sim_time == 0.0 and out.stage == "none"


def test_an_approach_that_hits_the_object_pushes_it_and_is_recorded(session):
    out = session.run(GRASPS[2], I4, I4, 0.5)
    assert out.outcome != START_IN_COLLISION and out.start_overlap == 0.0
    assert out.approach_contact
    # The -x pad comes down on the top face 25 mm from the -x edge and drives the box down and away.
    assert out.push_distance > 0.005, out
    assert np.isfinite(out.push_rotation)


@pytest.mark.parametrize("depth, expected", [(0.0005, False), (0.003, True)])
def test_start_penetration_is_measured_against_the_true_surface(steel_box, box_assets, depth, expected):
    # Without the approach (the old protocol): jaw 1's pad face starts `depth` inside the box's -x face.
    grasp = GraspSet(np.array([[-0.02 + 0.05 + depth, 0.0, 0.03]]), np.array([[1.0, 0, 0]]),
                     np.array([[0, 0, -1.0]]), 0.10)[0]
    for engine in ENGINES:
        with open_session(engine, steel_box, box_assets, TELEPORT, friction_mean=MU_MEAN) as s:
            out = s.run(grasp, I4, I4, 0.5)
        assert (out.outcome == START_IN_COLLISION) == expected, (engine, out)
        # The engines' own collision shapes agree (Bullet's margin discounted): the same depth, to 0.6 mm.
        assert out.start_overlap == pytest.approx(depth, abs=6e-4), (engine, out)


def test_teleport_protocol_starts_at_the_grasp(steel_box, box_assets):
    with open_session("mujoco", steel_box, box_assets, TELEPORT, friction_mean=MU_MEAN) as s:
        out = s.run(GRASPS[0], I4, I4, 0.8)
    with open_session("mujoco", steel_box, box_assets, SimConfig(), friction_mean=MU_MEAN) as s:
        approached = s.run(GRASPS[0], I4, I4, 0.8)
    assert out.outcome == approached.outcome == HELD
    # The approach covers 60 mm at 0.1 m/s: 0.6 s more simulated time.
    assert approached.sim_time - out.sim_time == pytest.approx(0.6, abs=0.03)


def test_pull_and_shake_protocols(steel_box, box_assets):
    # At the gripper's full 50 N: the sideways pulls act 30 mm below the grasp centre, and at the relative
    # grip force (18.8 N) their 0.38 N m about the grasp axis turns the box in the pads (in PyBullet).
    for engine in ENGINES:
        for protocol in ("pull", "shake"):
            with open_session(engine, steel_box, box_assets, SimConfig(protocol=protocol),
                              grip=GripForce(mode="absolute")) as s:
                strong = s.run(GRASPS[0], I4, I4, 0.8)
                weak = s.run(GRASPS[0], I4, I4, 0.05)
            assert strong.outcome == HELD, (engine, protocol, strong)
            assert weak.outcome == DROPPED, (engine, protocol, weak)
            assert weak.phase.startswith("pull" if protocol == "pull" else "lift"), weak


def test_grip_force_modes(steel_box, box_assets):
    spec = load_gripper("pr2")
    with open_session("mujoco", steel_box, box_assets, SimConfig(), grip=GripForce(mode="absolute")) as s:
        assert s.grip_force == spec.grip_force
    with open_session("mujoco", steel_box, box_assets, SimConfig(), grip=GripForce(mode="absolute", force=7.0)) as s:
        assert s.grip_force == 7.0 and s.run(GRASPS[0], I4, I4, 0.8).grip_force == 7.0
    with open_session("mujoco", steel_box, box_assets, SimConfig(), grip=GripForce(multiple=3.0),
                      friction_mean=0.2) as s:
        # 3 * 1.28 * 9.81 / 0.4 = 94 N: capped at the gripper's 50 N.
        assert s.grip_force == spec.grip_force
    with pytest.raises(ValueError, match="friction_mean"):
        open_session("mujoco", steel_box, box_assets, SimConfig()).__enter__()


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
with open_session(engine, obj, collision_assets(obj, cache), SimConfig(), friction_mean=0.5) as s:
    o = s.run(g[0], d.object_pose[0, 0], d.gripper_offset[0, 0], d.friction[0, 0])
print(json.dumps([o.outcome, o.slip, o.slip_max, o.push_distance, o.sim_time]))
"""


@pytest.mark.parametrize("engine", ENGINES)
def test_same_draw_same_outcome_in_a_fresh_process(engine, steel_box, box_assets):
    draws = draws_for_grasps(NoiseModel(), 7, steel_box.name, [0], [2])
    with open_session(engine, steel_box, box_assets, SimConfig(), friction_mean=MU_MEAN) as s:
        s.run(GRASPS[2], I4, I4, 0.3)           # another trial first (one that pushes): state must not leak
        here = s.run(GRASPS[0], draws.object_pose[0, 0], draws.gripper_offset[0, 0], draws.friction[0, 0])
    cache = box_assets.folder.parent
    out = subprocess.run([sys.executable, "-c", _FRESH, engine, str(cache)], capture_output=True, text=True,
                         check=True)
    outcome, slip, slip_max, push, sim_time = json.loads(out.stdout.strip().splitlines()[-1])
    assert outcome == here.outcome
    assert [slip, slip_max, push, sim_time] == [here.slip, here.slip_max, here.push_distance, here.sim_time]


def test_blow_up_is_unstable_not_held(steel_box, box_assets, tmp_path):
    # A grip force of 10 MN on 1 g fingers sends MuJoCo's fingers through each other.
    text = (load_gripper.__globals__["GRIPPER_DIR"] / "pr2.toml").read_text()
    text = text.replace("grip_force = 50.0", "grip_force = 1.0e7").replace("finger_mass = 0.05", "finger_mass = 0.001")
    (tmp_path / "brute.toml").write_text(text)
    config = SimConfig(gripper=str(tmp_path / "brute.toml"))
    with open_session("mujoco", steel_box, box_assets, config, grip=GripForce(mode="absolute")) as s:
        out = s.run(GRASPS[0], I4, I4, 0.8)
    assert out.outcome == UNSTABLE and "travel" in out.detail


class _ScriptedEngine(Engine):
    """Holds the object in the palm, then (after ``after`` steps) moves it in the palm frame by ``slip`` m
    along the palm's y and turns it by ``turn`` rad about the palm's x, still touching both pads; or, with
    ``how`` "nan" / "speed", reports a non-finite or runaway state."""

    name = "scripted"
    timestep = 0.01

    def __init__(self, after: int, how: str = "", slip: float = 0.0, turn: float = 0.0, release: int = 10 ** 9):
        self.after, self.how, self.slip, self.turn, self.steps = after, how, slip, turn, 0
        self.release = release
        self.palm = np.eye(4)

    def reset(self, object_pose, gripper_pose, friction, grip_force, table=None):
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
        rel = np.eye(4)
        if self.steps > self.after:
            if self.how == "nan":
                rel[0, 3] = np.nan
            elif self.how == "speed":
                velocity[0] = 1e3
            c, s = math.cos(self.turn), math.sin(self.turn)
            rel[1:3, 1:3] = [[c, -s], [s, c]]
            rel[1, 3] = self.slip
        touching = self.steps <= self.release
        return EngineState(self.palm @ rel, velocity, self.palm.copy(), 0.04, np.array([touching, touching]), touching,
                           0.0)

    def fingerprint(self): return ""

    def render(self, *args): raise NotImplementedError

    def close(self): pass


_CONFIG = SimConfig(timing=ProtocolConfig(control_period=0.01))


def _rig(engine: Engine, clear: bool = True) -> Rig:
    return Rig(engine, load_gripper("pr2"), _CONFIG, 1.0, np.zeros(3), lambda pose: clear)


def _scripted(engine: Engine):
    return run_trial(_rig(engine), I4, I4, 0.5, 10.0)


@pytest.mark.parametrize("how", ["nan", "speed"])
def test_protocol_reports_runaway_states_as_unstable(how):
    calm = _scripted(_ScriptedEngine(10 ** 9, how))
    assert calm.outcome == HELD and calm.stage == "held"
    out = _scripted(_ScriptedEngine(100, how))
    assert out.outcome == UNSTABLE and out.phase in ("lift", "hold") and out.stage == "closed"


def test_an_object_turning_30_degrees_in_the_grip_is_not_held():
    # The scripted engine closes at once; after the 0.6 s approach and the 0.75 s lift the object turns at 1.5 s,
    # early in the final hold.
    turned = _scripted(_ScriptedEngine(150, turn=math.radians(30)))
    assert turned.outcome == DROPPED and "turned 30 deg" in turned.detail, turned
    assert turned.rotation_max == pytest.approx(math.radians(30)) and turned.slip_max == pytest.approx(0.0)
    assert _scripted(_ScriptedEngine(150, turn=math.radians(10))).outcome == HELD


def test_the_nested_criteria_judge_the_same_trial():
    # 10 deg: held by every criterion; 30 deg: dropped (strict), held loose (45 deg) and in the gripper;
    # 60 deg: only in the gripper; let go of just after turning (no contact from step 155): held by none.
    for turn, strict, loose, in_gripper, release in ((10, True, True, True, 10 ** 9), (30, False, True, True, 10 ** 9),
                                                     (60, False, False, True, 10 ** 9), (30, False, False, False, 155)):
        out = _scripted(_ScriptedEngine(150, turn=math.radians(turn), release=release))
        assert (out.outcome == HELD, out.held_loose, out.held_in_gripper) == (strict, loose, in_gripper), (turn, out)
    # A strict loss freezes the strict record (slip, rotation, time and phase of the loss) ...
    turned = _scripted(_ScriptedEngine(150, turn=math.radians(30)))
    assert turned.rotation_max == pytest.approx(math.radians(30)) and turned.phase == "hold"
    # ... while the trial goes on until the looser criteria are decided: here until the object has settled
    # in the final hold with room under the loose bound, 12 control periods after the turn.
    assert turned.sim_time == pytest.approx(1.62)


def test_slip_beyond_the_bound_is_not_held_and_rotation_about_the_grasp_centre_is_not_slip():
    slipped = _scripted(_ScriptedEngine(150, slip=0.025))
    assert slipped.outcome == DROPPED and "slipped 25 mm" in slipped.detail
    assert slipped.slip_max == pytest.approx(0.025)
    held = _scripted(_ScriptedEngine(150, slip=0.015, turn=math.radians(10)))
    assert held.outcome == HELD and held.slip_max == pytest.approx(0.015)


def test_start_check_decides_start_in_collision():
    out = run_trial(_rig(_ScriptedEngine(10 ** 9), clear=False), I4, I4, 0.5, 10.0)
    assert out.outcome == START_IN_COLLISION and out.stage == "none"


def test_width_mismatch_is_refused(steel_box, box_assets):
    with pytest.raises(GripperError, match="franka"):
        open_session("mujoco", steel_box, box_assets, SimConfig(gripper="franka"),
                     friction_mean=MU_MEAN).__enter__()


def test_run_task_matches_the_session_and_the_batch_carries_every_field(steel_box, box_assets, tmp_path):
    from planning.mesh import save_prepared
    save_prepared(steel_box, tmp_path / "prepared")
    task = SimTask("mujoco", tmp_path / "prepared", box_assets.folder.parent, SimConfig(), steel_box.name,
                   GRASPS.centers[:3], GRASPS.axes[:3], GRASPS.approaches[:3], 0.10,
                   np.array([0, 1, 2]), np.array([0, 1]), NoiseModel(), 3)
    batch = run_task(task)
    assert batch.outcome.shape == (3, 2)
    draws = draws_for_grasps(NoiseModel(), 3, steel_box.name, [0, 1, 2], [0, 1])
    with open_session("mujoco", steel_box, box_assets, SimConfig(), friction_mean=MU_MEAN) as s:
        ref = [[s.run(GRASPS[k], draws.object_pose[k, i], draws.gripper_offset[k, i], draws.friction[k, i])
                for i in range(2)] for k in range(3)]
    for field in dataclasses.fields(TrialBatch):
        values = getattr(batch, field.name)
        assert values.shape == (3, 2), field.name
        for k in range(3):
            for i in range(2):
                o = ref[k][i]
                expected = {"outcome": OUTCOMES.index(o.outcome), "stage": STAGES.index(o.stage)}.get(
                    field.name, getattr(o, field.name, None))
                np.testing.assert_equal(values[k, i], expected, err_msg=field.name)


def _box_gap(centre_a, half_a, centre_b, half_b) -> float:
    """Distance (m) between two axis-aligned boxes (centres (3,), half extents (3,))."""
    gaps = np.maximum(0.0, np.abs(np.asarray(centre_a) - centre_b) - np.asarray(half_a) - half_b)
    return float(np.linalg.norm(gaps))


@pytest.mark.parametrize("engine", ENGINES)
def test_clearances_are_the_gaps_between_the_boxes(engine, steel_box, box_assets):
    # The open gripper, fingers up (+z), below and beside the box (40 x 50 x 80 mm in its frame): each part's
    # gap is the closed-form distance between axis-aligned boxes (PyBullet reads short by its margins).
    half_box = 0.5 * (steel_box.mesh.bounds[1] - steel_box.mesh.bounds[0])
    assert np.allclose(steel_box.mesh.bounds.sum(axis=0), 0.0, atol=1e-9)
    with open_session(engine, steel_box, box_assets, SimConfig(), friction_mean=MU_MEAN) as s:
        spec, e = s.spec, s.engine
        for shift in ([0.0, 0.0, -0.12], [0.03, 0.01, -0.10], [-0.085, 0.0, -0.03]):
            pose = np.eye(4)
            pose[:3, 3] = shift
            e.reset(I4, pose, 0.5, 5.0)
            parts = [(spec.pad_center(k), 0.5 * np.asarray(spec.pad_size)) for k in (0, 1)]
            parts.append((spec.palm_center, 0.5 * np.asarray(spec.palm_size)))
            expected = np.array([_box_gap(c + shift, h, np.zeros(3), half_box) for c, h in parts])
            reach = 0.05
            got = e.clearances(reach)
            assert (got <= np.minimum(expected, reach) + 1e-4).all(), (shift, got, expected)
            slack = 2e-3 if engine == "pybullet" else 2e-4
            assert (got >= np.minimum(expected, reach) - slack).all(), (shift, got, expected)


@pytest.mark.parametrize("engine", ENGINES)
def test_free_travel_is_skipped_without_changing_the_trial(engine, steel_box, box_assets, monkeypatch):
    # The held top-down grasp and one beside the box (missed), with the free travel made without stepping
    # and with every step simulated: the same outcome and record to within 0.1 mm, in fewer steps.
    results = {}
    for skip in (False, True):
        config = SimConfig(timing=dataclasses.replace(ProtocolConfig(), skip_free_travel=skip))
        with open_session(engine, steel_box, box_assets, config, friction_mean=MU_MEAN) as s:
            steps = []
            step = s.engine.step
            monkeypatch.setattr(s.engine, "step", lambda n: (steps.append(n), step(n))[1])
            results[skip] = ([s.run(GRASPS[k], I4, I4, 0.8) for k in (0, 1)], sum(steps))
    (plain, plain_steps), (skipped, skipped_steps) = results[False], results[True]
    for a, b in zip(plain, skipped):
        assert a.outcome == b.outcome and a.stage == b.stage, (a, b)
        assert a.closed_gap == pytest.approx(b.closed_gap, abs=1e-4)
        assert a.sim_time == pytest.approx(b.sim_time, abs=0.021)
        if a.outcome == HELD:
            assert a.slip == pytest.approx(b.slip, abs=1e-4) and a.push_distance == pytest.approx(b.push_distance, abs=1e-5)
    assert plain[0].outcome == HELD and plain[1].outcome == MISSED
    assert skipped_steps < 0.8 * plain_steps, (skipped_steps, plain_steps)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_replay_sees_every_period_of_a_skipped_travel_and_moves_as_its_trial(engine, steel_box, box_assets):
    with open_session(engine, steel_box, box_assets, SimConfig(), friction_mean=MU_MEAN) as s:
        quiet = s.run(GRASPS[0], I4, I4, 0.8)
        frames = []
        shown = s.run(GRASPS[0], I4, I4, 0.8, on_tick=lambda e, clock, phase, state: frames.append(clock))
    assert dataclasses.astuple(quiet) == dataclasses.astuple(shown)
    period = SimConfig().timing.control_period
    assert np.allclose(np.diff(frames), period, atol=1e-3), np.diff(frames)
    assert frames[-1] == pytest.approx(shown.sim_time, abs=1e-9)

"""One geometry for clearance: the planner's per-draw gripper check (planning.approach, swept over the
approach) and the simulator's start check agree. At zero noise a grasp the planner calls clear never
starts in collision in either engine, and the engines' own pieces do not overlap it either; under noise,
no draw the label calls clear is start_in_collision."""

from __future__ import annotations

import numpy as np
import pytest

from planning.corpus import generate
from planning.grasp import AntipodalConfig, sample_antipodal
from planning.mesh import PrepareConfig, prepare_mesh
from planning.noise import NoiseModel, draws_for_grasps, nominal_draws
from planning.pf import evaluate_draws
from planning.sdf import SdfConfig
from sim.assets import collision_assets
from sim.config import DecompositionConfig, SimConfig
from sim.gripper_profiles import load_gripper
from sim.session import open_session
from sim.trial import OUTCOME_CODES, START_IN_COLLISION

ENGINES = ("mujoco", "pybullet")
CONFIG = SimConfig(decomposition=DecompositionConfig(refinements=0))
K, M = 8, 4


@pytest.fixture(scope="module", params=[("torus", 3), ("l_bracket", 3)], ids=lambda p: p[0])
def planned(request, tmp_path_factory):
    category, index = request.param
    obj = prepare_mesh(generate(category, index, seed=7), category,
                       PrepareConfig(gripper_width=0.10, sdf=SdfConfig(resolution=48)))
    jaws = load_gripper(CONFIG.gripper).jaw_geometry(CONFIG.timing.approach_standoff)
    grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=K, jaws=jaws), seed=2)
    assets = collision_assets(obj, tmp_path_factory.mktemp("collision"), CONFIG.decomposition)
    return obj, grasps, jaws, assets


@pytest.mark.parametrize("engine", ENGINES)
def test_nominal_clear_grasps_start_clear(planned, engine):
    obj, grasps, jaws, assets = planned
    nominal = nominal_draws(NoiseModel(), (len(grasps), 1))
    assert evaluate_draws(obj, grasps, nominal, jaws=jaws).gripper_clear.all()   # the sampler made them so
    with open_session(engine, obj, assets, CONFIG, friction_mean=0.5) as s:
        batch = s.run_draws(grasps, nominal)
    assert (batch.outcome != OUTCOME_CODES[START_IN_COLLISION]).all()
    assert (batch.start_overlap <= CONFIG.timing.start_penetration).all(), batch.start_overlap


@pytest.mark.parametrize("engine", ENGINES)
def test_draws_the_label_calls_clear_never_start_in_collision(planned, engine):
    obj, grasps, jaws, assets = planned
    # At 6x the default noise some draws do start inside the object, so the check is exercised.
    draws = draws_for_grasps(NoiseModel().scaled(6.0), 11, obj.name, np.arange(len(grasps)), np.arange(M))
    clear = evaluate_draws(obj, grasps, draws, jaws=jaws).gripper_clear
    with open_session(engine, obj, assets, CONFIG, friction_mean=0.5) as s:
        batch = s.run_draws(grasps, draws)
    starts = batch.outcome == OUTCOME_CODES[START_IN_COLLISION]
    assert starts.any() and clear.any()
    assert not (starts & clear).any()

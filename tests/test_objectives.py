"""The planner's objectives: each one's per-draw verdict is the label's predictor (with the
gripper's clearance for the _clear forms), computed alone as the full predictor pass computes it,
and a lazy oracle of it reads the same verdicts whether seeded from a table or not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planning.approach import JawGeometry
from planning.bandits import LazyOracle
from planning.grasp import sample_antipodal
from planning.grip import GripForce
from planning.noise import NoiseModel, draws_for_grasps
from planning.objectives import (OBJECTIVE_NAMES, OBJECTIVES, check_objectives, evaluate_objective, objective,
                                 predictor_columns)
from planning.pf import PredictorConfig, evaluate_predictors, gripper_clearance
from planning.planner import PlanConfig, plan_grasps


@pytest.fixture(scope="module")
def labelled(box):
    """12 grasps of the box under 30 draws, every predictor and the clearance evaluated in one pass."""
    grasps = sample_antipodal(box, seed=0).take(np.arange(12))
    draws = draws_for_grasps(NoiseModel(), 3, box.name, np.arange(12), np.arange(30))
    # A grip that just holds the box at the mean friction: the load verdicts then vary across draws.
    config = PredictorConfig(grip_force=GripForce(multiple=1.2).newtons(box.mass.mass, 0.5, 50.0),
                             lift_acceleration=1.0, epsilon_draws=0)
    full = predictor_columns(evaluate_predictors(box, grasps, draws, config),
                             gripper_clearance(box, grasps, draws, config.jaws))
    return grasps, draws, config, full


def test_the_names_are_the_reports_predictor_keys_and_their_clear_forms():
    base = ("fc_paper", "fc_literal", "fc_two_sided", "fc_coupled", "load", "pads_seated", "pads")
    assert OBJECTIVE_NAMES == base + tuple(f"{b}_clear" for b in base)
    assert objective("pads_clear").columns == ("pads_held", "gripper_clear")
    assert [o.name for o in OBJECTIVES.values() if o.grip_dependent] == ["load", "pads", "load_clear", "pads_clear"]
    with pytest.raises(ValueError, match="unknown objective 'pf'"):
        objective("pf")
    with pytest.raises(ValueError, match="selection.objectives must be distinct"):
        check_objectives(["pads", "pads"], "selection.objectives")


def test_a_verdict_is_its_column_and_the_clearance():
    cols = {"pads_held": np.array([[True, True, False]]), "gripper_clear": np.array([[True, False, True]])}
    np.testing.assert_array_equal(objective("pads").outcomes(cols), [[True, True, False]])
    np.testing.assert_array_equal(objective("pads_clear").outcomes(cols), [[True, False, False]])
    with pytest.raises(KeyError, match="load_held"):
        objective("load").outcomes(cols)


@pytest.mark.parametrize("name", OBJECTIVE_NAMES)
def test_an_objective_alone_gives_the_full_passes_verdicts(box, labelled, name):
    grasps, draws, config, full = labelled
    goal = objective(name)
    got = evaluate_objective(box, grasps, draws, goal, config)
    np.testing.assert_array_equal(got, goal.outcomes(full))
    assert 0 < got.sum() < got.size or name in ("fc_literal", "fc_literal_clear")


def test_the_load_verdicts_depend_on_the_grip_and_the_clearance_on_the_jaws(box, labelled):
    grasps, draws, config, full = labelled
    weak = evaluate_objective(box, grasps, draws, objective("pads"), dataclasses.replace(config, grip_force=0.05))
    assert weak.sum() < full["pads_held"].sum()
    np.testing.assert_array_equal(
        evaluate_objective(box, grasps, draws, objective("fc_paper"), dataclasses.replace(config, grip_force=0.05)),
        full["closure"])
    wide = JawGeometry(palm_clearance=0.005, pad_length=0.055)         # the palm 5 mm behind the grasp centre
    assert (evaluate_objective(box, grasps, draws, objective("fc_paper_clear"), config, jaws=wide).sum()
            < objective("fc_paper_clear").outcomes(full).sum())


def test_a_lazy_oracle_reads_a_pure_function_whether_seeded_or_not(box, labelled):
    grasps, _, config, _ = labelled
    goal = objective("pads_clear")
    calls = []

    def evaluate(arms, first, count):
        calls.append((tuple(arms), first, count))
        d = draws_for_grasps(NoiseModel(), 3, box.name, arms, np.arange(first, first + count))
        return evaluate_objective(box, grasps.take(arms), d, goal, config)

    d = draws_for_grasps(NoiseModel(), 3, box.name, np.arange(12), np.arange(70))
    truth = evaluate_objective(box, grasps, d, goal, config)
    lazy = LazyOracle(12, evaluate, chunk=16)
    assert [lazy.outcome(5, n) for n in range(70)] == list(truth[5])
    assert calls[0] == (tuple(range(12)), 0, 16)                        # prefetched: every arm's first chunk at once
    seeded = LazyOracle(12, evaluate, chunk=16, table=truth[:, :30])
    calls.clear()
    assert [seeded.outcome(2, n) for n in range(70)] == list(truth[2])
    assert seeded.evaluated == 90 and calls == [((2,), 30, 30), ((2,), 60, 60)]          # geometric growth


def test_two_objectives_return_different_grasps_of_the_same_candidates(sphere):
    """Known answer: of two candidates on the sphere, grasp 3 is in force closure on 76 of its first 100 draws
    and held by the seated pads with the gripper clear on 37, grasp 34 on 39 and 76; a planner maximising
    either objective returns that objective's better grasp."""
    ids = np.array([3, 34])
    grasps = sample_antipodal(sphere, seed=0).take(ids)
    config = PredictorConfig(grip_force=GripForce(multiple=1.5).newtons(sphere.mass.mass, 0.5, 50.0),
                             lift_acceleration=1.0, epsilon_draws=0)

    def verdicts(goal, arms, first, count):
        d = draws_for_grasps(NoiseModel(), 3, sphere.name, ids[arms], np.arange(first, first + count))
        return evaluate_objective(sphere, grasps.take(arms), d, goal, config)

    for name, held, best in (("fc_paper", [76, 39], 0), ("pads_clear", [37, 76], 1)):
        goal = objective(name)
        assert verdicts(goal, np.arange(2), 0, 100).sum(axis=1).tolist() == held
        oracle = LazyOracle(2, lambda arms, first, count, goal=goal: verdicts(goal, arms, first, count))
        for policy in ("uniform", "thompson"):
            r = plan_grasps(sphere, grasps, None, PlanConfig(policy=policy, n_iterations=100, budgets=(100,),
                                                             objective=name), oracle=oracle)
            assert r.returned == (best,) and r.objective == name, (name, policy)

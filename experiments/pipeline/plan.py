"""Dex-Net 1.0's planner in the run pipeline: `dexsim plan MESH... --db DB`, and the grasps each
planning policy returns after a budget of iterations (the Fig. 9-in-physics selection).

A plan run is a run (experiments.pipeline.sweep) whose label stage samples and labels the candidates
the way the database's objects were (its seed, noise model, friction model and sampler, the
paper's SDF contacts); its plan stage (one task per object) runs planning.planner.plan_grasps with
the database's fitted kernel weights and prior strength and stores, per grasp, the prior and
posterior beliefs, mean, lower confidence bound and rank, and per object the neighbours used and
the grasp returned at each budget. The selection stage then executes the top-ranked grasps.

The planner maximises an objective (planning.objectives: force closure as the paper, or any other
per-draw predictor the label computes); its n-th pull of grasp k is the objective's verdict on
label draw n of grasp k, read from the run's own label draws (and computed with the label's own
settings for pulls past them: :func:`run_oracle`), under the run's main noise condition and
support, at the main grip or, for the grip-dependent load objectives in the policies' selection,
at each grip of the run. Its priors come from the database's labels of the same objective.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from experiments.pipeline.label import (LabelConfig, clear_of_table, grasps_from_table, support_world,
                                       world_from_table)
from experiments.run import schema
from experiments.run.config import ConfigError, build, to_dict
from experiments.run.executors import Executor, Task, TaskResult
from experiments.run.stages import SILENT, Reporter, StageResult, run_stage
from experiments.run.store import RunFolderError, RunStore, atomic_write_json
from planning.bandits import LazyOracle
from planning.choices import check_choices
from planning.noise import draws_for_grasps
from planning.objectives import DEFAULT_OBJECTIVE, Objective, evaluate_objective, objective
from planning.planner import PlanConfig, PlanPolicy, plan_grasps
from planning.priors import KernelWeights, PriorStrength

log = logging.getLogger(__name__)

# The fitted prior of each objective, cached beside the database file ("{}": the objective).
PRIOR_FIT_FILE = "prior_fit_{}.json"
# The chunk folders the plan stage writes ("plan" last: it marks an object planned).
PLAN_STAGES = ("plan_neighbours", "plan_returned", "plan")


@dataclass(frozen=True)
class PlannerConfig:
    """database: the folder or file of `dexsim db build`. policy: the planner (default Dex-Net 1.0;
    planning.planner.PLAN_POLICIES). n_iterations: its budget of force-closure evaluations;
    budgets: iteration counts at which the returned grasp is recorded. n_neighbours: prior
    objects. top: how many of the best-ranked grasps the selection stage executes. objective:
    what the planner maximises (planning.objectives; "fc_paper", force closure, is the paper's)."""

    database: str = "results/db"
    policy: PlanPolicy = "dexnet"
    n_iterations: int = 1000
    budgets: tuple[int, ...] = (1, 10, 100, 1000)
    n_neighbours: int = 10
    top: int = 10
    objective: str = DEFAULT_OBJECTIVE

    def __post_init__(self) -> None:
        check_choices(self, "plan")
        try:
            objective(self.objective)
        except ValueError as exc:
            raise ValueError(f"plan.objective: {exc}") from None
        if self.n_iterations < 1 or self.top < 1 or self.n_neighbours < 1:
            raise ValueError("n_iterations, top and n_neighbours must be at least 1")
        if any(not 0 <= b <= self.n_iterations for b in self.budgets):
            raise ValueError(f"budgets must lie in 0 .. n_iterations ({self.n_iterations}), got {list(self.budgets)}")


_DATABASES: dict[str, object] = {}


def database(path: str | Path):
    """This process's open GraspDatabase at ``path`` (opened once: its shape model takes a second
    to load). Raises RunFolderError for a missing or unreadable database."""
    from planning.database import GraspDatabase
    key = str(Path(path).resolve())
    if key not in _DATABASES:
        try:
            _DATABASES[key] = GraspDatabase.open(path)
        except (FileNotFoundError, ValueError, OSError) as exc:
            raise RunFolderError(f"{path}: {exc}") from None
    return _DATABASES[key]


def fitted_prior(path: str | Path, goal: str = DEFAULT_OBJECTIVE) -> tuple[KernelWeights, PriorStrength]:
    """The database's kernel weights and prior strength for an objective (planning.planner.fit_prior
    on its labels of that objective), computed once and cached in ``prior_fit_<objective>.json``
    beside the database file. Raises RunFolderError when the database does not store the
    objective's per-draw labels."""
    from planning.planner import PriorFitConfig, fit_prior
    db = database(path)
    cache = Path(db.path).parent / PRIOR_FIT_FILE.format(goal)
    fit = PriorFitConfig(objective=goal)
    # A fit is reused for the same database and the same fitting settings (their defaults change with dexsim).
    key = json.loads(json.dumps(to_dict(fit)))
    if cache.exists():
        stored = json.loads(cache.read_text())
        if stored.get("database_sha") == _database_id(db) and stored.get("fit") == key:
            return KernelWeights(**stored["weights"]), PriorStrength(**stored["strength"])
    log.info("fitting the %s prior of %s (kernel weights and prior strength; once per database and objective)",
             goal, db.path)
    try:
        cal = fit_prior(db, fit)
    except KeyError as exc:
        raise RunFolderError(f"{path}: objective {goal!r}: {exc.args[0]}") from None
    atomic_write_json(cache, {"database_sha": _database_id(db), "fit": key, "weights": cal.weights.as_dict(),
                              "strength": dataclasses.asdict(cal.strength), "report": cal.report})
    return cal.weights, cal.strength


def _database_id(db) -> str:
    """What identifies a database build: its object list and creation attributes."""
    return hashlib.sha256(json.dumps([list(db.names), db.attrs.get("git_revision", ""),
                                      db.attrs.get("config", "")], sort_keys=True).encode()).hexdigest()[:16]


def label_for_database(path: str | Path, label: LabelConfig) -> LabelConfig:
    """``label`` (planned for its gripper) made to label candidates as the database labelled its
    objects: its seed, noise, friction model, draws and sampler, and the SDF contacts its
    planner's pulls use. Raises ConfigError when the gripper's opening is not the database's."""
    from planning.planner import database_sampler
    db = database(path)
    width = db.config.prepare.gripper_width
    if abs(width - label.prepare.gripper_width) > 1e-6:
        raise ConfigError(f"the database {path} was built for a {width * 1e3:.0f} mm opening, but gripper "
                          f"{label.gripper!r} opens {label.prepare.gripper_width * 1e3:.0f} mm; plan with the "
                          "database's gripper or build a database for this one")
    sampler = dataclasses.replace(database_sampler(db), jaws=label.sampler.jaws)
    return dataclasses.replace(label, seed=db.seed, noise=db.noise, friction=db.config.friction,
                               n_draws=db.config.n_draws, sampler=sampler,
                               predictors=dataclasses.replace(label.predictors, contacts="sdf"))


def plan_config(planner: PlannerConfig, policy: str | None = None, trial: int = 0,
                n_iterations: int | None = None, budgets: tuple[int, ...] | None = None,
                goal: str | None = None) -> PlanConfig:
    """The library's PlanConfig for a run's planner settings (goal: another objective than the
    planner's), with the database's prior fitted for the objective."""
    goal = goal or planner.objective
    weights, strength = fitted_prior(planner.database, goal)
    return PlanConfig(policy=policy or planner.policy, n_iterations=n_iterations or planner.n_iterations,
                      budgets=budgets if budgets is not None else planner.budgets,
                      n_neighbours=planner.n_neighbours, weights=weights, strength=strength, trial=trial,
                      objective=goal)


@dataclass
class LabelledObject:
    """One labelled object of a run as the planner reads it: the prepared object, its candidates (in
    grasp_id order, ``ids``), their nominal orientations in the world (None: z up) and its label draws
    (the label_draws chunk, every condition)."""

    obj: object
    grasps: object
    ids: np.ndarray
    world: np.ndarray | None
    draws: pd.DataFrame


def read_labelled(run: Path, name: str) -> LabelledObject:
    """The labelled object ``name`` of the run in folder ``run`` (its chunks and prepared object)."""
    import pyarrow.parquet as pq

    from planning.mesh import load_prepared
    chunks = Path(run) / "chunks"
    rows = pq.read_table(chunks / "label_grasps" / f"{name}.parquet").to_pandas().sort_values("grasp_id")
    draws = pq.read_table(chunks / "label_draws" / f"{name}.parquet").to_pandas()
    return LabelledObject(load_prepared(Path(run) / "objects" / name / "prepared"), grasps_from_table(rows),
                          rows.grasp_id.to_numpy(), world_from_table(rows), draws)


def run_oracle(labelled: LabelledObject, label: LabelConfig, goal: Objective, grip: str, support: str) -> LazyOracle:
    """The objective's verdict on the n-th pull of grasp k = its label draw n under the run's full noise
    model, grip ``grip`` and support ``support``: read from the run's label draws, and computed with the
    label's own settings (its predictors, the grip's force, the gripper's clearance and, on a table, the
    table's) for pulls past them. Raises ConfigError when the labels lack a column the objective needs
    (its predictor, or the clearance, turned off in the label config)."""
    obj, grasps = labelled.obj, labelled.grasps
    d = labelled.draws
    d = d[(d.noise == "full") & (d.grip == grip) & (d.support == support)].sort_values(["grasp_id", "draw"])
    k, n = len(grasps), int(d.draw.max()) + 1
    if len(d) != k * n or not np.array_equal(d.grasp_id.to_numpy(), np.repeat(labelled.ids, n)):
        raise ConfigError(f"{obj.name}: its label draws do not cover draws 0..{n - 1} of every grasp")
    empty = [c for c in goal.columns if c not in d or d[c].isna().any()]
    if empty:
        raise ConfigError(f"objective {goal.name!r} needs the label's per-draw {', '.join(empty)}, which this run's "
                          "labels do not hold (label.predictors.load / pads, or label.gripper_collisions, is off)")
    table = goal.outcomes({c: d[c].to_numpy(bool).reshape(k, n) for c in goal.columns})
    noise = label.noise_model("full")
    predictors = label.predictor_config(obj, label.grip(grip))
    jaws = label.sampler.jaws
    stable = None
    if support == "table":
        from planning.support import stable_pose
        stable = stable_pose(obj)
    orientation = support_world(support, stable, labelled.world, k)

    def evaluate(arms: np.ndarray, first: int, count: int) -> np.ndarray:
        draws = draws_for_grasps(noise, label.seed, obj.name, labelled.ids[arms], np.arange(first, first + count))
        some = grasps.take(arms)
        turn = None if orientation is None else orientation[arms]
        verdict = evaluate_objective(obj, some, draws, goal, predictors, jaws, object_world=turn)
        if goal.clear and support == "table":
            verdict &= clear_of_table(obj, some, draws, jaws, turn)
        return verdict

    return LazyOracle(k, evaluate, table=table)


def _grip_of(goal: Objective, grip: str) -> str:
    """The grip a plan's rows name: its own for a load objective, "" (any) for one the grip does not change."""
    return grip if goal.grip_dependent else ""


def plan_object(run: Path, name: str, database_path: str, config: PlanConfig, label: LabelConfig) -> dict[str, pa.Table]:
    """Worker: plan one labelled object of the run (the label's main condition); its plan, neighbours and
    returned-grasp rows."""
    labelled = read_labelled(run, name)
    goal = objective(config.objective)
    _, grip, support = label.main_condition
    oracle = run_oracle(labelled, label, goal, grip, support)
    r = plan_grasps(labelled.obj, labelled.grasps, database(database_path), config, oracle=oracle)
    ids = labelled.ids
    k = len(ids)
    rank = np.empty(k, dtype=np.int64)
    rank[r.ranking] = np.arange(k)
    plan = schema.PLAN.table({
        "object": [name] * k, "grasp_id": ids, "policy": [r.policy] * k, "objective": [goal.name] * k,
        "grip": [_grip_of(goal, grip)] * k, "label_rate": oracle.cached[:, :labelled.draws.draw.max() + 1].mean(axis=1),
        "prior_alpha": r.prior.alpha, "prior_beta": r.prior.beta, "alpha": r.posterior.alpha,
        "beta": r.posterior.beta, "mean": r.mean, "lcb": r.lcb, "rank": rank, "pulls": r.pulls,
        "successes": r.successes})
    neighbours = schema.NEIGHBOURS.table({
        "object": [name] * len(r.neighbours), "rank": np.arange(len(r.neighbours)),
        "neighbour": [n.name for n in r.neighbours], "category": [n.category for n in r.neighbours],
        "distance": [n.distance for n in r.neighbours]})
    returned = _returned_rows(name, r, ids, goal, _grip_of(goal, grip), config.trial)
    log.info("%s: planned in %.2f s (%s)", name, sum(r.seconds.values()),
             ", ".join(f"{k} {v:.2f}" for k, v in r.seconds.items()))
    return {"plan": plan, "neighbours": neighbours, "returned": returned}


def _returned_rows(name: str, r, ids: np.ndarray, goal: Objective, grip: str, trial: int) -> pa.Table:
    """Selection rows: the grasp a plan returned after each of its budgets."""
    n = len(r.budgets)
    return schema.SELECTION.table({
        "object": [name] * n, "selector": [r.policy] * n, "objective": [goal.name] * n, "grip": [grip] * n,
        "budget": list(r.budgets), "trial": [trial] * n, "grasp_id": ids[list(r.returned)], "rank": [0] * n})


def plan_stage(store: RunStore, executor: Executor, names: list[str], planner: PlannerConfig,
               reporter: Reporter = SILENT) -> StageResult:
    """Plan every labelled object not planned yet (one task per object), on the run's label draws."""
    config = plan_config(planner)
    label = build(LabelConfig, store.pinned("label")["config"])
    tasks = [Task(n, plan_object, (store.folder, n, planner.database, config, label), labels={"object": n})
             for n in names]

    def on_result(result: TaskResult) -> None:
        for stage in ("neighbours", "returned"):
            store.write_chunk(f"plan_{stage}", result.task.id, result.value[stage])
        store.write_chunk("plan", result.task.id, result.value["plan"])     # last: marks the object planned

    return run_stage(store, executor, "plan", tasks, on_result, reporter, unit="object",
                     is_done=lambda t: store.has_chunk("plan", t.id))


def policy_picks(run: Path, name: str, database_path: str, configs: dict[str, PlanConfig], policies: tuple[str, ...],
                 trials: int, label: LabelConfig) -> pa.Table:
    """Selection rows: the grasp each policy returns at each budget, in each trial, maximising each
    objective of ``configs`` (objective -> its PlanConfig: the database's prior fitted for it), on the
    run's label draws (planning.planner: the bandit's stream keyed by the trial), under the label's
    main noise condition and support: at every grip of the run for a load objective, at the main grip
    for the others (the grip does not change their verdicts)."""
    from planning.features import grasp_features
    from planning.shape.model import shape_feature
    labelled = read_labelled(run, name)
    db = database(database_path)
    _, main_grip, support = label.main_condition
    features = grasp_features(labelled.obj, labelled.grasps)
    psi = shape_feature(labelled.obj, db.shape_model) if "dexnet" in policies else None
    parts = []
    for goal_name, config in configs.items():
        goal = objective(goal_name)
        for grip in [g.name for g in label.grips] if goal.grip_dependent else [main_grip]:
            # One oracle for every policy and trial: its verdicts are a pure function of (grasp, draw).
            oracle = run_oracle(labelled, label, goal, grip, support)
            for policy in policies:
                for trial in range(trials):
                    r = plan_grasps(labelled.obj, labelled.grasps, db,
                                    dataclasses.replace(config, policy=policy, trial=trial), features=features,
                                    psi=psi, oracle=oracle)
                    parts.append(_returned_rows(name, r, labelled.ids, goal, _grip_of(goal, grip), trial))
    return pa.concat_tables(parts)


def write_plan_tables(store: RunStore) -> None:
    for stage, spec in (("plan", schema.PLAN), ("plan_neighbours", schema.NEIGHBOURS)):
        table = store.read_stage(stage, list(spec.key))
        if table is not None:
            store.write_table(spec.name, table)


def to_pinned(planner: PlannerConfig) -> dict:
    """The plan section a run pins: the planner settings and the fitted prior they use. The paper's
    objective is left out, so that a run planned before objectives existed resumes."""
    weights, strength = fitted_prior(planner.database, planner.objective)
    settings = to_dict(planner)
    if settings["objective"] == DEFAULT_OBJECTIVE:
        del settings["objective"]
    return settings | {"weights": weights.as_dict(), "strength": dataclasses.asdict(strength)}

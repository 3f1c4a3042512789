"""Dex-Net 1.0's planner in the run pipeline: `dexsim plan MESH... --db DB`, and the grasps each
planning policy returns after a budget of iterations (the Fig. 9-in-physics selection).

A plan run is a run (experiments.pipeline.sweep) whose label stage samples and labels the candidates
the way the database's objects were (its seed, noise model, friction model and sampler, the
paper's SDF contacts), so that the bandit's n-th pull of grasp k is label draw n of grasp k;
its plan stage (one task per object) runs planning.planner.plan_grasps with the database's
fitted kernel weights and prior strength and stores, per grasp, the prior and posterior
beliefs, mean, lower confidence bound and rank, and per object the neighbours used and the
grasp returned at each budget. The selection stage then executes the top-ranked grasps.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from experiments.pipeline.label import LabelConfig, grasps_from_table
from experiments.run import schema
from experiments.run.config import ConfigError, to_dict
from experiments.run.executors import Executor, Task, TaskResult
from experiments.run.stages import SILENT, Reporter, StageResult, run_stage
from experiments.run.store import RunFolderError, RunStore, atomic_write_json
from planning.choices import check_choices
from planning.planner import PlanConfig, PlanPolicy, plan_grasps
from planning.priors import KernelWeights, PriorStrength

log = logging.getLogger(__name__)

PRIOR_FIT_FILE = "prior_fit.json"
# The chunk folders the plan stage writes ("plan" last: it marks an object planned).
PLAN_STAGES = ("plan_neighbours", "plan_returned", "plan")


@dataclass(frozen=True)
class PlannerConfig:
    """database: the folder or file of `dexsim db build`. policy: the planner (default Dex-Net 1.0;
    planning.planner.PLAN_POLICIES). n_iterations: its budget of force-closure evaluations;
    budgets: iteration counts at which the returned grasp is recorded. n_neighbours: prior
    objects. top: how many of the best-ranked grasps the selection stage executes."""

    database: str = "results/db"
    policy: PlanPolicy = "dexnet"
    n_iterations: int = 1000
    budgets: tuple[int, ...] = (1, 10, 100, 1000)
    n_neighbours: int = 10
    top: int = 10

    def __post_init__(self) -> None:
        check_choices(self, "plan")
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


def fitted_prior(path: str | Path) -> tuple[KernelWeights, PriorStrength]:
    """The database's kernel weights and prior strength (planning.planner.fit_prior), computed
    once and cached in ``prior_fit.json`` beside the database file."""
    from planning.planner import fit_prior
    db = database(path)
    cache = Path(db.path).parent / PRIOR_FIT_FILE
    if cache.exists():
        stored = json.loads(cache.read_text())
        if stored.get("database_sha") == _database_id(db):
            return KernelWeights(**stored["weights"]), PriorStrength(**stored["strength"])
    log.info("fitting the prior of %s (kernel weights and prior strength; once per database)", db.path)
    cal = fit_prior(db)
    atomic_write_json(cache, {"database_sha": _database_id(db), "weights": cal.weights.as_dict(),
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
                n_iterations: int | None = None, budgets: tuple[int, ...] | None = None) -> PlanConfig:
    """The library's PlanConfig for a run's planner settings, with the database's fitted prior."""
    weights, strength = fitted_prior(planner.database)
    return PlanConfig(policy=policy or planner.policy, n_iterations=n_iterations or planner.n_iterations,
                      budgets=budgets if budgets is not None else planner.budgets,
                      n_neighbours=planner.n_neighbours, weights=weights, strength=strength, trial=trial)


def _run_plan(run: Path, name: str, database_path: str, config: PlanConfig):
    import pyarrow.parquet as pq

    from planning.mesh import load_prepared
    rows = pq.read_table(Path(run) / "chunks" / "label_grasps" / f"{name}.parquet").to_pandas().sort_values("grasp_id")
    obj = load_prepared(Path(run) / "objects" / name / "prepared")
    return rows.grasp_id.to_numpy(), plan_grasps(obj, grasps_from_table(rows), database(database_path), config)


def plan_object(run: Path, name: str, database_path: str, config: PlanConfig) -> dict[str, pa.Table]:
    """Worker: plan one labelled object of the run; its plan, neighbours and returned-grasp rows."""
    ids, r = _run_plan(run, name, database_path, config)
    k = len(ids)
    rank = np.empty(k, dtype=np.int64)
    rank[r.ranking] = np.arange(k)
    plan = schema.PLAN.table({
        "object": [name] * k, "grasp_id": ids, "policy": [r.policy] * k,
        "prior_alpha": r.prior.alpha, "prior_beta": r.prior.beta, "alpha": r.posterior.alpha,
        "beta": r.posterior.beta, "mean": r.mean, "lcb": r.lcb, "rank": rank, "pulls": r.pulls,
        "successes": r.successes})
    neighbours = schema.NEIGHBOURS.table({
        "object": [name] * len(r.neighbours), "rank": np.arange(len(r.neighbours)),
        "neighbour": [n.name for n in r.neighbours], "category": [n.category for n in r.neighbours],
        "distance": [n.distance for n in r.neighbours]})
    returned = schema.SELECTION.table({
        "object": [name] * len(r.budgets), "selector": [r.policy] * len(r.budgets), "budget": list(r.budgets),
        "trial": [config.trial] * len(r.budgets), "grasp_id": ids[list(r.returned)], "rank": [0] * len(r.budgets)})
    log.info("%s: planned in %.2f s (%s)", name, sum(r.seconds.values()),
             ", ".join(f"{k} {v:.2f}" for k, v in r.seconds.items()))
    return {"plan": plan, "neighbours": neighbours, "returned": returned}


def plan_stage(store: RunStore, executor: Executor, names: list[str], planner: PlannerConfig,
               reporter: Reporter = SILENT) -> StageResult:
    """Plan every labelled object not planned yet (one task per object)."""
    config = plan_config(planner)
    tasks = [Task(n, plan_object, (store.folder, n, planner.database, config), labels={"object": n}) for n in names]

    def on_result(result: TaskResult) -> None:
        for stage in ("neighbours", "returned"):
            store.write_chunk(f"plan_{stage}", result.task.id, result.value[stage])
        store.write_chunk("plan", result.task.id, result.value["plan"])     # last: marks the object planned

    return run_stage(store, executor, "plan", tasks, on_result, reporter, unit="object",
                     is_done=lambda t: store.has_chunk("plan", t.id))


def policy_picks(run: Path, name: str, database_path: str, config: PlanConfig, policies: tuple[str, ...],
                 trials: int) -> pa.Table:
    """Selection rows: the grasp each policy returns at each budget of ``config``, in each trial
    (planning.planner: the same label draws, the bandit's stream keyed by the trial)."""
    parts = []
    for policy in policies:
        for trial in range(trials):
            ids, r = _run_plan(run, name, database_path, dataclasses.replace(config, policy=policy, trial=trial))
            parts.append(schema.SELECTION.table({
                "object": [name] * len(r.budgets), "selector": [policy] * len(r.budgets),
                "budget": list(r.budgets), "trial": [trial] * len(r.budgets), "grasp_id": ids[list(r.returned)],
                "rank": [0] * len(r.budgets)}))
    return pa.concat_tables(parts)


def write_plan_tables(store: RunStore) -> None:
    for stage, spec in (("plan", schema.PLAN), ("plan_neighbours", schema.NEIGHBOURS)):
        table = store.read_stage(stage, list(spec.key))
        if table is not None:
            store.write_table(spec.name, table)


def to_pinned(planner: PlannerConfig) -> dict:
    """The plan section a run pins: the planner settings and the fitted prior they use."""
    weights, strength = fitted_prior(planner.database)
    return to_dict(planner) | {"weights": weights.as_dict(), "strength": dataclasses.asdict(strength)}

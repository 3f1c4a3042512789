"""The selection stage: which labelled candidates of each object the simulators execute.

mode "all": every candidate; "stratified": ``grasps_per_object`` spread evenly over ``bins``
equal P_F bins (so low, middle and high P_F are all tested; a bin with too few grasps gives
its share to the others); "bandit": the ``grasps_per_object`` arms with the highest lower
confidence bound (the published Dex-Net rule) after ``iterations`` pulls of ``policy`` on
the object's own label draws (evaluated lazily).

One task per object; its chunk (``selection/<object>``) holds the selection table's rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import pyarrow as pa

from experiments.pipeline.label import LabelConfig, grasps_from_table
from experiments.run import schema
from experiments.run.executors import Executor, Task, TaskResult
from experiments.run.stages import SILENT, Reporter, StageResult, run_stage
from experiments.run.store import RunFolderError, RunStore
from planning.choices import check_choices
from planning.noise import stream_seed
from planning.objectives import DEFAULT_OBJECTIVE, check_objectives
from planning.planner import PLAN_POLICIES

if TYPE_CHECKING:
    from experiments.pipeline.plan import PlannerConfig
    from planning.planner import PlanConfig

SelectionMode = Literal["all", "stratified", "bandit", "plan"]


@dataclass(frozen=True)
class SelectionConfig:
    """Which candidates to execute per object (see the module docstring).

    policies, budgets, trials: besides the mode's grasps, execute the grasp each of these
    planning policies (planning.planner.PLAN_POLICIES, e.g. "uniform", "thompson",
    "dexnet_no_prior", "dexnet") returns after each budget of iterations, in each of
    ``trials`` bandit runs, with the priors of ``database`` (the run's plan settings') for
    "dexnet": the paper's Fig. 9, in physics. Empty policies: none.
    objectives: what the policies maximise, each in turn (planning.objectives: "fc_paper" force
    closure as the paper, "load", "pads", their "_clear" forms, ...); "dexnet"'s priors come from
    the database's labels of the same objective."""

    mode: SelectionMode = "stratified"
    grasps_per_object: int = 50
    bins: int = 5
    policy: str = "thompson"
    iterations: int = 500
    policies: tuple[str, ...] = ()
    budgets: tuple[int, ...] = (1, 10, 100, 1000)
    trials: int = 3
    objectives: tuple[str, ...] = (DEFAULT_OBJECTIVE,)

    def __post_init__(self) -> None:
        check_choices(self, "selection")
        object.__setattr__(self, "objectives", check_objectives(self.objectives, "selection.objectives"))
        if not self.objectives:
            raise ValueError("selection.objectives must name at least one objective")
        if self.grasps_per_object < 1 or self.bins < 1 or self.iterations < 0 or self.trials < 1:
            raise ValueError("grasps_per_object, bins and trials must be at least 1, iterations non-negative")
        from planning.planner import PLAN_POLICIES
        unknown = sorted(set(self.policies) - set(PLAN_POLICIES))
        if unknown or any(b < 0 for b in self.budgets) or (self.policies and not self.budgets):
            raise ValueError(f"selection.policies must be of {', '.join(PLAN_POLICIES)} (got {unknown}) with "
                             "non-negative budgets")


def stratified(pf: np.ndarray, count: int, bins: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (sorted) of ``count`` candidates spread over ``bins`` equal bins of their P_F (K,)."""
    k = len(pf)
    n = min(count, k)
    if n == k:
        return np.arange(k)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(pf, edges[1:-1]), 0, bins - 1)
    pools = [list(rng.permutation(np.flatnonzero(which == b))) for b in range(bins)]
    chosen: list[int] = []
    while len(chosen) < n:
        for pool in pools:           # round robin: empty bins pass their turn on
            if pool and len(chosen) < n:
                chosen.append(int(pool.pop()))
    return np.sort(np.array(chosen))


def bandit_picks(obj, grasps, label: LabelConfig, policy: str, iterations: int, count: int,
                 trial: int = 0) -> np.ndarray:
    """The ``count`` arms with the highest lower confidence bound, best first, after ``iterations``
    pulls of ``policy``; the n-th pull of arm k is label draw n of grasp k."""
    from scipy.special import betaincinv

    from planning.bandits import BanditConfig, LazyClosureOracle, bandit_rng, run_bandit
    oracle = LazyClosureOracle(obj, grasps, label.noise, label.seed, label.friction)
    bandit = BanditConfig(policy=policy, n_iterations=iterations)
    trace = run_bandit(oracle, len(grasps), bandit, bandit_rng(label.seed, obj.name, trial))
    lcb = betaincinv(trace.final.alpha, trace.final.beta, 1.0 - bandit.confidence)
    return np.argsort(-lcb, kind="stable")[:count]


def select_object(run: Path, name: str, config: SelectionConfig, label: LabelConfig,
                  plans: "dict[str, PlanConfig] | None" = None, database_path: str = "") -> pa.Table:
    """Worker: the selection rows of one labelled object of the run in folder ``run``; plans: the
    planning policies' PlanConfig per objective."""
    import pyarrow.parquet as pq

    from planning.mesh import load_prepared
    rows = pq.read_table(Path(run) / "chunks" / "label_grasps" / f"{name}.parquet").to_pandas()
    rows = rows.sort_values("grasp_id")
    ids = rows.grasp_id.to_numpy()
    if config.mode == "all":
        picks, selector = np.arange(len(ids)), "all"
    elif config.mode == "stratified":
        rng = np.random.default_rng(stream_seed(label.seed, name, "select"))
        picks, selector = stratified(rows.pf.to_numpy(), config.grasps_per_object, config.bins, rng), "stratified"
    elif config.mode == "plan":
        ranked = pq.read_table(Path(run) / "chunks" / "plan" / f"{name}.parquet").to_pandas().sort_values("rank")
        picks = np.searchsorted(ids, ranked.grasp_id.to_numpy()[:config.grasps_per_object])
        selector, goal, grip = "plan", ranked.objective.iloc[0], ranked.grip.iloc[0]
    else:
        obj = load_prepared(Path(run) / "objects" / name / "prepared")
        picks = bandit_picks(obj, grasps_from_table(rows), label, config.policy, config.iterations,
                             config.grasps_per_object)
        selector = config.policy
    if config.mode != "plan":
        goal = DEFAULT_OBJECTIVE if config.mode == "bandit" else ""
        grip = ""
    table = schema.SELECTION.table({"object": [name] * len(picks), "selector": [selector] * len(picks),
                                    "objective": [goal] * len(picks), "grip": [grip] * len(picks),
                                    "budget": np.full(len(picks), -1), "trial": np.zeros(len(picks), dtype=int),
                                    "grasp_id": ids[picks], "rank": np.arange(len(picks))})
    if config.policies:
        from experiments.pipeline.plan import policy_picks
        table = pa.concat_tables([table, policy_picks(run, name, database_path, plans, config.policies,
                                                      config.trials, label)])
    return table


def selection_stage(store: RunStore, executor: Executor, names: list[str], config: SelectionConfig,
                    label: LabelConfig, reporter: Reporter = SILENT, planner: "PlannerConfig | None" = None) -> StageResult:
    """Select the grasps of every labelled object not selected yet. planner: the run's plan settings
    (its database), needed by the "plan" mode and by policies that use the database."""
    plans = None
    if config.policies:
        from experiments.pipeline.plan import PlannerConfig, plan_config
        planner = planner or PlannerConfig()
        plans = {goal: plan_config(planner, n_iterations=max(config.budgets), budgets=tuple(config.budgets), goal=goal)
                 for goal in config.objectives}
    path = planner.database if planner is not None else ""
    tasks = [Task(n, select_object, (store.folder, n, config, label, plans, path), labels={"object": n})
             for n in names]

    def on_result(result: TaskResult) -> None:
        store.write_chunk("selection", result.task.id, result.value)

    return run_stage(store, executor, "select", tasks, on_result, reporter, unit="object",
                     is_done=lambda t: store.has_chunk("selection", t.id))


# Selectors whose choice holds for every objective and grip: their chunks from before the selection table
# had those columns take the values written for them now.
_ANY_OBJECTIVE = {"all": "", "stratified": "", **{policy: DEFAULT_OBJECTIVE for policy in PLAN_POLICIES}}


def read_selection(store: RunStore) -> pa.Table | None:
    """The selection stage's chunks, sorted by the table's key; rows of chunks written before the table had
    an objective and a grip (selections of every grasp, stratified or by a bandit on force closure) read with
    the values written for them today. None if there are none."""
    table = store.read_stage("selection", ["object", "selector", "budget", "trial", "rank"])
    if table is None:
        return None
    df = table.to_pandas()
    stale = df.objective.isna() if "objective" in df else np.ones(len(df), dtype=bool)
    if stale.any():
        unknown = sorted(set(df.selector[stale]) - set(_ANY_OBJECTIVE))
        if unknown:
            raise RunFolderError(f"{store.folder}/chunks/selection: written by an older dexsim (no objective for "
                                 f"its {', '.join(unknown)} picks); delete that folder and run the command again "
                                 "to redo the stage")
        df.loc[stale, "objective"] = df.selector[stale].map(_ANY_OBJECTIVE)
        df.loc[stale, "grip"] = ""
    return schema.SELECTION.from_frame(df.sort_values(list(schema.SELECTION.key), kind="stable"))


def selected_grasps(store: RunStore) -> dict[str, np.ndarray]:
    """{object: sorted distinct grasp ids} chosen by any selector."""
    table = read_selection(store)
    if table is None:
        return {}
    df = table.to_pandas()
    return {name: np.unique(g.grasp_id.to_numpy()) for name, g in df.groupby("object", sort=True)}

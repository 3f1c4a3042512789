"""The chain of stages behind `dexsim label`, `simulate`, `plan` and `sweep`: one run folder,
one executor, the stages in order, each resumable.

1. label    - one task per object (experiments.pipeline.label).
2. plan     - one task per object, when a planner is given (experiments.pipeline.plan).
3. select   - one task per object: which grasps to execute (experiments.pipeline.selection).
4. assets   - one task per object and decomposition setting: collision assets (CoACD, cached).
5. simulate - one task per (object, engine, variant, protocol, block of grasps).
6. tables   - objects, grasps, draws, selection, assets, trials, grasp_trials, failures
              (experiments.run.schema), rebuilt from the chunks.

`dexsim label` runs stage 1; `dexsim simulate RUN` runs 3-5 on a labelled run (stage 1 is
already done there: it is the same run); `dexsim sweep` runs them all, then the report. The
manifest pins each stage's config (experiments.run.store), so a folder any command wrote can be
reported on, resumed and extended.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from experiments.pipeline.inputs import (check_files, check_gripper, merge_sources, migrate_run_manifest,
                                         record_gripper)
from experiments.pipeline.label import LABEL_STAGES, LabelConfig, label_stage, labelled_objects, write_label_tables
from experiments.pipeline.pinned import RUN_KIND, label_of_run, label_section, planner_of_run
from experiments.pipeline.plan import PLAN_STAGES, PlannerConfig, plan_stage, write_plan_tables
from experiments.pipeline.plan import to_pinned as plan_section
from experiments.pipeline.selection import SelectionConfig, selected_grasps, selection_stage
from experiments.pipeline.simulate import (SimulationConfig, assets_stage, simulation_stage,
                                           simulation_tasks, write_trial_tables)
from experiments.run import schema
from experiments.run.config import ConfigError, build, to_dict
from experiments.run.executors import Executor, ExecutorConfig
from experiments.run.objects import ObjectSource
from experiments.run.stages import SILENT, Reporter, StageResult, TaskFailure, stored_failures
from experiments.run.store import RunFolderError, RunStore, atomic_write_json, read_manifest

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ObjectFailure:
    """An input object that could not be used: its name, file and one-line reason."""

    object: str
    source: str
    reason: str


@dataclass
class RunResult:
    """What a run command did: the folder, whether it resumed an existing one, each stage's
    result, the objects that could not be used and the tasks that failed every attempt."""

    folder: Path
    resumed: bool
    stages: dict[str, StageResult]
    object_failures: list[ObjectFailure]
    task_failures: list[TaskFailure]

    @property
    def ok(self) -> bool:
        return not self.object_failures and not self.task_failures


def execute(out: str | Path, label: LabelConfig, sources: list[ObjectSource],
            selection: SelectionConfig | None = None, simulation: SimulationConfig | None = None,
            executor: ExecutorConfig = ExecutorConfig(), reporter: Reporter = SILENT,
            only: set[str] | None = None, copy_from: Path | None = None,
            planner: PlannerConfig | None = None, redo_changed: bool = False) -> RunResult:
    """Run (or resume, or extend) the stages the arguments ask for into folder ``out``.

    label and sources are always given (a simulation is of labelled objects); selection and
    simulation add stages 2-4; planner adds the plan stage after the label (experiments.pipeline.plan).
    sources join the objects the folder already has (experiments.pipeline.inputs, which also
    checks their files against what the folder was made from; redo_changed: redo the objects
    whose files or settings changed instead of refusing). only: restrict the later stages to
    these objects. copy_from: a run folder whose label stage (same config, same sources) is
    taken over instead of redone.
    """
    if simulation is not None and simulation.draws > label.n_draws:
        raise ConfigError(f"{simulation.draws} simulated draws per grasp, but the labels have {label.n_draws}: "
                          "simulated draws are a subset of the labelled ones")
    pinned = {"label": label_section(label)}
    if planner is not None:
        pinned["plan"] = plan_section(planner)
    if selection is not None:
        pinned["selection"] = to_dict(selection)
    if simulation is not None:
        settings = simulation.settings
        if settings.gripper != label.gripper:
            raise ConfigError(f"the labels were planned for gripper {label.gripper!r} but the simulation uses "
                              f"{settings.gripper!r}; label again for that gripper")
        planned = label.for_simulation(settings)
        if planned.sampler.jaws != label.sampler.jaws:
            log.warning("the labels' clearance check swept an approach of %.0f mm, the simulation's is %.0f mm: "
                        "grasps the labels call clear may start in collision", 1e3 * label.sampler.jaws.approach_standoff,
                        1e3 * planned.sampler.jaws.approach_standoff)
        pinned["simulation"] = simulation.pinned()
    stages: dict[str, StageResult] = {}
    defaults = {"label": {"config": to_dict(LabelConfig())}, "selection": to_dict(SelectionConfig()),
                "simulation": SimulationConfig().pinned()}
    # A changed gripper profile also changes the pinned config (its opening, its boxes): say which file
    # changed before the store names the first key that differs.
    if (Path(out) / "manifest.json").is_file():
        try:
            check_gripper(Path(out), read_manifest(out, RUN_KIND), label)
        except RunFolderError:
            pass              # not a run folder: the store says so
    with RunStore(out, RUN_KIND, pinned, defaults, migrate=migrate_run_manifest) as store, \
            Executor(executor, ray_temp_dir=store.folder / "ray") as ex:
        record_gripper(store, label)
        if copy_from is not None and Path(copy_from).resolve() != store.folder.resolve():
            store.copy_stages_from(copy_from, LABEL_STAGES + PLAN_STAGES)
        sources = merge_sources(store, sources, redo_changed, reporter)
        check_files(store, sources, redo_changed, reporter)
        stages["label"] = label_stage(store, ex, sources, label, reporter)
        names = [n for n in labelled_objects(store) if only is None or n in only]
        if planner is not None:
            stages["plan"] = plan_stage(store, ex, names, planner, reporter)
        if selection is not None:
            stages["select"] = selection_stage(store, ex, names, selection, label, reporter, planner)
        if simulation is not None:
            chosen = {n: ids for n, ids in selected_grasps(store).items() if n in set(names)}
            stages["assets"], broken = assets_stage(store, ex, sorted(chosen), simulation, reporter)
            tasks = simulation_tasks(store, label, simulation, chosen, skip=broken)
            stages["simulate"] = simulation_stage(store, ex, tasks, reporter)
        write_tables(store, sources)
        _log_timing(store, executor, stages)
        return RunResult(store.folder, store.resumed, stages, object_failures(store),
                         [f for s in stages.values() for f in s.failures])


def write_tables(store: RunStore, sources: list[ObjectSource]) -> None:
    """Every final table, rebuilt from the chunks (deterministic, whatever order tasks ran in)."""
    selection = store.read_stage("selection", list(schema.SELECTION.key))
    chosen = set()
    if selection is not None:
        store.write_table("selection", selection)
        chosen = set(zip(selection["object"].to_pylist(), selection["grasp_id"].to_pylist()))
    write_label_tables(store, sources, chosen)
    write_plan_tables(store)
    write_trial_tables(store)
    failures = stored_failures(store)
    store.write_table("failures", failures if failures is not None else schema.FAILURES.empty())


def object_failures(store: RunStore) -> list[ObjectFailure]:
    table = store.read_stage("label_objects", ["object"])
    if table is None:
        return []
    df = table.to_pandas()
    return [ObjectFailure(r.object, r.source, r.reason) for r in df[df.status != "ok"].itertuples()]


def _log_timing(store: RunStore, executor: ExecutorConfig, stages: dict[str, StageResult]) -> None:
    """Append this command's stage timings to timing.json (not a result: it varies)."""
    path = store.folder / "timing.json"
    runs = json.loads(path.read_text()) if path.exists() else []
    runs.append({"executor": executor.kind, "workers": executor.n_workers,
                 **{name: s.as_dict() for name, s in stages.items()}})
    atomic_write_json(path, runs)


def simulate_run(run: str | Path, simulation: SimulationConfig, selection: SelectionConfig | None = None,
                 out: str | Path | None = None, only: set[str] | None = None,
                 executor: ExecutorConfig = ExecutorConfig(), reporter: Reporter = SILENT,
                 redo_changed: bool = False) -> RunResult:
    """Simulate the grasps of a labelled run: in the run's own folder (extending it), or in a new
    folder ``out`` that takes the run's labels over. selection: default every candidate (or
    the selection the run already pins)."""
    label, sources = label_of_run(run)
    if only:
        unknown = sorted(set(only) - set(labelled_objects(Path(run))))
        if unknown:
            raise RunFolderError(f"{run}: no labelled object {unknown[0]!r} "
                                 f"(have: {', '.join(labelled_objects(Path(run))) or 'none'})")
    if selection is None:
        pinned = read_manifest(run)["pinned"].get("selection")
        selection = build(SelectionConfig, pinned) if pinned else SelectionConfig(mode="all")
    target = Path(out) if out is not None else Path(run)
    return execute(target, label, sources, selection, simulation, executor, reporter, only=only,
                   copy_from=Path(run) if target.resolve() != Path(run).resolve() else None,
                   planner=planner_of_run(run), redo_changed=redo_changed)

"""The run pipeline behind `dexsim label`, `simulate` and `sweep`: one run folder, one executor,
the stages in order, each resumable.

1. label    - one task per object (experiments.label).
2. select   - one task per object: which grasps to execute (experiments.selection).
3. assets   - one task per object and decomposition setting: collision assets (CoACD, cached).
4. simulate - one task per (object, engine, variant, protocol, block of grasps).
5. tables   - objects, grasps, draws, selection, assets, trials, grasp_trials, failures
              (experiments.schema), rebuilt from the chunks.

`dexsim label` runs stage 1; `dexsim simulate RUN` runs 2-4 on a labelled run (stage 1 is
already done there: it is the same run); `dexsim sweep` runs them all, then the report. The
manifest pins each stage's config (experiments.store), so a folder any command wrote can be
reported on, resumed and extended.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from experiments import schema
from experiments.config import ConfigError, apply_overrides, build, load_toml, to_dict
from experiments.executors import Executor, ExecutorConfig
from experiments.label import LABEL_STAGES, LabelConfig, label_stage, labelled_objects, write_label_tables
from experiments.objects import ObjectSource, load_manifest, sources_from_paths
from experiments.plan import PLAN_STAGES, PlannerConfig, plan_stage, write_plan_tables
from experiments.plan import to_pinned as plan_section
from experiments.selection import SelectionConfig, selected_grasps, selection_stage
from experiments.simulate import (SimulationConfig, assets_stage, default_settings, simulation_stage, simulation_tasks,
                                  variant_configs, write_trial_tables)
from experiments.stages import SILENT, Reporter, StageResult, TaskFailure, stored_failures
from experiments.store import RunFolderError, RunStore, atomic_write_json, read_manifest

log = logging.getLogger(__name__)

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DEMO_CONFIG = CONFIG_DIR / "demo.toml"
RUN_KIND = "run"


@dataclass(frozen=True)
class ObjectsConfig:
    """Which objects: a manifest and/or mesh paths (files or folders), optionally
    filtered by name and truncated to the first ``limit`` (0 = all)."""

    manifest: str = ""
    paths: tuple[str, ...] = ()
    scale: float = 1.0
    names: tuple[str, ...] = ()
    limit: int = 0


@dataclass(frozen=True)
class ReportConfig:
    """videos: replay videos of the most surprising draws (high P_F dropped, low P_F held);
    object_videos: a per-object replay (best and worst grasp by P_F, PyBullet and MuJoCo side by
    side, experiments.videos.object_replays) of every simulated object."""

    videos: int = 6
    bootstrap: int = 1000
    object_videos: bool = False


@dataclass(frozen=True)
class SweepConfig:
    """label, objects, selection, simulation, executor, report: the stages' settings (docs/runs.md).
    plan: the database and planner, used when the selection executes the planner's grasps
    (selection.mode = "plan") or the grasps planning policies return (selection.policies)."""

    label: LabelConfig = field(default_factory=LabelConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    plan: PlannerConfig = field(default_factory=PlannerConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    report: ReportConfig = field(default_factory=ReportConfig)

    def __post_init__(self) -> None:
        if self.simulation.draws > self.label.n_draws:
            raise ValueError(f"simulation.draws ({self.simulation.draws}) cannot exceed label.n_draws "
                             f"({self.label.n_draws}): simulated draws are a subset of the labelled ones")


def load_sweep_config(path: str | Path | None, overrides: list[str]) -> tuple[SweepConfig, Path]:
    """A sweep config from TOML plus overrides; relative object paths resolve against the file.

    The gripper the grasps are planned for is the simulated one (simulation.settings.gripper):
    the label config is planned for it (LabelConfig.for_gripper); naming another gripper
    in the label table, or setting the jaw opening or boxes by hand, is an error.
    """
    path = Path(path) if path else None
    mapping = apply_overrides(load_toml(path) if path else {}, overrides)
    base = path.parent if path else Path.cwd()
    planned = mapping.get("label", {})
    if planned.get("prepare", {}).get("gripper_width") is not None or planned.get("sampler", {}).get("jaws"):
        raise ConfigError("label.prepare.gripper_width and label.sampler.jaws come from the gripper profile "
                          "in a sweep; set simulation.settings.gripper instead")
    config = build(SweepConfig, mapping)
    settings = default_settings(config.simulation)
    if "gripper" in planned and planned["gripper"] != settings.gripper:
        raise ConfigError(f"label.gripper ({planned['gripper']!r}) differs from simulation.settings.gripper "
                          f"({settings.gripper!r}); a sweep plans for what it simulates: set only the latter")
    config = dataclasses.replace(config, label=config.label.for_simulation(settings))
    variant_configs(config.simulation)       # every simulation variant must build, before any work starts
    return config, base


def resolve_sources(config: ObjectsConfig, base: Path) -> list[ObjectSource]:
    sources: list[ObjectSource] = []
    if config.manifest:
        manifest = Path(config.manifest)
        sources += load_manifest(manifest if manifest.is_absolute() else base / manifest)
    sources += sources_from_paths([p if Path(p).is_absolute() else base / p for p in config.paths], config.scale)
    if config.names:
        keep = set(config.names)
        sources = [s for s in sources if s.name in keep]
    return sources[: config.limit] if config.limit else sources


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


def _label_section(config: LabelConfig, sources: list[ObjectSource]) -> dict:
    return {"config": to_dict(config), "sources": [{"name": s.name, "path": str(s.path), "scale": s.scale,
                                                    "category": s.category, "units": s.units,
                                                    "geometry": s.geometry, "grasps": s.grasps} for s in sources]}


def label_of_run(folder: str | Path) -> tuple[LabelConfig, list[ObjectSource]]:
    """The label config and the sources a run folder was labelled with. Raises RunFolderError."""
    manifest = read_manifest(folder, RUN_KIND)
    section = manifest["pinned"].get("label")
    if section is None:
        raise RunFolderError(f"{folder}: holds no labels (run `dexsim label` first)")
    try:
        config = build(LabelConfig, section["config"])
    except ConfigError as exc:
        raise RunFolderError(f"{folder}/manifest.json: {exc}") from None
    return config, [ObjectSource(**(s | {"path": Path(s["path"])})) for s in section["sources"]]


def execute(out: str | Path, label: LabelConfig, sources: list[ObjectSource],
            selection: SelectionConfig | None = None, simulation: SimulationConfig | None = None,
            executor: ExecutorConfig = ExecutorConfig(), reporter: Reporter = SILENT,
            only: set[str] | None = None, copy_from: Path | None = None,
            planner: PlannerConfig | None = None) -> RunResult:
    """Run (or resume, or extend) the stages the arguments ask for into folder ``out``.

    label and sources are always given (a simulation is of labelled objects); selection and
    simulation add stages 2-4; planner adds the plan stage after the label (experiments.plan).
    only: restrict the later stages to these objects. copy_from: a run folder whose label stage
    (same config, same sources) is taken over instead of redone.
    """
    if simulation is not None and simulation.draws > label.n_draws:
        raise ConfigError(f"{simulation.draws} simulated draws per grasp, but the labels have {label.n_draws}: "
                          "simulated draws are a subset of the labelled ones")
    pinned = {"label": _label_section(label, sources)}
    if planner is not None:
        pinned["plan"] = plan_section(planner)
    if selection is not None:
        pinned["selection"] = to_dict(selection)
    if simulation is not None:
        settings = default_settings(simulation)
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
    with RunStore(out, RUN_KIND, pinned, defaults) as store, \
            Executor(executor, ray_temp_dir=store.folder / "ray") as ex:
        if copy_from is not None and Path(copy_from).resolve() != store.folder.resolve():
            store.copy_stages_from(copy_from, LABEL_STAGES + PLAN_STAGES)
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


def run_sweep(config: SweepConfig, sources: list[ObjectSource], out: str | Path,
              reporter: Reporter = SILENT) -> RunResult:
    """Every stage of a sweep into ``out`` (resuming it if it holds the same sweep)."""
    if not sources:
        raise ConfigError("the config selects no objects (objects.manifest / objects.paths / objects.names)")
    uses_plan = config.selection.mode == "plan" or bool(config.selection.policies)
    return execute(out, config.label, sources, config.selection, config.simulation, config.executor, reporter,
                   planner=config.plan if uses_plan else None)


def simulate_run(run: str | Path, simulation: SimulationConfig, selection: SelectionConfig | None = None,
                 out: str | Path | None = None, only: set[str] | None = None,
                 executor: ExecutorConfig = ExecutorConfig(), reporter: Reporter = SILENT) -> RunResult:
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
                   planner=planner_of_run(run))


def planner_of_run(folder: str | Path) -> PlannerConfig | None:
    """The planner settings a run pins (None for a run without a plan)."""
    section = read_manifest(folder, RUN_KIND)["pinned"].get("plan")
    if section is None:
        return None
    return build(PlannerConfig, {k: v for k, v in section.items() if k not in ("weights", "strength")})


def simulation_of_run(folder: str | Path) -> SimulationConfig | None:
    """The simulation config a run folder pins (None if it has not been simulated)."""
    section = read_manifest(folder, RUN_KIND)["pinned"].get("simulation")
    if section is None:
        return None
    return build(SimulationConfig, {k: v for k, v in section.items() if k != "conditions"})


def report_run(folder: str | Path, bootstrap: int = 1000, videos: int = 0, best_and_worst: bool = False,
               cache_dir: str | Path | None = None, object_videos: bool = False) -> Path:
    """Film the run's most surprising trials and, if asked, per-object replays (their best and worst
    grasps, both engines side by side) of a few objects (best_and_worst) or of every one (object_videos),
    then write its report; the folder is locked meanwhile. Returns the page's path."""
    from experiments.report import build_report
    from experiments.videos import DEMO_OBJECTS, object_replays, surprising_videos
    simulation = simulation_of_run(folder)
    cache = Path(cache_dir or (simulation.cache_dir if simulation else SimulationConfig().cache_dir)).resolve()
    timing = default_settings(simulation).timing if simulation else None
    with RunStore(folder, RUN_KIND, {}) as store:
        replays = []
        if simulation and (best_and_worst or object_videos):
            simulated = sorted(set(schema.read(store.folder, schema.TRIALS).object))
            names = simulated if object_videos else ([n for n in DEMO_OBJECTS if n in simulated] or simulated[:2])
            replays = object_replays(store.folder, names, cache_dir=cache)
        films = surprising_videos(store.folder, videos, cache) if simulation else []
        return build_report(store.folder, reps=bootstrap, videos=films, object_videos=replays,
                            slip_bound=timing.max_slip if timing else None,
                            rotation_bound=timing.max_rotation if timing else None)

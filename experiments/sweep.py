"""`dexsim sweep CONFIG`: plan, label, simulate and store, resumably, on any executor.

Stages (each a set of tasks whose results are stored as chunks, see
experiments.store.RunStore):

1. label   - one task per object: prepare the mesh, sample K antipodal
             candidates, P_F with N draws and epsilon (experiments.label).
2. select  - in this process: which grasps to execute (all candidates, a
             sample stratified over P_F, or the picks of a bandit policy).
3. simulate - one task per (object, engine, contact-settings variant,
             protocol, block of grasps): M of the same draws per grasp.
4. tables  - draws.parquet (one row per simulated draw, with the analytic
             closure of the same draw), grasps.parquet, objects.parquet,
             failures.parquet; then the report (experiments.report).

A run folder is keyed by its resolved config: rerunning the same command
finishes an interrupted run; a changed config is refused.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
import pyarrow as pa
from tqdm import tqdm

from experiments.config import ConfigError, apply_overrides, build, load_toml, to_dict
from experiments.executors import Executor, ExecutorConfig, Task, TaskResult
from experiments.label import (LabelConfig, draw_table, grasp_table, grasps_from_table, label_object, object_row,
                               objects_table)
from experiments.objects import ObjectSource, load_manifest, sources_from_paths
from experiments.sim_stage import (simulation_tables, simulation_tasks, sim_settings_record, store_simulation,
                                   variant_configs)
from experiments.store import RunStore, atomic_write_json
from planning.mesh import MeshError, load_prepared, save_prepared
from planning.noise import stream_seed
from sim.config import SimConfig
from sim.gripper import load_gripper

SelectionMode = Literal["all", "stratified", "bandit"]
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DEMO_CONFIG = CONFIG_DIR / "demo.toml"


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
class SelectionConfig:
    """Which candidates to execute per object.

    mode "all": every candidate; "stratified": ``grasps_per_object`` spread evenly
    over ``bins`` equal P_F bins (so low, middle and high P_F are all tested;
    a bin with too few grasps gives its share to the others); "bandit": the
    ``grasps_per_object`` best arms of ``policy`` after ``iterations`` pulls.
    """

    mode: SelectionMode = "stratified"
    grasps_per_object: int = 50
    bins: int = 5
    policy: str = "thompson"
    iterations: int = 500


@dataclass(frozen=True)
class ContactVariant:
    """A named set of overrides of the simulation settings (dotted keys), e.g.
    {name = "condim6", engines = ["mujoco"], set = ["mujoco.condim=6"]}."""

    name: str = "default"
    engines: tuple[str, ...] = ()
    set: tuple[str, ...] = ()


@dataclass(frozen=True)
class SimulationConfig:
    """engines and protocols to run; draws: M per grasp (the first M label draws);
    trials_per_task: grasps are grouped so that a task runs about this many trials;
    settings: the simulator's own config table (sim.config.SimConfig);
    variants: contact-settings variants beside the default."""

    engines: tuple[str, ...] = ("pybullet", "mujoco")
    protocols: tuple[str, ...] = ("lift",)
    draws: int = 20
    trials_per_task: int = 200
    settings: dict = field(default_factory=dict)
    variants: tuple[ContactVariant, ...] = ()
    cache_dir: str = "results/cache/coacd"


@dataclass(frozen=True)
class ReportConfig:
    """videos: replay videos of the most surprising draws (high P_F dropped, low P_F held)."""

    videos: int = 6
    bootstrap: int = 1000


@dataclass(frozen=True)
class SweepConfig:
    label: LabelConfig = field(default_factory=LabelConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    report: ReportConfig = field(default_factory=ReportConfig)

    def __post_init__(self) -> None:
        if self.simulation.draws > self.label.n_draws:
            raise ValueError(f"simulation.draws ({self.simulation.draws}) cannot exceed label.n_draws "
                             f"({self.label.n_draws}): simulated draws are a subset of the labelled ones")


def load_sweep_config(path: str | Path | None, overrides: list[str]) -> tuple[SweepConfig, Path]:
    """A sweep config from TOML plus overrides; relative object paths resolve against the file.

    The jaw opening and the pad and palm boxes the grasps are planned for come
    from the simulated gripper's profile; setting them in the label table is an error.
    """
    path = Path(path) if path else None
    mapping = apply_overrides(load_toml(path) if path else {}, overrides)
    base = path.parent if path else Path.cwd()
    config = build(SweepConfig, mapping)
    spec = load_gripper(build(SimConfig, dict(config.simulation.settings)).gripper)
    planned = mapping.get("label", {})
    if planned.get("prepare", {}).get("gripper_width") is not None or planned.get("sampler", {}).get("jaws"):
        raise ConfigError("label.prepare.gripper_width and label.sampler.jaws come from the gripper profile "
                          f"({spec.name}) in a sweep; set simulation.settings.gripper instead")
    label = dataclasses.replace(
        config.label, prepare=dataclasses.replace(config.label.prepare, gripper_width=spec.max_opening),
        sampler=dataclasses.replace(config.label.sampler, jaws=spec.jaw_geometry()),
        gripper_collisions=planned.get("gripper_collisions", True))
    config = dataclasses.replace(config, label=label)
    variant_configs(config)              # every simulation variant must build, before any work starts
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


# -- stage 1: label ---------------------------------------------------------------------------------

def label_task(source: ObjectSource, config: LabelConfig) -> dict:
    """Worker: label one object. Bad input is a result (an error row), not an exception."""
    try:
        labels = label_object(source, config)
    except MeshError as exc:
        return {"row": object_row(source, error=exc.problem)}
    return {"row": object_row(source, labels), "grasps": grasp_table(labels),
            "draws": draw_table(labels), "prepared": labels.obj}


def _store_label(store: RunStore, result: TaskResult, source: ObjectSource) -> None:
    if not result.ok:
        row = object_row(source, error=f"labelling failed after {result.attempts} attempts: {result.error}")
        value = {"row": row}
    else:
        value = result.value
    if "prepared" in value:
        target = store.folder / "objects" / source.name / "prepared"
        tmp = target.with_name(".prepared.tmp-dir")
        shutil.rmtree(tmp, ignore_errors=True)
        save_prepared(value["prepared"], tmp)
        shutil.rmtree(target, ignore_errors=True)
        tmp.rename(target)
        store.write_chunk("label_grasps", source.name, value["grasps"])
        store.write_chunk("label_draws", source.name, value["draws"])
    # Written last: its presence marks the object done.
    store.write_chunk("label_objects", source.name, objects_table([value["row"]]))


# -- stage 2: select --------------------------------------------------------------------------------

def select_grasps(pf: np.ndarray, config: SelectionConfig, seed: int) -> np.ndarray:
    """Indices (sorted) of the candidates to execute, given their P_F (K,)."""
    k = len(pf)
    n = min(config.grasps_per_object, k)
    if config.mode == "all" or n == k:
        return np.arange(k)
    rng = np.random.default_rng(seed)
    if config.mode == "stratified":
        edges = np.linspace(0.0, 1.0, config.bins + 1)
        which = np.clip(np.digitize(pf, edges[1:-1]), 0, config.bins - 1)
        pools = [list(rng.permutation(np.flatnonzero(which == b))) for b in range(config.bins)]
        chosen: list[int] = []
        while len(chosen) < n:
            for pool in pools:           # round robin: empty bins pass their turn on
                if pool and len(chosen) < n:
                    chosen.append(int(pool.pop()))
        return np.sort(np.array(chosen))
    raise ValueError(f"selection mode {config.mode!r} needs the bandit stage")


def _selection(store: RunStore, config: SweepConfig) -> dict[str, np.ndarray]:
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"])
    if grasps is None:
        return {}
    df = grasps.select(["object", "grasp_id", "pf"]).to_pandas()
    out = {}
    for name, g in df.groupby("object", sort=True):
        pf = g.pf.to_numpy()
        if config.selection.mode == "bandit":
            idx = bandit_selection(store, name, config)
        else:
            idx = select_grasps(pf, config.selection, stream_seed(config.label.seed, name, "select"))
        out[name] = g.grasp_id.to_numpy()[idx]
    return out


def bandit_selection(store: RunStore, name: str, config: SweepConfig) -> np.ndarray:
    """The ``grasps_per_object`` arms with the highest lower confidence bound (the published
    Dex-Net rule) after ``iterations`` pulls of ``policy``, evaluating the label draws lazily."""
    from scipy.special import betaincinv

    from planning.bandits import BanditConfig, LazyClosureOracle, bandit_rng, run_bandit
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"]).to_pandas()
    g = grasps[grasps.object == name]
    obj = load_prepared(store.folder / "objects" / name / "prepared")
    grasp_set = grasps_from_table(g)
    oracle = LazyClosureOracle(obj, grasp_set, config.label.noise, config.label.seed, config.label.friction)
    bandit = BanditConfig(policy=config.selection.policy, n_iterations=config.selection.iterations)
    trace = run_bandit(oracle, len(grasp_set), bandit, bandit_rng(config.label.seed, name, 0))
    lcb = betaincinv(trace.final.alpha, trace.final.beta, 1.0 - bandit.confidence)
    order = np.argsort(-lcb, kind="stable")[: config.selection.grasps_per_object]
    return np.sort(order)


# -- driver -----------------------------------------------------------------------------------------

def run_sweep(config: SweepConfig, sources: list[ObjectSource], out: str | Path,
              progress: bool = True) -> RunStore:
    """Run (or finish) a sweep into the folder ``out``; returns its store.

    Each invocation appends the stages' wall time and summed task time to
    ``timing.json`` (not part of the results: it varies from run to run).
    """
    resolved = to_dict(config) | {"sources": [[s.name, str(s.path), s.scale, s.category] for s in sources],
                                  "sim_conditions": sim_settings_record(config)}
    store = RunStore(out, "sweep", resolved)
    by_name = {s.name: s for s in sources}
    timing = {"executor": config.executor.kind, "workers": config.executor.n_workers}

    with Executor(config.executor, ray_temp_dir=store.folder / "ray") as executor:
        todo = [Task(s.name, label_task, (s, config.label)) for s in sources
                if not store.has_chunk("label_objects", s.name)]
        with tqdm(total=len(todo), desc="label", unit="obj", disable=not progress) as bar, \
                _StageClock(timing, "label", len(todo)) as clock:
            def on_label(result: TaskResult) -> None:
                _store_label(store, result, by_name[result.task.id])
                clock.add(result.seconds)
                bar.update()
            executor.run(todo, on_label)

        selection = _selection(store, config)
        cache_dir = Path(config.simulation.cache_dir).resolve()
        tasks = [t for t in simulation_tasks(store, config, selection, cache_dir)
                 if not store.has_chunk("sim", t.id)]
        # Largest blocks first, so that the last tasks to finish are short ones.
        tasks.sort(key=lambda t: -len(t.args[0].grasp_ids))
        trials = sum(len(t.args[0].grasp_ids) * len(t.args[0].draw_ids) for t in tasks)
        with tqdm(total=trials, desc="simulate", unit="trial", disable=not progress) as bar, \
                _StageClock(timing, "simulate", len(tasks), trials=trials) as clock:
            def on_sim(result: TaskResult) -> None:
                store_simulation(store, result)
                clock.add(result.seconds)
                bar.update(len(result.task.args[0].grasp_ids) * len(result.task.args[0].draw_ids))
            executor.run(tasks, on_sim)
    write_tables(store, selection, config)
    log = store.folder / "timing.json"
    runs = json.loads(log.read_text()) if log.exists() else []
    atomic_write_json(log, runs + [timing])
    return store


class _StageClock:
    """Wall time of a stage and the summed time its tasks spent working, into ``timing[stage]``."""

    def __init__(self, timing: dict, stage: str, tasks: int, **extra):
        self.entry = {"tasks": tasks, "task_seconds": 0.0, **extra}
        timing[stage] = self.entry

    def add(self, seconds: float) -> None:
        self.entry["task_seconds"] += seconds

    def __enter__(self) -> "_StageClock":
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.entry["wall_seconds"] = time.perf_counter() - self.start


def write_tables(store: RunStore, selection: dict[str, np.ndarray], config: SweepConfig) -> None:
    """The final tables, rebuilt from the chunks (deterministic, whatever order tasks ran in)."""
    store.write_table("objects", store.read_stage("label_objects", ["object"]))
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"])
    if grasps is not None:
        chosen = {(n, int(i)) for n, sel in selection.items() for i in sel}
        flags = [(n, int(i)) in chosen for n, i in zip(grasps["object"].to_pylist(), grasps["grasp_id"].to_numpy())]
        store.write_table("grasps", grasps.append_column("selected", pa.array(flags)))
    for name, table in simulation_tables(store).items():
        store.write_table(name, table)


def surprising_videos(store: RunStore, config: SweepConfig) -> list[tuple[str, Path]]:
    """Render the report's most surprising draws (high P_F dropped, low P_F held); (caption, path) pairs."""
    from experiments.report import surprising_draws
    from experiments.videos import render_draws
    if config.report.videos <= 0 or not (store.folder / "draws.parquet").exists():
        return []
    picks = surprising_draws(pd.read_parquet(store.folder / "draws.parquet"), config.report.videos)
    rendered = render_draws(store.folder, config, picks, store.folder / "report" / "videos",
                            Path(config.simulation.cache_dir).resolve())
    return [(f"{r.object} grasp {r.grasp_id} draw {r.draw}, {r.engine}/{r.variant}/{r.protocol}: "
             f"P_F {r.pf:.2f}, {r.outcome} in the sweep, {rendered[i][1]} on camera", rendered[i][0])
            for i, r in enumerate(picks.itertuples(index=False))]


def best_and_worst_videos(store: RunStore, config: SweepConfig, objects: tuple[str, ...] = ("mug", "bunny"),
                          ) -> list[tuple[str, Path]]:
    """Videos of the highest- and lowest-P_F executed grasp of a few objects in every engine (draw 0)."""
    from experiments.videos import render_draws
    d = pd.read_parquet(store.folder / "draws.parquet")
    d = d[(d.draw == 0) & (d.variant == "default") & (d.protocol == config.simulation.protocols[0])]
    names = [n for n in objects if n in set(d.object)] or sorted(set(d.object))[:2]
    picks, captions = [], []
    for name in names:
        rows = d[d.object == name]
        for which, pf in (("best", rows.pf.max()), ("worst", rows.pf.min())):
            grasp_id = int(rows[rows.pf == pf].grasp_id.min())
            for _, row in rows[rows.grasp_id == grasp_id].sort_values("engine").iterrows():
                picks.append(row)
                captions.append(f"{name}: {which} executed grasp {grasp_id} (P_F {pf:.2f}), {row.engine}, "
                                f"draw 0: {row.outcome}")
    if not picks:
        return []
    rendered = render_draws(store.folder, config, pd.DataFrame(picks), store.folder / "report" / "videos",
                            Path(config.simulation.cache_dir).resolve())
    return [(captions[i], rendered[i][0]) for i in range(len(picks))]


def sweep_and_report(config_path: Path | None, overrides: list[str], out: Path | None, progress: bool,
                     extra_videos=None) -> tuple[RunStore, Path]:
    """The whole main job: sweep, videos of surprising draws (and extra_videos(store) if given), report."""
    from experiments.report import build_report
    config, base = load_sweep_config(config_path, overrides)
    sources = resolve_sources(config.objects, base)
    if not sources:
        raise ConfigError("the config selects no objects (objects.manifest / objects.paths / objects.names)")
    out = out or Path("results") / (Path(config_path).stem if config_path else "sweep")
    store = run_sweep(config, sources, out, progress=progress)
    videos = surprising_videos(store, config)
    if extra_videos:
        videos = extra_videos(store, config) + videos
    return store, build_report(store.folder, reps=config.report.bootstrap, videos=videos)


def cmd_sweep(args) -> int:
    store, page = sweep_and_report(args.config, args.set, args.out, not args.quiet)
    failed = _failed_objects(store)
    for name, source, reason in failed:
        print(f"dexsim: object {name} ({source}) not used: {reason}")
    print(f"report: {page}")
    return 0


def _failed_objects(store: RunStore) -> list[tuple[str, str, str]]:
    table = store.read_stage("label_objects", ["object"])
    if table is None:
        return []
    df = table.to_pandas()
    return [(r.object, r.source, r.reason) for r in df[df.status != "ok"].itertuples()]


def register(sub) -> None:
    p = sub.add_parser("sweep", help="plan, label, simulate in both engines, and report (the main job)",
                       description="Run the sweep a TOML config describes (see experiments/configs/): "
                                   "label candidates' P_F, execute the selected grasps in PyBullet and "
                                   "MuJoCo under the same noise draws, store everything in a run folder "
                                   "and write the correlation report. Interrupted runs resume.")
    p.add_argument("config", type=Path, help="sweep config (TOML)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set executor.kind=ray (repeatable)")
    p.add_argument("--out", type=Path, help="run folder (default results/<config name>)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_sweep)

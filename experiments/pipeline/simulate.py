"""The simulation stages: collision assets per object, then blocks of selected grasps run in
each engine under each contact-settings variant and protocol, for the first M label draws of
each grasp (so every trial pairs with the analytic label of the same draw).

``assets``: one task per (object, decomposition settings): CoACD (or the cached result).
``simulate``: one task per (object, engine, variant, protocol, block of grasps)
(sim.session.SimTask). ``write_trial_tables`` joins the stored trials with the analytic
draws and grasps: trials.parquet, grasp_trials.parquet, assets.parquet (experiments.run.schema).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from experiments.pipeline.label import LabelConfig, grasps_from_table, world_from_table
from experiments.run import progress, schema
from experiments.run.config import ConfigError, apply_overrides, build, to_dict
from experiments.run.executors import Executor, Task, TaskResult
from experiments.run.stages import SILENT, Reporter, StageResult, run_stage
from experiments.run.store import RunStore
from planning.mesh import load_prepared
from sim.assets import collision_assets
from sim.config import DecompositionConfig, SimConfig
from sim.gripper import GripperError
from sim.gripper_profiles import load_gripper
from sim.session import ENGINES, SimTask, run_task
from sim.trial import OUTCOMES, STAGES

log = logging.getLogger(__name__)

DEFAULT_VARIANT = "default"
DEFAULT_CACHE_DIR = "results/cache/collision"


@dataclass(frozen=True)
class ContactVariant:
    """A named set of overrides of the simulation settings (dotted keys), e.g.
    {name = "condim6", engines = ["mujoco"], set = ["mujoco.condim=6"]}."""

    name: str = "default"
    engines: tuple[str, ...] = ()
    set: tuple[str, ...] = ()


@dataclass(frozen=True)
class SimulationConfig:
    """What a run simulates (docs/sim.md)."""

    engines: tuple[str, ...] = ("pybullet", "mujoco")
    """The engines, each on the same draws (sim.session.ENGINES)."""
    protocols: tuple[str, ...] = ("lift",)
    """The load protocols (sim.config.Protocol), each a condition of its own."""
    draws: int = 20
    """M per grasp: the first M of the label's draws."""
    trials_per_task: int = 200
    """Grasps are grouped so that a task runs about this many trials."""
    settings: SimConfig = field(default_factory=SimConfig)
    """The simulator's settings (sim.config.SimConfig): the default variant's."""
    variants: tuple[ContactVariant, ...] = ()
    """Contact-settings variants beside the default."""
    cache_dir: str = DEFAULT_CACHE_DIR
    """Where collision assets are cached (shared across runs; not part of the results)."""

    def __post_init__(self) -> None:
        if self.draws < 1 or self.trials_per_task < 1:
            raise ValueError("simulation.draws and trials_per_task must be at least 1")
        if not self.engines or not self.protocols:
            raise ValueError("simulation.engines and protocols must not be empty")

    def pinned(self) -> dict:
        """What the simulated results depend on (the cache folder is only where files are kept)."""
        return {k: v for k, v in to_dict(self).items() if k != "cache_dir"} | {"conditions": {
            "/".join(key): to_dict(c) for key, c in variant_configs(self).items()}}


def variant_configs(config: SimulationConfig) -> dict[tuple[str, str, str], SimConfig]:
    """The SimConfig of every (engine, variant, protocol) to run; raises ConfigError early."""
    unknown = sorted(set(config.engines) - set(ENGINES))
    if unknown:
        raise ConfigError(f"simulation.engines: unknown engine {unknown[0]!r} (expected {', '.join(ENGINES)})")
    names = [DEFAULT_VARIANT] + [v.name for v in config.variants]
    if len(set(names)) != len(names):
        raise ConfigError("simulation.variants: names must be unique and not 'default'")
    out = {}
    for protocol in config.protocols:
        for engine in config.engines:
            for variant in [None, *config.variants]:
                if variant is not None and variant.engines and engine not in variant.engines:
                    continue
                mapping = apply_overrides(to_dict(config.settings) | {"protocol": protocol},
                                          list(variant.set) if variant else [])
                name = variant.name if variant else DEFAULT_VARIANT
                try:
                    out[(engine, name, protocol)] = c = build(SimConfig, mapping)
                except ConfigError as exc:
                    raise ConfigError(f"simulation variant {name!r}: {exc}") from None
                if c.fingertips != "pads":          # a sphere must fit the gripper's pads: say so before any trial
                    try:
                        load_gripper(c.gripper).finger_parts(0, c.fingertips, c.fingertip_radius)
                    except GripperError as exc:
                        raise ConfigError(f"simulation variant {name!r}: fingertip_radius: {exc}") from None
    return out


# -- assets -----------------------------------------------------------------------------------------

def _decomposition_key(config: DecompositionConfig) -> str:
    return hashlib.blake2b(json.dumps(to_dict(config), sort_keys=True).encode(), digest_size=4).hexdigest()


def assets_task(prepared: Path, cache_dir: Path, decomposition: DecompositionConfig) -> pa.Table:
    """Worker: the object's collision assets (decomposed now or found in the cache), as an assets row."""
    obj = load_prepared(prepared)
    a = collision_assets(obj, cache_dir, decomposition, progress=progress.say)
    if a.flagged:
        log.info("%s: the decomposition stays outside the true surface (%.1f %% of its volume, vertices up to "
                 "%.1f mm out)", obj.name, 100 * a.outside_fraction, 1e3 * a.max_outside_distance)
    return schema.ASSETS.table({"object": [obj.name], "assets_key": [a.key], "method": [a.method],
                                "fell_back": [a.fell_back], "reason": [a.reason], "pieces": [len(a.pieces)],
                                "vertices": [a.n_vertices], "seconds": [a.seconds],
                                "outside_fraction": [a.outside_fraction],
                                "max_outside_distance": [a.max_outside_distance],
                                "max_outside_depth": [a.max_outside_depth], "refinements": [a.refinements],
                                "flagged": [a.flagged]})


def assets_stage(store: RunStore, executor: Executor, names: list[str], config: SimulationConfig,
                 reporter: Reporter = SILENT) -> tuple[StageResult, set[tuple[str, str]]]:
    """Decompose every object once per distinct decomposition setting. Returns the stage result and
    the (object, decomposition key) pairs whose assets could not be made."""
    decompositions = {_decomposition_key(c.decomposition): c.decomposition for c in variant_configs(config).values()}
    cache = Path(config.cache_dir).resolve()
    tasks = [Task(f"{n}__{key}", assets_task, (store.object_dir(n) / "prepared", cache, dec), labels={"object": n})
             for n in names for key, dec in sorted(decompositions.items())]

    def on_result(result: TaskResult) -> None:
        store.write_chunk("assets", result.task.id, result.value)

    result = run_stage(store, executor, "assets", tasks, on_result, reporter, unit="object")
    broken = {tuple(f.task.rsplit("__", 1)) for f in result.failures}
    return result, broken


# -- simulation -------------------------------------------------------------------------------------

def simulation_tasks(store: RunStore, label: LabelConfig, config: SimulationConfig,
                     selection: dict[str, np.ndarray], skip: set[tuple[str, str]] = frozenset()) -> list[Task]:
    """One task per (object, label condition, engine, variant, protocol, block of grasps), largest blocks
    first. Objects in ``skip`` (object, decomposition key) have no collision assets and are left out."""
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"])
    if grasps is None:
        return []
    df = grasps.to_pandas().set_index(["object", "grasp_id"])
    draw_ids = np.arange(config.draws)
    per_task = max(1, config.trials_per_task // config.draws)
    cache = Path(config.cache_dir).resolve()
    tasks = []
    for (engine, variant, protocol), sim_config in variant_configs(config).items():
        key = _decomposition_key(sim_config.decomposition)
        for condition in label.conditions:
            noise, grip, support = condition
            for name in sorted(selection):
                if (name, key) in skip:
                    continue
                ids = np.asarray(selection[name])
                for block, start in enumerate(range(0, len(ids), per_task)):
                    chosen = ids[start:start + per_task]
                    rows = df.loc[name].loc[chosen]
                    grasp_set = grasps_from_table(rows)
                    sim_task = SimTask(
                        engine=engine, prepared=store.object_dir(name) / "prepared", cache_dir=cache,
                        config=sim_config, object_id=name,
                        centers=grasp_set.centers, axes=grasp_set.axes, approaches=grasp_set.approaches,
                        width=grasp_set.width, grasp_ids=chosen, draw_ids=draw_ids, noise=label.noise_model(noise),
                        seed=label.seed, grip=label.grip(grip), object_world=world_from_table(rows),
                        support=support)
                    # The main condition keeps the ids of runs that had one condition only; another names
                    # what it changes.
                    suffix = "".join(f"__{x}" for x, m in zip(condition, label.main_condition) if x != m)
                    tasks.append(Task(f"{name}__{engine}__{variant}__{protocol}__{block:04d}{suffix}", simulate_block,
                                      (sim_task, condition, variant, protocol), size=len(chosen) * len(draw_ids),
                                      labels={"object": name, "engine": engine, "variant": variant,
                                              "protocol": protocol}))
    # Largest blocks first, so that the last tasks to finish are short ones.
    tasks.sort(key=lambda t: -t.size)
    return tasks


def simulate_block(task: SimTask, condition: tuple[str, str, str], variant: str, protocol: str) -> pa.Table:
    """Worker: run one block and return its rows (one per grasp and draw), with the
    parameters of each draw (its twists; friction comes with the analytic label)."""
    batch = run_task(task)
    draws = task.draws()              # microseconds, against seconds of simulation
    k, m = batch.outcome.shape
    outcome = [OUTCOMES[c] for c in batch.outcome.reshape(-1)]
    cols = {
        "object": [task.object_id] * (k * m),
        "grasp_id": np.repeat(np.asarray(task.grasp_ids), m),
        **{key: [value] * (k * m) for key, value in zip(schema.LABEL_KEY, condition)},
        "draw": np.tile(np.asarray(task.draw_ids), k),
        "engine": [task.engine] * (k * m), "variant": [variant] * (k * m), "protocol": [protocol] * (k * m),
        "outcome": outcome,
        "held": np.array([o == "held" for o in outcome]),
        "held_loose": batch.held_loose.reshape(-1),
        "held_in_gripper": batch.held_in_gripper.reshape(-1),
        "stage": [STAGES[c] for c in batch.stage.reshape(-1)],
        "slip": batch.slip.reshape(-1),
        "slip_angle": batch.slip_angle.reshape(-1),
        "slip_max": batch.slip_max.reshape(-1),
        "rotation_max": batch.rotation_max.reshape(-1),
        "grip_force": batch.grip_force.reshape(-1),
        "approach_contact": batch.approach_contact.reshape(-1),
        "push_distance": batch.push_distance.reshape(-1),
        "push_rotation": batch.push_rotation.reshape(-1),
        "start_overlap": batch.start_overlap.reshape(-1),
        "max_penetration": batch.max_penetration.reshape(-1),
        "time_of_loss": batch.time_of_loss.reshape(-1),
        "closed_gap": batch.closed_gap.reshape(-1),
        "end_phase": [str(p) for p in batch.phase.reshape(-1)],
        "sim_time": batch.sim_time.reshape(-1),
    }
    for prefix, twist in (("object_twist", draws.object_twist), ("gripper_twist", draws.gripper_twist)):
        for j, c in enumerate(("tx", "ty", "tz", "rx", "ry", "rz")):
            cols[f"{prefix}_{c}"] = twist[..., j].reshape(-1)
    return schema.SIM_CHUNK.table(cols)


def simulation_stage(store: RunStore, executor: Executor, tasks: list[Task], reporter: Reporter = SILENT) -> StageResult:
    def on_result(result: TaskResult) -> None:
        store.write_chunk("sim", result.task.id, result.value)

    return run_stage(store, executor, "simulate", tasks, on_result, reporter, unit="trial",
                     is_done=lambda t: store.has_chunk("sim", t.id))


def write_trial_tables(store: RunStore) -> None:
    """trials (simulated draws joined with their analytic labels), grasp_trials (per grasp and
    condition) and assets, rebuilt from the chunks."""
    assets = store.read_stage("assets", ["object", "assets_key"])
    if assets is not None:
        store.write_table("assets", assets)
    sim = store.read_stage("sim", list(schema.TRIALS.key))
    if sim is None:
        return
    labels = store.read_stage("label_draws", list(schema.DRAWS.key)).to_pandas()
    predictions = store.read_stage("label_predictions", list(schema.PREDICTIONS.key)).to_pandas()
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"]).to_pandas()
    d = sim.to_pandas().merge(labels, on=list(schema.DRAWS.key), how="left", validate="many_to_one")
    d = d.merge(predictions[list(schema.PREDICTIONS.key) + ["pf", "pf_clear"]], on=list(schema.PREDICTIONS.key),
                how="left", validate="many_to_one")
    d = d.merge(grasps[["object", "grasp_id", "epsilon"]].rename(columns={"epsilon": "grasp_epsilon"}),
                on=["object", "grasp_id"], how="left")
    d = d.rename(columns={"contact": "analytic_contact"})
    store.write_table("trials", schema.TRIALS.from_frame(d))
    keys = list(schema.GRASP_TRIALS.key)
    per = d.groupby(keys, sort=True).agg(
        trials=("held", "size"), held=("held", "sum"), held_loose=("held_loose", "sum"),
        held_in_gripper=("held_in_gripper", "sum"), success_rate=("held", "mean"), pf=("pf", "first"),
        pf_clear=("pf_clear", "first"), epsilon=("grasp_epsilon", "first"), analytic_rate=("closure", "mean"),
        mean_slip=("slip", "mean")).reset_index()
    counts = pd.crosstab([d[c] for c in keys], d.outcome)
    counts = counts.reindex(columns=list(OUTCOMES), fill_value=0).add_prefix("n_").reset_index()
    store.write_table("grasp_trials", schema.GRASP_TRIALS.from_frame(per.merge(counts, on=keys)))

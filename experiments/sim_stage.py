"""The sweep's simulation stage: tasks, their stored chunks, and the final joined tables.

Each task runs a block of selected grasps of one object in one engine under
one contact-settings variant and one protocol, for the first M label draws
of each grasp (sim.session.SimTask). Its rows pair up with the analytic
labels of the same draws, so the draws table carries both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from experiments.config import ConfigError, apply_overrides, build, to_dict
from experiments.executors import Task, TaskResult
from experiments.label import grasps_from_table
from experiments.store import RunStore
from sim.config import SimConfig
from sim.session import ENGINES, SimTask, run_task
from sim.trial import OUTCOMES

DEFAULT_VARIANT = "default"


def variant_configs(config) -> dict[tuple[str, str, str], SimConfig]:
    """The SimConfig of every (engine, variant, protocol) the sweep runs; raises ConfigError early."""
    sim = config.simulation
    unknown = sorted(set(sim.engines) - set(ENGINES))
    if unknown:
        raise ConfigError(f"simulation.engines: unknown engine {unknown[0]!r} (expected {', '.join(ENGINES)})")
    names = [DEFAULT_VARIANT] + [v.name for v in sim.variants]
    if len(set(names)) != len(names):
        raise ConfigError("simulation.variants: names must be unique and not 'default'")
    out = {}
    for protocol in sim.protocols:
        for engine in sim.engines:
            for variant in [None, *sim.variants]:
                if variant is not None and variant.engines and engine not in variant.engines:
                    continue
                mapping = apply_overrides(dict(sim.settings) | {"protocol": protocol},
                                          list(variant.set) if variant else [])
                name = variant.name if variant else DEFAULT_VARIANT
                try:
                    out[(engine, name, protocol)] = build(SimConfig, mapping)
                except ConfigError as exc:
                    raise ConfigError(f"simulation variant {name!r}: {exc}") from None
    return out


def simulation_tasks(store: RunStore, config, selection: dict[str, np.ndarray], cache_dir: Path) -> list[Task]:
    """One task per (object, engine, variant, protocol, block of grasps), in a fixed order."""
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"])
    if grasps is None:
        return []
    df = grasps.to_pandas().set_index(["object", "grasp_id"])
    draw_ids = np.arange(config.simulation.draws)
    per_task = max(1, config.simulation.trials_per_task // max(1, config.simulation.draws))
    tasks = []
    for (engine, variant, protocol), sim_config in variant_configs(config).items():
        for name in sorted(selection):
            ids = np.asarray(selection[name])
            for block, start in enumerate(range(0, len(ids), per_task)):
                chosen = ids[start:start + per_task]
                rows = df.loc[name].loc[chosen]
                grasp_set = grasps_from_table(rows)
                sim_task = SimTask(
                    engine=engine, prepared=store.folder / "objects" / name / "prepared", cache_dir=cache_dir,
                    config=sim_config, object_id=name,
                    centers=grasp_set.centers, axes=grasp_set.axes, approaches=grasp_set.approaches,
                    width=grasp_set.width, grasp_ids=chosen, draw_ids=draw_ids,
                    noise=config.label.noise, seed=config.label.seed)
                task_id = f"{name}__{engine}__{variant}__{protocol}__{block:04d}"
                tasks.append(Task(task_id, simulate_block, (sim_task, name, variant, protocol)))
    return tasks


TWIST_COLUMNS = ("tx", "ty", "tz", "rx", "ry", "rz")


def simulate_block(task: SimTask, name: str, variant: str, protocol: str) -> pa.Table:
    """Worker: run one block and return its rows (one per grasp and draw), with the
    parameters of each draw (its twists; friction comes with the analytic label)."""
    batch = run_task(task)
    draws = task.draws()              # microseconds, against seconds of simulation
    k, m = batch.outcome.shape
    outcome = [OUTCOMES[c] for c in batch.outcome.reshape(-1)]
    cols = {
        "object": [name] * (k * m),
        "grasp_id": np.repeat(np.asarray(task.grasp_ids, dtype=np.int64), m),
        "draw": np.tile(np.asarray(task.draw_ids, dtype=np.int64), k),
        "engine": [task.engine] * (k * m),
        "variant": [variant] * (k * m),
        "protocol": [protocol] * (k * m),
        "outcome": outcome,
        "held": np.array([o == "held" for o in outcome]),
        "slip": batch.slip.reshape(-1),
        "slip_angle": batch.slip_angle.reshape(-1),
        "time_of_loss": batch.time_of_loss.reshape(-1),
        "closed_gap": batch.closed_gap.reshape(-1),
        "end_phase": [str(p) for p in batch.phase.reshape(-1)],
    }
    for prefix, twist in (("object_twist", draws.object_twist), ("gripper_twist", draws.gripper_twist)):
        for j, c in enumerate(TWIST_COLUMNS):
            cols[f"{prefix}_{c}"] = twist[..., j].reshape(-1)
    return pa.table(cols)


def store_simulation(store: RunStore, result: TaskResult) -> None:
    """A finished block becomes a chunk; a block that failed every attempt becomes a failure row."""
    if result.ok:
        store.write_chunk("sim", result.task.id, result.value)
        return
    sim_task, name, variant, protocol = result.task.args
    store.write_chunk("failures", result.task.id, pa.table({
        "stage": ["simulate"], "task": [result.task.id], "object": [name], "engine": [sim_task.engine],
        "variant": [variant], "protocol": [protocol], "grasps": [len(sim_task.grasp_ids)],
        "attempts": [result.attempts], "error": [result.error]}))


def simulation_tables(store: RunStore) -> dict[str, pa.Table]:
    """draws (simulated draws joined with their analytic labels), grasp_sim (per grasp and
    condition), failures."""
    out = {}
    failures = store.read_stage("failures", ["task"])
    if failures is not None:
        out["failures"] = failures
    sim = store.read_stage("sim", ["object", "grasp_id", "draw", "engine", "variant", "protocol"])
    if sim is None:
        return out
    labels = store.read_stage("label_draws", ["object", "grasp_id", "draw"]).to_pandas()
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"]).to_pandas()
    d = sim.to_pandas().merge(labels, on=["object", "grasp_id", "draw"], how="left", validate="many_to_one")
    d = d.merge(grasps[["object", "grasp_id", "pf", "pf_clear", "epsilon"]], on=["object", "grasp_id"], how="left")
    d = d.rename(columns={"contact": "analytic_contact"})
    out["draws"] = pa.Table.from_pandas(d, preserve_index=False)
    g = d.groupby(["object", "grasp_id", "engine", "variant", "protocol"], sort=True)
    per = g.agg(trials=("held", "size"), held=("held", "sum"), success_rate=("held", "mean"),
                pf=("pf", "first"), pf_clear=("pf_clear", "first"), epsilon=("epsilon", "first"),
                analytic_rate=("closure", "mean"),
                mean_slip=("slip", "mean")).reset_index()
    counts = pd.crosstab([d[c] for c in ["object", "grasp_id", "engine", "variant", "protocol"]], d.outcome)
    counts = counts.reindex(columns=list(OUTCOMES), fill_value=0).add_prefix("n_").reset_index()
    out["grasp_sim"] = pa.Table.from_pandas(per.merge(counts), preserve_index=False)
    return out


def sim_settings_record(config) -> dict:
    """The resolved SimConfig of each condition, for the run manifest."""
    return {"/".join(k): to_dict(v) for k, v in variant_configs(config).items()}

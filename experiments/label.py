"""`dexsim label`: prepare meshes, sample antipodal candidates, label P_F and epsilon, write tables.

Output folder layout (docs/formats.md has every column):

    manifest.json        kind "label", the resolved config, seed, package versions, git revision
    objects.parquet      one row per input object, including failed ones (status, reason)
    grasps.parquet       one row per candidate grasp: pose, nominal contacts, P_F with CI, epsilon
    draws.parquet        one row per (grasp, draw): friction, contact status, force closure
    objects/<name>/      the prepared object (mesh.ply, sdf.npy, object.json) and its own
                         object.json / grasps / draws rows; DONE marks it complete

An interrupted run resumes: objects whose folder has DONE are not redone.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from experiments.config import to_dict
from experiments.objects import ObjectSource
from experiments.store import atomic_write_json, atomic_write_table, atomic_write_text, open_run
from planning.grasp import CONTACT_STATUS_NAMES, AntipodalConfig, Contacts, GraspSet, find_contacts, sample_antipodal
from planning.mesh import MeshError, PrepareConfig, PreparedObject, prepare_file, save_prepared
from planning.noise import NoiseModel, stream_seed
from planning.pf import DrawOutcomes, PFEstimate, estimate_pf, nominal_epsilon
from planning.quality import FrictionModel


@dataclass(frozen=True)
class LabelConfig:
    """Everything that determines a label run's numbers.

    seed: run seed; the draws and the sampler are keyed by it and the object name.
    n_draws: Monte Carlo draws per grasp for P_F. confidence: CI level.
    gripper_collisions: also check, per draw, whether the open gripper's pads and
        palm (sampler.jaws) start clear of the object, giving pf_clear beside pf
        (about 0.5 s per 25,000 draws; `dexsim sweep` turns it on).
    """

    seed: int = 0
    n_draws: int = 100
    confidence: float = 0.95
    gripper_collisions: bool = False
    prepare: PrepareConfig = field(default_factory=PrepareConfig)
    sampler: AntipodalConfig = field(default_factory=AntipodalConfig)
    noise: NoiseModel = field(default_factory=NoiseModel)
    friction: FrictionModel = field(default_factory=FrictionModel)

    def __post_init__(self) -> None:
        if self.n_draws < 1:
            raise ValueError(f"n_draws must be at least 1, got {self.n_draws}")


@dataclass
class ObjectLabels:
    """One labelled object: its prepared form, K candidates, their nominal contacts,
    P_F estimates, per-draw outcomes (K, M) and nominal epsilon (K,)."""

    source: ObjectSource
    obj: PreparedObject
    grasps: GraspSet
    contacts: Contacts
    estimate: PFEstimate
    outcomes: DrawOutcomes
    epsilon: np.ndarray
    seconds: float


def label_object(source: ObjectSource, config: LabelConfig) -> ObjectLabels:
    """Prepare one mesh and label its candidates. Raises MeshError for unusable input."""
    start = time.perf_counter()
    prep = dataclasses.replace(config.prepare, scale=config.prepare.scale * source.scale)
    obj = prepare_file(source.path, source.name, prep)
    grasps = sample_antipodal(obj, config.sampler, seed=stream_seed(config.seed, source.name, "antipodal"))
    contacts = find_contacts(obj, grasps.centers, grasps.axes, grasps.width)
    estimate, outcomes = estimate_pf(obj, grasps, config.noise, config.seed, config.n_draws,
                                     config.friction, confidence=config.confidence,
                                     jaws=config.sampler.jaws if config.gripper_collisions else None)
    epsilon = nominal_epsilon(obj, grasps, config.noise.friction_mean, config.friction)
    return ObjectLabels(source, obj, grasps, contacts, estimate, outcomes, epsilon,
                        time.perf_counter() - start)


def _xyz(prefix: str, arr: np.ndarray) -> dict[str, np.ndarray]:
    return {f"{prefix}_{c}": arr[..., i] for i, c in enumerate("xyz")}


def grasp_table(labels: ObjectLabels) -> pa.Table:
    g, c, e = labels.grasps, labels.contacts, labels.estimate
    k = len(g)
    cols = {"object": [labels.obj.name] * k, "grasp_id": np.arange(k, dtype=np.int64)}
    cols |= _xyz("center", g.centers) | _xyz("axis", g.axes) | _xyz("approach", g.approaches)
    cols["width"] = np.full(k, g.width)
    cols["nominal_contact"] = [CONTACT_STATUS_NAMES[int(s)] for s in c.status]
    cols |= _xyz("contact1", c.points[:, 0]) | _xyz("contact2", c.points[:, 1])
    cols |= _xyz("normal1", c.normals[:, 0]) | _xyz("normal2", c.normals[:, 1])
    cols |= {"pf": e.pf, "pf_ci_low": e.ci_low, "pf_ci_high": e.ci_high,
             "n_draws": np.full(k, e.n_draws, dtype=np.int64), "n_missed": e.n_missed.astype(np.int64),
             "n_start_inside": e.n_start_inside.astype(np.int64), "epsilon": labels.epsilon,
             "pf_clear": e.pf_clear if e.pf_clear is not None else np.full(k, np.nan),
             "n_collision": e.n_collision.astype(np.int64) if e.n_collision is not None else np.full(k, -1)}
    return pa.table(cols)


def grasps_from_table(rows: pd.DataFrame) -> GraspSet:
    """The grasps of one object's rows of a grasps table (see grasp_table), in row order."""
    center, axis, approach = (rows[[f"{p}_x", f"{p}_y", f"{p}_z"]].to_numpy(dtype=float)
                              for p in ("center", "axis", "approach"))
    return GraspSet(center, axis, approach, float(rows["width"].iloc[0]))


def draw_table(labels: ObjectLabels) -> pa.Table:
    out = labels.outcomes
    k, m = out.closure.shape
    return pa.table({
        "object": [labels.obj.name] * (k * m),
        "grasp_id": np.repeat(np.arange(k, dtype=np.int64), m),
        "draw": np.tile(np.arange(m, dtype=np.int64), k),
        "friction": out.friction.reshape(-1),
        "contact": [CONTACT_STATUS_NAMES[int(s)] for s in out.status.reshape(-1)],
        "closure": out.closure.reshape(-1),
        "gripper_clear": pa.array(out.gripper_clear.reshape(-1) if out.gripper_clear is not None else [None] * (k * m),
                                  type=pa.bool_()),
    })


def object_row(source: ObjectSource, labels: ObjectLabels | None = None, error: str = "") -> dict:
    row = {"object": source.name, "source": str(source.path), "category": source.category,
           "status": "ok" if labels else "error", "reason": error}
    if labels is None:
        return row
    o = labels.obj
    row |= {"source_sha256": o.source_sha256, "scale": o.scale, "faces": len(o.mesh.faces),
            "watertight": o.watertight, "mass_method": o.mass.method, "volume": o.mass.volume,
            "mass": o.mass.mass, **{k: float(v) for k, v in _xyz("extent", o.extents).items()},
            **{k: float(v) for k, v in _xyz("com", o.mass.com).items()},
            "n_grasps": len(labels.grasps), "pf_mean": float(labels.estimate.pf.mean()),
            "pf_max": float(labels.estimate.pf.max()), "notes": "; ".join(o.notes)}
    return row


_ROW_KEYS = ["object", "source", "category", "status", "reason", "source_sha256", "scale", "faces",
             "watertight", "mass_method", "volume", "mass", "extent_x", "extent_y", "extent_z",
             "com_x", "com_y", "com_z", "n_grasps", "pf_mean", "pf_max", "notes"]


def objects_table(rows: list[dict]) -> pa.Table:
    """The per-object table (no timings, so that reruns are byte-identical)."""
    return pa.table({k: [r.get(k) for r in rows] for k in _ROW_KEYS})


@dataclass
class LabelRun:
    folder: Path
    rows: list[dict]

    @property
    def failures(self) -> list[dict]:
        return [r for r in self.rows if r["status"] != "ok"]


def label_run(sources: list[ObjectSource], config: LabelConfig, out: str | Path,
              progress: bool = True) -> LabelRun:
    """Label every source into the run folder ``out`` (resuming if it holds the same run).

    A source that cannot be prepared or has no antipodal grasp becomes an
    error row with its reason; the others are labelled.
    """
    folder = open_run(out, "label", to_dict(config))
    rows = []
    bar = tqdm(sources, desc="label", unit="obj", disable=not progress)
    for source in bar:
        bar.set_postfix_str(source.name)
        obj_dir = folder / "objects" / source.name
        if (obj_dir / "DONE").exists():
            rows.append(json.loads((obj_dir / "row.json").read_text()))
            continue
        try:
            labels = label_object(source, config)
        except MeshError as exc:
            row = object_row(source, error=exc.problem)
            if obj_dir.exists():
                shutil.rmtree(obj_dir)
            atomic_write_json(obj_dir / "row.json", row)
            atomic_write_text(obj_dir / "DONE", "")
            rows.append(row)
            continue
        save_prepared(labels.obj, obj_dir / "prepared")
        atomic_write_table(obj_dir / "grasps.parquet", grasp_table(labels))
        atomic_write_table(obj_dir / "draws.parquet", draw_table(labels))
        row = object_row(source, labels)
        atomic_write_json(obj_dir / "row.json", row)
        atomic_write_text(obj_dir / "DONE", "")
        rows.append(row | {"seconds": labels.seconds})
    _merge_tables(folder, rows)
    return LabelRun(folder, rows)


def _merge_tables(folder: Path, rows: list[dict]) -> None:
    atomic_write_table(folder / "objects.parquet", objects_table(rows))
    for name in ("grasps", "draws"):
        parts = [pq.read_table(folder / "objects" / r["object"] / f"{name}.parquet")
                 for r in rows if r["status"] == "ok"]
        if parts:
            table = pa.concat_tables(parts, promote_options="permissive")
            atomic_write_table(folder / f"{name}.parquet", table.combine_chunks())

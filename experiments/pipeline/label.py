"""The label stage: prepare each mesh, sample antipodal candidates, label P_F and epsilon.

One task per object (``label_task``, run on the run's executor). Its result is stored as
chunks (``label_grasps``, ``label_draws``, ``label_predictions`` and, last,
``label_objects``, whose presence marks the object done) and the prepared object under ``objects/<name>/prepared``.
A mesh that cannot be used is a result too: an ``objects`` row with status "error" and a
one-line reason. ``write_label_tables`` rebuilds objects.parquet, grasps.parquet, draws.parquet and
predictions.parquet from the chunks (columns: experiments.run.schema).
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
from scipy.spatial.transform import Rotation

from experiments.run import progress, schema
from experiments.run.config import ConfigError, build
from experiments.run.executors import Executor, Task, TaskResult
from experiments.run.objects import ObjectSource, grasps_digest, prepare_source, source_digest
from experiments.run.stages import SILENT, Reporter, StageResult, run_stage
from experiments.run.store import RunStore
from planning.contacts import jaw_contacts
from planning.errors import InputError
from planning.grasp import CONTACT_STATUS_NAMES, AntipodalConfig, Contacts, GraspSet, sample_antipodal
from planning.grasp_checks import check_contacts
from planning.grasp_io import FRAMES, WIDTH_POLICIES, RealOutcomes, import_grasps, real_outcomes
from planning.grip import GripForce
from planning.mesh import PrepareConfig, PreparedObject, save_prepared
from planning.noise import NOISE_CONDITIONS, NoiseModel, draws_for_grasps, stream_seed
from planning.pf import (DrawOutcomes, DrawPredictions, PFEstimate, PredictorConfig, evaluate_predictors,
                         gripper_clearance, summarise, summarise_predictors)
from planning.quality import FrictionModel
from planning.support import (SUPPORTS, StablePose, hull_vertices, stable_pose, table_clear, table_heights,
                              world_poses)
from sim.config import SimConfig
from sim.gripper_profiles import DEFAULT_GRIPPER, load_gripper
from sim.trial import lift_peak_acceleration

log = logging.getLogger(__name__)
# The chunk folders the label stage writes (label_objects last: it marks an object done).
LABEL_STAGES = ("label_grasps", "label_draws", "label_predictions", "label_objects")


@dataclass(frozen=True)
class LabelConfig:
    """Everything that determines a label run's numbers.

    seed: run seed; the draws and the sampler are keyed by it and the object name.
    n_draws: Monte Carlo draws per grasp for P_F. confidence: CI level.
    gripper: the gripper profile the grasps are planned for (assets/grippers); its opening
        and pad and palm boxes fill ``prepare.gripper_width`` and ``sampler.jaws``
        (``for_gripper``), so they are never set by hand.
    gripper_collisions: also check, per draw, whether the open gripper's pads and palm
        start clear of the object, giving pf_clear beside pf (about 0.5 s per 25,000 draws).
    noise_conditions: which perturbations the draws carry (planning.noise.NOISE_CONDITIONS):
        "full" (the noise model as configured; always labelled, and the P_F of grasps.parquet)
        and, to take the gap between analytic and simulated labels apart, "pose_only",
        "friction_only", "none". Each condition labels (and a simulation simulates) its own
        draws, all from the same random numbers.
    grasp_frame, grasp_width_policy: how a source's grasps file is read (planning.grasp_io):
        the gripper frame convention ("center", "franka_hand"; "" = what the file says, or
        its format's default) and what to do with widths other than the gripper's opening
        ("exact": refuse; "opening": evaluate from the full opening).
    grips: how hard the gripper squeezes (planning.grip.GripForce), a study axis like the noise
        conditions: each grip labels the load-aware and pad predictors on the same draws, and a
        simulation of these labels squeezes by each (the main one, the report's headline, is the
        smallest relative multiple, else the rated force: GripForce.order). TOML:
        grips = [{mode = "relative", multiple = 1.5}, {mode = "absolute"}] (1.5x, the rated force).
    supports: what holds the object before the grasp (planning.support.SUPPORTS), a study axis too:
        "none" (Dex-Net 1.0's floating object, gravity off until the load) or "table" (the object
        rests in its most probable stable pose on a table, gravity on throughout; the gripper and
        its approach must clear the table).
    predictors: every analytic predictor (planning.pf.PredictorConfig): the contact method
        ("mesh", exact, by default; "sdf", the paper's marcher), the soft-finger models, the
        load and pad predictors; its jaws, grip force cap and lift acceleration come from
        the gripper and the protocol (for_gripper). P_F (``pf``) is the paper's soft-finger
        model at these contacts.
    """

    seed: int = 0
    n_draws: int = 100
    confidence: float = 0.95
    gripper: str = DEFAULT_GRIPPER
    gripper_collisions: bool = True
    noise_conditions: tuple[str, ...] = ("full",)
    grasp_frame: str = ""
    grasp_width_policy: str = "exact"
    grips: tuple[GripForce, ...] = (GripForce(),)
    supports: tuple[str, ...] = ("none",)
    prepare: PrepareConfig = field(default_factory=PrepareConfig)
    sampler: AntipodalConfig = field(default_factory=AntipodalConfig)
    noise: NoiseModel = field(default_factory=NoiseModel)
    friction: FrictionModel = field(default_factory=FrictionModel)
    predictors: PredictorConfig = field(default_factory=PredictorConfig)

    def __post_init__(self) -> None:
        if self.n_draws < 1:
            raise ValueError(f"n_draws must be at least 1, got {self.n_draws}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")
        if "paper" not in self.predictors.soft_fingers:
            raise ValueError("predictors.soft_fingers must include 'paper': P_F is the paper's model")
        unknown = sorted(set(self.noise_conditions) - set(NOISE_CONDITIONS))
        if self.grasp_frame and self.grasp_frame not in FRAMES:
            raise ValueError(f"grasp_frame must be one of {', '.join(FRAMES)} (or empty), got {self.grasp_frame!r}")
        if self.grasp_width_policy not in WIDTH_POLICIES:
            raise ValueError(f"grasp_width_policy must be one of {', '.join(WIDTH_POLICIES)}")
        if unknown or "full" not in self.noise_conditions or len(set(self.noise_conditions)) < len(self.noise_conditions):
            raise ValueError(f"noise_conditions must hold 'full' and others of {', '.join(NOISE_CONDITIONS)}, "
                             f"each once; got {list(self.noise_conditions)}")
        names = [g.name for g in self.grips]
        if not names or len(set(names)) < len(names):
            raise ValueError(f"grips must be one or more distinct grip-force rules, got {names}")
        if not self.supports or set(self.supports) - set(SUPPORTS) or len(set(self.supports)) < len(self.supports):
            raise ValueError(f"supports must be distinct names of {', '.join(SUPPORTS)}, got {list(self.supports)}")

    def for_gripper(self, gripper: str) -> "LabelConfig":
        """This config planned for the gripper profile ``gripper`` (a bundled name or a file), simulated
        with the default settings (see for_simulation). Raises GripperError for a bad profile."""
        return self.for_simulation(SimConfig(gripper=gripper))

    def for_simulation(self, settings: SimConfig) -> "LabelConfig":
        """This config planned for what ``settings`` simulates: the gripper's opening, its pad and palm
        boxes swept over the approach, and the lift's acceleration. Raises GripperError for a bad
        gripper profile."""
        spec = load_gripper(settings.gripper)
        timing = settings.timing
        jaws = spec.jaw_geometry(timing.approach_standoff if timing.approach else 0.0)
        return dataclasses.replace(
            self, gripper=settings.gripper,
            prepare=dataclasses.replace(self.prepare, gripper_width=spec.max_opening),
            sampler=dataclasses.replace(self.sampler, jaws=jaws),
            predictors=dataclasses.replace(self.predictors, jaws=jaws, lift_acceleration=lift_peak_acceleration(timing)))

    def noise_model(self, condition: str) -> NoiseModel:
        """The noise model of one of the run's noise conditions."""
        return self.noise.condition(condition)

    @property
    def conditions(self) -> list[tuple[str, str, str]]:
        """Every (noise condition, grip name, support) the run labels, the main one ("full", the first grip,
        the first support) first."""
        return [(n, g.name, s) for n in self.noise_conditions for g in self.grips for s in self.supports]

    @property
    def main_condition(self) -> tuple[str, str, str]:
        """The full noise model, the main grip (GripForce.order: the smallest relative multiple) and the
        floating object (else the first support), as the report's headline takes them."""
        support = "none" if "none" in self.supports else self.supports[0]
        return ("full", min((g.name for g in self.grips), key=GripForce.order), support)

    def grip(self, name: str) -> GripForce:
        """The grip-force rule of a grip condition, by name."""
        return next(g for g in self.grips if g.name == name)

    def predictor_config(self, obj: PreparedObject, grip: GripForce) -> PredictorConfig:
        """The predictors' settings for one object under a grip-force rule: the force the simulators squeeze
        it with."""
        force = grip.newtons(obj.mass.mass, self.noise.friction_mean, load_gripper(self.gripper).grip_force)
        return dataclasses.replace(self.predictors, grip_force=force)


def resolve_label_config(mapping: dict | None, where: str = "") -> LabelConfig:
    """A LabelConfig from a (TOML) mapping, planned for its gripper profile; ``where`` prefixes the keys
    an error names (e.g. "label."). Setting the jaw opening or the jaw boxes by hand is an error: they
    come from the profile."""
    mapping = mapping or {}
    if mapping.get("prepare", {}).get("gripper_width") is not None or mapping.get("sampler", {}).get("jaws"):
        raise ConfigError("label.prepare.gripper_width and label.sampler.jaws come from the gripper profile; "
                          "set the gripper instead (--gripper, or label.gripper)")
    config = build(LabelConfig, mapping, where)
    return config.for_gripper(config.gripper)


@dataclass(frozen=True)
class ConditionLabels:
    """The labels of one noise condition: P_F estimates (K,), per-draw outcomes (K, N) (the
    paper's closure, contact status, friction, clearance), every predictor per draw, and their
    per-grasp columns (planning.pf.summarise_predictors)."""

    estimate: PFEstimate
    outcomes: DrawOutcomes
    predictions: DrawPredictions
    summary: dict[str, np.ndarray]


@dataclass
class ObjectLabels:
    """One labelled object: its prepared form, K candidates, their nominal contacts and
    nominal epsilon (K,), and the labels of each condition (noise, grip, support): ``main`` is the
    configured noise model's, the first grip's and the first support's."""

    source: ObjectSource
    obj: PreparedObject
    grasps: GraspSet
    contacts: Contacts
    conditions: dict[tuple[str, str, str], ConditionLabels]
    epsilon: np.ndarray
    seconds: float
    main: tuple[str, str, str] = ("full", "1.5x", "none")
    world: np.ndarray | None = None
    """(K, 3, 3): each grasp's nominal object orientation in the world (None: z up); a table support
    replaces it with the object's stable pose."""
    real: RealOutcomes | None = None
    """Real robot outcomes of the grasps, from their grasps file."""
    stable: StablePose | None = None
    """The object's most probable stable pose on a table (planning.support)."""

    @property
    def estimate(self) -> PFEstimate:
        return self.conditions[self.main].estimate


def label_object(source: ObjectSource, config: LabelConfig) -> ObjectLabels:
    """Prepare one mesh and label its candidates. Raises MeshError for unusable input."""
    start = time.perf_counter()
    progress.say("preparing the mesh")
    obj = prepare_source(source, config.prepare)
    large = config.noise.too_large_for(float(np.min(obj.extents)), config.sampler.jaws.pad_width)
    if large:
        log.warning("%s: %s", source.name, large)
        obj = dataclasses.replace(obj, notes=obj.notes + (large,))
    if source.grasps:
        # Another planner's grasps, in the file's row order: grasp_id k is row k, and keys the draws.
        imported = import_grasps(source.grasps, obj, config.grasp_frame or None, config.grasp_width_policy)
        touching = check_contacts(source.grasps, obj, imported.grasps, config.grasp_frame or None,
                                  config.grasp_width_policy, config.predictors.contacts)
        notes = (f"{len(imported.grasps)} grasps from {source.grasps}", *imported.notes, *touching)
        if imported.object_mass is not None:
            notes += (f"mass {imported.object_mass * 1e3:.4g} g from the grasps file (the mesh at "
                      f"{obj.mass.mass / obj.mass.volume:.4g} kg/m^3 would weigh {obj.mass.mass * 1e3:.4g} g)",)
            obj = dataclasses.replace(obj, mass=obj.mass.with_mass(imported.object_mass))
        obj = dataclasses.replace(obj, notes=obj.notes + notes)
        real = real_outcomes(imported.columns, source.grasps)
        return label_grasps(source, obj, imported.grasps, config, start, imported.object_world, real)
    progress.say(f"sampling {config.sampler.n_grasps} antipodal grasps")
    grasps = sample_antipodal(obj, config.sampler, seed=stream_seed(config.seed, source.name, "antipodal"))
    return label_grasps(source, obj, grasps, config, start)


def label_grasps(source: ObjectSource, obj: PreparedObject, grasps: GraspSet, config: LabelConfig,
                 start: float | None = None, world: np.ndarray | None = None,
                 real: RealOutcomes | None = None) -> ObjectLabels:
    """Label given grasps of a prepared object: nominal contacts and epsilon, and for each noise
    condition P_F over the config's draws (and the gripper clearance, if on). world (K, 3, 3):
    each grasp's nominal object orientation in the world (None: z up); real: their real outcomes."""
    start = time.perf_counter() if start is None else start
    method = config.predictors.contacts
    contacts = jaw_contacts(obj, grasps.centers, grasps.axes, grasps.width, method)
    jaws = config.sampler.jaws if config.gripper_collisions else None
    ids = np.arange(len(grasps))
    conditions = {}
    stable = stable_pose(obj) if "table" in config.supports else None
    for noise in config.noise_conditions:
        draws = draws_for_grasps(config.noise_model(noise), config.seed, obj.name, ids, np.arange(config.n_draws))
        progress.say(f"labelling {len(grasps)} grasps x {config.n_draws} draws"
                     + (f" ({noise} noise)" if len(config.noise_conditions) > 1 else ""))
        body_clear = gripper_clearance(obj, grasps, draws, jaws) if jaws is not None else None
        for support in config.supports:
            orientation = support_world(support, stable, world, len(grasps))
            clear = body_clear
            if support == "table" and jaws is not None:
                clear = body_clear & clear_of_table(obj, grasps, draws, jaws, orientation)
            for grip in config.grips:
                predictors = config.predictor_config(obj, grip)
                pred = evaluate_predictors(obj, grasps, draws, predictors, nominal_friction=config.noise.friction_mean,
                                           object_world=orientation)
                outcomes = DrawOutcomes(pred.closure["paper"], pred.status, draws.friction, clear)
                conditions[(noise, grip.name, support)] = ConditionLabels(
                    summarise(outcomes, config.confidence), outcomes, pred, summarise_predictors(pred, clear).columns)
    epsilon = conditions[config.main_condition].summary["epsilon_coupled"]
    return ObjectLabels(source, obj, grasps, contacts, conditions, epsilon, time.perf_counter() - start,
                        config.main_condition, world, real, stable)


def support_world(support: str, stable: StablePose | None, world: np.ndarray | None, k: int) -> np.ndarray | None:
    """The K grasps' nominal object orientations in the world under a support: a grasps file's (its real
    trials' poses), else the stable pose on a table, else None (z up)."""
    if world is not None or support != "table" or stable is None:
        return world
    return np.repeat(stable.rotation[None], k, axis=0)


def clear_of_table(obj: PreparedObject, grasps: GraspSet, draws, jaws, orientation: np.ndarray) -> np.ndarray:
    """(K, M) bool: under each draw the open gripper's swept boxes stay above the table the object rests on
    (planning.support), the whole scene turned by each grasp's orientation (K, 3, 3)."""
    k, m = draws.shape
    turn = np.repeat(orientation, m, axis=0)
    objects = world_poses(turn, draws.object_pose.reshape(-1, 4, 4))
    grippers = world_poses(turn, (grasps.poses()[:, None] @ draws.gripper_offset).reshape(-1, 4, 4))
    return table_clear(grasps.width, jaws, grippers, table_heights(hull_vertices(obj), objects)).reshape(k, m)


def _xyz(prefix: str, arr: np.ndarray) -> dict[str, np.ndarray]:
    return {f"{prefix}_{c}": arr[..., i] for i, c in enumerate("xyz")}


def grasp_table(labels: ObjectLabels) -> pa.Table:
    """The object's rows of grasps.parquet (``selected`` false: the selection stage sets it)."""
    g, c, e = labels.grasps, labels.contacts, labels.estimate
    k = len(g)
    cols = {"object": [labels.obj.name] * k, "grasp_id": np.arange(k)}
    cols |= _xyz("center", g.centers) | _xyz("axis", g.axes) | _xyz("approach", g.approaches)
    cols["width"] = np.full(k, g.width)
    cols["nominal_contact"] = [CONTACT_STATUS_NAMES[int(s)] for s in c.status]
    cols |= _xyz("contact1", c.points[:, 0]) | _xyz("contact2", c.points[:, 1])
    cols |= _xyz("normal1", c.normals[:, 0]) | _xyz("normal2", c.normals[:, 1])
    cols |= {"pf": e.pf, "pf_ci_low": e.ci_low, "pf_ci_high": e.ci_high,
             "n_draws": np.full(k, e.n_draws), "n_missed": e.n_missed, "n_start_inside": e.n_start_inside,
             "epsilon": labels.epsilon,
             "pf_clear": e.pf_clear if e.pf_clear is not None else np.full(k, np.nan),
             "n_collision": e.n_collision if e.n_collision is not None else np.full(k, -1),
             "selected": np.zeros(k, dtype=bool)}
    world = np.repeat([[1.0, 0.0, 0.0, 0.0]], k, axis=0) if labels.world is None else \
        Rotation.from_matrix(labels.world).as_quat()[:, [3, 0, 1, 2]]
    cols |= {f"world_q{c}": world[:, i] for i, c in enumerate("wxyz")}
    real = labels.real
    cols |= {"real_trials": real.trials if real else np.zeros(k, dtype=np.int64),
             "real_successes": real.successes if real else np.zeros(k)}
    return schema.GRASPS.table(cols)


def grasps_from_table(rows: pd.DataFrame) -> GraspSet:
    """The grasps of one object's rows of a grasps table (see grasp_table), in row order."""
    center, axis, approach = (rows[[f"{p}_x", f"{p}_y", f"{p}_z"]].to_numpy(dtype=float)
                              for p in ("center", "axis", "approach"))
    return GraspSet(center, axis, approach, float(rows["width"].iloc[0]))


def world_from_table(rows: pd.DataFrame) -> np.ndarray | None:
    """The grasps' nominal object orientations in the world (K, 3, 3) from rows of a grasps table, or None
    when every one is the identity (z up)."""
    if "world_qw" not in rows:                # labelled before grasps had an orientation in the world
        return None
    q = rows[[f"world_q{c}" for c in "wxyz"]].to_numpy(dtype=float)
    if np.allclose(q, [1.0, 0.0, 0.0, 0.0]):
        return None
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()


def _draw_predictor_columns(pred: DrawPredictions, n: int) -> dict:
    """The per-draw predictor columns of schema.DRAW_PREDICTORS, flattened (K * M,); null where off."""
    cols = pred.columns()
    out = {}
    for c in schema.DRAW_PREDICTORS:
        value = cols.get(c.name)
        if value is None:
            out[c.name] = [None] * n
        elif c.name == "pad_contact":
            out[c.name] = [CONTACT_STATUS_NAMES[int(v)] for v in value.reshape(-1)]
        else:
            out[c.name] = value.reshape(-1)
    return out


def draw_table(labels: ObjectLabels) -> pa.Table:
    """The object's rows of draws.parquet: every draw of every condition, every predictor."""
    parts = []
    for (noise, grip, support), c in labels.conditions.items():
        out = c.outcomes
        k, m = out.closure.shape
        clear = out.gripper_clear.reshape(-1) if out.gripper_clear is not None else [None] * (k * m)
        parts.append(schema.DRAWS.table({
            "object": [labels.obj.name] * (k * m),
            "grasp_id": np.repeat(np.arange(k), m),
            "noise": [noise] * (k * m), "grip": [grip] * (k * m), "support": [support] * (k * m),
            "draw": np.tile(np.arange(m), k),
            "friction": out.friction.reshape(-1),
            "contact": [CONTACT_STATUS_NAMES[int(s)] for s in out.status.reshape(-1)],
            "closure": out.closure.reshape(-1),
            "gripper_clear": clear,
            **_draw_predictor_columns(c.predictions, k * m),
        }))
    return pa.concat_tables(parts)


def prediction_table(labels: ObjectLabels) -> pa.Table:
    """The object's rows of predictions.parquet: every analytic predictor per grasp and condition."""
    parts = []
    k = len(labels.grasps)
    for (noise, grip, support), c in labels.conditions.items():
        e, out = c.estimate, c.outcomes
        checked = out.gripper_clear is not None
        cols = {"object": [labels.obj.name] * k, "grasp_id": np.arange(k), "noise": [noise] * k,
                "grip": [grip] * k, "support": [support] * k,
                "n_draws": np.full(k, e.n_draws), "pf": e.pf, "pf_ci_low": e.ci_low, "pf_ci_high": e.ci_high,
                "p_clear": out.gripper_clear.mean(axis=1) if checked else np.full(k, np.nan),
                "pf_clear": e.pf_clear if checked else np.full(k, np.nan)}
        for col in schema.GRASP_PREDICTORS:
            cols[col.name] = c.summary.get(col.name, np.full(k, np.nan))
        parts.append(schema.PREDICTIONS.table(cols))
    return pa.concat_tables(parts)


def object_row(source: ObjectSource, labels: ObjectLabels | None = None, error: str = "") -> dict:
    """The object's row of objects.parquet (mass properties, P_F summary), or an error row."""
    row = {k: None for k in schema.OBJECTS.names}
    # The digests of what the object was made from, even when it could not be used: a rerun compares
    # them with the files as they are then (experiments.pipeline.inputs).
    row |= {"object": source.name, "source": source.location, "category": source.category,
            "status": "ok" if labels else "error", "reason": error, "notes": "",
            "source_sha256": source_digest(source), "grasps_sha256": grasps_digest(source)}
    if labels is None:
        return row
    o = labels.obj
    row |= {"units": o.units.unit if o.units else "", "units_how": o.units.how if o.units else "",
            "scale": o.scale, "faces": len(o.mesh.faces),
            "watertight": o.watertight, "mass_method": o.mass.method, "volume": o.mass.volume,
            "mass": o.mass.mass, "density": o.mass.density, "mass_from": o.mass.mass_from,
            **{k: float(v) for k, v in _xyz("extent", o.extents).items()},
            **{k: float(v) for k, v in _xyz("com", o.mass.com).items()},
            "n_grasps": len(labels.grasps), "pf_mean": float(labels.estimate.pf.mean()),
            "pf_max": float(labels.estimate.pf.max()), "notes": "; ".join(o.notes)}
    if labels.stable is not None:
        q = Rotation.from_matrix(labels.stable.rotation).as_quat()
        row |= {f"stable_q{c}": float(q[(3, 0, 1, 2)[i]]) for i, c in enumerate("wxyz")}
        row["stable_probability"] = labels.stable.probability
    return row


def objects_table(rows: list[dict]) -> pa.Table:
    """The per-object table (no timings, so that reruns are byte-identical)."""
    return schema.OBJECTS.table({k: [r.get(k) for r in rows] for k in schema.OBJECTS.names})


def label_task(source: ObjectSource, config: LabelConfig) -> dict:
    """Worker: label one object. Bad input is a result (an error row), not an exception."""
    try:
        labels = label_object(source, config)
    except InputError as exc:
        # A problem with the mesh is said of the mesh; one with its grasps file names that file.
        return {"row": object_row(source, error=exc.problem if exc.source == source.location else str(exc))}
    return {"row": object_row(source, labels), "grasps": grasp_table(labels), "draws": draw_table(labels),
            "predictions": prediction_table(labels), "prepared": labels.obj, "seconds": labels.seconds}


def store_labels(store: RunStore, name: str, value: dict) -> None:
    """Store one object's label result: prepared object, grasp and draw chunks, then its row
    (written last: its presence marks the object done)."""
    if "prepared" in value:
        target = store.object_dir(name) / "prepared"
        tmp = target.with_name(".prepared.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        save_prepared(value["prepared"], tmp)
        shutil.rmtree(target, ignore_errors=True)
        tmp.rename(target)
        store.write_chunk("label_grasps", name, value["grasps"])
        store.write_chunk("label_draws", name, value["draws"])
        store.write_chunk("label_predictions", name, value["predictions"])
    store.write_chunk("label_objects", name, objects_table([value["row"]]))


def label_stage(store: RunStore, executor: Executor, sources: list[ObjectSource], config: LabelConfig,
                reporter: Reporter = SILENT) -> StageResult:
    """Label every source not yet labelled in the run (one task per object)."""
    tasks = [Task(s.name, label_task, (s, config), labels={"object": s.name}) for s in sources]

    def on_result(result: TaskResult) -> None:
        value = result.value
        if value["row"]["status"] != "ok":
            log.info("%s not used: %s", value["row"]["source"], value["row"]["reason"])
        store_labels(store, result.task.id, value)

    return run_stage(store, executor, "label", tasks, on_result, reporter, unit="object",
                     is_done=lambda t: store.has_chunk("label_objects", t.id))


def write_label_tables(store: RunStore, sources: list[ObjectSource], selected: set[tuple[str, int]]) -> None:
    """objects.parquet (every source: labelled, refused, or failed in every attempt), grasps.parquet
    (``selected`` from the selection stage) and draws.parquet, rebuilt from the chunks."""
    done = store.read_stage("label_objects", ["object"])
    rows = done.to_pylist() if done is not None else []
    known = {r["object"] for r in rows}
    failures = {f["task"]: f for f in (store.read_stage("failures", ["task"]) or pa.table({"task": []})).to_pylist()
                if f.get("stage") == "label"}
    for s in sources:
        if s.name not in known and s.name in failures:
            rows.append(object_row(s, error=f"labelling failed after {failures[s.name]['attempts']} attempts: "
                                            f"{failures[s.name]['error']}"))
    rows.sort(key=lambda r: r["object"])
    store.write_table("objects", objects_table(rows))
    grasps = store.read_stage("label_grasps", ["object", "grasp_id"])
    if grasps is not None:
        flags = [(n, int(i)) in selected for n, i in zip(grasps["object"].to_pylist(), grasps["grasp_id"].to_pylist())]
        grasps = grasps.set_column(grasps.schema.get_field_index("selected"), "selected", pa.array(flags))
        store.write_table("grasps", grasps)
        store.write_table("draws", store.read_stage("label_draws", list(schema.DRAWS.key)))
        store.write_table("predictions", store.read_stage("label_predictions", list(schema.PREDICTIONS.key)))


def labelled_objects(store_or_folder: RunStore | Path) -> list[str]:
    """Names of the objects a run labelled successfully, sorted."""
    folder = store_or_folder.folder if isinstance(store_or_folder, RunStore) else Path(store_or_folder)
    from experiments.run.store import read_stage
    table = read_stage(folder, "label_objects", ["object"])
    if table is None:
        return []
    df = table.to_pandas()
    return df.loc[df.status == "ok", "object"].tolist()

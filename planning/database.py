"""The prior-object database (Section VI): labelled grasps of many objects, their shape
features psi, and nearest neighbours in psi space.

One HDF5 file (layout in docs/database.md, versioned by ``SCHEMA_VERSION``).
Per object: the prepared object, K antipodal grasps, P_F by brute force with
successes S and trials N, the per-draw force-closure table (K, N_s), the per-draw
verdicts of the other predictors a planner may maximise (planning.objectives: the
load on the jaw line, the load on the seated pads, the gripper's clearance, at a
stated grip-force rule), the grasp features of ``planning.features``, and the
multi-view renders. Global:
psi (M, 100), the D2 baseline, the trained shape model (MV-CNN + PCA) and
the objects that failed, with their reasons.

``build_entry`` labels one prepared object (a pure function of the object
and the config); ``write_entry`` / ``read_entry`` are the per-object layout,
shared by the per-object part files a build writes and the final file.
``GraspDatabase`` is the read API: open, look up, find neighbours.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from scipy.spatial import cKDTree

from planning.features import grasp_features
from planning.grasp import AntipodalConfig, GraspSet, sample_antipodal
from planning.grip import GripForce
from planning.mesh import MassProperties, PrepareConfig, PreparedObject
from planning.noise import NoiseModel, draws_for_grasps, stream_seed
from planning.objectives import Objective, predictor_columns
from planning.pf import PredictorConfig, estimate_pf, evaluate_predictors, gripper_clearance
from planning.quality import FrictionModel
from planning.sdf import SdfConfig, SignedDistanceField
from planning.shape.d2 import d2_descriptor
from planning.shape.model import ShapeModel, object_views
from planning.shape.mvcnn import NetConfig, TrainConfig
from planning.shape.views import ViewConfig

SCHEMA_VERSION = 1
KIND = "dexsim-grasp-database"
DATABASE_FILE = "database.h5"
# Per-draw tables compress ~10x (mostly zeros and ones), heightmaps and SDF grids 20-30 %;
# level 4 costs little time.
_GZIP = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


@dataclass(frozen=True)
class DrawPredictors:
    """The per-draw predictors a database stores beside force closure, so that a planner
    maximising one of them (planning.objectives) gets its priors from the same predictor."""

    store: bool = True
    """Label them; off, the database holds force closure only (Dex-Net 1.0's objective)."""
    draws: int = 25
    """On the first this-many of the closure table's draws: the pad predictor costs about 12 times
    the closure (3 s an object of 250 grasps and 100 draws on a free core), and a grasp's prior
    holds tens of pseudo-observations (the fitted scale: median 22 on the default database), which 25 draws of each of
    its neighbours' grasps carry."""
    grip: GripForce = field(default_factory=GripForce)
    """The grip-force rule the load predictors assume (planning.grip): by default 1.5 times the
    holding force of the object at the mean friction, capped at ``rated_force``."""
    rated_force: float = 50.0
    """N per finger: the gripper's rated force (the bundled PR2 profile's), the relative rule's cap."""
    predictors: PredictorConfig = field(default_factory=lambda: PredictorConfig(contacts="sdf", epsilon_draws=0))
    """The predictors' settings: the paper's SDF contacts (as the closure table's), every soft-finger
    model, no epsilon. Its jaws are replaced by the sampler's and its grip force by ``grip`` per
    object; ``lift_acceleration`` is the simulated lift's (the build sets it)."""

    def __post_init__(self) -> None:
        if self.draws < 1:
            raise ValueError(f"predictors.draws must be at least 1, got {self.draws}")
        if not (np.isfinite(self.rated_force) and self.rated_force > 0):
            raise ValueError(f"predictors.rated_force must be positive (N), got {self.rated_force}")
        if "paper" not in self.predictors.soft_fingers:
            raise ValueError("predictors.predictors.soft_fingers must include 'paper' (the stored closure)")

    def config_for(self, obj: PreparedObject, jaws, friction_mean: float) -> PredictorConfig:
        """The predictor settings for one object: the sampler's jaws and the grip rule's force on it."""
        force = self.grip.newtons(obj.mass.mass, friction_mean, self.rated_force)
        return dataclasses.replace(self.predictors, jaws=jaws, grip_force=force)


@dataclass(frozen=True)
class DatabaseConfig:
    """Everything that determines a database entry's numbers.

    The SDF resolution defaults to 48 (not the 64 of ``dexsim label``): at 64
    mesh2sdf alone takes ~1 s of the ~2.4 core-seconds an object may cost in
    the 30-minute, 1,500-object build; 48 costs ~0.35 s and keeps cells
    below 3 mm on a 120 mm object. The sampler tries 8 approach rotations
    (not 16) in rounds of 500 contact points (not 2,000; 80 rounds keep the
    40,000-point limit): the collision-free approach search dominates
    sampling, and smaller rounds stop sooner once 250 grasps are found
    (0.15-0.4 s per object instead of 0.3-3 s). d2_bins: bins of the D2 baseline.
    predictors: the per-draw predictors stored beside closure (:class:`DrawPredictors`).
    """

    seed: int = 0
    n_draws: int = 100
    # The paper's database practice: objects shrunk to fit the gripper (noted on each object).
    prepare: PrepareConfig = field(default_factory=lambda: PrepareConfig(rescale=True, sdf=SdfConfig(resolution=48)))
    sampler: AntipodalConfig = field(default_factory=lambda: AntipodalConfig(batch=500, max_rounds=80,
                                                                             approach_angles=8))
    noise: NoiseModel = field(default_factory=NoiseModel)
    friction: FrictionModel = field(default_factory=FrictionModel)
    views: ViewConfig = field(default_factory=ViewConfig)
    d2_bins: int = 32
    train: TrainConfig = field(default_factory=TrainConfig)
    net: NetConfig = field(default_factory=NetConfig)
    predictors: DrawPredictors = field(default_factory=DrawPredictors)

    def __post_init__(self) -> None:
        if self.n_draws < 1:
            raise ValueError(f"n_draws must be at least 1, got {self.n_draws}")


@dataclass
class ObjectEntry:
    """One labelled object as stored: its prepared form, K grasps, S (K,) and N (K,) with
    pf = S / N, closure (K, N_s) bool and contact status (K, N_s) int8 per draw, grasp
    features {key: (K, d)}, views uint8 (V, S, S), d2 (bins,), stage timings (s), and the
    other predictors' per-draw verdicts {draws.parquet column: (K, N_s) bool} (empty when
    the config stores none)."""

    name: str
    category: str
    obj: PreparedObject
    grasps: GraspSet
    successes: np.ndarray
    trials: np.ndarray
    closure: np.ndarray
    contact_status: np.ndarray
    features: dict[str, np.ndarray]
    views: np.ndarray
    d2: np.ndarray
    seconds: dict[str, float] = field(default_factory=dict)
    draws: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def pf(self) -> np.ndarray:
        return self.successes / np.maximum(self.trials, 1)


@dataclass(frozen=True)
class GraspRecord:
    """An object's labelled grasps: grasps (K), features {key: (K, d)}, successes (K,),
    trials (K,), pf (K,) = successes / trials, closure (K, N_s) bool per draw (draw i of grasp
    k is draw i of ``planning.noise.draws_for_grasps`` with the database's seed and noise),
    contact_status (K, N_s) int8 (planning.grasp CONTACT_*), and draws: the other stored
    predictors' per-draw verdicts {draws.parquet column: (K, N_p) bool} on the first N_p of
    those draws."""

    grasps: GraspSet
    features: dict[str, np.ndarray]
    successes: np.ndarray
    trials: np.ndarray
    pf: np.ndarray
    closure: np.ndarray
    contact_status: np.ndarray
    draws: dict[str, np.ndarray] = field(default_factory=dict)

    def outcomes(self, objective: Objective) -> np.ndarray:
        """The objective's per-draw verdict (K, N) bool: on the closure table's N_s draws for force
        closure, else on the N_p draws the other predictors were stored for. Raises KeyError when the
        database does not store a column it needs (built without ``predictors.store``)."""
        n = min((v.shape[1] for v in self.draws.values()), default=self.closure.shape[1])
        closure = self.closure if objective.columns == ("closure",) else self.closure[:, :n]
        try:
            return objective.outcomes({"closure": closure, **self.draws})
        except KeyError as exc:
            raise KeyError(f"{exc.args[0]}: the database stores no such per-draw predictor (build it with "
                           "database.predictors.store = true)") from None

    def counts(self, objective: Objective) -> tuple[np.ndarray, np.ndarray]:
        """S (K,) and N (K,) of the objective's per-draw verdicts: successes and draws per grasp."""
        if objective.column == "closure" and not objective.clear:
            return self.successes, self.trials
        verdict = self.outcomes(objective)
        return verdict.sum(axis=1).astype(np.int64), np.full(len(verdict), verdict.shape[1], dtype=np.int64)


def build_entry(obj: PreparedObject, category: str, config: DatabaseConfig,
                seconds: dict[str, float] | None = None) -> ObjectEntry:
    """Sample, label, featurise and render one prepared object. Raises MeshError (e.g.
    NoGraspError) for objects that cannot be labelled. seconds: timings to extend."""
    times = dict(seconds or {})

    def timed(stage, fn, *args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        times[stage] = time.perf_counter() - start
        return out

    grasps = timed("sampling", sample_antipodal, obj, config.sampler,
                   seed=stream_seed(config.seed, obj.name, "antipodal"))
    estimate, outcomes = timed("labelling", estimate_pf, obj, grasps, config.noise, config.seed,
                               config.n_draws, config.friction)
    features = timed("features", grasp_features, obj, grasps)
    views = timed("renders", object_views, obj, config.views)
    d2 = timed("d2", d2_descriptor, obj.mesh, config.d2_bins, seed=stream_seed(config.seed, obj.name, "d2"))
    draws = timed("predictors", stored_predictors, obj, grasps, config) if config.predictors.store else {}
    successes = outcomes.closure.sum(axis=1).astype(np.int32)
    return ObjectEntry(obj.name, category, obj, grasps, successes,
                       np.full(len(grasps), estimate.n_draws, dtype=np.int32), outcomes.closure,
                       outcomes.status.astype(np.int8), features, views, d2, times, draws)


def stored_predictors(obj: PreparedObject, grasps: GraspSet, config: DatabaseConfig) -> dict[str, np.ndarray]:
    """The per-draw verdicts (K, N_p) bool a database stores beside closure, on the first N_p =
    ``config.predictors.draws`` of the closure table's draws: every predictor of
    ``config.predictors`` and the open gripper's clearance (with the sampler's jaws), named as
    draws.parquet's columns; the paper's closure is left out (it is the closure table)."""
    n = min(config.predictors.draws, config.n_draws)
    draws = draws_for_grasps(config.noise, config.seed, obj.name, np.arange(len(grasps)), np.arange(n))
    jaws = config.sampler.jaws
    pred = evaluate_predictors(obj, grasps, draws, config.predictors.config_for(obj, jaws, config.noise.friction_mean))
    cols = predictor_columns(pred, gripper_clearance(obj, grasps, draws, jaws))
    cols.pop("closure")
    return cols


def write_entry(group: h5py.Group, entry: ObjectEntry) -> None:
    """Write one entry into an empty group (the layout of /objects/<name>, docs/database.md)."""
    o = entry.obj
    group.attrs.update({"name": entry.name, "category": entry.category, "source": o.source,
                        "source_sha256": o.source_sha256, "watertight": o.watertight,
                        "notes": json.dumps(list(o.notes)), "n_grasps": len(entry.grasps),
                        "n_draws": entry.closure.shape[1], "seconds": json.dumps(entry.seconds)})
    g = group.create_group("grasps")
    g.attrs["width"] = entry.grasps.width
    for key in ("centers", "axes", "approaches"):
        g.create_dataset(key, data=getattr(entry.grasps, key))
    group.create_dataset("successes", data=entry.successes)
    group.create_dataset("trials", data=entry.trials)
    group.create_dataset("pf", data=entry.pf)
    group.create_dataset("closure", data=entry.closure, **_GZIP)
    group.create_dataset("contact_status", data=entry.contact_status, **_GZIP)
    if entry.draws:
        d = group.create_group("draws")
        for key, value in entry.draws.items():
            d.create_dataset(key, data=np.asarray(value, dtype=bool), **_GZIP)
    f = group.create_group("features")
    for key, value in entry.features.items():
        f.create_dataset(key, data=np.asarray(value), **_GZIP)
    group.create_dataset("views", data=entry.views, **_GZIP)
    group.create_dataset("d2", data=entry.d2)
    p = group.create_group("prepared")
    p.create_dataset("vertices", data=np.asarray(o.mesh.vertices))
    p.create_dataset("faces", data=np.asarray(o.mesh.faces, dtype=np.int32))
    p.create_dataset("sdf", data=o.sdf.values.astype(np.float32), **_GZIP)
    p.create_dataset("transform", data=o.transform)
    p.create_dataset("com", data=o.mass.com)
    p.create_dataset("inertia", data=o.mass.inertia)
    p.attrs.update({"sdf_origin": o.sdf.origin, "sdf_spacing": o.sdf.spacing, "scale": o.scale,
                    "gripper_width": o.gripper_width, "volume": o.mass.volume, "mass": o.mass.mass,
                    "mass_method": o.mass.method})


def read_prepared(group: h5py.Group) -> PreparedObject:
    """The PreparedObject stored in an object group."""
    import trimesh

    p = group["prepared"]
    a = p.attrs
    mesh = trimesh.Trimesh(np.asarray(p["vertices"]), np.asarray(p["faces"]), process=False)
    mass = MassProperties(float(a["volume"]), float(a["mass"]), np.asarray(p["com"]),
                          np.asarray(p["inertia"]), str(a["mass_method"]))
    sdf = SignedDistanceField(np.asarray(p["sdf"]), np.asarray(a["sdf_origin"]), float(a["sdf_spacing"]))
    g = group.attrs
    return PreparedObject(name=str(g["name"]), source=str(g["source"]), source_sha256=str(g["source_sha256"]),
                          mesh=mesh, transform=np.asarray(p["transform"]), scale=float(a["scale"]),
                          watertight=bool(g["watertight"]), mass=mass, sdf=sdf,
                          gripper_width=float(a["gripper_width"]), notes=tuple(json.loads(g["notes"])))


def read_record(group: h5py.Group) -> GraspRecord:
    """The GraspRecord stored in an object group."""
    g = group["grasps"]
    grasps = GraspSet(np.asarray(g["centers"]), np.asarray(g["axes"]), np.asarray(g["approaches"]),
                      float(g.attrs["width"]))
    features = {k: np.asarray(v) for k, v in group["features"].items()}
    draws = {k: np.asarray(v) for k, v in group["draws"].items()} if "draws" in group else {}
    return GraspRecord(grasps, features, np.asarray(group["successes"]), np.asarray(group["trials"]),
                       np.asarray(group["pf"]), np.asarray(group["closure"]), np.asarray(group["contact_status"]),
                       draws)


def _from_plain(cls, data: dict):
    """Rebuild a (nested) frozen dataclass from its ``dataclasses.asdict`` JSON form."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value, hint = data[f.name], hints[f.name]
        if dataclasses.is_dataclass(hint):
            value = _from_plain(hint, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def config_from_json(text: str) -> DatabaseConfig:
    """The DatabaseConfig stored in a database's ``config`` attribute (a database from before the
    per-draw predictors stores none of them)."""
    data = json.loads(text)
    data.setdefault("predictors", {"store": False})
    return _from_plain(DatabaseConfig, data)


def config_to_json(config: DatabaseConfig) -> str:
    return json.dumps(dataclasses.asdict(config), sort_keys=True)


def atomic_h5(path: Path, fill) -> None:
    """Create an HDF5 file at path atomically: fill(h5py.File) writes a temporary file that is
    renamed into place only when complete, so a killed writer never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            fill(f)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_part(path: str | Path, entry: ObjectEntry) -> None:
    """A build's per-object result file (atomic): the entry in group "entry"."""
    atomic_h5(Path(path), lambda f: (f.attrs.update({"status": "ok"}), write_entry(f.create_group("entry"), entry)))


def write_failure_part(path: str | Path, name: str, category: str, source: str, reason: str,
                       source_sha256: str = "") -> None:
    """A build's per-object result file for an object that could not be labelled (atomic)."""
    atomic_h5(Path(path), lambda f: f.attrs.update({"status": "error", "name": name, "category": category,
                                                     "source": source, "reason": reason,
                                                     "source_sha256": source_sha256}))


@dataclass(frozen=True)
class PartSummary:
    """What a part file holds: status "ok" or "error", the object's name, category, source, reason,
    and the digest of the input it was built from."""

    path: Path
    status: str
    name: str
    category: str
    source: str
    reason: str
    source_sha256: str


def read_part_summary(path: str | Path) -> PartSummary:
    with h5py.File(path, "r") as f:
        a = f.attrs if f.attrs["status"] == "error" else f["entry"].attrs
        return PartSummary(Path(path), str(f.attrs["status"]), str(a["name"]), str(a["category"]),
                           str(a["source"]), str(a.get("reason", "")), str(a.get("source_sha256", "")))


def _strings(group: h5py.Group, key: str, values) -> None:
    group.create_dataset(key, data=np.array([str(v) for v in values], dtype=object), dtype=h5py.string_dtype())


def write_database(path: str | Path, parts: list[PartSummary], failures: list[PartSummary], psi: np.ndarray,
                   d2: np.ndarray, train_mask: np.ndarray, model: ShapeModel, config: DatabaseConfig,
                   attrs: dict) -> None:
    """Assemble the database file (atomically) from ok parts (rows of psi, d2, train_mask, in order)
    and failed parts. attrs: extra root attributes (versions, git revision, shape report), JSON-able."""
    def fill(f: h5py.File) -> None:
        f.attrs.update({"kind": KIND, "schema_version": SCHEMA_VERSION, "config": config_to_json(config),
                        "n_objects": len(parts)})
        f.attrs.update({k: v if isinstance(v, (int, float, str)) else json.dumps(v) for k, v in attrs.items()})
        index = f.create_group("index")
        _strings(index, "names", [p.name for p in parts])
        _strings(index, "categories", [p.category for p in parts])
        _strings(index, "sources", [p.source for p in parts])
        f.create_dataset("shape_features", data=np.asarray(psi, dtype=float).reshape(len(parts), -1))
        f.create_dataset("d2", data=np.asarray(d2, dtype=float).reshape(len(parts), -1))
        f.create_dataset("shape_train", data=np.asarray(train_mask, dtype=bool))
        model.save(f.create_group("shape_model"))
        fail = f.create_group("failures")
        for key, attr in (("names", "name"), ("categories", "category"), ("sources", "source"), ("reasons", "reason")):
            _strings(fail, key, [getattr(p, attr) for p in failures])
        objects = f.create_group("objects")
        for p in parts:
            with h5py.File(p.path, "r") as src:
                src.copy(src["entry"], objects, name=p.name)
    atomic_h5(Path(path), fill)


class GraspDatabase:
    """Read access to a database file (or the folder holding ``database.h5``).

    names (list, M), categories (list, M), shape_features (M, 100) psi, row i for names[i];
    config (DatabaseConfig), seed and noise (to regenerate any stored draw); failures
    {name: reason}. Use as a context manager, or call close().
    """

    def __init__(self, path: str | Path):
        path = Path(path)
        self.path = path / DATABASE_FILE if path.is_dir() else path
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no grasp database here (build one with `dexsim db build`)")
        self._file = h5py.File(self.path, "r")
        attrs = self._file.attrs
        if attrs.get("kind") != KIND:
            raise ValueError(f"{self.path}: not a dexsim grasp database")
        version = int(attrs["schema_version"])
        if version != SCHEMA_VERSION:
            raise ValueError(f"{self.path}: schema version {version}, this code reads {SCHEMA_VERSION}")
        self.names: list[str] = [s.decode() for s in self._file["index/names"][()]]
        self.categories: list[str] = [s.decode() for s in self._file["index/categories"][()]]
        self.sources: list[str] = [s.decode() for s in self._file["index/sources"][()]]
        self.shape_features: np.ndarray = np.asarray(self._file["shape_features"])
        self.d2: np.ndarray = np.asarray(self._file["d2"])
        self.config: DatabaseConfig = config_from_json(attrs["config"])
        fail = self._file["failures"]
        self.failures: dict[str, str] = {n.decode(): r.decode() for n, r in
                                         zip(fail["names"][()], fail["reasons"][()])}
        self._row = {n: i for i, n in enumerate(self.names)}
        self._trees: dict[tuple[str, ...] | None, tuple[cKDTree, np.ndarray]] = {}
        self._shape_model: ShapeModel | None = None

    @classmethod
    def open(cls, path: str | Path) -> "GraspDatabase":
        return cls(path)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "GraspDatabase":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self.names)

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def noise(self) -> NoiseModel:
        return self.config.noise

    @property
    def attrs(self) -> dict:
        """The file's root attributes: schema_version, config (JSON), versions, git_revision, shape report."""
        return dict(self._file.attrs)

    def index(self, name: str) -> int:
        """Row of an object in names / shape_features. Raises KeyError."""
        if name not in self._row:
            raise KeyError(f"{name!r} is not in the database" +
                           (f" (it failed: {self.failures[name]})" if name in self.failures else ""))
        return self._row[name]

    def psi(self, name: str) -> np.ndarray:
        """psi (100,) of a stored object."""
        return self.shape_features[self.index(name)]

    def _tree(self, among) -> tuple[cKDTree, np.ndarray]:
        key = None if among is None else tuple(sorted(set(among)))
        if key not in self._trees:
            rows = np.arange(len(self.names)) if key is None else np.array([self.index(n) for n in key], dtype=int)
            rows.sort()
            self._trees[key] = (cKDTree(self.shape_features[rows]), rows)
        return self._trees[key]

    def nearest(self, psi: np.ndarray, n: int = 10, exclude=(), among=None) -> list[tuple[str, float]]:
        """The n objects nearest to psi (100,) as (name, ||psi - psi_j||^2), nearest first.

        exclude: names to skip (e.g. the query itself); among: restrict the search to these
        names (the nested 15 / 150 / 1,500-object priors). Ties break by row order.
        """
        tree, rows = self._tree(among)
        skip = set(exclude)
        k = min(len(rows), n + len(skip))
        if k == 0 or n <= 0:
            return []
        dist, idx = tree.query(np.asarray(psi, dtype=float), k=k)
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        out = []
        for d, i in sorted(zip(dist, idx), key=lambda t: (t[0], rows[t[1]])):
            name = self.names[rows[i]]
            if name not in skip:
                out.append((name, float(d) ** 2))
            if len(out) == n:
                break
        return out

    def nearest_reference(self, psi: np.ndarray, n: int = 10, exclude=(), among=None) -> list[tuple[str, float]]:
        """Brute-force :meth:`nearest` (for tests)."""
        names = self.names if among is None else [m for m in self.names if m in set(among)]
        cand = [(float(((self.psi(m) - psi) ** 2).sum()), self.index(m), m) for m in names if m not in set(exclude)]
        return [(m, d) for d, _, m in sorted(cand)[:n]]

    def neighbours(self, name: str, n: int = 10, among=None) -> list[tuple[str, float]]:
        """The n nearest other objects of a stored object (the edges of the similarity network)."""
        return self.nearest(self.psi(name), n, exclude=(name,), among=among)

    def category(self, name: str) -> str:
        return self.categories[self.index(name)]

    def grasp_record(self, name: str) -> GraspRecord:
        """The labelled grasps of a stored object."""
        return read_record(self._file["objects"][self.names[self.index(name)]])

    def prepared(self, name: str) -> PreparedObject:
        """The stored prepared object (principal-frame mesh, SDF, mass properties)."""
        return read_prepared(self._file["objects"][self.names[self.index(name)]])

    def views(self, name: str) -> np.ndarray:
        """The stored renders uint8 (V, S, S) of an object."""
        return np.asarray(self._file["objects"][self.names[self.index(name)]]["views"])

    @property
    def shape_model(self) -> ShapeModel:
        """The trained MV-CNN and PCA that produced shape_features (loaded on first use)."""
        if self._shape_model is None:
            self._shape_model = ShapeModel.load(self._file["shape_model"])
        return self._shape_model

"""Building the prior-object database: select objects, label them in parallel, train the
shape model, assemble the HDF5 file (the pipeline behind `dexsim db build`).

A build folder holds:

    manifest.json      kind "database", the pinned config (labels depend on it), versions, git revision
    parts/<name>.h5    one file per object, written atomically by the worker that built it;
                       its existence is the object's completion marker (ok or failed, with reason)
    shape_model.h5     the trained MV-CNN + PCA, cached by the list of objects it was trained on
    database.h5        the assembled database (planning.database), written atomically
    build.json         object counts, shape report, stage seconds

Killed at any moment (even SIGKILL), a rerun of the same command skips the
objects whose part exists, builds the rest, and reassembles: no object is
lost, repeated or half-written. Growing the object selection (more per
category, more categories) reuses every existing part.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.run.config import build, to_dict
from experiments.run.executors import Executor, ExecutorConfig, Task
from experiments.run.objects import (ObjectSource, corpus_source, load_manifest, prepare_source, pybullet_data_path,
                                     source_digest, unique_names)
from experiments.run.stages import SILENT, Reporter, TaskFailure, run_stage
from experiments.run.store import RunStore, atomic_write_json, git_revision, package_versions
from planning.corpus import CATEGORY_NAMES
from planning.database import (DATABASE_FILE, DatabaseConfig, PartSummary, atomic_h5, build_entry, read_part_summary,
                               write_database, write_failure_part, write_part)
from planning.mesh import MeshError
from planning.noise import stream_seed
from planning.shape.model import ShapeReport

log = logging.getLogger(__name__)
# The drill is left out of the default database: it is the paper's object with no near neighbour.
DEFAULT_CATEGORIES = tuple(c for c in CATEGORY_NAMES if c != "drill")
RANDOM_CATEGORY = "random"


@dataclass(frozen=True)
class ObjectSelection:
    """Which objects go in: per_category corpus objects (indices 0..per_category-1, seed
    corpus_seed) of each category, the first n_random of pybullet_data/random_urdfs at
    random_scale (their URDFs' scale), and every object of the given TOML manifests."""

    corpus_seed: int = 0
    per_category: int = 25
    categories: tuple[str, ...] = DEFAULT_CATEGORIES
    n_random: int = 1000
    random_scale: float = 0.015
    manifests: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.categories) - set(CATEGORY_NAMES))
        if unknown:
            raise ValueError(f"unknown corpus categories {unknown} (known: {', '.join(CATEGORY_NAMES)})")
        if self.per_category < 0 or not 0 <= self.n_random <= 1000:
            raise ValueError("per_category must be >= 0 and n_random in 0..1000")


@dataclass(frozen=True)
class BuildConfig:
    """database: how each object is labelled; objects: which objects; held_out: the fraction of
    objects (chosen by a hash of the name) kept out of MV-CNN training to measure 1-NN accuracy;
    executor: where the objects are built (never part of the results)."""

    database: DatabaseConfig = field(default_factory=DatabaseConfig)
    objects: ObjectSelection = field(default_factory=ObjectSelection)
    held_out: float = 0.2
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)

    def __post_init__(self) -> None:
        if not 0 <= self.held_out < 1:
            raise ValueError(f"held_out must be in [0, 1), got {self.held_out}")

    def pinned(self) -> dict:
        """The part of the config every stored number depends on (a rerun must match it)."""
        return {"database": to_dict(self.database), "held_out": self.held_out,
                "corpus_seed": self.objects.corpus_seed, "random_scale": self.objects.random_scale}


def build_config(mapping: dict | None = None) -> BuildConfig:
    """A BuildConfig from a (partial) nested mapping; every key not given keeps its default
    (experiments.run.config.build merges a partial table over the field's own default)."""
    return build(BuildConfig, mapping or {})


def select_objects(selection: ObjectSelection) -> list[ObjectSource]:
    """The objects of a selection, in build order (corpus by category, random, manifests)."""
    sources = [corpus_source(c, i, selection.corpus_seed) for c in selection.categories
               for i in range(selection.per_category)]
    random_dir = pybullet_data_path() / "random_urdfs"
    sources += [ObjectSource(f"random_{i:03d}", random_dir / f"{i:03d}" / f"{i:03d}.obj", selection.random_scale,
                             RANDOM_CATEGORY) for i in range(selection.n_random)]
    listed = [s for m in selection.manifests for s in load_manifest(m)]
    listed = [dataclasses.replace(s, category=s.category or "uncategorised") for s in listed]
    return unique_names(sources + listed)


def build_object(source: ObjectSource, config: DatabaseConfig, part: str, digest: str) -> str:
    """Worker: build one object and write its part file. Returns "" or the reason it failed
    (a failed object gets a failure part: it is done, with its reason)."""
    start = time.perf_counter()
    try:
        # The part records the digest it was built from (source_digest), which _current compares.
        obj = dataclasses.replace(prepare_source(source, config.prepare), source_sha256=digest)
        entry = build_entry(obj, source.category, config, {"prepare": time.perf_counter() - start})
    except MeshError as exc:
        reason = exc.problem
    except (ValueError, IndexError, RuntimeError, np.linalg.LinAlgError) as exc:
        # Third-party meshes break trimesh / mesh2sdf in ways no validation foresees; a build
        # records them (with the exception type, so a bug of ours stays recognisable) and goes on.
        reason = f"{type(exc).__name__}: {exc}"
    else:
        write_part(part, entry)
        return ""
    write_failure_part(part, source.name, source.category, source.location,
                       reason.splitlines()[0] if reason else "failed", digest)
    return reason


def _held_out(name: str, seed: int, fraction: float) -> bool:
    return stream_seed(seed, name, "held_out") / 2.0 ** 63 < fraction


def _train_shape(parts: list[PartSummary], config: BuildConfig, folder: Path, progress: bool):
    """Views, D2 and labels of the ok parts; the shape model (trained, or reused from the cache)."""
    import h5py

    from planning.shape.model import ShapeModel, fit_shape_model

    views, d2 = [], []
    for p in parts:
        with h5py.File(p.path, "r") as f:
            views.append(np.asarray(f["entry/views"]))
            d2.append(np.asarray(f["entry/d2"]))
    views, d2 = np.stack(views), np.stack(d2)
    classes = tuple(sorted({p.category for p in parts}))
    labels = np.array([classes.index(p.category) for p in parts])
    train = np.array([not _held_out(p.name, config.database.seed, config.held_out) for p in parts])
    key = hashlib.sha256(json.dumps([[p.name for p in parts], config.pinned()], sort_keys=True).encode()).hexdigest()
    cache = folder / "shape_model.h5"
    if cache.exists():
        with h5py.File(cache, "r") as f:
            if f.attrs.get("key") == key:
                report = ShapeReport(**{k: (tuple(v) if k == "losses" else v)
                                        for k, v in json.loads(f.attrs["report"]).items()})
                return ShapeModel.load(f["model"]), report, views, d2, train
    # A context: an interrupted training closes its bar before the command's one line.
    with tqdm(total=config.database.train.epochs, desc="train MV-CNN", unit="epoch", disable=not progress) as bar:
        model, report = fit_shape_model(views, labels, classes, config.database.views, train, d2,
                                        config.database.train, config.database.net,
                                        progress=lambda epoch, loss: (bar.update(1),
                                                                      bar.set_postfix(loss=f"{loss:.3f}")))
    atomic_h5(cache, lambda f: (f.attrs.update({"key": key, "report": json.dumps(dataclasses.asdict(report))}),
                                 model.save(f.create_group("model"))))
    return model, report, views, d2, train


def _current(part: Path, digest: str) -> bool:
    """Whether a part exists, is readable and was built from the current input (not from an older
    version of its mesh file or of the corpus generator)."""
    if not part.exists():
        return False
    try:
        return read_part_summary(part).source_sha256 == digest
    except (OSError, KeyError):
        return False


@dataclass
class BuildResult:
    """A finished build: its folder, objects stored, failed parts, tasks that crashed every
    attempt, shape report (None when no object could be built), stage seconds."""

    folder: Path
    n_objects: int
    failures: list[PartSummary]
    crashed: list[TaskFailure]
    report: ShapeReport | None
    seconds: dict[str, float]


def build_database(config: BuildConfig, out: str | Path, reporter: Reporter = SILENT,
                   progress: bool = False) -> BuildResult:
    """Build (or resume, or grow) the database in folder ``out``; see the module docstring."""
    t0 = time.perf_counter()
    with RunStore(out, "database", {"database": config.pinned()}) as store, \
            Executor(config.executor, ray_temp_dir=store.folder / "ray") as executor:
        folder = store.folder
        parts_dir = folder / "parts"
        parts_dir.mkdir(exist_ok=True)
        sources = select_objects(config.objects)
        digests = {s.name: source_digest(s) for s in sources}

        def part(name: str) -> Path:
            return parts_dir / f"{name}.h5"

        tasks = [Task(s.name, build_object, (s, config.database, str(part(s.name)), digests[s.name]),
                      labels={"object": s.name}) for s in sources]
        for t in tasks:
            if not _current(part(t.id), digests[t.id]):
                part(t.id).unlink(missing_ok=True)
        stage = run_stage(store, executor, "db build", tasks, lambda r: None, reporter, unit="object",
                          is_done=lambda t: part(t.id).exists())
        t1 = time.perf_counter()
        summaries = [read_part_summary(part(s.name)) for s in sources if part(s.name).exists()]
        ok = [p for p in summaries if p.status == "ok"]
        failures = [p for p in summaries if p.status != "ok"]
        if not ok:
            return BuildResult(folder, 0, failures, stage.failures, None, {"objects": t1 - t0})
        model, report, views, d2, train = _train_shape(ok, config, folder, progress)
        t2 = time.perf_counter()
        psi = model.embed(views)
        attrs = {"versions": package_versions(), "git_revision": git_revision(),
                 "shape_report": dataclasses.asdict(report)}
        write_database(folder / DATABASE_FILE, ok, failures, psi, d2, train, model, config.database, attrs)
        t3 = time.perf_counter()
        seconds = {"objects": t1 - t0, "shape": t2 - t1, "assemble": t3 - t2, "total": t3 - t0}
        atomic_write_json(folder / "build.json", {"n_objects": len(ok), "n_failed": len(failures),
                                                  "built_now": stage.ran, "seconds": seconds,
                                                  "shape_report": dataclasses.asdict(report)})
    return BuildResult(folder, len(ok), failures, stage.failures, report, seconds)

"""What a run folder was made from, checked every time a command opens it, so that a changed
input is never silently reused and nothing a user made is silently replaced.

* The objects. A run's objects are those of every command that wrote it (``manifest.json``
  records them under ``sources``): a command naming objects the run does not have adds them
  (a file refused for its unit, given again with ``--units cm``, joins the run it was refused
  from); naming one it has with the same settings resumes it. Naming one with other settings
  (unit, scale, geometry, density, mass, grasps file) redoes it when it could not be used,
  and otherwise is refused in one line naming the file and the setting, unless the command
  says ``--redo-changed``. Another file with the name of one the run has gets a name of its own
  (``mug-2``).
* Their files. Each object's row (objects.parquet) records the sha256 of its file (for a robot
  file, of it and every mesh it names) and of its grasps file. A file that changed since is
  refused in one line naming it (or, with ``--redo-changed``, the object is labelled again and
  everything made from it redone); an object that could not be used is tried again when its
  file has changed (a fixed mesh); a file that is gone keeps the labels made from it.
* The gripper. The digest of the gripper profile's files (its TOML, its URDF and meshes) is
  recorded under ``inputs``; a changed profile is refused: every label and trial depends on it.

Redoing an object removes what was made from it, downstream first and its label row last, so
an interrupted redo is redone by the same command.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from experiments.pipeline.label import LABEL_STAGES, LabelConfig
from experiments.pipeline.plan import PLAN_STAGES
from experiments.run.errors import UsageError
from experiments.run.objects import ObjectSource, grasps_digest, source_digest
from experiments.run.stages import FAILURES, Reporter
from experiments.run.store import RunStore
from planning.errors import GraspFileError
from planning.files.meshes import files_sha256
from planning.grasp_io import WIDTH_TOLERANCE, read_grasps
from sim.gripper import GripperError
from sim.gripper_profiles import available_grippers, gripper_files, load_gripper

log = logging.getLogger(__name__)

# The settings of a source that decide its labels (ObjectSource fields), in the order messages name them.
SETTINGS = ("path", "scale", "units", "geometry", "density", "mass", "grasps", "category")
# The chunk folders made from one object after its label, each keyed by the object's name (with a
# "__..." suffix for per-condition tasks).
DOWNSTREAM_STAGES = ("sim", "assets", "selection") + PLAN_STAGES
# The stage runner's names of a run's stages (failure rows are keyed "<stage>__<task>").
TASK_STAGES = ("label", "plan", "select", "assets", "simulate")


class InputChangedError(UsageError):
    """An input of a run folder changed since the folder was made from it."""


def source_record(s: ObjectSource) -> dict:
    """A source as the manifest keeps it."""
    record = {"name": s.name, "path": str(s.path) if s.path is not None else "", "scale": s.scale,
              "category": s.category, "units": s.units, "geometry": s.geometry, "grasps": s.grasps,
              "density": s.density, "mass": s.mass, "manifest": s.manifest}
    # Only a corpus object records its index and seed: a file's record reads as it always did.
    return record | ({"corpus_index": s.corpus_index, "corpus_seed": s.corpus_seed} if s.generated else {})


def source_from_record(record: dict) -> ObjectSource:
    return ObjectSource(**(record | {"path": Path(record["path"]) if record["path"] else None}))


def migrate_run_manifest(manifest: dict) -> dict:
    """A run manifest of the layout before the objects were a record of their own: its label section
    pinned them (so any other list of objects was refused as a different config)."""
    label = manifest.get("pinned", {}).get("label", {})
    if "sources" in label:
        manifest = manifest | {"sources": label["sources"],
                               "pinned": manifest["pinned"] | {"label": {k: v for k, v in label.items()
                                                                         if k != "sources"}}}
    return manifest


def run_sources(manifest: dict) -> list[ObjectSource]:
    """The objects a run folder's manifest records (any layout)."""
    return [source_from_record(r) for r in migrate_run_manifest(manifest).get("sources", [])]


def _same_file(a: Path | None, b: Path | None) -> bool:
    if a is None or b is None:
        return a == b
    return str(a) == str(b) or Path(a).resolve() == Path(b).resolve()


def _differences(old: ObjectSource, new: ObjectSource) -> list[str]:
    out = []
    for key in SETTINGS:
        a, b = getattr(old, key), getattr(new, key)
        if key == "path" and _same_file(a, b):
            continue
        if a != b:
            out.append(f"{key} {a!r} -> {b!r}" if key != "units" else
                       f"units {a or 'auto'!r} -> {b or 'auto'!r}")
    if old.generated and (old.corpus_index, old.corpus_seed) != (new.corpus_index, new.corpus_seed):
        out.append(f"corpus object {old.location} -> {new.location}")
    return out


def _where(s: ObjectSource) -> str:
    """How a message names a source: its file (and the manifest that lists it)."""
    return f"{s.manifest}: object {s.name!r} ({s.location})" if s.manifest else s.location


def _label_rows(store: RunStore) -> dict[str, dict]:
    table = store.read_stage("label_objects", ["object"])
    return {r["object"]: r for r in table.to_pylist()} if table is not None else {}


def merge_sources(store: RunStore, given: list[ObjectSource], redo_changed: bool = False,
                  reporter: Reporter | None = None) -> list[ObjectSource]:
    """The run's objects after this command (see the module docstring), recorded in its manifest.
    Raises InputChangedError for an object labelled with other settings (unless redo_changed)."""
    stored = {s.name: s for s in run_sources(store.manifest)}
    merged = dict(stored)
    rows = _label_rows(store)
    for s in given:
        old = stored.get(s.name)
        if old is not None and not _same_file(old.path, s.path) and not old.generated:
            # Another file of the same name: the one the run has under another name, else a new name.
            match = next((o for o in stored.values() if not o.generated and _same_file(o.path, s.path)), None)
            s = replace(s, name=match.name if match else _free_name(s.name, merged))
            old = stored.get(s.name)
        if old is None:
            merged[s.name] = s
            continue
        changed = _differences(old, s)
        if not changed:
            continue
        row = rows.get(s.name)
        if row is not None and row["status"] == "ok" and not redo_changed:
            raise InputChangedError(f"{_where(s)}: labelled into {store.folder} with other settings "
                                    f"({'; '.join(changed)}); add --redo-changed to label it again, "
                                    "or choose another --out")
        if row is not None:
            drop_object(store, s.name)
            if reporter is not None:
                reporter.note(f"{s.location}: labelling again ({'; '.join(changed)})")
        merged[s.name] = s
    store.record("sources", [source_record(s) for s in merged.values()])
    return list(merged.values())


def _free_name(name: str, taken: dict) -> str:
    k = 2
    while f"{name}-{k}" in taken:
        k += 1
    return f"{name}-{k}"


def check_files(store: RunStore, sources: list[ObjectSource], redo_changed: bool = False,
                reporter: Reporter | None = None) -> None:
    """Compare each labelled object's files with the digests its row recorded (see the module
    docstring): an object that could not be used and whose file changed is made to be tried again;
    a changed file of a labelled one raises InputChangedError, or with redo_changed has the object
    redone."""
    rows = _label_rows(store)
    for s in sources:
        row = rows.get(s.name)
        if row is None:
            continue
        digest, grasps = source_digest(s), grasps_digest(s)
        source_same = (row.get("source_sha256") or "") == digest
        grasps_same = row.get("grasps_sha256") is None or row["grasps_sha256"] == grasps
        if source_same and grasps_same:
            continue
        what = s.location if not source_same else s.grasps
        if row["status"] != "ok":
            log.info("%s changed since it could not be used; trying it again", what)
            drop_object(store, s.name)
        elif (not source_same and not digest and not s.generated) or (not grasps_same and not grasps):
            if reporter is not None:
                reporter.note(f"{what}: gone; the labels made from it in {store.folder} are kept")
        elif redo_changed:
            if reporter is not None:
                reporter.note(f"{what}: changed since it was labelled; labelling it again")
            drop_object(store, s.name)
        else:
            old = (row.get("source_sha256") if not source_same else row.get("grasps_sha256")) or ""
            new = digest if not source_same else grasps
            raise InputChangedError(f"{what}: changed since it was labelled into {store.folder} (sha256 "
                                    f"{old[:12]} -> {new[:12]}); add --redo-changed to label it again and redo "
                                    "what was made from it, or choose another --out")


def drop_object(store: RunStore, name: str) -> None:
    """Remove everything the run made from object ``name``: its trials, assets, selection, plan, failure
    rows, labels and prepared form, its label row last (so an interrupted drop is redone)."""
    safe = store.chunk_path("-", name).stem
    chunks = store.folder / "chunks"
    for stage in DOWNSTREAM_STAGES:
        store.remove_chunk(stage, name)
        for path in (chunks / stage).glob(f"{safe}__*.parquet"):
            path.unlink(missing_ok=True)
    for stage in TASK_STAGES:
        store.remove_chunk(FAILURES, f"{stage}__{name}")
        for path in (chunks / FAILURES).glob(f"{stage}__{safe}__*.parquet"):
            path.unlink(missing_ok=True)
    for stage in LABEL_STAGES:
        if stage != "label_objects":
            store.remove_chunk(stage, name)
    shutil.rmtree(store.object_dir(name) / "prepared", ignore_errors=True)
    store.remove_chunk("label_objects", name)


def gripper_digest(gripper: str) -> str:
    files = gripper_files(gripper)
    return files_sha256(files) if files else ""


def check_gripper(folder: Path, manifest: dict, label: LabelConfig) -> None:
    """Refuse (InputChangedError naming the profile's file) a gripper profile that changed since the run
    whose ``manifest`` is given was labelled for it."""
    then = manifest.get("inputs", {}).get("gripper")
    if then is None or then.get("profile") != label.gripper:
        return
    digest = gripper_digest(label.gripper)
    if then.get("sha256") != digest:
        files = gripper_files(label.gripper)
        raise InputChangedError(f"{files[0] if files else label.gripper}: the gripper profile (or a file it names) "
                                f"changed since {folder} was labelled for it (sha256 {then['sha256'][:12]} -> "
                                f"{digest[:12]}); its labels and trials are of the old one: choose another --out")


def record_gripper(store: RunStore, label: LabelConfig) -> None:
    """Check the gripper profile against the run's record (check_gripper), then record its digest."""
    check_gripper(store.folder, store.manifest, label)
    store.record("inputs", dict(store.manifest.get("inputs", {})) | {
        "gripper": {"profile": label.gripper, "sha256": gripper_digest(label.gripper)}})


def check_grasp_widths(path: str | Path, label: LabelConfig) -> str:
    """Before another planner's grasps are labelled for ``label``'s gripper: refuse (GraspFileError, one
    line) widths that are not its opening when the label's width policy is "exact", naming the bundled
    gripper profiles whose opening fits them and the way to evaluate them from the full opening.
    Returns a note when the widths are the opening only within the tolerance ("" otherwise). A file
    that cannot be read is left to the label stage to report."""
    try:
        table = read_grasps(path, label.grasp_frame or None)
    except GraspFileError:
        return ""
    if table.widths is None or not len(table):
        return ""
    opening = label.prepare.gripper_width
    widths = np.asarray(table.widths, dtype=float)
    off = np.abs(widths - opening) > WIDTH_TOLERANCE
    if off.any() and label.grasp_width_policy == "exact":
        fits = []
        for name in available_grippers():
            try:
                profile_opening = load_gripper(name).max_opening
            except GripperError:
                continue
            if np.all(np.abs(widths - profile_opening) <= WIDTH_TOLERANCE):
                fits.append(f"{name} ({profile_opening * 1e3:.2f} mm)")
        span = f"{widths.min() * 1e3:.4g} mm" if widths.min() == widths.max() else \
            f"{widths.min() * 1e3:.4g} to {widths.max() * 1e3:.4g} mm"
        hint = f"--gripper {fits[0].split()[0]} opens to fit them; " if fits else ""
        raise GraspFileError(path, f"{int(off.sum())} of {len(widths)} grasps are {span} wide, but gripper "
                                   f"{label.gripper!r} opens {opening * 1e3:.4g} mm (widths within "
                                   f"{WIDTH_TOLERANCE * 1e3:g} mm count as its opening); {hint}or evaluate them "
                                   "from the full opening with --width-policy opening")
    if not off.any() and np.any(widths != opening):
        return (f"{path}: widths of {widths.min() * 1e3:.4g} mm evaluated at gripper {label.gripper!r}'s "
                f"{opening * 1e3:.4g} mm opening (within {WIDTH_TOLERANCE * 1e3:g} mm)")
    return ""

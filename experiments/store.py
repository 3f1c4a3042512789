"""Run folders that survive crashes: atomic writes, a manifest that pins the config, Parquet tables.

Every file is written to a temporary name in the same folder and renamed
into place, so a reader (or a resumed run) sees either the old file or the
new one, never half of one.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from importlib import metadata
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from experiments.objects import PROJECT_ROOT

TRACKED_PACKAGES = ("dexsim", "numpy", "scipy", "trimesh", "mesh2sdf", "coacd", "pybullet", "mujoco",
                    "pandas", "pyarrow", "h5py", "torch", "ray")


class RunMismatchError(RuntimeError):
    """A run folder holds a run with a different configuration."""


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")


def atomic_write_table(path: str | Path, table: pa.Table) -> None:
    """Write a Parquet table atomically (no timestamps: same rows, same bytes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        pq.write_table(table, tmp, compression="zstd")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def package_versions() -> dict[str, str]:
    out = {}
    for name in TRACKED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_revision() -> str:
    """The project's git commit (with "+dirty" for uncommitted changes), or "unknown"."""
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=PROJECT_ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def open_run(folder: str | Path, kind: str, config: dict) -> Path:
    """Create a run folder, or reopen one that holds the same kind of run with the same config.

    The manifest (manifest.json) records the kind, the resolved config, the
    seed, package versions and git revision. Raises RunMismatchError when the
    folder holds a different run, naming the first differing key.
    """
    folder = Path(folder)
    manifest_path = folder / "manifest.json"
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("kind") != kind:
            raise RunMismatchError(f"{folder} holds a {old.get('kind')!r} run, not a {kind!r} run; "
                                   "choose another --out folder")
        diff = first_difference(old.get("config"), json.loads(json.dumps(config)))
        if diff is not None:
            raise RunMismatchError(f"{folder} holds a run with a different config ({diff}); "
                                   "choose another --out folder or delete it to start over")
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(manifest_path, {"kind": kind, "config": config, "seed": config.get("seed"),
                                      "versions": package_versions(), "git_revision": git_revision()})
    return folder


def first_difference(a, b, path: str = "") -> str | None:
    """Where two JSON-like values first differ, as "key: old -> new", or None if equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else key
            if key not in a or key not in b:
                return f"{sub}: {'missing' if key not in a else a[key]!r} -> {'missing' if key not in b else b[key]!r}"
            found = first_difference(a[key], b[key], sub)
            if found:
                return found
        return None
    return None if a == b else f"{path or 'value'}: {a!r} -> {b!r}"


class RunStore:
    """A run folder: manifest.json plus result chunks, one Parquet file per finished task.

    Layout: ``chunks/<stage>/<task id>.parquet``. A chunk is written atomically
    once its task has finished, so after a crash at any moment each task is
    either wholly present or absent; rerunning the same command runs only the
    absent ones. The final tables are rebuilt from the chunks, sorted by their
    keys, so they do not depend on the order in which tasks finished.
    """

    def __init__(self, folder: str | Path, kind: str, config: dict):
        self.folder = open_run(folder, kind, config)
        self._drop_partial_writes()

    def _drop_partial_writes(self) -> None:
        for tmp in self.folder.rglob(".*.tmp"):
            tmp.unlink()

    def chunk_path(self, stage: str, task_id: str) -> Path:
        safe = "".join(c if c.isalnum() or c in "-_.=" else "_" for c in task_id)
        return self.folder / "chunks" / stage / f"{safe}.parquet"

    def has_chunk(self, stage: str, task_id: str) -> bool:
        return self.chunk_path(stage, task_id).exists()

    def write_chunk(self, stage: str, task_id: str, table: pa.Table) -> None:
        atomic_write_table(self.chunk_path(stage, task_id), table)

    def read_stage(self, stage: str, sort_by: list[str]) -> pa.Table | None:
        """All chunks of a stage as one table sorted by ``sort_by``, or None if there are none."""
        paths = sorted((self.folder / "chunks" / stage).glob("*.parquet"))
        if not paths:
            return None
        table = pa.concat_tables([pq.read_table(p) for p in paths], promote_options="permissive")
        return table.sort_by([(k, "ascending") for k in sort_by]).combine_chunks()

    def write_table(self, name: str, table: pa.Table) -> Path:
        path = self.folder / f"{name}.parquet"
        atomic_write_table(path, table)
        return path

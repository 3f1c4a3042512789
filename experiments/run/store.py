"""Run folders that survive crashes: atomic writes, a manifest that pins each stage's config,
chunks written per finished task, and a lock against a second writer.

Every file is written to a temporary name in the same folder and renamed into place, so a
reader (or a resumed run) sees either the old file or the new one, never half of one.

The manifest pins the configuration *sections* the stored results depend on (for a run:
``label``, ``selection``, ``simulation``; for a database build or a convergence
experiment: one section). Reopening a folder with a section it already pins but with
other values is refused, naming the first differing key; a section it does not pin yet
is added, so a folder written by ``dexsim label`` can later be extended by ``dexsim
simulate``. Settings that decide where tasks run (the executor) are never pinned.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from experiments.run.errors import UsageError

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parents[2]
TRACKED_PACKAGES = ("dexsim", "numpy", "scipy", "trimesh", "mesh2sdf", "coacd", "pybullet", "mujoco",
                    "pandas", "pyarrow", "h5py", "torch", "ray")
MANIFEST = "manifest.json"
LOCK = ".lock"
# Bumped when the folder layout changes meaning; older folders are refused with a message.
FORMAT = 2


class RunMismatchError(UsageError):
    """A run folder holds a run of another kind, or with a different configuration."""


class RunLockedError(UsageError):
    """Another dexsim process is writing the run folder."""


class RunFolderError(UsageError):
    """A folder that is not (or not yet) the run folder a command needs."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, readable as the umask allows (not mkstemp's 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)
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
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf, compression="zstd")
    atomic_write_bytes(path, buf.getvalue().to_pybytes())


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


_NO_DEFAULT = object()


def first_difference(a, b, path: str = "", defaults=_NO_DEFAULT) -> str | None:
    """Where two JSON-like values first differ, as "key: old -> new", or None if equal.

    defaults: a value of the same shape as ``b`` holding the current defaults. A key that ``a``
    (an older run's record) lacks is no difference when ``b`` gives it its default, because a
    setting added later with a default that reproduces the old behaviour changes nothing.
    """
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else key
            default = defaults.get(key, _NO_DEFAULT) if isinstance(defaults, dict) else _NO_DEFAULT
            if key not in a and key in b and default is not _NO_DEFAULT and b[key] == default:
                continue
            if key not in a or key not in b:
                return f"{sub}: {'missing' if key not in a else a[key]!r} -> {'missing' if key not in b else b[key]!r}"
            found = first_difference(a[key], b[key], sub, default)
            if found:
                return found
        return None
    return None if a == b else f"{path or 'value'}: {a!r} -> {b!r}"


def _plain(obj):
    """A JSON-round-tripped copy (tuples become lists), so comparisons see what the file holds."""
    return json.loads(json.dumps(obj))


def read_manifest(folder: str | Path, kind: str | None = None) -> dict:
    """The manifest of a run folder. Raises RunFolderError when there is none, it is of another
    kind, or it was written in an older layout."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not folder.exists():
        raise RunFolderError(f"{folder}: no such folder")
    if not path.is_file():
        raise RunFolderError(f"{folder}: not a dexsim run folder (no {MANIFEST})")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{path}: unreadable ({exc})") from None
    if manifest.get("format") != FORMAT:
        raise RunFolderError(f"{folder}: written by an older dexsim (layout {manifest.get('format', 1)}, "
                             f"this one reads {FORMAT}); run the command again into a new folder")
    if kind is not None and manifest.get("kind") != kind:
        raise RunFolderError(f"{folder}: holds a {manifest.get('kind')!r} folder, not a {kind!r} one")
    return manifest


class RunStore:
    """A run folder: manifest.json, result chunks (one file per finished task), final tables.

    Layout: ``chunks/<stage>/<task id>.parquet``. A chunk is written atomically once its task
    has finished, so after a crash at any moment each task is either wholly present or
    absent; rerunning the same command runs only the absent ones. Final tables are rebuilt
    from the chunks, sorted by their keys, so they do not depend on the order tasks finished.

    Open it as a context manager: the folder is locked (``.lock``, an exclusive flock) until
    it is closed, so a second command writing the same folder refuses with a message.

        with RunStore(out, "run", {"label": label_config}) as store: ...

    pinned: the config sections the results depend on; reopening with a different one refuses.
    defaults: the same sections built from default configs, so a run recorded before a setting
    existed resumes when the setting keeps its default (the manifest then records it).
    migrate: turns a manifest of an older layout of this kind into the current one before it is
    compared (it is written back so only when something else changes it too).

    Besides the pinned sections a manifest keeps *records* (``record``): what the folder was
    made from that its commands extend and check themselves (a run's objects and the digests
    of its inputs), never compared here.
    """

    def __init__(self, folder: str | Path, kind: str, pinned: dict[str, dict], defaults: dict | None = None,
                 migrate: Callable[[dict], dict] | None = None):
        self.folder = Path(folder)
        self._lock_fh = None
        self._migrate = migrate
        self._prepare_folder()
        self._lock()
        try:
            self.manifest, self.resumed = self._open_manifest(kind, _plain(pinned), _plain(defaults or {}))
            self._drop_partial_writes()
        except BaseException:
            self.close()
            raise

    # -- opening -------------------------------------------------------------------------------

    def _prepare_folder(self) -> None:
        if self.folder.exists() and not self.folder.is_dir():
            raise RunFolderError(f"{self.folder}: exists and is not a folder; choose another --out")
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunFolderError(f"{self.folder}: cannot create the folder ({exc.strerror})") from None
        if not os.access(self.folder, os.W_OK | os.X_OK):
            raise RunFolderError(f"{self.folder}: not writable; choose another --out")

    def _lock(self) -> None:
        path = self.folder / LOCK
        fh = open(path, "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise RunLockedError(f"{self.folder} is being written by another dexsim command ({holder}); "
                                 "wait for it to finish or choose another --out") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}, since {datetime.now(timezone.utc):%Y-%m-%d %H:%M:%S} UTC\n")
        fh.flush()
        self._lock_fh = fh

    def _open_manifest(self, kind: str, pinned: dict, defaults: dict) -> tuple[dict, bool]:
        path = self.folder / MANIFEST
        if not path.exists():
            if any(p.name != LOCK for p in self.folder.iterdir()):
                raise RunFolderError(f"{self.folder}: not empty and not a dexsim run folder; choose another --out")
            manifest = {"kind": kind, "format": FORMAT, "pinned": pinned, "seed": _seed_of(pinned),
                        "versions": package_versions(), "git_revision": git_revision(), "extended": []}
            atomic_write_json(path, manifest)
            return manifest, False
        manifest = read_manifest(self.folder)
        if self._migrate is not None and manifest.get("kind") == kind:
            manifest = self._migrate(manifest)
        if manifest.get("kind") != kind:
            raise RunMismatchError(f"{self.folder} holds a {manifest.get('kind')!r} folder, not a {kind!r} one; "
                                   "choose another --out")
        added, defaulted = [], []
        for section, value in pinned.items():
            if section in manifest["pinned"]:
                diff = first_difference(manifest["pinned"][section], value, section,
                                        defaults.get(section, _NO_DEFAULT))
                if diff is not None:
                    raise RunMismatchError(f"{self.folder} holds a run with a different config ({diff}); "
                                           "choose another --out folder or delete it to start over")
                if first_difference(manifest["pinned"][section], value) is not None:
                    defaulted.append(section)
            else:
                added.append(section)
        if added or defaulted:
            for section in added + defaulted:
                manifest["pinned"][section] = pinned[section]
            manifest["extended"].append({"sections": added, "defaults_recorded": defaulted,
                                         "versions": package_versions(), "git_revision": git_revision()})
            atomic_write_json(path, manifest)
        return manifest, True

    def _drop_partial_writes(self) -> None:
        for tmp in self.folder.rglob(".*.tmp"):
            if tmp.is_dir():
                shutil.rmtree(tmp)
            else:
                tmp.unlink()

    def close(self) -> None:
        if self._lock_fh is not None:
            fcntl.flock(self._lock_fh, fcntl.LOCK_UN)
            self._lock_fh.close()
            self._lock_fh = None

    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- chunks and tables ---------------------------------------------------------------------

    def pinned(self, section: str) -> dict | None:
        return self.manifest["pinned"].get(section)

    def record(self, key: str, value) -> None:
        """Keep ``value`` under ``key`` in the manifest (not pinned: see the class docstring)."""
        value = _plain(value)
        if self.manifest.get(key) != value:
            self.manifest[key] = value
            atomic_write_json(self.folder / MANIFEST, self.manifest)

    def chunk_path(self, stage: str, task_id: str, suffix: str = ".parquet") -> Path:
        safe = "".join(c if c.isalnum() or c in "-_.=" else "_" for c in task_id)
        return self.folder / "chunks" / stage / f"{safe}{suffix}"

    def has_chunk(self, stage: str, task_id: str) -> bool:
        return self.chunk_path(stage, task_id).exists()

    def write_chunk(self, stage: str, task_id: str, table: pa.Table) -> None:
        atomic_write_table(self.chunk_path(stage, task_id), table)

    def remove_chunk(self, stage: str, task_id: str) -> None:
        self.chunk_path(stage, task_id).unlink(missing_ok=True)

    def chunk_ids(self, stage: str) -> list[str]:
        return sorted(p.stem for p in (self.folder / "chunks" / stage).glob("*.parquet"))

    def read_stage(self, stage: str, sort_by: list[str]) -> pa.Table | None:
        """All chunks of a stage as one table sorted by ``sort_by``, or None if there are none."""
        return read_stage(self.folder, stage, sort_by)

    def write_table(self, name: str, table: pa.Table) -> Path:
        path = self.folder / f"{name}.parquet"
        atomic_write_table(path, table)
        return path

    def object_dir(self, name: str) -> Path:
        return self.folder / "objects" / name

    def copy_stages_from(self, source: Path, stages: tuple[str, ...]) -> None:
        """Hard-link (or copy) another run's chunks of ``stages`` and its prepared objects into
        this folder, so that this run starts where that one ended without redoing its work.

        What this folder already has is kept (a rerun of the same command, after success or an
        interrupt, takes over only what is still missing), and each chunk and each object's
        folder arrives whole or not at all."""
        source = Path(source)
        for stage in stages:
            for src in sorted((source / "chunks" / stage).glob("*.parquet")):
                _link_or_copy(src, self.folder / "chunks" / stage / src.name)
        for src in sorted((source / "objects").glob("*/prepared")):
            dst = self.folder / "objects" / src.parent.name / "prepared"
            if dst.exists():
                continue
            tmp = dst.with_name(".prepared.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(src, tmp, copy_function=_link_or_copy)
            tmp.rename(dst)


def read_stage(folder: Path, stage: str, sort_by: list[str]) -> pa.Table | None:
    """All chunks of a stage of the run in ``folder``, sorted by ``sort_by``; None if none."""
    paths = sorted((Path(folder) / "chunks" / stage).glob("*.parquet"))
    if not paths:
        return None
    table = pa.concat_tables([pq.read_table(p) for p in paths], promote_options="permissive")
    lacking = [k for k in sort_by if k not in table.column_names]
    if lacking:
        raise RunFolderError(f"{folder}/chunks/{stage}: written by an older dexsim (no columns {lacking}); "
                             f"delete that folder and run the command again to redo the stage")
    return table.sort_by([(k, "ascending") for k in sort_by]).combine_chunks()


def _link_or_copy(src: str | Path, dst: str | Path) -> None:
    """Hard-link (or copy) src to dst atomically; a dst that exists is kept."""
    dst = Path(dst)
    if dst.exists():
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copy2(src, tmp)
        os.replace(tmp, dst)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _seed_of(pinned: dict):
    for section in pinned.values():
        if isinstance(section, dict) and "seed" in section:
            return section["seed"]
    return None

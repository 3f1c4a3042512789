"""What a running task is doing, for the progress line: a task says it, the command shows it.

A stage's bar counts finished tasks; a long task (a convex decomposition of minutes, a
Franka's clearance check) would leave it standing still with no word. So every task runs
with a status file (``<run>/.status/<stage>/<task>.json``: its name, when it started and
what it says it is doing now), written by the process that runs it, whichever executor:

    from experiments.run import progress
    progress.say("CoACD, refinement 1")       # in task code; a no-op outside a task

and the command reads the files of the tasks in flight (:func:`running`) to show "bunny:
CoACD, refinement 1 (1 min 05 s)" beside the bar. The files are transient: the stage
runner removes a task's file when its result arrives and the folder when the stage ends.
A status that cannot be written (a remote Ray worker, a full disk) is skipped: progress
is never worth failing a task for.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

STATUS_DIR = ".status"
_current: dict = {}


@dataclass(frozen=True)
class Status:
    """A task in flight: its name (the object it is about, or its id), when it started (time.time()
    seconds) and what it last said it was doing ("" for nothing yet)."""

    name: str
    since: float
    text: str

    def describe(self, now: float | None = None) -> str:
        """"bunny: CoACD, refinement 1 (1 min 05 s)"."""
        elapsed = (time.time() if now is None else now) - self.since
        return f"{self.name}: {self.text} ({duration(elapsed)})" if self.text else \
            f"{self.name} ({duration(elapsed)})"


def duration(seconds: float) -> str:
    """"42 s", "1 min 05 s", "1 h 02 min"."""
    seconds = max(0, int(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"


def status_path(folder: str | Path, stage: str, task_id: str) -> Path:
    """Where the task ``task_id`` of ``stage`` in the run folder ``folder`` keeps its status."""
    safe = "".join(c if c.isalnum() or c in "-_.=" else "_" for c in task_id)
    return Path(folder) / STATUS_DIR / stage.replace(" ", "_") / f"{safe}.json"


def _write(record: dict) -> None:
    path = Path(record["path"])
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps({k: v for k, v in record.items() if k != "path"}))
        os.replace(tmp, path)
    except OSError as exc:
        log.debug("status %s not written: %s", path, exc)


def begin(path: str, name: str) -> None:
    """The calling process starts a task whose status lives at ``path`` ("" = none)."""
    _current.clear()
    if path:
        _current.update(path=path, name=name, since=time.time(), text="")
        _write(_current)


def say(text: str) -> None:
    """The running task is now doing ``text`` (shown beside the stage's bar); no-op outside a task."""
    if _current:
        _current["text"] = text
        _write(_current)


def end() -> None:
    """The calling process has finished its task (the stage runner removes the file)."""
    _current.clear()


def running(folder: str | Path, stage: str) -> list[Status]:
    """The tasks of ``stage`` in flight in run folder ``folder``, longest-running first."""
    out = []
    for path in (Path(folder) / STATUS_DIR / stage.replace(" ", "_")).glob("*.json"):
        try:
            record = json.loads(path.read_text())
            out.append(Status(str(record["name"]), float(record["since"]), str(record.get("text", ""))))
        except (OSError, ValueError, KeyError, TypeError):
            continue          # removed or being replaced right now
    return sorted(out, key=lambda s: s.since)


def clear(folder: str | Path, stage: str) -> None:
    """Remove the stage's status files (its tasks are over, or belong to a run that was killed)."""
    folder = Path(folder) / STATUS_DIR / stage.replace(" ", "_")
    for path in folder.glob("*"):
        path.unlink(missing_ok=True)
    for d in (folder, folder.parent):
        try:
            d.rmdir()
        except OSError:
            pass              # not empty (another stage's files) or already gone

"""The one stage runner every pipeline uses: tasks of a stage run on the run's executor, each
finished task is stored as a chunk by the stage's own callback, a task that fails every
attempt becomes a failure row, and a resumed run skips what is done.

    with RunStore(out, "run", pinned) as store, Executor(config) as executor:
        result = run_stage(store, executor, "label", tasks, store_label, reporter)

A pipeline describes each stage by its tasks (``experiments.run.executors.Task``: a module-level
function, its arguments, a unique id, labels for failure rows, a size for progress) and by
what to do with a result; whether a task is already done is, by default, whether its
chunk exists. Failure rows (``chunks/failures/<stage>__<task>.parquet``, table
``failures``) are rewritten or removed when a rerun retries the task, so the failures
table always says what is still missing.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
from tqdm import tqdm

from experiments.run import progress
from experiments.run.executors import Executor, Task, TaskResult
from experiments.run.progress import Status
from experiments.run.store import RunStore

log = logging.getLogger(__name__)

FAILURES = "failures"
# Labels a failure row may carry (the failures table's columns besides stage, task, attempts, error).
FAILURE_LABELS = ("object", "engine", "variant", "protocol")


class Reporter:
    """What a pipeline tells the person running it, as it happens: a stage starting (and how
    much of it a previous run already did), progress, a stage ending. The silent base class
    suits tests and library use; the command line passes a ConsoleReporter."""

    def stage_started(self, stage: str, total: int, done: int, unit: str,
                      running: Callable[[], list[Status]] | None = None) -> None:
        """``total`` units of work, ``done`` of them already stored by an earlier run; running() says
        which tasks are in flight and what each is doing (experiments.run.progress)."""

    def advance(self, units: int) -> None:
        """``units`` more units of the current stage finished."""

    def stage_finished(self, result: "StageResult") -> None:
        """The current stage is over."""

    def note(self, message: str) -> None:
        """Something worth a line: an object skipped, a resumed run, a fallback."""


SILENT = Reporter()


class ConsoleReporter(Reporter):
    """Progress bars (tqdm, on stderr) and lines about resuming; quiet keeps only the lines.

    Beside the bar, what the tasks in flight are doing and for how long ("bunny: CoACD,
    refinement 1 (1 min 05 s)"), refreshed every ``tick`` seconds by a thread of its own, so
    that a bar that counts objects does not stand still for minutes without a word."""

    def __init__(self, quiet: bool = False, stream=None, tick: float = 1.0):
        self.quiet = quiet
        self._stream = stream
        self._tick = tick
        self._bar: tqdm | None = None
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def stream(self):
        return self._stream or sys.stderr

    def stage_started(self, stage, total, done, unit, running=None):
        if done and done < total:
            self.note(f"resuming {stage}: {done} of {total} {unit}s already done, {total - done} to go")
        elif done and done == total:
            self.note(f"{stage}: already done ({total} {unit}{'' if total == 1 else 's'})")
        if not self.quiet and done < total:
            self._bar = tqdm(total=total, initial=done, desc=stage, unit=unit, file=self.stream,
                             smoothing=0.05, dynamic_ncols=True)
            if running is not None:
                self._stop.clear()
                self._ticker = threading.Thread(target=self._show_running, args=(self._bar, running), daemon=True)
                self._ticker.start()

    def _show_running(self, bar: tqdm, running: Callable[[], list[Status]]) -> None:
        while not self._stop.wait(self._tick):
            tasks = running()
            text = tasks[0].describe() if tasks else ""
            if len(tasks) > 1:
                text += f"; {len(tasks) - 1} more running"
            bar.set_postfix_str(text, refresh=True)

    def advance(self, units):
        if self._bar is not None:
            self._bar.update(units)

    def stage_finished(self, result):
        if self._ticker is not None:
            self._stop.set()
            self._ticker.join()
            self._ticker = None
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def note(self, message):
        if self._bar is not None:
            self._bar.write(message, file=self.stream)
        else:
            print(message, file=self.stream)


@dataclass(frozen=True)
class TaskFailure:
    """A task that failed every attempt: its stage, id, labels (object, engine, ...), attempts, error."""

    stage: str
    task: str
    labels: dict
    attempts: int
    error: str


@dataclass
class StageResult:
    """What one run of a stage did: tasks in the stage, already done before, run now, failed
    (after retries), and the wall and summed task seconds of this run."""

    stage: str
    total: int
    done_before: int
    ran: int = 0
    failures: list[TaskFailure] = field(default_factory=list)
    wall_seconds: float = 0.0
    task_seconds: float = 0.0

    def as_dict(self) -> dict:
        return {"tasks": self.total, "done_before": self.done_before, "ran": self.ran,
                "failed": len(self.failures), "wall_seconds": self.wall_seconds,
                "task_seconds": self.task_seconds}


def failure_table(failures: Iterable[TaskFailure]) -> pa.Table:
    failures = list(failures)
    cols = {"stage": [f.stage for f in failures], "task": [f.task for f in failures]}
    for key in FAILURE_LABELS:
        cols[key] = [str(f.labels.get(key, "")) for f in failures]
    cols["attempts"] = pa.array([f.attempts for f in failures], pa.int64())
    cols["error"] = [f.error for f in failures]
    return pa.table(cols)


def _failure_id(stage: str, task_id: str) -> str:
    return f"{stage}__{task_id}"


def run_stage(store: RunStore, executor: Executor, stage: str, tasks: Iterable[Task],
              on_result: Callable[[TaskResult], None], reporter: Reporter = SILENT, unit: str = "task",
              is_done: Callable[[Task], bool] | None = None) -> StageResult:
    """Run the tasks of ``stage`` that are not done yet; see the module docstring.

    on_result(result) is called in this process for every task that succeeded (it stores
    the value, writing the chunk that marks the task done); a task that failed every attempt
    is stored here as a failure row. Progress is counted in task sizes (``Task.size``).
    Tasks are started in the order given: put the longest first.
    """
    tasks = list(tasks)
    done = is_done or (lambda t: store.has_chunk(stage, t.id))
    todo = [dataclasses.replace(t, status=str(progress.status_path(store.folder, stage, t.id)))
            for t in tasks if not done(t)]
    total = sum(t.size for t in tasks)
    result = StageResult(stage, len(tasks), len(tasks) - len(todo))
    progress.clear(store.folder, stage)
    reporter.stage_started(stage, total, total - sum(t.size for t in todo), unit,
                           running=lambda: progress.running(store.folder, stage))
    start = time.perf_counter()

    def finished(r: TaskResult) -> None:
        if r.task.status:
            Path(r.task.status).unlink(missing_ok=True)
        result.ran += 1
        result.task_seconds += r.seconds
        if r.ok:
            on_result(r)
            store.remove_chunk(FAILURES, _failure_id(stage, r.task.id))
        else:
            failure = TaskFailure(stage, r.task.id, dict(r.task.labels), r.attempts, r.error)
            log.info("%s task %s failed after %d attempts: %s", stage, r.task.id, r.attempts, r.error)
            log.debug("%s", r.detail)
            store.write_chunk(FAILURES, _failure_id(stage, r.task.id), failure_table([failure]))
            result.failures.append(failure)
        reporter.advance(r.task.size)

    try:
        executor.run(todo, finished)
    finally:
        # Also when interrupted: the bar ends on its own line, before the command's last word.
        result.wall_seconds = time.perf_counter() - start
        reporter.stage_finished(result)
        progress.clear(store.folder, stage)
    return result


def stored_failures(store: RunStore) -> pa.Table | None:
    """Every failure row still in the run (tasks that have not succeeded since), sorted."""
    return store.read_stage(FAILURES, ["stage", "task"])

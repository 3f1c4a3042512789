"""Where sweep tasks run: in this process, in a local process pool, or on a Ray cluster.

All three take the same list of tasks and report each task's result back to
the calling process as it completes; the caller does every write, so the
results (and the tables made from them) do not depend on the executor. A
task that raises is retried up to ``retries`` times and then reported as a
failure; a worker process that dies takes its task down with it (the pool is
rebuilt and the task retried), never the sweep.
"""

from __future__ import annotations

import hashlib
import logging
import os
import signal
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Literal

from experiments.run import progress
from planning.choices import check_choices

ExecutorKind = Literal["serial", "pool", "ray"]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExecutorConfig:
    """kind: "serial", "pool" (local processes, the default) or "ray".
    workers: processes (pool) or CPUs (local Ray); 0 means all cores (on a Ray cluster at ``address``:
        all the cluster's CPUs, as many tasks in flight as it can run).
    address: an existing Ray cluster ("auto", "host:6379" or "ray://host:10001"); empty starts a local one.
    retries: further attempts after a task raises or its worker dies.
    """

    kind: ExecutorKind = "pool"
    workers: int = 0
    address: str = ""
    retries: int = 2

    def __post_init__(self) -> None:
        check_choices(self, "executor")
        if self.workers < 0 or self.retries < 0:
            raise ValueError("workers and retries must be non-negative")

    @property
    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1


@dataclass(frozen=True)
class Task:
    """A unit of work: ``fn(*args)`` with a unique, deterministic id. fn must be a
    module-level function so that it can be sent to another process. labels: what the task
    is about (object, engine, ...), for failure rows and logs; size: its share of the
    stage's progress (e.g. trials)."""

    id: str
    fn: Callable
    args: tuple = ()
    labels: dict = field(default_factory=dict)
    size: int = 1
    status: str = ""
    """Where the running task says what it is doing (experiments.run.progress; "" = nowhere)."""

    @property
    def name(self) -> str:
        """What the task is about, for people: its object, else its id."""
        return str(self.labels.get("object") or self.id)


@dataclass(frozen=True)
class TaskResult:
    """What came back: the value, or the last error's one-line summary and traceback."""

    task: Task
    value: Any = None
    error: str = ""
    detail: str = ""
    attempts: int = 1
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.error


@dataclass
class _Outcome:
    value: Any = None
    error: str = ""
    detail: str = ""
    seconds: float = 0.0


def _call(task: Task) -> _Outcome:
    """Run one task, turning any exception into data (so every executor reports it alike)."""
    start = time.perf_counter()
    progress.begin(task.status, task.name)
    try:
        return _Outcome(value=task.fn(*task.args), seconds=time.perf_counter() - start)
    except Exception as exc:  # a task's failure must never stop the sweep
        return _Outcome(error=f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                        detail=traceback.format_exc(), seconds=time.perf_counter() - start)
    finally:
        progress.end()


def _worker_init() -> None:
    """A pool worker: one numerical thread, and deaf to Ctrl-C. A terminal's Ctrl-C reaches the
    whole process group; the driver alone answers it (one line, then it stops the workers), so
    no worker prints a traceback of its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _limit_threads()


def _limit_threads() -> None:
    """One numerical thread per worker process: the parallelism is across workers."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass


Callback = Callable[[TaskResult], None]


class Executor:
    """The configured executor, kept open across several batches of tasks so that worker
    processes (and a Ray cluster) start once per sweep, not once per stage.

        with Executor(config, ray_temp_dir=run / "ray") as ex:
            ex.run(label_tasks, on_label)
            ex.run(sim_tasks, on_sim)
    """

    def __init__(self, config: ExecutorConfig, ray_temp_dir: Path | None = None):
        self.config = config
        self.ray_temp_dir = ray_temp_dir
        self._pool: ProcessPoolExecutor | None = None
        self._ray_started = False

    def __enter__(self) -> "Executor":
        if self.config.kind == "ray":
            self._start_ray()
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if self._pool is not None:
            if exc_type is not None:
                # Interrupted (or failed) mid-stage: the tasks in flight are not wanted any more, and
                # waiting for them (a decomposition can take minutes) would keep the user waiting.
                _stop_workers(self._pool)
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._ray_started:
            import ray
            ray.shutdown()
            self._ray_started = False

    def run(self, tasks: Iterable[Task], on_result: Callback) -> None:
        """Run every task, calling on_result (in this process) once per task as it finishes.
        Tasks are started in the order given: put the longest first."""
        tasks = list(tasks)
        if not tasks:
            return
        if self.config.kind == "serial":
            self._run_serial(tasks, on_result)
        elif self.config.kind == "pool":
            self._run_pool(tasks, on_result)
        else:
            self._run_ray(tasks, on_result)

    def _run_serial(self, tasks: list[Task], on_result: Callback) -> None:
        for task in tasks:
            for attempt in range(1, self.config.retries + 2):
                out = _call(task)
                if not out.error:
                    break
                if attempt <= self.config.retries:
                    log.info("task %s failed (%s); retrying", task.id, out.error)
            on_result(TaskResult(task, out.value, out.error, out.detail, attempt, out.seconds))

    def _new_pool(self) -> ProcessPoolExecutor:
        # "spawn": workers start clean, with no copy of the parent's simulator or GL state.
        return ProcessPoolExecutor(max_workers=self.config.n_workers, mp_context=get_context("spawn"),
                                   initializer=_worker_init)

    def _run_pool(self, tasks: list[Task], on_result: Callback) -> None:
        attempts = {t.id: 0 for t in tasks}
        queue = list(reversed(tasks))
        running: dict = {}
        while queue or running:
            if self._pool is None:
                self._pool = self._new_pool()
            broken = False
            while queue and len(running) < 2 * self.config.n_workers:
                task = queue.pop()
                attempts[task.id] += 1
                running[self._pool.submit(_call, task)] = task
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                task = running.pop(future)
                try:
                    out = future.result()
                except BrokenProcessPool:
                    broken = True
                    out = _Outcome(error="worker process died (BrokenProcessPool)")
                self._finish(task, out, attempts, queue, on_result)
            if broken:
                log.warning("a worker process died; restarting the pool")
                # Every task still in flight died with the pool: they get another attempt.
                for task in running.values():
                    self._finish(task, _Outcome(error="worker process died"), attempts, queue, on_result)
                running.clear()
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None

    def _finish(self, task: Task, out: _Outcome, attempts: dict, queue: list, on_result: Callback) -> None:
        if out.error and attempts[task.id] <= self.config.retries:
            log.info("task %s failed (%s); retrying", task.id, out.error)
            queue.append(task)
        else:
            on_result(TaskResult(task, out.value, out.error, out.detail, attempts[task.id], out.seconds))

    def _start_ray(self) -> None:
        import ray
        if ray.is_initialized():
            return
        if self.config.address:
            ray.init(address=self.config.address, log_to_driver=False)
        else:
            kwargs = {"_temp_dir": str(short_ray_dir(Path(self.ray_temp_dir)))} if self.ray_temp_dir else {}
            ray.init(num_cpus=self.config.n_workers, include_dashboard=False, log_to_driver=False,
                     configure_logging=False, **kwargs)
        self._ray_started = True

    def _ray_slots(self) -> int:
        """CPUs to keep busy: the configured workers, or on a cluster at an address every CPU it has (this
        machine's core count would leave the other nodes idle)."""
        import ray
        if self.config.workers or not self.config.address:
            return self.config.n_workers
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def _run_ray(self, tasks: list[Task], on_result: Callback) -> None:
        import ray
        self._start_ray()
        # Ray's own retries stay off: a task lost with its node comes back here as a RayError and is retried
        # by _finish like any other failure, so every executor counts attempts alike.
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
        attempts = {t.id: 0 for t in tasks}
        queue = list(reversed(tasks))
        running: dict[Any, Task] = {}
        slots = self._ray_slots()
        while queue or running:
            while queue and len(running) < 2 * slots:
                task = queue.pop()
                attempts[task.id] += 1
                running[remote.remote(task)] = task
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                task = running.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayError as exc:   # the worker or its whole node died
                    out = _Outcome(error=f"Ray worker failed: {type(exc).__name__}")
                self._finish(task, out, attempts, queue, on_result)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate a pool's worker processes (ProcessPoolExecutor has no public way before Python 3.14)."""
    processes = getattr(pool, "_processes", None) or {}
    for process in list(processes.values()):
        if process.is_alive():
            process.terminate()


def _ray_call(task: Task) -> _Outcome:
    _limit_threads()
    return _call(task)


def short_ray_dir(folder: Path) -> Path:
    """A path to folder short enough for Ray's Unix sockets (at most 107 bytes including
    Ray's ~65-byte session suffix): a symlink in /tmp when the folder's own path is long,
    so that Ray's files still live in the folder."""
    folder = folder.resolve()
    folder.mkdir(parents=True, exist_ok=True)
    if len(str(folder)) <= 40:
        return folder
    link = Path("/tmp") / f"dexsim-ray-{hashlib.blake2b(str(folder).encode(), digest_size=4).hexdigest()}"
    if link.is_symlink() and link.resolve() != folder:
        link.unlink()
    if not link.exists():
        link.symlink_to(folder, target_is_directory=True)
    return link

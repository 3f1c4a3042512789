"""Run folders: pinned sections, extension, a lock against a second writer, bad --out folders,
file modes, and resume messages from the stage runner."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pyarrow as pa
import pytest

from experiments.run.executors import Executor, ExecutorConfig, Task
from experiments.run.stages import ConsoleReporter, run_stage
from experiments.run.store import RunFolderError, RunLockedError, RunMismatchError, RunStore, read_manifest


def test_sections_are_pinned_and_new_ones_extend_the_manifest(tmp_path):
    with RunStore(tmp_path / "r", "run", {"label": {"seed": 1}}) as store:
        assert not store.resumed
    with RunStore(tmp_path / "r", "run", {"label": {"seed": 1}, "simulation": {"draws": 3}}) as store:
        assert store.resumed
    manifest = read_manifest(tmp_path / "r")
    assert manifest["pinned"] == {"label": {"seed": 1}, "simulation": {"draws": 3}}
    assert manifest["extended"][0]["sections"] == ["simulation"] and manifest["seed"] == 1
    with pytest.raises(RunMismatchError, match=r"simulation.draws: 3 -> 4"):
        RunStore(tmp_path / "r", "run", {"simulation": {"draws": 4}})
    with pytest.raises(RunMismatchError, match="holds a 'run' folder, not a 'converge' one"):
        RunStore(tmp_path / "r", "converge", {})


def test_a_setting_added_later_resumes_an_older_run_only_at_its_default(tmp_path):
    with RunStore(tmp_path / "r", "run", {"selection": {"mode": "all"}}):
        pass
    defaults = {"selection": {"mode": "stratified", "budgets": [1, 10]}}
    with pytest.raises(RunMismatchError, match=r"selection.budgets: 'missing' -> \[5\]"):
        RunStore(tmp_path / "r", "run", {"selection": {"mode": "all", "budgets": [5]}}, defaults)
    with pytest.raises(RunMismatchError, match=r"selection.budgets: 'missing' -> \[1, 10\]"):
        RunStore(tmp_path / "r", "run", {"selection": {"mode": "all", "budgets": [1, 10]}})
    with RunStore(tmp_path / "r", "run", {"selection": {"mode": "all", "budgets": [1, 10]}}, defaults) as store:
        assert store.resumed
    manifest = read_manifest(tmp_path / "r")
    assert manifest["pinned"]["selection"] == {"mode": "all", "budgets": [1, 10]}
    assert manifest["extended"][-1]["defaults_recorded"] == ["selection"]


def test_chunks_without_the_columns_a_stage_now_has_name_the_stage_to_redo(tmp_path):
    import pyarrow.parquet as pq
    with RunStore(tmp_path / "r", "run", {}) as store:
        (store.folder / "chunks" / "selection").mkdir(parents=True)
        pq.write_table(pa.table({"object": ["a"], "grasp_id": [1]}), store.folder / "chunks" / "selection" / "a.parquet")
        with pytest.raises(RunFolderError, match=r"chunks/selection: written by an older dexsim \(no columns \['budget'\]\)"):
            store.read_stage("selection", ["object", "budget"])


def test_a_second_writer_is_refused_while_the_first_holds_the_folder(tmp_path):
    folder = tmp_path / "r"
    with RunStore(folder, "run", {}):
        # Another process, as a second `dexsim` command would be.
        code = ("import sys; from experiments.run.store import RunStore, RunLockedError\n"
                f"try:\n    RunStore({str(folder)!r}, 'run', {{}})\nexcept RunLockedError as e:\n"
                "    print(e); sys.exit(3)\n")
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert res.returncode == 3 and "is being written by another dexsim command (pid" in res.stdout
        with pytest.raises(RunLockedError):
            RunStore(folder, "run", {})          # a second handle in this process too
    with RunStore(folder, "run", {}):           # released on close
        pass


def test_bad_output_folders_are_refused_with_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="exists and is not a folder"):
        RunStore(tmp_path / "file", "run", {})
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="not empty and not a dexsim run folder"):
        RunStore(tmp_path / "other", "run", {})
    if os.geteuid() != 0:                       # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(RunFolderError, match="not writable"):
            RunStore(ro / "run", "run", {})


def test_results_are_readable_by_others_as_the_umask_allows(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    with RunStore(tmp_path / "r", "run", {}) as store:
        store.write_table("t", pa.table({"a": [1]}))
    for name in ("manifest.json", "t.parquet"):          # not mkstemp's 0600
        assert stat.S_IMODE((tmp_path / "r" / name).stat().st_mode) == 0o666 & ~umask, name


def _square(x: int) -> pa.Table:
    if x == 3:
        raise ValueError("three")
    return pa.table({"x": [x * x]})


def test_the_stage_runner_skips_done_tasks_says_so_and_records_failures(tmp_path, capsys):
    tasks = [Task(f"t{i}", _square, (i,), labels={"object": f"o{i}"}) for i in range(5)]
    reporter = ConsoleReporter(quiet=True)
    with RunStore(tmp_path / "r", "run", {}) as store, Executor(ExecutorConfig(kind="serial", retries=0)) as ex:
        first = run_stage(store, ex, "squares", tasks[:2], lambda r: store.write_chunk("squares", r.task.id, r.value),
                          reporter)
        assert (first.done_before, first.ran) == (0, 2)
        second = run_stage(store, ex, "squares", tasks, lambda r: store.write_chunk("squares", r.task.id, r.value),
                           reporter)
    assert (second.done_before, second.ran, len(second.failures)) == (2, 3, 1)
    assert "resuming squares: 2 of 5 tasks already done, 3 to go" in capsys.readouterr().err
    failure = second.failures[0]
    assert failure.task == "t3" and failure.labels == {"object": "o3"} and failure.error == "ValueError: three"
    assert sorted(p.stem for p in (tmp_path / "r" / "chunks" / "failures").glob("*.parquet")) == ["squares__t3"]


def test_selection_chunks_from_before_objectives_resume_with_the_values_written_today(tmp_path):
    from experiments.pipeline.selection import read_selection
    old = pa.table({"object": ["a", "a", "b"], "selector": ["stratified", "stratified", "thompson"],
                    "budget": [-1, -1, -1], "trial": [0, 0, 0], "grasp_id": [4, 1, 7], "rank": [0, 1, 0]})
    with RunStore(tmp_path / "r", "run", {"selection": {"mode": "all"}}) as store:
        store.write_chunk("selection", "a", old.slice(0, 2))
        store.write_chunk("selection", "b", old.slice(2, 1))
        df = read_selection(store).to_pandas()
        assert df.objective.tolist() == ["", "", "fc_paper"] and df.grip.tolist() == ["", "", ""]
        assert df.grasp_id.tolist() == [4, 1, 7]
        # A planner's picks of that age name no objective: refused, naming the stage to redo.
        store.write_chunk("selection", "c", pa.table({"object": ["c"], "selector": ["plan"], "budget": [-1],
                                                      "trial": [0], "grasp_id": [0], "rank": [0]}))
        with pytest.raises(RunFolderError, match="no objective for its plan picks"):
            read_selection(store)

"""Tests of sb3_hapi.experiments.sweep: process vs inline vs Ray, resuming after kill -9, partial lines, failures, summaries,
tasks passed as deep copies, and pool workers that end with their killed parent."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from reliability_helpers import popping_run
from sweep_helpers import SLEEP_ENV, flaky_run, toy_run, toy_tasks

from sb3_hapi.experiments.sweep import (
    TIMING_FIELDS,
    format_interval,
    load_records,
    markdown_table,
    run_sweep,
    strip_timing,
    summarise,
    t_interval,
    task_grid,
    task_key,
    wilson_interval,
)

HELPER_SCRIPT = Path(__file__).with_name("sweep_helpers.py")
WORKERS_SCRIPT = Path(__file__).with_name("reliability_helpers.py")  # a sweep whose workers sleep
N_TASKS = 12


@pytest.fixture(scope="module")
def process_records(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    """The uninterrupted reference: the toy sweep on two spawned worker processes (its file and records)."""
    path = tmp_path_factory.mktemp("process") / "records.jsonl"
    return path, run_sweep(toy_tasks(N_TASKS), toy_run, path, workers=2, progress=False)


def comparable(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [strip_timing(record) for record in records]


def by_key(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(comparable(records), key=lambda record: record["key"])


def must_not_run(task: dict[str, Any]) -> dict[str, Any]:
    raise AssertionError(f"task {task} was already recorded and must not run again")


# ----------------------------------------------------------------------------------- tasks and keys


def test_task_key_is_canonical() -> None:
    assert task_key({"a": 1, "b": [1, 2]}) == task_key({"b": (1, 2), "a": 1})
    assert task_key({"a": 1}) != task_key({"a": 2}) != task_key({"a": "1"})
    assert len(task_key({})) == 40


def test_task_grid_is_the_cartesian_product_last_axis_fastest() -> None:
    tasks = task_grid(algo=["LSPI", "HLSPI"], env="Chain-HAPI-v0", seed=range(3))
    assert len(tasks) == 6
    assert tasks[0] == {"algo": "LSPI", "env": "Chain-HAPI-v0", "seed": 0}
    assert tasks[3] == {"algo": "HLSPI", "env": "Chain-HAPI-v0", "seed": 0}


# ----------------------------------------------------------------------------------- running and resuming


def test_process_backend_equals_inline(process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path) -> None:
    path, records = process_records
    inline = run_sweep(toy_tasks(N_TASKS), toy_run, tmp_path / "inline.jsonl", workers=1, progress=False)
    assert comparable(records) == comparable(inline)
    assert [record["seed"] for record in records] == list(range(N_TASKS))  # task order, not finishing order
    assert all(record["status"] == "ok" and record["wall_s"] >= 0.1 for record in records)
    assert TIMING_FIELDS <= set(records[0])
    assert len(path.read_bytes().splitlines()) == N_TASKS
    assert by_key(load_records(path)) == by_key(records)


def test_rerun_skips_recorded_tasks(process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path) -> None:
    path, records = process_records
    copy = tmp_path / "records.jsonl"
    copy.write_bytes(path.read_bytes())
    assert run_sweep(toy_tasks(N_TASKS), must_not_run, copy, workers=1, progress=False) == records  # timings too
    assert copy.read_bytes() == path.read_bytes()
    # a superset sweep runs only the new tasks and returns just its own tasks' records
    more = run_sweep(toy_tasks(N_TASKS + 2), toy_run, copy, workers=1, progress=False)
    assert more[:N_TASKS] == records and len(more) == N_TASKS + 2
    assert len(copy.read_bytes().splitlines()) == N_TASKS + 2


def test_kill_9_loses_no_finished_run(process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path) -> None:
    """SIGKILL a slow sweep (parent and workers) mid-way; a rerun completes it with each run recorded once."""
    path = tmp_path / "records.jsonl"
    stderr = tmp_path / "stderr.txt"
    env = {**os.environ, SLEEP_ENV: "0.5"}
    with open(stderr, "wb") as err:
        sweep = subprocess.Popen(
            [sys.executable, str(HELPER_SCRIPT), str(path), str(N_TASKS), "2"], env=env, stderr=err, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 120  # interpreter and worker start-up dominate (torch import)
        while not path.exists() or path.read_bytes().count(b"\n") < 2:
            assert sweep.poll() is None, f"the sweep exited early: {stderr.read_text()}"
            assert time.monotonic() < deadline, "the sweep recorded nothing in time"
            time.sleep(0.02)
    finally:
        os.killpg(sweep.pid, signal.SIGKILL)
        sweep.wait()
    before = path.read_bytes()
    assert 2 <= before.count(b"\n") < N_TASKS, "the kill should have interrupted the sweep"
    kept = load_records(path)

    rerun = run_sweep(toy_tasks(N_TASKS), toy_run, path, workers=1, progress=False)
    after = path.read_bytes()
    # append-only: the runs finished before the kill are kept as written (a cut-off last line would be dropped)
    assert after.startswith(before[: before.rfind(b"\n") + 1])
    lines = [json.loads(line) for line in after.splitlines()]
    assert len(lines) == N_TASKS and len({line["key"] for line in lines}) == N_TASKS
    rerun_by_key = {record["key"]: record for record in rerun}
    assert all(rerun_by_key[record["key"]] == record for record in kept)  # timings included: not rerun
    assert by_key(rerun) == by_key(process_records[1])


def test_partial_trailing_line_is_ignored_and_repaired(
    process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path
) -> None:
    lines = process_records[0].read_bytes().splitlines(keepends=True)
    path = tmp_path / "records.jsonl"
    path.write_bytes(b"".join(lines[:5]) + lines[5][: len(lines[5]) // 2])  # a write cut short by kill -9
    with pytest.warns(UserWarning, match="partial last line"):
        assert len(load_records(path)) == 5
    with pytest.warns(UserWarning, match="partial last line"):
        records = run_sweep(toy_tasks(N_TASKS), toy_run, path, workers=1, progress=False)
    assert by_key(records) == by_key(process_records[1])
    assert len(load_records(path, latest=False)) == N_TASKS  # every line parses: the fragment was cut off


def test_complete_last_line_without_newline_is_kept(
    process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path
) -> None:
    lines = process_records[0].read_bytes().splitlines(keepends=True)
    path = tmp_path / "records.jsonl"
    path.write_bytes(b"".join(lines[:-1]) + lines[-1].rstrip(b"\n"))
    assert run_sweep(toy_tasks(N_TASKS), must_not_run, path, workers=1, progress=False) == process_records[1]
    assert path.read_bytes() == process_records[0].read_bytes()  # only the newline was added


def test_corrupt_line_in_the_middle_raises(process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path) -> None:
    lines = process_records[0].read_bytes().splitlines(keepends=True)
    path = tmp_path / "records.jsonl"
    path.write_bytes(lines[0] + b"{not json\n" + lines[1])
    with pytest.raises(ValueError, match=r"records.jsonl:2: corrupt record line"):
        load_records(path)


def test_failed_runs_are_recorded_once_and_retried_on_request(tmp_path: Path) -> None:
    marker = tmp_path / "failing"
    marker.touch()
    tasks = [{"seed": seed, "fail_while": str(marker)} for seed in range(3)]
    path = tmp_path / "records.jsonl"
    failed = run_sweep(tasks, flaky_run, path, workers=1, progress=False)
    assert [record["status"] for record in failed] == ["failed"] * 3
    assert "RuntimeError('seed 0 fails" in failed[0]["error"] and "Traceback" in failed[0]["traceback"]
    marker.unlink()
    assert run_sweep(tasks, flaky_run, path, workers=1, progress=False) == failed  # not retried by default
    retried = run_sweep(tasks, flaky_run, path, workers=1, progress=False, retry_failed=True)
    assert [(record["status"], record["value"]) for record in retried] == [("ok", 0), ("ok", 1), ("ok", 2)]
    assert load_records(path) == retried  # the retry supersedes the failure ...
    assert len(load_records(path, latest=False)) == 6  # ... which stays in the file's history


def test_duplicate_tasks_run_once(tmp_path: Path) -> None:
    path = tmp_path / "records.jsonl"
    records = run_sweep(toy_tasks(2) + toy_tasks(1), toy_run, path, workers=1, progress=False)
    assert records[0] == records[2] and len(path.read_bytes().splitlines()) == 2


def bad_record(task: dict[str, Any]) -> Any:
    return {"list": [1], "not_a_dict": None, "clash": {"seed": task["seed"] + 1}}[task["kind"]]


def test_invalid_records_fail_the_run_and_invalid_tasks_raise(tmp_path: Path) -> None:
    tasks = [{"kind": kind, "seed": 0} for kind in ("list", "not_a_dict", "clash")]
    records = run_sweep(tasks, bad_record, tmp_path / "records.jsonl", workers=1, progress=False)
    assert [record["status"] for record in records] == ["failed"] * 3
    assert "contradict the task" in records[2]["error"]
    with pytest.raises(ValueError, match="reserved"):
        run_sweep([{"status": 1}], toy_run, tmp_path / "other.jsonl", workers=1)
    with pytest.raises(TypeError, match="picklable"):
        run_sweep(toy_tasks(2), lambda task: {}, tmp_path / "other.jsonl", workers=2)


def test_one_writer_per_records_file(tmp_path: Path) -> None:
    path = tmp_path / "records.jsonl"

    def nested_sweep(task: dict[str, Any]) -> dict[str, Any]:
        return {"inner": run_sweep([{"inner": 1}], toy_run, path, workers=1, progress=False)}

    (record,) = run_sweep([{"seed": 0}], nested_sweep, path, workers=1, progress=False)
    assert record["status"] == "failed" and "being written by another sweep" in record["error"]


def numpy_record(task: dict[str, Any]) -> dict[str, Any]:
    return {"ok": np.bool_(True), "curve": np.array([0.0, 0.5])}


def test_numpy_values_are_stored_as_python_values(tmp_path: Path) -> None:
    records = run_sweep([{"seed": np.int64(3)}], numpy_record, tmp_path / "records.jsonl", workers=1, progress=False)
    assert records[0]["status"] == "ok" and records[0]["seed"] == 3
    assert records[0]["ok"] is True and records[0]["curve"] == [0.0, 0.5]


def test_inline_sweep_passes_a_deep_copy_of_the_task(tmp_path: Path) -> None:
    """A run function that edits its task's nested settings changes neither the stored record nor the caller's task."""
    task = {"seed": 0, "config": {"n": 0, "lr": 0.1}}
    inline = run_sweep([task], lambda t: {"value": t["config"].pop("n")}, tmp_path / "inline.jsonl", workers=1,
                       progress=False)
    pooled = run_sweep([task], popping_run, tmp_path / "pooled.jsonl", workers=2, progress=False)
    assert inline[0]["status"] == pooled[0]["status"] == "ok"
    assert inline[0]["config"] == pooled[0]["config"] == {"n": 0, "lr": 0.1}
    assert task == {"seed": 0, "config": {"n": 0, "lr": 0.1}}


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # pragma: no cover  (no /proc)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.skipif(sys.platform == "win32", reason="kill -9 and process groups are POSIX")
def test_kill_9_of_the_sweep_parent_ends_its_pool_workers(tmp_path: Path) -> None:
    """SIGKILL only the sweep's parent while its two workers sleep in a task: the workers exit within seconds."""
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    stderr = tmp_path / "stderr.txt"
    with open(stderr, "wb") as err:
        sweep = subprocess.Popen([sys.executable, str(WORKERS_SCRIPT), str(tmp_path / "r.jsonl"), str(pid_dir)],
                                 stderr=err, start_new_session=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120  # interpreter and worker start-up dominate (torch import)
        while len(list(pid_dir.glob("*.pid"))) < 2:
            assert sweep.poll() is None, f"the sweep exited early: {stderr.read_text()}"
            assert time.monotonic() < deadline, "the workers never started their tasks"
            time.sleep(0.05)
        workers = [int(path.read_text()) for path in pid_dir.glob("*.pid")]
        assert sweep.pid not in workers and all(_alive(pid) for pid in workers)
        os.kill(sweep.pid, signal.SIGKILL)  # the parent only: the workers are orphaned mid-task
        sweep.wait()
        deadline = time.monotonic() + 5
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [pid for pid in workers if _alive(pid)], "pool workers outlived their killed parent"
    finally:
        try:
            os.killpg(sweep.pid, signal.SIGKILL)  # this test's own process group: leave no sleeper behind
        except ProcessLookupError:
            pass
        sweep.wait()



# ----------------------------------------------------------------------------------- summaries


def test_wilson_and_t_intervals_against_hand_values() -> None:
    # Wilson, 8 of 10 at 95%: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z = 1.959964
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.49016, abs=1e-5) and hi == pytest.approx(0.94332, abs=1e-5)
    assert wilson_interval(0, 5)[0] == 0.0 and wilson_interval(5, 5)[1] == 1.0
    # mean 2.5, sd sqrt(5/3), t(0.975, 3) = 3.182446
    lo, hi = t_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446 * math.sqrt(5 / 3) / 2
    assert lo == pytest.approx(2.5 - half, abs=1e-5) and hi == pytest.approx(2.5 + half, abs=1e-5)
    assert all(math.isnan(bound) for bound in t_interval([1.0]))


def test_summarise_groups_rates_and_means() -> None:
    records: list[dict[str, Any]] = [
        {"status": "ok", "algo": "A", "success": True, "steps": 10},
        {"status": "ok", "algo": "A", "success": False, "steps": 20},
        {"status": "ok", "algo": "B", "success": True, "steps": None},
        {"status": "failed", "algo": "B", "error": "boom"},
        {"status": "ok", "algo": "A", "success": True, "steps": 30},
    ]
    rows = summarise(records, by=["algo"], metrics=["success", "steps"])
    assert [(row["algo"], row["runs"], row["failed"]) for row in rows] == [("A", 3, 0), ("B", 2, 1)]
    a, b = rows
    assert a["success_mean"] == pytest.approx(2 / 3) and (a["success_lo"], a["success_hi"]) == wilson_interval(2, 3)
    assert a["steps_mean"] == 20 and (a["steps_lo"], a["steps_hi"]) == t_interval([10, 20, 30])
    assert b["success_n"] == 1 and b["steps_n"] == 0 and math.isnan(b["steps_mean"])


def test_markdown_table() -> None:
    rows = [{"algo": "HLSPI", "success_mean": 0.9, "success_lo": 0.8, "success_hi": 0.95, "note": "a|b"}]
    table = markdown_table(rows, {"algorithm": "algo", "success": lambda r: format_interval(r, "success"), "note": "note"})
    assert table == "| algorithm | success | note |\n| --- | --- | --- |\n| HLSPI | 0.9 [0.8, 0.95] | a\\|b |\n"
    assert markdown_table(rows, ["algo", "success_mean", "missing"]).splitlines()[-1] == "| HLSPI | 0.9 |  |"


# ----------------------------------------------------------------------------------- Ray


def test_ray_backend_equals_process_backend(
    process_records: tuple[Path, list[dict[str, Any]]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ray = pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a local 2-CPU Ray that run_sweep starts and shuts down
    # Ray's workers start in another directory: give them tests/ so that they can import sweep_helpers
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(HELPER_SCRIPT.parent), os.environ.get("PYTHONPATH")])))
    assert not ray.is_initialized()
    records = run_sweep(toy_tasks(4), toy_run, tmp_path / "records.jsonl", workers=2, backend="ray", progress=False)
    assert not ray.is_initialized()
    assert comparable(records) == comparable(process_records[1][:4])

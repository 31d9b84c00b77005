"""Resumable, parallel benchmark sweeps: run ``fn(task)`` over many tasks, one JSON line per finished run.

A sweep is a list of *tasks*, JSON-able dicts of settings (``{"algo": "HKLSPI", "env": ..., "seed": 7}``),
and a picklable module-level function ``fn(task) -> dict`` whose record depends only on the task.
:func:`run_sweep` runs the tasks on a process pool (or on Ray) and appends each finished run to a
JSONL file as soon as it finishes, from the parent process only, flushed and fsynced. A ``kill -9``
therefore loses only the runs still in flight; rerunning the same call skips every task already
recorded, so each finished run is kept exactly once. The process pool's workers exit when their parent
dies, so a killed sweep leaves no worker running.

Each line of the records file is one flat dict::

    {"key": <sha1 of the task's canonical JSON>, "status": "ok" | "failed",
     <task settings...>, <fn's record fields...>, "wall_s": <seconds in fn>, "finished_at": <UTC ISO time>}

with ``"error"`` (``repr`` of the exception) and ``"traceback"`` in place of fn's fields for a failed run.
:data:`TIMING_FIELDS` vary between otherwise identical runs; leave them out when comparing records.

The reading side, shared by all benchmarks: :func:`load_records`, :func:`summarise` (mean and 95%
interval per group: Wilson for success rates, Student t for means), :func:`format_interval` and
:func:`markdown_table`.
"""

from __future__ import annotations

import copy
import datetime
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import pickle
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import closing, contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np
from scipy import stats

try:  # POSIX advisory lock: one writer per records file
    import fcntl
except ImportError:  # pragma: no cover  (Windows)
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "RESERVED_FIELDS",
    "TIMING_FIELDS",
    "format_interval",
    "load_records",
    "markdown_table",
    "run_sweep",
    "strip_timing",
    "summarise",
    "t_interval",
    "task_grid",
    "task_key",
    "wilson_interval",
]

Record = dict[str, Any]

#: Fields that differ between two runs of the same task; exclude them when comparing records.
TIMING_FIELDS: frozenset[str] = frozenset({"wall_s", "finished_at"})
#: Fields the sweep writes itself; neither a task nor fn's record may use them.
RESERVED_FIELDS: frozenset[str] = frozenset({"key", "status", "error", "traceback"}) | TIMING_FIELDS

BACKENDS = ("process", "ray")


# --------------------------------------------------------------------------------------------- tasks


def _json_default(obj: Any) -> Any:
    # numpy scalars and arrays are the usual non-JSON values in a record; store them as Python values
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable: {obj!r}")


def _dumps(obj: Any) -> str:
    return json.dumps(obj, default=_json_default)


def _canonical_json(task: Mapping[str, Any]) -> str:
    return json.dumps(task, sort_keys=True, separators=(",", ":"), default=_json_default)


def task_key(task: Mapping[str, Any]) -> str:
    """Return the task's identity: the sha1 hex digest of its canonical JSON (sorted keys, compact).

    Two tasks with the same settings have the same key whatever their key order; a tuple and a list
    with the same items are the same setting (JSON has only lists).
    """
    return hashlib.sha1(_canonical_json(task).encode("utf-8")).hexdigest()


def task_grid(**axes: Sequence[Any] | Any) -> list[Record]:
    """Return the Cartesian product of the axes as tasks, the last axis varying fastest.

    ``task_grid(algo=["LSPI", "HLSPI"], seed=range(100))`` gives 200 tasks; an axis given a single
    non-sequence value (``env="Chain-HAPI-v0"``) is held fixed.
    """
    names = list(axes)
    values = [
        list(axis) if isinstance(axis, Sequence | np.ndarray) and not isinstance(axis, str | bytes) else [axis]
        for axis in axes.values()
    ]
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*values)]


def strip_timing(record: Mapping[str, Any]) -> Record:
    """Return the record without :data:`TIMING_FIELDS` (for comparing runs)."""
    return {name: value for name, value in record.items() if name not in TIMING_FIELDS}


# ------------------------------------------------------------------------------------ one run (worker)


def _execute(fn: Callable[[Record], Mapping[str, Any]], task: Record) -> Record:
    """Run ``fn(task)`` and return its outcome as JSON-safe fields: status, fn's record or the error, ``wall_s``.

    Runs in the worker (or inline). Any failure of fn, including a record that is not a JSON-able dict
    or that contradicts a task setting, becomes a ``"failed"`` outcome rather than an exception.
    """
    start = time.perf_counter()
    try:
        # a deep copy: inline, fn would otherwise edit the task the record stores (a pool worker gets a pickled copy)
        record = fn(copy.deepcopy(task))
        if not isinstance(record, Mapping):
            raise TypeError(f"fn must return a dict (a mapping), got {type(record).__name__}")
        record = json.loads(_dumps(dict(record)))
        reserved = RESERVED_FIELDS.intersection(record)
        if reserved:
            raise ValueError(f"record fields {sorted(reserved)} are reserved for the sweep")
        clashes = [name for name in record if name in task and record[name] != task[name]]
        if clashes:
            raise ValueError(f"record fields {clashes} contradict the task's settings")
        outcome: Record = {"status": "ok", **{k: v for k, v in record.items() if k not in task}}
    except Exception as exc:  # a failed run is recorded, not raised: one bad seed must not stop a sweep
        outcome = {"status": "failed", "error": repr(exc), "traceback": traceback.format_exc()}
    outcome["wall_s"] = time.perf_counter() - start
    return outcome


# ------------------------------------------------------------------------------------ records file


def _parse_lines(data: bytes, path: Path) -> tuple[list[Record], int]:
    """Return the records in ``data`` and the byte length of its valid part (a trailing partial line excluded)."""
    records: list[Record] = []
    lines = data.split(b"\n")
    valid_length = 0
    for lineno, raw in enumerate(lines, start=1):
        is_last = lineno == len(lines)
        if not raw.strip():
            valid_length += len(raw) + (0 if is_last else 1)
            continue
        try:
            record = json.loads(raw.decode("utf-8"))
            if not isinstance(record, dict) or "key" not in record:
                raise ValueError("not a record (a JSON object with a 'key')")
        except ValueError as exc:  # json.JSONDecodeError and UnicodeDecodeError are ValueErrors
            if is_last:  # the tail of a write cut short by a kill: the run was not finished
                warnings.warn(f"{path}: ignoring a partial last line ({len(raw)} bytes)", stacklevel=3)
                break
            raise ValueError(f"{path}:{lineno}: corrupt record line: {exc}") from exc
        records.append(record)
        valid_length += len(raw) + (0 if is_last else 1)
    return records, valid_length


def _latest_by_key(records: Sequence[Record]) -> dict[str, Record]:
    latest: dict[str, Record] = {}
    for record in records:
        latest[record["key"]] = record  # a retried run's line comes after its failed one
    return latest


def load_records(path: str | Path, latest: bool = True) -> list[Record]:
    """Return the records in a sweep's JSONL file (``[]`` if it does not exist).

    A last line cut short (no newline and not valid JSON, as a ``kill -9`` mid-write may leave) is
    ignored with a warning; a corrupt line elsewhere raises ``ValueError``.

    :param latest: one record per key, the last one written (a retried failure is superseded by its
        rerun), in the order keys first appear; ``False``: every line, in file order.
    """
    path = Path(path)
    if not path.exists():
        return []
    records, _ = _parse_lines(path.read_bytes(), path)
    return list(_latest_by_key(records).values()) if latest else records


class _RecordWriter:
    """The sweep's single writer: appends one fsynced line per run to a locked records file."""

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        created = not path.exists()
        self._file: IO[bytes] = open(path, "a+b")  # noqa: SIM115  (closed in close())
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise RuntimeError(f"{path} is being written by another sweep") from None
            if created:  # make the new file's directory entry durable too
                _fsync_dir(path.parent)
            self.records = self._read_and_repair()
        except BaseException:
            self._file.close()
            raise

    def _read_and_repair(self) -> list[Record]:
        self._file.seek(0)
        data = self._file.read()
        records, valid_length = _parse_lines(data, self.path)
        if valid_length < len(data):  # drop the partial line, or the next append would be glued onto it
            self._file.truncate(valid_length)
        elif data and not data.endswith(b"\n"):  # a complete last record that lost only its newline
            self._file.write(b"\n")
        self._file.flush()
        os.fsync(self._file.fileno())
        return records

    def append(self, record: Record) -> Record:
        line = _dumps(record) + "\n"
        self._file.write(line.encode("utf-8"))  # one write of one whole line; the file is opened O_APPEND
        self._file.flush()
        os.fsync(self._file.fileno())
        return json.loads(line)  # exactly what a later load_records returns

    def close(self) -> None:
        self._file.close()  # releases the lock


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover  (platforms without directory fds)
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------ backends

Outcomes = Generator[tuple[str, Record], None, None]

#: Seconds between a pool worker's checks that the sweep's parent process is still alive.
PARENT_POLL_S = 0.25


def _exit_with_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Start a daemon thread that ends this process (``os._exit``) once its parent ``parent_pid`` is gone.

    The pool's initializer: a ``kill -9`` of the sweep skips the pool's shutdown, and its workers would
    otherwise finish their tasks (whose results nobody records) and linger. Polling ``os.getppid()``
    works on every platform with ``fork``/``spawn``: an orphan is re-parented, so its parent pid changes.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)  # no cleanup to run: the task's result could not be delivered anyway

    threading.Thread(target=watch, name="sweep-parent-watch", daemon=True).start()


def _run_inline(fn: Callable[[Record], Mapping[str, Any]], pending: dict[str, Record]) -> Outcomes:
    for key, task in pending.items():
        yield key, _execute(fn, task)


def _run_processes(fn: Callable[[Record], Mapping[str, Any]], pending: dict[str, Record], workers: int) -> Outcomes:
    try:
        pickle.dumps(fn)
    except Exception as exc:
        raise TypeError(
            f"fn must be picklable for the process backend (a module-level function, not a lambda or closure): {exc}"
        ) from exc
    # spawn: fresh interpreters, safe with torch's threads (fork is not), and the same on every platform
    executor = ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_exit_with_parent, initargs=(os.getpid(),))
    futures: dict[Future[Record], str] = {executor.submit(_execute, fn, task): key for key, task in pending.items()}
    try:
        not_done = set(futures)
        while not_done:
            done, not_done = wait(not_done, return_when=FIRST_COMPLETED)
            for future in done:
                try:
                    outcome = future.result()
                except BrokenProcessPool as exc:
                    # a worker died (out of memory, segfault, killed): every task in flight fails with it, so the
                    # culprit is unknown; stop, keeping what finished (a rerun resumes; workers=1 finds the culprit)
                    raise RuntimeError(
                        "a sweep worker process died while running one of the tasks in flight; the finished runs are "
                        "recorded and a rerun resumes from them (workers=1 runs inline to find the failing task)"
                    ) from exc
                yield futures[future], outcome
    except BaseException:
        # interrupted (Ctrl-C, an error, the caller stopped): runs in flight would not be recorded, so stop them
        processes: dict[int, Any] = getattr(executor, "_processes", None) or {}  # private; terminate_workers() is 3.14+
        for process in list(processes.values()):
            process.terminate()
        raise
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def _run_ray(
    fn: Callable[[Record], Mapping[str, Any]], pending: dict[str, Record], workers: int, address: str | None
) -> Outcomes:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("backend='ray' needs ray: pip install 'sb3-hapi[ray]'") from exc
    started_here = False
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS")
        if address:
            ray.init(address=address)  # an existing cluster decides its own size; `workers` does not apply
        else:
            ray.init(address="local", num_cpus=workers)  # "local": never attach to a stale cluster by accident
        started_here = True
    not_done: list[Any] = []
    try:
        remote_execute = ray.remote(num_cpus=1)(_execute)
        fn_ref = ray.put(fn)  # serialised once, not once per task
        refs = {remote_execute.remote(fn_ref, task): key for key, task in pending.items()}
        not_done = list(refs)
        while not_done:
            done, not_done = ray.wait(not_done, num_returns=1)
            for ref in done:
                try:
                    outcome = ray.get(ref)
                except Exception as exc:
                    # _execute records fn's own errors, so this is Ray's: a worker that died after Ray's retries
                    # (out of memory), or fn's module not importable on the workers. Stop, as the process backend does.
                    raise RuntimeError(
                        f"Ray could not run a sweep task ({type(exc).__name__}); the finished runs are recorded and a "
                        "rerun resumes from them. If fn's module is not found, make it importable on the workers "
                        "(install it, or ray.init(runtime_env={'env_vars': {'PYTHONPATH': ...}}))"
                    ) from exc
                yield refs[ref], outcome
    finally:
        for ref in not_done:
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


# ------------------------------------------------------------------------------------ the sweep


def _normalised_task(task: object) -> Record:
    """``task`` as the records file will hold it (lists for tuples, etc.), checked for reserved settings."""
    if not isinstance(task, Mapping):
        raise TypeError(f"a task must be a dict of settings, got {type(task).__name__}")
    reserved = RESERVED_FIELDS.intersection(task)
    if reserved:
        raise ValueError(f"task settings {sorted(reserved)} are reserved for the sweep: {dict(task)}")
    return json.loads(_dumps(dict(task)))  # type: ignore[no-any-return]


def run_sweep(
    tasks: Sequence[Mapping[str, Any]],
    fn: Callable[[Record], Mapping[str, Any]],
    records_path: str | Path,
    workers: int = 2,
    backend: str = "process",
    progress: bool = True,
    retry_failed: bool = False,
    address: str | None = None,
) -> list[Record]:
    """Run ``fn`` on every task not yet recorded in ``records_path`` and return all the tasks' records, in task order.

    Each finished run is appended to ``records_path`` at once, as one line of JSON (see the module
    docstring), flushed and fsynced by this process only; an interrupted sweep (``kill -9``
    included) resumes by calling ``run_sweep`` again with the same tasks. Records of other tasks
    already in the file are kept and not returned. A task listed twice runs once.

    A run whose ``fn`` raises (or returns something that is not a JSON-able dict) is recorded with
    ``status="failed"`` and its ``error``, and is not rerun, so that a deterministic failure does not
    loop forever; ``retry_failed=True`` reruns those tasks, and the new line supersedes the failed
    one (:func:`load_records` keeps the last line per key). If a worker process dies (out of memory,
    segfault), or Ray fails a task itself, the sweep stops with ``RuntimeError`` after recording what had
    finished; the tasks in flight are not recorded, so a rerun retries them.

    :param tasks: JSON-able dicts of settings; a task's identity is :func:`task_key`. Task settings
        must not use :data:`RESERVED_FIELDS`.
    :param fn: ``fn(task) -> record``, a JSON-able dict that depends only on the task (seed it from the
        task); it gets a deep copy of the task, so editing it changes nothing stored. Numpy scalars and
        arrays are stored as Python numbers and lists. Record fields may repeat a task setting only with
        the same value. For ``backend="process"`` fn must be picklable:
        a function defined at module level in an importable module (in a script run as ``__main__``,
        call ``run_sweep`` under ``if __name__ == "__main__":``).
    :param records_path: the JSONL file (created with its directory if missing). Only one sweep may
        write a file at a time (an advisory lock enforces it on POSIX).
    :param workers: parallel runs; ``1`` with ``backend="process"`` runs inline in this process (for
        debugging: breakpoints and prints work). For ``"ray"``: the CPUs of the local Ray instance
        this call starts (unused when connecting to a cluster).
    :param backend: ``"process"`` (a spawn-started process pool) or ``"ray"`` (needs the ``ray`` extra).
        Ray already initialised by the caller is used as is (do that to reuse it across sweeps);
        otherwise this call connects to ``address`` or ``$RAY_ADDRESS``, or starts a local instance
        with ``workers`` CPUs, and shuts down what it started when done.
    :param progress: a tqdm progress bar on stderr, if tqdm is installed.
    :param retry_failed: rerun tasks whose recorded run failed.
    :param address: a Ray cluster address (``"auto"``, ``"ray://host:10001"``); only for ``"ray"``.
    :return: one record per task (``key``, ``status``, the settings, fn's fields or ``error``, ``wall_s``,
        ``finished_at``), as read back from the file.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if address is not None and backend != "ray":
        raise ValueError("address is a Ray cluster address: it needs backend='ray'")
    normalised = [_normalised_task(task) for task in tasks]
    keys = [task_key(task) for task in normalised]

    writer = _RecordWriter(Path(records_path))
    try:
        recorded = _latest_by_key(writer.records)
        pending = {key: task for key, task in zip(keys, normalised, strict=True)
                   if key not in recorded or (retry_failed and recorded[key].get("status") == "failed")}
        if pending:
            outcomes = (_run_ray(fn, pending, workers, address) if backend == "ray" else
                        _run_inline(fn, pending) if workers == 1 else _run_processes(fn, pending, workers))
            n_unique = len(set(keys))
            # closing: on any exit the backend's generator stops its pool or Ray tasks before we return
            with _progress_bar(progress, total=n_unique, initial=n_unique - len(pending)) as bar, closing(outcomes):
                for key, outcome in outcomes:
                    status = outcome.pop("status")
                    finished_at = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
                    recorded[key] = writer.append(
                        {"key": key, "status": status, **pending[key], **outcome, "finished_at": finished_at}
                    )
                    if bar is not None:
                        bar.update(1)
                        if status == "failed":
                            bar.set_postfix_str(f"last failure: {outcome['error'][:60]}")
    finally:
        writer.close()
    return [recorded[key] for key in keys]


@contextmanager
def _progress_bar(enabled: bool, total: int, initial: int) -> Iterator[Any]:
    """Yield a tqdm bar, or ``None`` when disabled or tqdm is not installed."""
    try:
        from tqdm.auto import tqdm
    except ImportError:
        enabled = False
    if not enabled:
        yield None
        return
    with tqdm(total=total, initial=initial, desc="sweep", unit="run", file=sys.stderr, dynamic_ncols=True) as bar:
        yield bar


# ------------------------------------------------------------------------------------ summaries


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Return the Wilson score interval ``(lo, hi)`` for a success rate of ``successes`` out of ``n``.

    Wilson (1927); unlike the normal interval it stays inside [0, 1] and is sensible at 0/n and n/n.
    ``(nan, nan)`` for ``n = 0``.
    """
    if n == 0:
        return math.nan, math.nan
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    rate = successes / n
    denominator = 1 + z * z / n
    centre = (rate + z * z / (2 * n)) / denominator
    half_width = z * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half_width), min(1.0, centre + half_width)


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """Return the Student-t interval ``(lo, hi)`` for the mean of ``values``; ``(nan, nan)`` for fewer than 2."""
    n = len(values)
    if n < 2:
        return math.nan, math.nan
    array = np.asarray(values, dtype=np.float64)
    mean = float(array.mean())
    half_width = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * float(array.std(ddof=1)) / math.sqrt(n)
    return mean - half_width, mean + half_width


def summarise(
    records: Sequence[Mapping[str, Any]], by: Sequence[str], metrics: Sequence[str], confidence: float = 0.95
) -> list[Record]:
    """Return one row per group of records: the group's settings, run counts and each metric's mean and interval.

    Groups are the distinct values of the ``by`` fields, in order of first appearance. Failed runs
    count in ``failed`` and are left out of the metrics; a metric missing from a record, ``None`` or
    NaN is left out of that metric (its ``_n`` says how many runs it averages).

    For each metric ``m`` the row has ``m_mean``, ``m_std`` (ddof 1), ``m_lo``, ``m_hi`` and ``m_n``: a
    metric whose values are all booleans is a success rate with the Wilson interval
    (:func:`wilson_interval`); any other numbers get the t interval of the mean (:func:`t_interval`).

    :return: rows ``{<by fields>, "runs": int, "failed": int, "<m>_mean": float, ...}``.
    """
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for record in records:
        groups.setdefault(_dumps([record.get(name) for name in by]), []).append(record)
    rows: list[Record] = []
    for members in groups.values():
        ok = [record for record in members if record.get("status", "ok") == "ok"]
        row: Record = {name: members[0].get(name) for name in by}
        row["runs"], row["failed"] = len(members), len(members) - len(ok)
        for metric in metrics:
            values = [record[metric] for record in ok if record.get(metric) is not None]
            values = [value for value in values if not (isinstance(value, float) and math.isnan(value))]
            numbers = [float(value) for value in values]
            n = len(numbers)
            if n and all(isinstance(value, bool | np.bool_) for value in values):
                lo, hi = wilson_interval(sum(bool(value) for value in values), n, confidence)
            else:
                lo, hi = t_interval(numbers, confidence)
            row[f"{metric}_mean"] = float(np.mean(numbers)) if n else math.nan
            row[f"{metric}_std"] = float(np.std(numbers, ddof=1)) if n > 1 else math.nan
            row[f"{metric}_lo"], row[f"{metric}_hi"], row[f"{metric}_n"] = lo, hi, n
        rows.append(row)
    return rows


def format_interval(row: Mapping[str, Any], metric: str, spec: str = ".3g") -> str:
    """Return ``"mean [lo, hi]"`` for a :func:`summarise` row, e.g. ``"0.93 [0.86, 0.97]"``."""
    mean, lo, hi = (row[f"{metric}_{part}"] for part in ("mean", "lo", "hi"))
    if math.isnan(lo):
        return format(mean, spec)
    return f"{mean:{spec}} [{lo:{spec}}, {hi:{spec}}]"


def markdown_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str] | Mapping[str, str | Callable[[Mapping[str, Any]], Any]],
    float_format: str = ".3g",
) -> str:
    """Return a GitHub-flavoured markdown table of ``rows``.

    :param columns: field names (each also its header), or ``{header: field name or row -> value}``,
        e.g. ``{"algorithm": "algo", "success": lambda r: format_interval(r, "success")}``.
    :param float_format: format spec for float cells; ``None`` cells are empty.
    """
    spec: Mapping[str, str | Callable[[Mapping[str, Any]], Any]] = (
        columns if isinstance(columns, Mapping) else {name: name for name in columns}
    )

    def cell(row: Mapping[str, Any], source: str | Callable[[Mapping[str, Any]], Any]) -> str:
        value = source(row) if callable(source) else row.get(source)
        if value is None:
            text = ""
        elif isinstance(value, float | np.floating):
            text = format(float(value), float_format)
        else:
            text = str(value)
        return text.replace("|", "\\|").replace("\n", " ")

    headers = [header.replace("|", "\\|") for header in spec]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(" --- " for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(row, source) for source in spec.values()) + " |" for row in rows]
    return "\n".join(lines) + "\n"

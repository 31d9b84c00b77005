"""Helpers for the sweep tests (tests/test_sweep.py): run functions for spawned sweep workers, and a sweep to kill.

``python tests/reliability_helpers.py RECORDS_PATH PID_DIR`` runs two tasks of :func:`sleeping_run` on two
worker processes. The functions live here so that spawned workers import only this small module by name.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any


def popping_run(task: dict[str, Any]) -> dict[str, Any]:
    """Return ``{"value": n}``, popping ``n`` out of the task's nested ``config`` (a run function that edits its task)."""
    return {"value": task["config"].pop("n")}


def sleeping_run(task: dict[str, Any]) -> dict[str, Any]:
    """Write this worker's pid to ``<pid_dir>/<seed>.pid``, then sleep ``task["sleep_s"]`` seconds."""
    pid_file = Path(task["pid_dir"]) / f"{task['seed']}.pid"
    pid_file.with_suffix(".tmp").write_text(str(os.getpid()))
    pid_file.with_suffix(".tmp").replace(pid_file)  # the test never reads a half-written pid
    time.sleep(task["sleep_s"])
    return {"slept": True}


if __name__ == "__main__":
    from reliability_helpers import sleeping_run as importable_run  # workers unpickle it by name, not as __main__'s

    from sb3_hapi.experiments.sweep import run_sweep

    records_path, pid_dir = sys.argv[1], sys.argv[2]
    tasks = [{"seed": seed, "pid_dir": pid_dir, "sleep_s": 60.0} for seed in range(2)]
    run_sweep(tasks, importable_run, records_path, workers=2, progress=False)

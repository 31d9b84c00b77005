"""Helpers for tests/test_sweep.py: cheap deterministic run functions, and a sweep to run (and kill) as a script.

``python tests/sweep_helpers.py RECORDS_PATH N_TASKS WORKERS`` runs :func:`toy_tasks` with :func:`toy_run`
on the process backend. The functions live here rather than in the test module so that spawned
workers and Ray workers import only this small module (by name; tests/ is on their ``sys.path``).
"""

from __future__ import annotations

import math
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

#: Seconds each :func:`toy_run` sleeps; not a task setting (it does not change the record), so a slow
#: sweep and a fast one over the same tasks have the same keys and records.
SLEEP_ENV = "SB3_HAPI_TEST_SWEEP_SLEEP_S"


def toy_tasks(n_tasks: int) -> list[dict[str, Any]]:
    """Return ``n_tasks`` tasks over two cells and consecutive seeds."""
    return [{"cell": ["chain", "car"][seed % 2], "seed": seed} for seed in range(n_tasks)]


def toy_run(task: dict[str, Any]) -> dict[str, Any]:
    """Return a record that depends only on the task (seeded from it), after a short sleep."""
    time.sleep(float(os.environ.get(SLEEP_ENV, "0.1")))
    rng = random.Random(f"{task['cell']}-{task['seed']}")
    steps = rng.randint(50, 200)
    return {"success": steps < 150, "steps": steps, "score": math.sin(task["seed"]) + rng.random()}


def flaky_run(task: dict[str, Any]) -> dict[str, Any]:
    """Return ``{"value": seed}``; raise while the file ``task["fail_while"]`` exists."""
    if Path(task["fail_while"]).exists():
        raise RuntimeError(f"seed {task['seed']} fails while {task['fail_while']} exists")
    return {"value": task["seed"]}


if __name__ == "__main__":
    from sweep_helpers import toy_run as importable_toy_run  # not __main__.toy_run: workers unpickle it by name

    from sb3_hapi.experiments.sweep import run_sweep

    records_path, n_tasks, workers = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    run_sweep(toy_tasks(n_tasks), importable_toy_run, records_path, workers=workers, progress=False)

"""What the speed benchmark's measuring (``benchmarks.speed``) and its report (``benchmarks.speed_report``) share.

A module of its own so that the report never imports ``benchmarks.speed``: it renders the records alone. The
measuring modules (``benchmarks.speed``, ``benchmarks.speed_scale``) share its timing and data helpers.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hapi_envs.mountain_car import MountainCarParams, mountain_car_step

#: The repository root (not ``benchmarks.harness.ROOT``: a scale point's child process imports this module, and its
#: peak memory must not include the harness's imports).
ROOT = Path(__file__).resolve().parents[1]
ONE_THREAD = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
GIB = 2.0**30

# The parts, keyed as on the command line (``--parts 1,5``) and in the records file.
PART_TITLES = {"1": "LSTDQ efficiency", "2": "mushroom-rl", "3": "adaptive collection", "4": "end to end", "5": "scale"}
GAMMA = 0.9  # the discount of parts 1 and 2's LSTDQ problems; part 2's report states it


def median(values: list[float]) -> float:
    """The median of ``values``; nan for none."""
    return float(np.median(values)) if values else float("nan")


def now() -> float:
    return time.perf_counter()


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    start = now()
    result = fn()
    return now() - start, result


def profile_summary(profiler: cProfile.Profile, limit: int = 14) -> list[tuple[str, int, float, float]]:
    """The ``limit`` functions with the most own time: ``(function, calls, own s, cumulative s)``."""
    stats = pstats.Stats(profiler, stream=io.StringIO())
    rows = []
    for (filename, line, name), (_, ncalls, tottime, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
        path = filename.replace(str(ROOT) + "/", "")
        path = path.split("site-packages/")[-1]
        rows.append((f"{path}:{line}({name})", int(ncalls), float(tottime), float(cumtime)))
    rows.sort(key=lambda row: -row[2])
    return rows[:limit]


def mountain_car_transitions(m: int, seed: int) -> dict[str, np.ndarray]:
    """Uniform random one-step transitions: p ~ U[-1.5, 0.5], v ~ U[-0.07, 0.07], a ~ U{0, 1} (eq. 48-49)."""
    rng = np.random.default_rng(seed)
    params = MountainCarParams()
    obs = rng.uniform(params.low, params.high, size=(m, 2))
    actions = rng.integers(0, 2, m)
    next_p, next_v, rewards, terminated = mountain_car_step(obs[:, 0], obs[:, 1], actions, params)
    return {"obs": obs, "actions": actions, "rewards": rewards, "next_obs": np.stack([next_p, next_v], axis=1),
            "terminated": terminated}

"""Time the default fit of two checkouts on the same samples, alternating (issue 16: a speed change, before and after).

The samples are collected once (``HKLSPI(env, seed=0, collection_episodes=N, selection=None).learn()``) and saved;
each fit then runs in its own process with the code of the checkout it is given, so two commits compare on one
machine in one run::

    git worktree add --detach ../before <commit>
    python -m tools.fit_ab MountainCar3D-HAPI-v0 5 --checkouts ../before . --repeats 2

Each child runs this file as a script with ``PYTHONPATH`` set to the checkout it fits with (and its ``envs/``), so that
``sb3_hapi`` and ``hapi_envs`` come from there; the parent uses this checkout's.

Prints, per fit, the wall time, the largest stages and the tree (nodes, first thresholds, every candidate's nodes),
then the median per checkout: equal trees and a time ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "records"


def buffer_path(env_id: str, episodes: int) -> Path:
    return RECORDS / f"fit_ab_{env_id}_{episodes}.npz"


def collect(env_id: str, episodes: int) -> None:
    """Collect ``episodes`` episodes as ``learn()`` does (one tree, to save the final fit's time) and save them."""
    import numpy as np

    from sb3_hapi import HKLSPI, batch_from_buffer

    model = HKLSPI(env_id, seed=0, collection_episodes=episodes, selection=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn()
    assert model.replay_buffer is not None
    batch = batch_from_buffer(model.replay_buffer)
    n = len(batch)
    RECORDS.mkdir(parents=True, exist_ok=True)
    np.savez(buffer_path(env_id, episodes), obs=batch.obs, actions=batch.actions, rewards=batch.rewards,
             next_obs=batch.next_obs, terminated=batch.terminated)
    print(f"saved {n} samples to {buffer_path(env_id, episodes)}", flush=True)


def fit_once(env_id: str, episodes: int) -> dict[str, Any]:
    """Child process: the default fit of the saved samples with this process's ``sb3_hapi``; one JSON line."""
    import gymnasium as gym
    import numpy as np
    import torch
    from threadpoolctl import threadpool_limits

    import sb3_hapi
    from sb3_hapi import HKLSPI, replay_buffer_from_arrays

    torch.set_num_threads(1)
    data = np.load(buffer_path(env_id, episodes))
    env = gym.make(env_id)
    buffer = replay_buffer_from_arrays(data["obs"], data["actions"].astype(np.int64), data["rewards"], data["next_obs"],
                                       data["terminated"].astype(bool), env.observation_space, env.action_space)
    model = HKLSPI("HAPIPolicy", env, seed=0)
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        start = time.perf_counter()
        model.fit(buffer)
        seconds = time.perf_counter() - start
    assert model.tree is not None and model.last_fit is not None
    return {"code": str(Path(sb3_hapi.__file__).parents[1]), "seconds": seconds,
            "stages": {k: v for k, v in model.last_fit.timings.items() if k in ("root_s", "candidates_s", "selection_s")},
            "nodes": len(model.tree), "thresholds": [round(float(node.threshold), 6) for node in model.tree.nodes[:6]],
            "candidates": [row["nodes"] for row in model.selection_report or []]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("env_id")
    parser.add_argument("episodes", type=int)
    parser.add_argument("--checkouts", nargs="+", type=Path, default=[ROOT], help="repository roots to compare")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(fit_once(args.env_id, args.episodes)))
        return
    if not buffer_path(args.env_id, args.episodes).exists():
        collect(args.env_id, args.episodes)
    results: dict[str, list[dict[str, Any]]] = {}
    for _ in range(args.repeats):
        for checkout in args.checkouts:
            code = checkout.resolve()
            # A script's own folder (tools/) is first on its sys.path, so sb3_hapi comes from PYTHONPATH: the checkout.
            command = [sys.executable, __file__, args.env_id, str(args.episodes), "--child", str(code)]
            out = subprocess.run(command, capture_output=True, text=True, check=True,
                                 env={**os.environ, "OMP_NUM_THREADS": "1",
                                      "PYTHONPATH": os.pathsep.join([str(code), str(code / "envs")])})
            row = json.loads(out.stdout.strip().splitlines()[-1])
            results.setdefault(str(checkout), []).append(row)
            stages = ", ".join(f"{k} {v:.1f}" for k, v in row["stages"].items())
            print(f"{checkout}: {row['seconds']:.2f} s ({stages}); {row['nodes']} nodes, thresholds {row['thresholds']}, "
                  f"candidates {row['candidates']}", flush=True)
    medians = {name: sorted(r["seconds"] for r in rows)[len(rows) // 2] for name, rows in results.items()}
    trees = {json.dumps([r["nodes"], r["thresholds"], r["candidates"]]) for rows in results.values() for r in rows}
    print("median s: " + ", ".join(f"{name} {s:.2f}" for name, s in medians.items())
          + f"; trees {'identical' if len(trees) == 1 else 'DIFFER'}")


if __name__ == "__main__":
    main()

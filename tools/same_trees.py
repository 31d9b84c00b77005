"""Check that a speed change leaves the learning outcomes alone (issue 16): the chosen trees on the default seeds.

For seeds 0-19 on ``MountainCar-HAPI-v0`` at the defaults, each run's chosen candidate index, number of tree nodes and
``goal_rollout(model, "MountainCar-HAPI-v0").steps``. Record them on one commit, then compare on another::

    python -m tools.same_trees --out benchmarks/records/same_trees_before.json      # on the starting commit
    python -m tools.same_trees --compare benchmarks/records/same_trees_before.json  # after the change

``--compare`` prints both side by side and exits with status 1 when a run differs.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path
from typing import Any

from sb3_hapi import HKLSPI
from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.save_util import write_text_atomic

ENV_ID = "MountainCar-HAPI-v0"
FIELDS = ("chosen", "nodes", "steps", "success")


def outcome(seed: int) -> dict[str, Any]:
    """One default ``HKLSPI(ENV_ID, seed=seed).learn()``: the chosen candidate, its nodes, its goal rollout."""
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = HKLSPI(ENV_ID, seed=seed).learn()
    seconds = time.perf_counter() - start
    report = model.selection_report or []
    chosen = next((i for i, row in enumerate(report) if row["chosen"]), -1)
    rollout = goal_rollout(model, ENV_ID)
    assert model.tree is not None
    return {"seed": seed, "chosen": chosen, "nodes": len(model.tree), "steps": rollout.steps,
            "success": rollout.success, "learn_s": seconds}


def differences(before: list[dict[str, Any]], after: list[dict[str, Any]]) -> list[str]:
    """One line per seed whose outcome differs between the two records."""
    old = {row["seed"]: row for row in before}
    return [f"seed {row['seed']}: " + ", ".join(f"{f} {old[row['seed']][f]} -> {row[f]}" for f in FIELDS
                                                 if old[row["seed"]][f] != row[f])
            for row in after if row["seed"] in old and any(old[row["seed"]][f] != row[f] for f in FIELDS)]


def table(before: list[dict[str, Any]] | None, after: list[dict[str, Any]]) -> str:
    """A plain-text table of the outcomes (and the earlier ones beside them)."""
    old = {row["seed"]: row for row in before or []}
    lines = ["seed  chosen nodes steps  learn_s" + ("  | before: chosen nodes steps  learn_s" if before else "")]
    for row in after:
        line = f"{row['seed']:>4}  {row['chosen']:>6} {row['nodes']:>5} {row['steps']:>5}  {row['learn_s']:7.2f}"
        if row["seed"] in old:
            b = old[row["seed"]]
            line += f"  |         {b['chosen']:>6} {b['nodes']:>5} {b['steps']:>5}  {b['learn_s']:7.2f}"
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..n-1 (default 20)")
    parser.add_argument("--out", type=Path, default=None, help="write the outcomes to this JSON file")
    parser.add_argument("--compare", type=Path, default=None, help="compare with the outcomes in this JSON file")
    args = parser.parse_args(argv)
    rows = [outcome(seed) for seed in range(args.seeds)]
    before = json.loads(args.compare.read_text())["runs"] if args.compare else None
    print(table(before, rows))
    if args.out:
        write_text_atomic(args.out, json.dumps({"runs": rows}, indent=1))
    if before is None:
        return 0
    diff = differences(before, rows)
    print("\n".join(diff) if diff else f"identical: chosen candidate, nodes and goal-rollout steps on all {len(rows)} seeds")
    return 1 if diff else 0


if __name__ == "__main__":
    raise SystemExit(main())

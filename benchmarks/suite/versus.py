"""Two suite sweeps of HKLSPI side by side, seed by seed and start by start: what a change did on each task.

    python -m benchmarks.suite --records /tmp/before.jsonl --out /tmp/before.md     # at the old code
    python -m benchmarks.suite --records /tmp/after.jsonl --out /tmp/after.md       # at the new code
    python -m benchmarks.suite.versus /tmp/before.jsonl /tmp/after.jsonl --out docs/results/suite_change.md

Runs are paired by task, seed, budget and evaluation starts, whatever made them: two versions of the code, or a
what-if (``--hklspi-kwargs``) beside the defaults.
Per task: HKLSPI's success and steps over the reference before and after (the same starts and the same reference),
env steps and learn time (means per seed, with their ratio), and how many of the paired rollouts are the same.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness import command_line, write_report
from benchmarks.suite.__main__ import _cell, _fmt
from benchmarks.suite.tasks import TASKS
from sb3_hapi.experiments.sweep import load_records

PAIRED_BY = ("task", "seed", "budget", "starts")


def _pair_key(record: dict[str, Any]) -> tuple[Any, ...]:
    return tuple(str(record.get(name)) for name in PAIRED_BY)


def paired_runs(before: Sequence[dict[str, Any]], after: Sequence[dict[str, Any]],
                task: str) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """The HKLSPI runs of ``task`` present in both sweeps, as (before, after) pairs in seed order."""
    def runs(records: Sequence[dict[str, Any]]) -> dict[tuple[Any, ...], dict[str, Any]]:
        return {_pair_key(r): r for r in records
                if r["task"] == task and r["algo"] == "hklspi" and r.get("status", "ok") != "failed"}

    old, new = runs(before), runs(after)
    return sorted(((old[k], new[k]) for k in old.keys() & new.keys()), key=lambda pair: str(pair[0]["seed"]))


def _mean(pairs: Sequence[tuple[dict[str, Any], dict[str, Any]]], side: int, field: str) -> float:
    return float(np.mean([pair[side][field] for pair in pairs]))


def report(before: Sequence[dict[str, Any]], after: Sequence[dict[str, Any]], command: str, note: str = "") -> str:
    """Markdown: one row per task with paired runs in both sweeps (``note``: a paragraph on what was compared)."""
    lines = ["# Goal-task suite: HKLSPI before and after a change, paired", "", f"Command: `{command}`", "",
             *([note, ""] if note else []),
             "Each task's runs are paired by seed (the same evaluation starts and reference). Success: share of the "
             "greedy rollouts that reach the goal, with a 95% Wilson interval; steps / ref: the successful rollouts' "
             "steps over the reference's from the same starts (summed); env steps and learn s: means per seed, "
             "with the ratio after / before; same rollouts: paired starts whose rollout took the same number of "
             "steps (or failed in both).", "",
             "| task | split | seeds | success before | success after | steps / ref before | steps / ref after "
             "| env steps before -> after | learn s before -> after | learn ratio | same rollouts |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    references = {r["task"]: r["per_start"] for r in [*before, *after] if r["algo"] == "reference"}
    for key, task in TASKS.items():
        pairs = paired_runs(before, after, key)
        reference = references.get(task.reference_of or key)
        if not pairs or reference is None:
            continue
        cells = [_cell([pair[side] for pair in pairs], "success", "steps", "per_start", reference) for side in (0, 1)]
        same = sum(a == b for old, new in pairs for a, b in zip(old["per_start"], new["per_start"], strict=True))
        total = sum(len(old["per_start"]) for old, _ in pairs)
        learn = [_mean(pairs, side, "learn_s") for side in (0, 1)]
        steps = [_mean(pairs, side, "env_steps") for side in (0, 1)]
        lines.append("| " + " | ".join([
            key, task.split, str(len(pairs)), cells[0]["success"], cells[1]["success"], cells[0]["ratio"],
            cells[1]["ratio"], f"{_fmt(steps[0], ',.0f')} -> {_fmt(steps[1], ',.0f')}",
            f"{_fmt(learn[0])} -> {_fmt(learn[1])}", _fmt(learn[1] / learn[0], ".2f"), f"{same} / {total}"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.suite.versus", description=__doc__.split("\n")[0])
    parser.add_argument("before", type=Path, help="suite records at the old code")
    parser.add_argument("after", type=Path, help="suite records at the new code")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--note", default="", help="a paragraph under the command: what the two sweeps are")
    args = parser.parse_args(argv)
    given = argv if argv is not None else sys.argv[1:]
    shown = [a for i, a in enumerate(given) if a != "--note" and (i == 0 or given[i - 1] != "--note")]
    command = command_line("suite.versus", shown)
    write_report(args.out, report(load_records(args.before), load_records(args.after), command, args.note))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

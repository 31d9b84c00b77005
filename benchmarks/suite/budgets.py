"""Quality against samples on the goal-task suite: HKLSPI (and KLSPI on its samples) at several env-step budgets.

    python -m benchmarks.suite                                               # learn(): benchmarks/records/suite.jsonl
    python -m benchmarks.suite --budget 10000 --records benchmarks/records/suite_10000.jsonl --out /tmp/b10.md
    python -m benchmarks.suite --budget 30000 --records benchmarks/records/suite_30000.jsonl --out /tmp/b30.md
    python -m benchmarks.suite.budgets benchmarks/records/suite_10000.jsonl benchmarks/records/suite.jsonl \
        benchmarks/records/suite_30000.jsonl                                  # docs/results/suite_budgets.md

Each records file is a suite sweep (``python -m benchmarks.suite``); its HKLSPI runs are grouped by their budget
(``learn(total_timesteps=N)``, or ``learn()`` at the default budget). The table gives, per task and budget, the env
steps used, success with its Wilson interval and steps over the reference's steps from the same starts, for HKLSPI
and for KLSPI on the same samples.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness import RESULTS, command_line, write_report
from benchmarks.suite.__main__ import _cell, _fmt
from benchmarks.suite.tasks import TASKS
from sb3_hapi.experiments.sweep import load_records


def _budget_label(budget: int | None) -> str:
    return "learn()" if budget is None else f"{budget:,}"


def _order(budget: int | None, env_steps: float) -> float:
    """Budgets sorted by the env steps their runs used (``learn()``'s default budget stops where it has enough)."""
    return env_steps if budget is None else float(budget)


def report(records: Sequence[dict[str, Any]], command: str) -> str:
    """Markdown: per task, one row per budget (HKLSPI and KLSPI on its samples), then the mean success per split."""
    done = [r for r in records if r.get("status", "ok") != "failed"]
    lines = ["# Goal-task suite: quality against samples", "", f"Command: `{command}`", "",
             "HKLSPI is `HKLSPI(env, seed=s).learn(total_timesteps=N)` at each budget N, and `learn()` (its default "
             "budget: until enough goal episodes and greedy probes, at most 30,000 env steps); KLSPI is fitted on "
             "HKLSPI's samples (paired). Success: share of greedy rollouts from the task's evaluation starts that reach "
             "the goal, with a 95% Wilson interval over all rollouts (3 seeds x 20 starts); steps / ref: the successful "
             "rollouts' steps over the reference's steps from the same starts (summed). Env steps and learn time: "
             "mean per seed, two runs in parallel on the 2-core machine.", "",
             "| task | split | budget | env steps | HKLSPI success | HKLSPI steps / ref | KLSPI success | KLSPI steps / "
             "ref | learn s |", "|---|---|---|---|---|---|---|---|---|"]
    split_rates: dict[tuple[str, str], list[float]] = {}
    for key, task in TASKS.items():
        refs = [r for r in done if r["task"] == (task.reference_of or key) and r["algo"] == "reference"]
        runs = [r for r in done if r["task"] == key and r["algo"] == "hklspi"]
        if not refs or not runs:
            continue
        reference = refs[0]["per_start"]
        by_budget: dict[int | None, list[dict[str, Any]]] = {}
        for r in runs:
            by_budget.setdefault(r.get("budget"), []).append(r)
        steps = {b: float(np.mean([r["env_steps"] for r in group])) for b, group in by_budget.items()}
        for budget in sorted(by_budget, key=lambda b: _order(b, steps[b])):
            group = by_budget[budget]
            hapi = _cell(group, "success", "steps", "per_start", reference)
            flat = _cell(group, "klspi_success", "klspi_steps", "klspi_per_start", reference)
            split_rates.setdefault((task.split, _budget_label(budget)), []).append(hapi["rate"])
            lines.append("| " + " | ".join([key, task.split, _budget_label(budget), _fmt(steps[budget], ",.0f"),
                                            hapi["success"], hapi["ratio"], flat["success"], flat["ratio"],
                                            _fmt(float(np.mean([r["learn_s"] for r in group])))]) + " |")
    budgets = sorted({b for _, b in split_rates}, key=lambda b: (b != "learn()", b.replace(",", "").zfill(12)))
    lines += ["", "Mean HKLSPI success over the tasks of each split:", "",
              "| split | " + " | ".join(budgets) + " |", "|---|" + "---|" * len(budgets)]
    for split in ("tune", "held-out"):
        cells = [_fmt(float(np.mean(split_rates[(split, b)])), ".2f") if (split, b) in split_rates else ""
                 for b in budgets]
        lines.append(f"| {split} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.suite.budgets", description=__doc__.split("\n")[0])
    parser.add_argument("records", nargs="+", type=Path, help="suite records files (one sweep per budget)")
    parser.add_argument("--out", type=Path, default=RESULTS / "suite_budgets.md")
    args = parser.parse_args(argv)
    records = [r for path in args.records for r in load_records(path)]
    write_report(args.out, report(records, command_line("suite.budgets", argv if argv is not None else None)))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

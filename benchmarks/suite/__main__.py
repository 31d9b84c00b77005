"""The goal-task suite: HKLSPI at its defaults (and KLSPI on the same samples, DQN, PPO) on user-like tasks.

    python -m benchmarks.suite                          # every task, 3 seeds, 20 starts: docs/results/suite.md
    python -m benchmarks.suite --quick                  # two small tasks, 1 seed, 5 starts (a test runs it)
    python -m benchmarks.suite --algos hklspi --split held-out
    python -m benchmarks.suite --algos dqn ppo --deep-budget 100000
    python -m benchmarks.suite --report-only
    python -m benchmarks.suite --hklspi-kwargs '{"gamma": 0.97}' --records /tmp/g97.jsonl --out /tmp/g97.md

Each run is one line of ``benchmarks/records/suite.jsonl`` (``--quick``: ``suite_quick.jsonl``); an interrupted
run resumes. HKLSPI runs ``HKLSPI(env, seed=s).learn()`` exactly as a user would (``--budget N``:
``learn(total_timesteps=N)``); KLSPI is fitted on its replay buffer (paired). DQN and PPO use SB3's default
hyperparameters at ``--deep-budget`` steps. The reference of a task is its exact or searched optimum per start
(``plan``), a hand-written controller, or the best fixed action, measured on the same starts.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness import RECORDS, RESULTS, command_line, write_report
from benchmarks.suite.run import run_record
from benchmarks.suite.tasks import TASKS
from sb3_hapi.experiments.sweep import load_records, run_sweep, t_interval, wilson_interval

QUICK_TASKS = ("point2d", "mountaincar200")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.suite", description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", choices=sorted(TASKS), help="default: every task (of --split)")
    parser.add_argument("--split", choices=("tune", "held-out", "all"), default="all")
    parser.add_argument("--algos", nargs="+", choices=("hklspi", "dqn", "ppo"), default=["hklspi"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--starts", type=int, default=20)
    parser.add_argument("--budget", type=int, default=None, help="HKLSPI: learn(total_timesteps=N); default learn()")
    parser.add_argument("--deep-budget", type=int, default=100_000)
    parser.add_argument("--hklspi-kwargs", type=json.loads, default=None, help="HKLSPI constructor arguments as JSON "
                        "(KLSPI gets those it accepts): a what-if beside the defaults; pair it with --records and --out")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="two tasks, 1 seed, 5 starts, 3,000-step budget")
    parser.add_argument("--records", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None, help="report (default docs/results/suite.md; --quick: "
                        "beside the records)")
    parser.add_argument("--report-only", action="store_true")
    return parser


def _tasks(args: argparse.Namespace) -> list[str]:
    keys = args.tasks or [k for k, t in TASKS.items() if args.split in ("all", t.split)]
    missing = [k for k in keys for m in TASKS[k].needs if not _importable(m)]
    if missing:
        print(f"skipping {missing}: needs {sorted({m for k in missing for m in TASKS[k].needs})}", file=sys.stderr)
    return [k for k in keys if k not in missing]


def _importable(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def runs(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The sweep entries: each task's reference, then every algorithm x seed."""
    out: list[dict[str, Any]] = []
    for key in _tasks(args):
        reference = TASKS[key].reference_of or key
        if not any(r["task"] == reference and r["algo"] == "reference" for r in out):
            out.append({"task": reference, "algo": "reference", "seed": 0, "budget": None, "starts": args.starts})
        for algo in args.algos:
            budget = args.budget if algo == "hklspi" else args.deep_budget
            extra = {"kwargs": args.hklspi_kwargs} if algo == "hklspi" and args.hklspi_kwargs else {}
            out += [{"task": key, "algo": algo, "seed": s, "budget": budget, "starts": args.starts, **extra}
                    for s in range(args.seeds)]
    return out


def _fmt(value: float | None, spec: str = ".1f") -> str:
    return "" if value is None or (isinstance(value, float) and np.isnan(value)) else format(value, spec)


def _cell(records: Sequence[dict[str, Any]], success: str, steps: str, per_start: str,
          reference: Sequence[int | None]) -> dict[str, Any]:
    """Success with its Wilson interval over every rollout, mean steps with a t interval over seeds, and steps / ref:
    the successful rollouts' steps over the reference's steps from the same starts (summed)."""
    n = sum(len(r[per_start]) for r in records)
    wins = sum(s is not None for r in records for s in r[per_start])
    low, high = wilson_interval(wins, n) if n else (np.nan, np.nan)
    means = [r[steps] for r in records if r.get(steps) is not None]
    mean = float(np.mean(means)) if means else None
    interval = t_interval(means) if len(means) > 1 else (np.nan, np.nan)
    pairs = np.array([(s, ref) for r in records for s, ref in zip(r[per_start], reference, strict=True)
                      if s is not None and ref], dtype=float).reshape(-1, 2)
    return {"rate": wins / n if n else np.nan,
            "success": f"{wins / n:.2f} [{low:.2f}, {high:.2f}]" if n else "",
            "steps": f"{_fmt(mean)}" + (f" [{_fmt(interval[0])}, {_fmt(interval[1])}]" if len(means) > 1 else ""),
            "ratio": _fmt(float(pairs[:, 0].sum() / pairs[:, 1].sum()), ".2f") if len(pairs) else ""}


def report(records: Sequence[dict[str, Any]], command: str) -> str:
    """Markdown: one summary table over the tasks, then each task's table."""
    done = [r for r in records if r.get("status", "ok") != "failed"]
    settings = sorted({json.dumps(r["kwargs"], sort_keys=True) for r in done if r.get("kwargs")})
    hklspi = f"HKLSPI(env, seed=s, **{' or '.join(settings)}).learn()" if settings else "HKLSPI(env, seed=s).learn()"
    lines = ["# Goal-task suite" + (" (not at the defaults)" if settings else " at the defaults"), "",
             f"Command: `{command}`", "",
             f"HKLSPI is `{hklspi}`" + ("" if settings else " (no other argument)") + "; KLSPI is fitted on HKLSPI's samples "
             "(paired); DQN and PPO use SB3's default hyperparameters (their budget: the env steps of their rows). "
             "Success: share of greedy rollouts from the evaluation starts "
             "that reach the goal, with a 95% Wilson interval over all rollouts; steps: mean over the successful "
             "rollouts, averaged over seeds (95% t interval over seeds); steps / ref: the successful rollouts' "
             "steps over the reference's steps from the same starts (summed). Env steps and learn time: mean "
             "per seed, measured with two runs in parallel on the 2-core machine.", "",
             "## Summary", "",
             "| task | split | reference (steps) | HKLSPI success | HKLSPI steps / ref | KLSPI success | KLSPI steps / ref "
             "| DQN success | DQN steps / ref | PPO success | PPO steps / ref | HKLSPI env steps | HKLSPI learn s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    sections: list[str] = []
    split_rates: dict[tuple[str, str], list[float]] = {}
    for key, task in TASKS.items():
        rows = [r for r in done if r["task"] == key]
        refs = [r for r in done if r["task"] == (task.reference_of or key) and r["algo"] == "reference"]
        if not refs or not any(r["algo"] != "reference" for r in rows):
            continue
        reference = refs[0]["per_start"]
        ref_label = f"{_fmt(refs[0].get('steps'))} ({task.reference}, success {refs[0]['success']:.2f})"
        hapi = [r for r in rows if r["algo"] == "hklspi"]
        cells = {"hklspi": _cell(hapi, "success", "steps", "per_start", reference) if hapi else None,
                 "klspi": _cell(hapi, "klspi_success", "klspi_steps", "klspi_per_start", reference) if hapi else None}
        for algo in ("dqn", "ppo"):
            algo_rows = [r for r in rows if r["algo"] == algo]
            cells[algo] = _cell(algo_rows, "success", "steps", "per_start", reference) if algo_rows else None
        for algo, cell in cells.items():
            if cell is not None:
                split_rates.setdefault((task.split, algo), []).append(cell["rate"])
        summary = [key, task.split, ref_label]
        for algo in ("hklspi", "klspi", "dqn", "ppo"):
            cell = cells[algo]
            summary += [cell["success"], cell["ratio"]] if cell else ["", ""]
        summary += [_fmt(float(np.mean([r["env_steps"] for r in hapi])), ",.0f") if hapi else "",
                    _fmt(float(np.mean([r["learn_s"] for r in hapi]))) if hapi else ""]
        lines.append("| " + " | ".join(summary) + " |")
        sections += [f"## {key} ({task.split}): `{task.env_id}`", "", f"{task.description}. Starts: {task.starts}. "
                     f"Reference: {ref_label}.", "",
                     "| algorithm | seeds | success | steps | steps / ref | env steps | learn s | nodes | goal transitions |",
                     "|---|---|---|---|---|---|---|---|---|"]
        for algo, label, group in (("hklspi", "HKLSPI", hapi), ("klspi", "KLSPI (same samples)", hapi),
                                   ("dqn", "DQN", [r for r in rows if r["algo"] == "dqn"]),
                                   ("ppo", "PPO", [r for r in rows if r["algo"] == "ppo"])):
            cell = cells[algo]
            if not group or cell is None:
                continue
            learn = [r["klspi_fit_s"] for r in group] if algo == "klspi" else [r["learn_s"] for r in group]
            extra = ([_fmt(float(np.mean([r["nodes"] for r in group])), ".1f"),
                      _fmt(float(np.mean([r["goal_transitions"] for r in group])), ".0f")]
                     if algo == "hklspi" else ["1" if algo == "klspi" else "", ""])
            sections.append("| " + " | ".join([label, str(len(group)), cell["success"], cell["steps"], cell["ratio"],
                                               _fmt(float(np.mean([r["env_steps"] for r in group])), ",.0f"),
                                               _fmt(float(np.mean(learn))), *extra]) + " |")
        choices = [r["choice"] for r in hapi if "choice" in r]
        if choices:
            counts = ", ".join(f"{name} on {choices.count(name)}" for name in sorted(set(choices)))
            gammas = sorted({round(float(r["gamma"]), 3) for r in hapi if r.get("gamma") is not None})
            sections += ["", f"HKLSPI's final tree, per seed: {counts} (gamma {', '.join(f'{g:g}' for g in gammas)})."]
        warned = sorted({w for r in hapi for w in r.get("warnings", [])})
        if warned:
            sections += ["", "HKLSPI's warnings: " + "; ".join(f"*{w}...*" for w in warned[:3])]
        sections.append("")
    splits = ["", "Mean success over the tasks of each split (tasks with a run of that algorithm):", "",
              "| split | HKLSPI | KLSPI | DQN | PPO |", "|---|---|---|---|---|"]
    for split in ("tune", "held-out"):
        rates = [_fmt(float(np.mean(split_rates[(split, a)])), ".2f") if (split, a) in split_rates else ""
                 for a in ("hklspi", "klspi", "dqn", "ppo")]
        splits.append(f"| {split} | " + " | ".join(rates) + " |")
    return "\n".join([*lines, *splits, "", *sections])


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    if args.quick:
        args.tasks = args.tasks or list(QUICK_TASKS)
        args.seeds, args.starts, args.budget = 1, 5, args.budget or 3_000
        args.deep_budget = min(args.deep_budget, 3_000)
    records_path = args.records or RECORDS / ("suite_quick.jsonl" if args.quick else "suite.jsonl")
    out = args.out or (records_path.with_suffix(".md") if args.quick else RESULTS / "suite.md")
    entries = runs(args)
    if not args.report_only:
        run_sweep(entries, run_record, records_path, workers=args.workers, progress=not args.quick)
    records = load_records(records_path) if records_path.exists() else []
    given = [a for a in (argv if argv is not None else sys.argv[1:]) if a != "--report-only"]
    write_report(out, report(records, command_line("suite", given)))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

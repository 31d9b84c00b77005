"""Generality: HKLSPI, KLSPI (same samples), DQN and PPO on four goal tasks, each policy evaluated from many starts.

    python -m benchmarks.generality --quick                      # a few minutes: the pipeline end to end
    python -m benchmarks.generality                              # the full run (resumes), writes docs/results/
    python -m benchmarks.generality --algos hklspi klspi --rerun # refit the HAPI rows only, reuse DQN/PPO records
    python -m benchmarks.generality --report-only                # render docs/results/generality.md from records

Tasks: ``MountainCar-HAPI-v0`` (the paper's 2-D car), ``MountainCar3D-HAPI-v0`` (4-D, 5 actions),
Gymnasium's ``MountainCar-v0`` through :class:`sb3_hapi.wrappers.GoalReward` (-1 per step, +100 at the flag) and
the P3-AT tracker (``P3ATTracker-HAPI-v0``, evaluated on the noise-free 400-step ``P3ATTrackerEval-HAPI-v0``).

- **HKLSPI**: ``HKLSPI(env, seed=s, collection_episodes=N).learn()`` with the library defaults, plus only what
  ``zoo_configs/hklspi.yml`` fixes for the task (P3-AT: kernel widths, ALD threshold, random collection);
  **KLSPI** is fitted on HKLSPI's replay buffer (paired: the same samples), with ``zoo_configs/klspi.yml``'s
  task settings. Their learn time counts the collection (with its online solves) plus the fit.
- **DQN, PPO**: rl-zoo3 runs (:func:`sb3_hapi.experiments.compare.run_one`) with ``zoo_configs/{dqn,ppo}.yml``;
  MountainCar-v0's entries wrap the env with ``env_wrapper: sb3_hapi.wrappers.GoalReward``. Each seed trains once
  at the largest budget and is evaluated at 1/4, 1/2, 3/4 and all of it (checkpoints of one run: the exploration
  and learning-rate schedules are the largest budget's). Learn time at a checkpoint excludes the evaluations.
- **Evaluation** (:func:`sb3_hapi.experiments.compare.evaluation_starts`): MountainCar-HAPI-v0 from the 21 grid
  starts p0 = -0.60, ..., -0.40, v0 = 0, whose optimal steps are known; the other tasks from 20 seeded resets
  (seeds 10,000 to 10,019) of their own start distribution; the same starts for every algorithm, seed and budget.
  One greedy rollout per start.

Records: one JSON line per run in ``benchmarks/records/generality.jsonl`` (``--quick``: ``generality_quick.jsonl``),
written by :func:`sb3_hapi.experiments.sweep.run_sweep`: an interrupted run resumes.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import harness
from sb3_hapi.experiments.compare import (
    NEAR_OPTIMAL_FACTOR,
    REFERENCE_MEAN_OPTIMUM,
    SUCCESS_TARGET,
    evaluate_starts,
    evaluation_starts,
    is_near_optimal,
    load_config,
    near_optimal_reference,
    rollout_summary,
    run_one,
)
from sb3_hapi.experiments.configs import config_dir
from sb3_hapi.experiments.sweep import load_records, markdown_table, run_sweep
from sb3_hapi.save_util import save_figure_atomic, write_text_atomic

HAPI = ("hklspi", "klspi")
BASELINES = ("dqn", "ppo")
QUICK_BUDGET = 2_000
CHECKPOINTS = 4
RUN_COMMAND = "python -m benchmarks.generality --seeds 3 --baseline-seeds 1"


# ------------------------------------------------------------------------------------ runs
def run_hapi(task: Mapping[str, Any]) -> dict[str, Any]:
    """HKLSPI with N collection episodes, then KLSPI on its replay buffer; both evaluated from the task's starts."""
    harness.one_thread()
    env_id, seed = task["env_id"], task["seed"]
    starts = evaluation_starts(env_id, task["starts"])
    eval_env = harness.make_task_eval_env(env_id)
    model, learn_s = harness.learn_hklspi(lambda: harness.make_train_env(env_id), seed, collection_episodes=task["episodes"],
                                          **harness.constructor_kwargs(env_id, "hklspi"))
    collection_s = model.timings.get("collection_s", 0.0) + model.timings.get("online_s", 0.0)
    record: dict[str, Any] = {"hklspi": {"env_steps": int(model.num_timesteps), "train_s": learn_s,
                                         "tree_nodes": len(model.tree or []), "timings": dict(model.timings),
                                         "rollouts": evaluate_starts(model, eval_env, starts)}}
    if "klspi" in task["algos"]:
        flat, fit_s = harness.paired_klspi(model, lambda: harness.make_train_env(env_id), seed,
                                           **harness.constructor_kwargs(env_id, "klspi"))
        record["klspi"] = {"env_steps": int(model.num_timesteps), "train_s": collection_s + fit_s,
                           "rollouts": evaluate_starts(flat, eval_env, starts)}
    eval_env.close()
    return record


def run_baseline(task: Mapping[str, Any]) -> dict[str, Any]:
    """One rl-zoo3 run at the task's budget, evaluated from the starts at every checkpoint (``curve``)."""
    config = load_config(config_dir(), task["algo"], task["env_id"])
    record = run_one(task["algo"], task["env_id"], task["seed"], task["budget"], config,
                     eval_every=max(1, task["budget"] // CHECKPOINTS), starts=task["starts"])
    return {"curve": record["curve"], "env_steps": record["env_steps"], "train_s": record["train_s"]}


def run_any(task: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`run_hapi` or :func:`run_baseline`, by the task's ``kind``."""
    return run_hapi(task) if task["kind"] == "hapi" else run_baseline(task)


def make_tasks(names: Sequence[str], algos: Sequence[str], seeds: int, baseline_seeds: int,
               quick: bool) -> list[dict[str, Any]]:
    """The sweep's tasks: HAPI first (seconds), then the baselines seed by seed (so every cell fills early), then
    the slow HAPI budgets (:attr:`benchmarks.harness.Task.slow_from`)."""
    tasks: list[dict[str, Any]] = []
    slow: list[dict[str, Any]] = []
    hapi_algos = [a for a in HAPI if a in algos]
    for name in names:
        spec = harness.TASKS[name]
        starts = harness.QUICK_STARTS if quick else spec.starts
        episodes = (harness.QUICK_EPISODES[name],) if quick else spec.episodes
        n_seeds = 1 if quick else min(seeds, spec.hapi_seeds or seeds)
        for n in episodes if hapi_algos else ():
            late = not quick and spec.slow_from is not None and n >= spec.slow_from
            (slow if late else tasks).extend({"kind": "hapi", "env_id": spec.env_id, "episodes": n, "seed": seed,
                                              "starts": starts, "algos": hapi_algos} for seed in range(n_seeds))
    for seed in range(1 if quick else baseline_seeds):
        for name in names:
            spec = harness.TASKS[name]
            for algo in (a for a in BASELINES if a in algos):
                budget = QUICK_BUDGET if quick else spec.budgets[algo]
                tasks.append({"kind": "baseline", "algo": algo, "env_id": spec.env_id, "budget": budget, "seed": seed,
                              "starts": harness.QUICK_STARTS if quick else spec.starts})
    return tasks + slow


def drop_records(path: Path, algos: Sequence[str], env_ids: Sequence[str] | None = None) -> int:
    """Remove the records of ``algos`` (HAPI: the paired HKLSPI/KLSPI runs) on ``env_ids`` (None: all) from ``path``.

    :return: how many lines were removed.
    """
    if not path.exists():
        return 0
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    records = load_records(path, latest=False)
    keep = [line for line, record in zip(lines, records, strict=True)
            if not (_belongs(record, algos) and (env_ids is None or record.get("env_id") in env_ids))]
    write_text_atomic(path, "".join(line + "\n" for line in keep))
    return len(lines) - len(keep)


def _belongs(record: Mapping[str, Any], algos: Sequence[str]) -> bool:
    if record.get("kind") == "hapi":
        return any(a in algos for a in HAPI)
    return record.get("algo") in algos


# ------------------------------------------------------------------------------------ cells
def cells(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One cell per (task, algorithm, budget): the runs' env steps, learn times and pooled rollouts."""
    grouped: dict[tuple[str, str, int], dict[str, Any]] = {}

    def add(env_id: str, algo: str, budget: int, label: str, env_steps: int, train_s: float,
            rollouts: Sequence[Mapping[str, Any]]) -> None:
        cell = grouped.setdefault((env_id, algo, budget), {"env_id": env_id, "algo": algo, "budget": budget,
                                                            "label": label, "env_steps": [], "train_s": [],
                                                            "rollouts": [], "runs": 0})
        cell["env_steps"].append(env_steps)
        cell["train_s"].append(train_s)
        cell["rollouts"] += list(rollouts)
        cell["runs"] += 1

    for record in records:
        if record.get("status", "ok") != "ok":
            continue
        if record["kind"] == "hapi":
            for algo in HAPI:
                if algo in record:
                    result = record[algo]
                    episodes = record["episodes"]
                    add(record["env_id"], algo, episodes, f"{episodes} episode{'s' if episodes != 1 else ''}",
                        result["env_steps"], result["train_s"], result["rollouts"])
        else:
            for point in record["curve"]:
                steps = int(point["env_steps"])
                add(record["env_id"], record["algo"], steps, f"{steps:,} steps", steps, point["train_s"],
                    point["rollouts"])
    order = {name: i for i, name in enumerate([*HAPI, *BASELINES])}
    result = sorted(grouped.values(), key=lambda c: (list(harness.TASKS).index(c["env_id"]), order[c["algo"]], c["budget"]))
    for cell in result:
        cell.update(rollout_summary(cell["rollouts"]))
    return result


def _interval(values: Sequence[float], spec: str, floor: float | None = 0.0) -> str:
    """``mean [lo, hi]`` (Student t), the lower bound clipped at ``floor`` (counts and times are not negative)."""
    return harness.interval_text(*harness.mean_interval(values, floor), spec)


def _rate(rollouts: Sequence[Mapping[str, Any]]) -> str:
    return harness.rate_text(sum(bool(r["success"]) for r in rollouts), len(rollouts))


def _over_optimum(cell: Mapping[str, Any]) -> str:
    reached = [r for r in cell["rollouts"] if r["success"]]
    mean_optimum = REFERENCE_MEAN_OPTIMUM.get(cell["env_id"])
    if reached and all(r.get("optimum") is not None for r in reached):
        return _interval([r["steps"] - r["optimum"] for r in reached], ".1f")
    if reached and mean_optimum is not None:
        return _interval([r["steps"] - mean_optimum for r in reached], ".1f", floor=None) + " (vs the mean)"
    return "-"


def _near_optimal_lines(task_cells: Sequence[Mapping[str, Any]], env_id: str) -> list[str]:
    kind, reference = near_optimal_reference(env_id, task_cells)
    if reference is not None:
        what = f"{kind}, {reference:.1f} steps"
    else:
        what = "each cell's mean optimum over its successful starts" if kind == "per start" else "none, no success"
    lines = [f"Env steps to near-optimal (success >= {SUCCESS_TARGET} and mean steps to goal <= {NEAR_OPTIMAL_FACTOR} x "
             f"the reference: {what}):", ""]
    for algo in dict.fromkeys(c["algo"] for c in task_cells):
        mine = [c for c in task_cells if c["algo"] == algo]
        first = next((c for c in mine if is_near_optimal(c, reference)), None)
        reached = "not reached" if first is None else f"{np.mean(first['env_steps']):,.0f} ({first['label']})"
        lines.append(f"- {algo.upper()}: {reached}")
    return [*lines, ""]


def report(records: Sequence[Mapping[str, Any]], out: Path, command: str, stem: str) -> Path:
    """Write ``<out>/<stem>.md`` and its two plots from the records; return the .md path."""
    all_cells = cells(records)
    out.mkdir(parents=True, exist_ok=True)
    run_s = sum(float(r.get("wall_s") or 0.0) for r in records)
    columns: dict[str, Any] = {
        "algorithm": lambda c: c["algo"].upper(),
        "budget": "label",
        "runs x starts": lambda c: f"{c['runs']} x {len(c['rollouts']) // max(c['runs'], 1)}",
        "env steps [95% CI]": lambda c: _interval(c["env_steps"], ",.0f"),
        "success [95% CI]": lambda c: _rate(c["rollouts"]),
        "steps to goal [95% CI]": lambda c: _interval([r["steps"] for r in c["rollouts"] if r["success"]], ".1f"),
        "steps over optimum [95% CI]": _over_optimum,
        "learn wall time s [95% CI]": lambda c: _interval(c["train_s"], ".1f"),
    }
    lines = [
        "# Generality: HKLSPI, KLSPI, DQN and PPO on four goal tasks, from many starts",
        "",
        f"Runs: `{RUN_COMMAND}`{' --quick' if stem.endswith('quick') else ''} (resumable records in "
        f"`{harness.relative(harness.RECORDS)}/{stem}.jsonl`); this file rendered by `{command}` (do not edit by hand). "
        f"{len(records)} runs, {run_s / 60:.0f} min of run time ({_time_by_kind(records)}) on a shared 2-core "
        "machine (2 worker processes, one thread each; other jobs ran beside them, so wall times are loaded ones).",
        "",
        *_protocol_lines(),
    ]
    for env_id, spec in harness.TASKS.items():
        task_cells = [c for c in all_cells if c["env_id"] == env_id]
        if not task_cells:
            continue
        lines += [f"## {spec.label}", "", markdown_table(task_cells, columns), "", *_near_optimal_lines(task_cells, env_id)]
    plots = _plot(all_cells, out, stem)
    lines += [f"![{path.stem}]({path.name})" for path in plots]
    failures = [r for r in records if r.get("status") == "failed"]
    if failures:
        lines += ["", "## Failed runs", ""]
        lines += [f"- {r['env_id']} {r.get('algo', 'hapi')} seed {r['seed']}: {str(r.get('error', ''))[:200]}"
                  for r in failures]
    return harness.write_report(out / f"{stem}.md", "\n".join(lines) + "\n")


def _time_by_kind(records: Sequence[Mapping[str, Any]]) -> str:
    minutes: dict[str, float] = {}
    for record in records:
        name = "HKLSPI + KLSPI" if record.get("kind") == "hapi" else str(record.get("algo", "?")).upper()
        minutes[name] = minutes.get(name, 0.0) + float(record.get("wall_s") or 0.0) / 60
    return ", ".join(f"{name} {value:.0f} min" for name, value in minutes.items())


def _protocol_lines() -> list[str]:
    return [
        "Protocol (`benchmarks/generality.py` docstring). HKLSPI: library defaults plus what `zoo_configs/hklspi.yml` "
        "fixes for the task, N collection episodes; KLSPI: fitted on HKLSPI's replay buffer (same samples), its learn "
        "time = HKLSPI's collection (with the online solves) + its own fit. DQN / PPO: rl-zoo3 runs with "
        "`zoo_configs/{dqn,ppo}.yml`, each seed trained once at the largest budget and evaluated at 1/4, 1/2, 3/4 and "
        "all of it (learn time excludes the evaluations). PPO's rl-zoo budget on mountain car (1,000,000 steps) does "
        "not fit the shared machine: 200,000 here (P3-AT: 100,000; DQN on P3-AT: 30,000 of its 100,000).",
        "",
        "Evaluation: one greedy rollout per start, the same starts for every algorithm, seed and budget. "
        "MountainCar-HAPI-v0: the 21 grid starts p0 = -0.60, -0.59, ..., -0.40, v0 = 0 (Gymnasium's start "
        "distribution), with the per-start optima of docs/results/mountain_car_optima.md (mean 87.1); *steps over "
        "optimum* is per start. "
        "Other tasks: 20 seeded resets (seeds 10,000 to 10,019) of their own start distribution (MountainCar-v0: "
        "p0 ~ U[-0.6, -0.4]; 3-D car: x, y ~ U[-0.6, -0.4]; P3-AT: its collection starts U([0,1] x [-1,6] x "
        "[-pi/18, 10 pi/18]), rolled out noise-free for up to 400 steps); MountainCar-v0's steps over optimum "
        "are against 97.55, the optimum averaged over its start distribution (not per start).",
        "",
        "Intervals (95%): success, Wilson over the pooled rollouts (runs x starts; the rollouts of one policy are "
        "correlated, so this is narrower than an interval over seeds); steps to goal and steps over optimum, Student t "
        "over the successful rollouts; env steps and learn time, Student t over runs.",
        "",
    ]


def _plot(all_cells: Sequence[Mapping[str, Any]], out: Path, stem: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"hklspi": "tab:red", "klspi": "tab:blue", "dqn": "tab:green", "ppo": "tab:purple"}
    paths = []
    for kind, ylabel in (("success", "success rate over starts"), ("steps", "mean steps to goal (successes)")):
        envs = [e for e in harness.TASKS if any(c["env_id"] == e for c in all_cells)]
        fig, axes = plt.subplots(1, len(envs), figsize=(4.2 * len(envs), 3.6), squeeze=False)
        for ax, env_id in zip(axes[0], envs, strict=True):
            for algo, colour in colours.items():
                mine = [c for c in all_cells if c["env_id"] == env_id and c["algo"] == algo]
                if kind == "steps":
                    mine = [c for c in mine if c["steps_to_goal"] is not None]
                if not mine:
                    continue
                xs = [float(np.mean(c["env_steps"])) for c in mine]
                ys = [c["success"] if kind == "success" else c["steps_to_goal"] for c in mine]
                ax.plot(xs, ys, "o-", color=colour, label=algo.upper())
            ax.set_xscale("log")
            ax.set_title(harness.TASKS[env_id].label, fontsize="small")
            ax.set_xlabel("environment steps used")
            ax.grid(True, which="both", alpha=0.3)
            if kind == "success":
                ax.set_ylim(-0.03, 1.03)
        axes[0][0].set_ylabel(ylabel)
        labelled = [ax for ax in axes[0] if ax.get_legend_handles_labels()[0]]
        if labelled:  # the panel with the most algorithms carries the legend
            max(labelled, key=lambda ax: len(ax.get_legend_handles_labels()[0])).legend(fontsize="small")
        fig.tight_layout()
        path = out / f"{stem}_{kind}.png"
        save_figure_atomic(fig, path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------------ command line
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one seed, the smallest HAPI budget, 2,000 baseline steps, "
                                                               "5 starts; records and report apart from the full run's")
    parser.add_argument("--tasks", nargs="+", choices=list(harness.TASKS), default=list(harness.TASKS))
    parser.add_argument("--algos", nargs="+", choices=[*HAPI, *BASELINES], default=[*HAPI, *BASELINES])
    parser.add_argument("--seeds", type=int, default=3, help="HKLSPI/KLSPI seeds per budget (default 3)")
    parser.add_argument("--baseline-seeds", type=int, default=1,
                        help="DQN/PPO seeds (default 1: minutes per run on the shared 2-core machine; more where it fits)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rerun", action="store_true",
                        help="drop the records of --algos on --tasks first and run them again")
    parser.add_argument("--report-only", action="store_true", help="render the report from the records, run nothing")
    args = parser.parse_args(argv)
    stem = "generality_quick" if args.quick else "generality"
    records_path = harness.RECORDS / f"{stem}.jsonl"
    out = harness.RECORDS if args.quick else harness.RESULTS
    command = harness.command_line("generality", argv)
    if not args.report_only:
        if args.rerun:
            dropped = drop_records(records_path, args.algos, args.tasks)
            print(f"dropped {dropped} record(s) of {' '.join(args.algos)} on {' '.join(args.tasks)}")
        tasks = make_tasks(args.tasks, args.algos, args.seeds, args.baseline_seeds, args.quick)
        run_sweep(tasks, run_any, records_path, workers=args.workers)
    records = load_records(records_path) if records_path.exists() else []
    print(f"wrote {report(records, out, command, stem)}")


if __name__ == "__main__":
    main()

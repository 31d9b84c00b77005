"""Tables I and II (and Figs. 7, 8): KLSPI vs HKLSPI on mountain car, Models 1-5, from the same samples.

Each run collects ``N`` episodes adaptively with HKLSPI's ``learn()`` (with the flat online KLSPI
estimate, or with the combined policy under ``collection_policy="tree"``: the samples never depend on the
final fit), then fits KLSPI on the very same replay buffer; both greedy policies are rolled out once
from (-0.5, 0). Runs are resumable records (``sb3_hapi.experiments.sweep``): a killed sweep resumes where it stopped.

    python -m benchmarks.mountain_car_tables --config paper --runs 100          # Tables I/II, paper settings
    python -m benchmarks.mountain_car_tables --config default --runs 100 --episodes 10
    python -m benchmarks.mountain_car_tables --config paper --figures --runs 100  # + N = 1..30 curves
    python -m benchmarks.mountain_car_tables --config paper_tree_collection --runs 100  # collecting with HAPI
    python -m benchmarks.mountain_car_tables --config paper_ald_0.05 --runs 100   # the library's ALD threshold
    python -m benchmarks.mountain_car_tables --config paper_literal_wall --runs 100   # env: left_wall="reset"
    python -m benchmarks.mountain_car_tables --config default_literal_wall --runs 100 --episodes 10

Writes ``docs/results/mountain_car_tables_<config>.md`` (and ``.png`` with ``--figures``); the records
are kept in ``benchmarks/records/``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym

from benchmarks import harness
from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.experiments.sweep import format_interval, markdown_table, run_sweep, summarise
from sb3_hapi.save_util import save_figure_atomic

MODELS = {
    1: "MountainCar-HAPI-v0",
    2: "MountainCarGravityUniform-HAPI-v0",
    3: "MountainCarGravityGaussian-HAPI-v0",
    4: "MountainCarActionUniform-HAPI-v0",
    5: "MountainCarActionGaussian-HAPI-v0",
}

CONFIGS: dict[str, dict[str, Any]] = {
    "paper": harness.MOUNTAIN_CAR_PAPER,
    "default": {},
}
# The configs below keep the records they were measured with: the paper's settings at the library's ALD threshold.
CONFIGS["paper_ald_0.05"] = {**CONFIGS["paper"], "ald_threshold": 0.05}
CONFIGS["paper_ridge_1e-6"] = {**CONFIGS["paper_ald_0.05"], "ridge": 1e-6}
# Beyond the paper: the collection's online API is HAPI itself once a goal was reached,
# epsilon-greedy on the combined policy of Algorithms 1-2, refitted every 250 steps, instead of the flat online
# KLSPI estimate that stalls at the bottom in 8-29% of the `paper_literal_wall` collections. The final fits are the
# paper's.
CONFIGS["paper_tree_collection"] = {**CONFIGS["paper_ald_0.05"], "collection_policy": "tree", "tree_refit_freq": 250}
# The paper's settings and the defaults on the env with the left wall read literally (left_wall="reset": v is reset
# whenever p' lies on the bound, so with the printed old-velocity update a car resting against the wall stays there
# for good), MountainCar-HAPI-v0's default until the registered env moved to the inelastic wall.
CONFIGS["paper_literal_wall"] = dict(CONFIGS["paper_ald_0.05"])
CONFIGS["default_literal_wall"] = {}
#: Env arguments of the configs that do not run the registered env as is. `paper_ridge_1e-6` and
#: `paper_tree_collection` were measured on the literal wall and are kept there (not rerun on the new default).
ENV_KWARGS: dict[str, dict[str, Any]] = {
    name: {"left_wall": "reset"}
    for name in ("paper_literal_wall", "default_literal_wall", "paper_ridge_1e-6", "paper_tree_collection")}

PAPER_SR = {1: (0.10, 0.71, 0.10, 0.76, 0.12, 0.89), 2: (0.11, 0.85, 0.12, 0.84, 0.09, 0.89),
            3: (0.13, 0.71, 0.20, 0.82, 0.16, 0.86), 4: (0.10, 0.83, 0.12, 0.84, 0.13, 0.86),
            5: (0.11, 0.70, 0.15, 0.86, 0.16, 0.85)}
PAPER_AS = {1: (266.50, 154.39, 285.10, 127.62, 253.58, 131.89), 2: (217.00, 150.21, 222.25, 142.75, 235.00, 129.37),
            3: (237.90, 146.03, 236.00, 143.59, 288.06, 132.37), 4: (260.90, 147.66, 286.33, 147.8, 291.15, 129.27),
            5: (292.50, 152.73, 270.60, 129.8, 285.38, 125.47)}


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """One paired run: collect N episodes, fit HKLSPI and KLSPI on the same buffer, roll both out."""
    harness.one_thread()
    warnings.filterwarnings("ignore")
    config = dict(CONFIGS[task["config"]])
    env_kwargs = ENV_KWARGS.get(task["config"])
    env_id, seed = MODELS[task["model"]], task["seed"]

    def env() -> Any:  # the registered env, or one made with the config's env arguments
        return env_id if env_kwargs is None else gym.make(env_id, **env_kwargs)

    hapi, collect_and_fit = harness.learn_hklspi(env, seed, collection_episodes=task["episodes"], **config)
    flat, flat_fit = harness.paired_klspi(hapi, env_id, seed, **harness.flat_kwargs(config))
    record: dict[str, Any] = {"samples": int(hapi.num_timesteps), "tree_nodes": len(hapi.tree or []),
                              "collection_s": hapi.collection_time, "learn_s": collect_and_fit,
                              "klspi_fit_s": flat_fit, "hklspi_fit_s": hapi.fit_time}
    record["goals_collected"] = harness.goals_collected(hapi)
    for name, model in (("hklspi", hapi), ("klspi", flat)):
        # Models 2-5 are noisy: the evaluation rollout is seeded per run, as the collection is.
        result = goal_rollout(model, env(), seed=seed)
        record[f"{name}_success"] = bool(result.success)
        record[f"{name}_steps"] = int(result.steps) if result.success else None
    return record


def tasks_for(config: str, models: list[int], episodes: list[int], runs: int, first_seed: int = 0) -> list[dict[str, Any]]:
    # Seed-major order: an interrupted sweep has filled every cell evenly.
    return [{"config": config, "model": m, "episodes": n, "seed": s}
            for s in range(first_seed, first_seed + runs) for m in models for n in episodes]


def collection_rows(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (model, N): the share of runs whose collection reached the goal at most ``FEW_GOALS`` times, and
    HKLSPI's success rate in those runs and in the others (the collection caps what any fit can reach)."""
    marked = [{**r, "few_goals": r["goals_collected"] <= harness.FEW_GOALS} for r in records
              if r.get("status") == "ok" and "goals_collected" in r]
    split = {(r["model"], r["episodes"], r["few_goals"]): r
             for r in summarise(marked, by=["model", "episodes", "few_goals"], metrics=["hklspi_success"])}
    rows = summarise(marked, by=["model", "episodes"], metrics=["few_goals", "goals_collected", "hklspi_success"])
    for row in rows:
        for name, few in (("few", True), ("rest", False)):
            other = split.get((row["model"], row["episodes"], few))
            row[f"{name}_success"] = other["hklspi_success_mean"] if other else None
            row[f"{name}_runs"] = other["runs"] - other["failed"] if other else 0
    return sorted(rows, key=lambda r: (r["model"], r["episodes"]))


def write_tables(records: list[dict[str, Any]], config: str, episodes: list[int], path: Path, wall: float) -> None:
    rows = summarise(records, by=["model", "episodes"],
                     metrics=["klspi_success", "hklspi_success", "klspi_steps", "hklspi_steps", "samples", "tree_nodes",
                              "learn_s", "klspi_fit_s"])
    by_cell = {(r["model"], r["episodes"]): r for r in rows}
    lines = [f"# Mountain car, Tables I and II: KLSPI vs HKLSPI from the same samples (`{config}` settings)", "",
             f"Settings: `{CONFIGS[config] or 'the library defaults'}`"
             + (f", env arguments `{ENV_KWARGS[config]}`" if config in ENV_KWARGS else "") + ". Seeds "
             f"{min(r['seed'] for r in records)}-{max(r['seed'] for r in records)}.", "",
             "Each cell: mean [95% interval] over the runs (Wilson for success rates, t for steps; steps average the "
             "successful runs only, as the paper's). Paper values in parentheses where the paper has the cell.", ""]
    for title, metric, paper in (("Table I: success rate", "success", PAPER_SR), ("Table II: average steps to goal",
                                                                                 "steps", PAPER_AS)):
        header = ["model"] + [f"{alg} N={n}" for n in episodes for alg in ("KLSPI", "HKLSPI")]
        table = [f"## {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for model in sorted({r["model"] for r in rows}):
            cells = [f"Model {model}"]
            for n in episodes:
                row = by_cell.get((model, n))
                for j, alg in enumerate(("klspi", "hklspi")):
                    if row is None or row.get(f"{alg}_{metric}_n", 0) == 0:
                        cells.append("n/a")
                        continue
                    text = format_interval(row, f"{alg}_{metric}", ".2f" if metric == "success" else ".1f")
                    if n in (10, 20, 30):
                        text += f" ({paper[model][2 * (n // 10 - 1) + j]:g})"
                    cells.append(text)
            table.append("| " + " | ".join(cells) + " |")
        lines += table + [""]
    lines += ["## Per cell: samples, tree size, time", "",
              markdown_table(rows, {"model": "model", "N": "episodes", "runs": "runs", "failed": "failed",
                                    "samples": lambda r: f"{r['samples_mean']:.0f}",
                                    "tree nodes": lambda r: f"{r['tree_nodes_mean']:.1f}",
                                    "learn (collect + HKLSPI fit) s": lambda r: f"{r['learn_s_mean']:.2f}",
                                    "KLSPI fit s": lambda r: f"{r['klspi_fit_s_mean']:.3f}"}), "",
              "## What the collection leaves to the fit", "",
              f"A run whose collection reached the goal at most {harness.FEW_GOALS} times (*few goals*) gives any fit little "
              "to learn from: HKLSPI's success rate in those runs and in the others.", "",
              markdown_table(collection_rows(records), {
                  "model": "model", "N": "episodes",
                  "goals collected, mean": lambda r: f"{r['goals_collected_mean']:.1f}",
                  f"runs with <= {harness.FEW_GOALS} goals": lambda r: format_interval(r, "few_goals", ".2f"),
                  "HKLSPI success, few goals": lambda r: _rate(r["few_success"], r["few_runs"]),
                  "HKLSPI success, the others": lambda r: _rate(r["rest_success"], r["rest_runs"]),
                  "HKLSPI success, all": lambda r: f"{r['hklspi_success_mean']:.2f}"}), "",
              f"Run time of the recorded runs: {sum(r.get('wall_s', 0.0) for r in records) / 60:.1f} min in all"
              f", about half that in wall time on 2 workers (this invocation: {wall:.0f} s; a rerun resumes from the "
              "records).", ""]
    harness.write_report(path, "\n".join(lines))


def _rate(rate: float | None, runs: int) -> str:
    return "n/a" if rate is None else f"{rate:.2f} (n = {runs})"


def plot_curves(records: list[dict[str, Any]], config: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in summarise(records, by=["model", "episodes"], metrics=["klspi_success", "hklspi_success",
                                                                           "klspi_steps", "hklspi_steps"])
            if r["model"] == 1]
    rows.sort(key=lambda r: r["episodes"])
    n = [r["episodes"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for alg, colour in (("klspi", "tab:blue"), ("hklspi", "tab:red")):
        for ax, metric in zip(axes, ("success", "steps"), strict=True):
            mean = [r[f"{alg}_{metric}_mean"] for r in rows]
            lo = [r[f"{alg}_{metric}_lo"] for r in rows]
            hi = [r[f"{alg}_{metric}_hi"] for r in rows]
            ax.plot(n, mean, "o-", color=colour, label=alg.upper())
            ax.fill_between(n, lo, hi, color=colour, alpha=0.2)
    axes[0].set(xlabel="sampling episodes N", ylabel="success rate", title="Fig. 7: success rate (Model 1)", ylim=(0, 1.05))
    axes[1].set(xlabel="sampling episodes N", ylabel="steps to goal", title="Fig. 8: average steps to goal (Model 1)")
    axes[1].axhline(86, color="grey", ls="--", lw=1, label="optimum (86)")
    for ax in axes:
        ax.legend()
        ax.grid(alpha=0.3)
    fig.suptitle(f"{config} settings, 95% intervals")
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", choices=sorted(CONFIGS), default="paper")
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--models", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--episodes", type=int, nargs="+", default=[10, 20, 30])
    parser.add_argument("--figures", action="store_true", help="also N = 1, 2, 5, 15, 25 on Model 1 for Figs. 7-8")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", choices=["process", "ray"], default="process")
    parser.add_argument("--first-seed", type=int, default=0,
                        help="seeds first-seed .. first-seed + runs - 1 (default 0; otherwise the files are suffixed "
                             "_seeds<first>-<last>: fresh seeds for a check out of the sample settings were chosen on)")
    args = parser.parse_args()
    tasks = tasks_for(args.config, args.models, args.episodes, args.runs, args.first_seed)
    curve_episodes = sorted(set(args.episodes) | {1, 2, 5, 15, 25}) if args.figures else []
    if args.figures:
        tasks += [t for t in tasks_for(args.config, [1], curve_episodes, args.runs, args.first_seed)
                  if t["episodes"] not in args.episodes]
    harness.RECORDS.mkdir(parents=True, exist_ok=True)
    harness.RESULTS.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    records = run_sweep(tasks, run_one, harness.RECORDS / f"mountain_car_{args.config}.jsonl", workers=args.workers,
                        backend=args.backend)
    wall = time.perf_counter() - start
    suffix = "" if args.first_seed == 0 else f"_seeds{args.first_seed}-{args.first_seed + args.runs - 1}"
    out = harness.RESULTS / f"mountain_car_tables_{args.config}{suffix}.md"
    write_tables([r for r in records if r["episodes"] in args.episodes], args.config, args.episodes, out, wall)
    if args.figures:
        plot_curves(records, args.config, harness.RESULTS / f"mountain_car_curves_{args.config}{suffix}.png")
    print(f"wrote {out} ({len(records)} runs, {wall:.0f} s)")


if __name__ == "__main__":
    main()

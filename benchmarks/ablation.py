"""What matters in the default HKLSPI on mountain car: one setting changed at a time, against the defaults.

Every variant is ``HKLSPI(env, seed=s, **variant).learn()`` at the default budget (N = 10 collection
episodes from (-0.5, 0)), rolled out once greedily from the start; seeds 0..R-1, the same seeds for every
variant (so the collection of the defaults and a fit-only variant is identical). "flat KLSPI" fits KLSPI on
each default run's own replay buffer (same samples: the hierarchy alone). Runs are resumable records
(``sb3_hapi.experiments.sweep``).

    python -m benchmarks.ablation --runs 50                 # Model 1
    python -m benchmarks.ablation --runs 50 --env MountainCarActionGaussian-HAPI-v0
    python -m benchmarks.ablation --runs 50 --base paper    # the paper's settings, one unstated choice changed

``--base paper`` starts from the paper's settings instead and changes one choice the paper leaves open (eta, the
ridge, the ALD threshold, the re-solve frequency, the dictionary per node), recording how often each run's
collection reached the goal. Writes ``docs/results/ablation_<env>[_paper].md``; records in ``benchmarks/records/``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path
from typing import Any

from benchmarks import harness
from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.experiments.sweep import format_interval, markdown_table, run_sweep, summarise

# The base of the paper ablations: `python -m benchmarks.mountain_car_tables --config paper`. Variant names identify the
# records: keep them fixed (the records of the ridge-1e-6 base, measured on the literal left wall, were retired when
# MountainCar-HAPI-v0 moved to the inelastic wall).
PAPER_SETTINGS = harness.MOUNTAIN_CAR_PAPER
OPTIMUM = 86  # fewest steps from (-0.5, 0): docs/results/mountain_car_optima.md (python -m benchmarks.suite.optima)

#: name -> (what it changes, keyword arguments on top of the defaults). "flat" is KLSPI on the defaults' samples.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "defaults": ("the library defaults", {}),
    "flat": ("no hierarchy: KLSPI fitted on the defaults' own samples", {}),
    "no_selection": ("one tree (selection=None), no model-based choice among candidate trees: the paper's",
                     {"selection": None}),
    "selection_betas": ("candidates beta 0.3 / 0.4 / 0.5 only (no wider-kernel candidate)",
                        {"candidates": [{}, {"beta": 0.4}, {"beta": 0.5}]}),
    "paper_widths": ("kernel widths (0.5, 0.05), the paper's", {"kernel_widths": (0.5, 0.05)}),
    "no_sticky": ("plain epsilon-greedy (sticky_steps=1), the paper's", {"sticky_steps": 1}),
    "every_100": ("online re-solve every 100 steps (resolve_growth=0)", {"resolve_growth": 0.0}),
    "own_dictionary": ("one ALD dictionary per node (shared_features=False), the paper's", {"shared_features": False}),
    "random_init": ("random initial policy per node (node_init='random'), the paper's", {"node_init": "random"}),
    "ridge_1e-6": ("ridge 1e-6 (almost none, as the paper)", {"ridge": 1e-6}),
    "beta_0.2": ("beta 0.2", {"beta": 0.2}),
    "beta_0.4": ("beta 0.4", {"beta": 0.4}),
    "ald_0.01": ("ALD threshold 0.01 (larger dictionary)", {"ald_threshold": 0.01}),
    "narrow_widths": ("kernel widths (0.15, 0.015)", {"kernel_widths": (0.15, 0.015)}),
    "tree_collection": ("collect with the combined policy once a goal was reached (collection_policy='tree')",
                        {"collection_policy": "tree"}),
    "paper_all": ("all of the paper's settings (benchmarks.mountain_car_tables --config paper)", PAPER_SETTINGS),
}


#: The paper's settings with one choice changed that the paper does not state (section IV-B gives gamma, the widths,
#: beta, N_min, epsilon-greedy collection with "a small positive" eta and an online API re-solved "in every time step").
PAPER_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper": ("the paper's settings (eta 0.1, ridge 1e-8, ALD 0.01, re-solve every 50 steps, a dictionary per node)",
              PAPER_SETTINGS),
    "paper_eta_0.2": ("eta 0.2", {**PAPER_SETTINGS, "exploration_rate": 0.2}),
    "paper_eta_0.3": ("eta 0.3", {**PAPER_SETTINGS, "exploration_rate": 0.3}),
    "paper_ridge_1e-6": ("ridge 1e-6", {**PAPER_SETTINGS, "ridge": 1e-6}),
    "paper_ridge_1e-4": ("ridge 1e-4", {**PAPER_SETTINGS, "ridge": 1e-4}),
    "paper_ald_0.05": ("ALD threshold 0.05, the library's (benchmarks.mountain_car_tables --config paper_ald_0.05)",
                       {**PAPER_SETTINGS, "ald_threshold": 0.05}),
    "paper_every_10": ("online re-solve every 10 steps", {**PAPER_SETTINGS, "train_freq": 10}),
    "paper_every_step": ("online re-solve every step, as the paper words it", {**PAPER_SETTINGS, "train_freq": 1}),
    "paper_shared": ("one dictionary for all nodes (shared_features=True)", {**PAPER_SETTINGS, "shared_features": True}),
    "paper_tree": ("beyond the paper: the collection's online API is HAPI, epsilon-greedy on the combined policy once "
                   "a goal was reached, refitted every 250 steps",
                   {**PAPER_SETTINGS, "collection_policy": "tree", "tree_refit_freq": 250}),
}
ALL_VARIANTS = {**VARIANTS, **PAPER_VARIANTS}


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """One run of one variant: learn, roll out from the start, record success, steps, samples and time."""
    harness.one_thread()
    warnings.filterwarnings("ignore")
    kwargs = dict(ALL_VARIANTS[task["variant"]][1])
    model: Any
    model, seconds = harness.learn_hklspi(task["env_id"], task["seed"], **kwargs)
    nodes, samples = len(model.tree or []), int(model.num_timesteps)
    goals = harness.goals_collected(model)
    if task["variant"] == "flat":
        model, seconds = harness.paired_klspi(model, task["env_id"], task["seed"], **harness.flat_kwargs(kwargs))
        nodes = 1
    result = goal_rollout(model, task["env_id"], seed=task["seed"])
    return {"success": bool(result.success), "steps": int(result.steps) if result.success else None,
            "optimal_within_10pct": bool(result.success and result.steps <= 1.1 * OPTIMUM),
            "samples": samples, "seconds": seconds, "nodes": nodes, "goals": goals, "few_goals": goals <= harness.FEW_GOALS}


def report(records: list[dict[str, Any]], env_id: str, runs: int, path: Path, wall: float, command: str,
           workers: int, base_name: str = "defaults") -> None:
    rows = summarise(records, by=["variant"], metrics=["success", "steps", "optimal_within_10pct", "samples", "seconds",
                                                       "nodes", "few_goals"])
    order = {name: i for i, name in enumerate(ALL_VARIANTS)}
    rows.sort(key=lambda r: order[r["variant"]])
    base = next((r for r in rows if r["variant"] == base_name), None)

    def delta(row: dict[str, Any], metric: str, spec: str) -> str:
        if base is None or row is base or row[f"{metric}_n"] == 0:
            return ""
        return f"{row[f'{metric}_mean'] - base[f'{metric}_mean']:+{spec}}"

    columns: dict[str, Any] = {
        "variant": lambda r: f"`{r['variant']}`: {ALL_VARIANTS[r['variant']][0]}",
        "runs": "runs",
        "success [95% CI]": lambda r: format_interval(r, "success", ".2f"),
        f"vs {base_name}": lambda r: delta(r, "success", ".2f"),
        "steps to goal [95% CI]": lambda r: format_interval(r, "steps", ".1f") if r["steps_n"] else "",
        f"vs {base_name} ": lambda r: delta(r, "steps", ".1f"),
        f"runs <= {1.1 * OPTIMUM:.0f} steps": lambda r: f"{r['optimal_within_10pct_mean']:.2f}",
        "env steps": lambda r: f"{r['samples_mean']:,.0f}",
        "fit/learn s": lambda r: f"{r['seconds_mean']:.2f}",
        "nodes": lambda r: f"{r['nodes_mean']:.1f}",
    }
    if any(r["few_goals_n"] for r in rows):  # recorded since the paper-base ablation
        columns[f"collections with <= {harness.FEW_GOALS} goals"] = \
            lambda r: f"{r['few_goals_mean']:.2f}" if r["few_goals_n"] else ""
    table = markdown_table(rows, columns)
    lines = [
        f"# Ablation: HKLSPI on {env_id}, one setting changed at a time"
        + ("" if base_name == "defaults" else f" from the {base_name}'s settings"), "",
        f"Generated by `{command}` (do not edit by hand): {len(records)} runs, seeds 0-{runs - 1} for every variant, "
        f"{sum(r.get('wall_s', 0.0) for r in records) / 60:.1f} min of run time in all (this invocation: {wall:.0f} s on "
        f"{workers} worker process(es); a rerun resumes from the records).", "",
        "Each run: `HKLSPI(env, seed=s, **variant).learn()` at the default budget (10 collection episodes), then one "
        "greedy rollout from (-0.5, 0). Success: Wilson 95% interval; steps: mean over the successful runs with a t "
        f"interval (the proven optimum is {OPTIMUM}); *runs <= {1.1 * OPTIMUM:.0f} steps*: share of all runs within 1.1 "
        "times the optimum. *fit/learn s*: the learn() time (flat: the KLSPI fit on the defaults' samples). "
        + ("Variants that change only the fit (`flat`, `no_selection`, `selection_betas`, `own_dictionary`, `random_init`, "
           "`ridge_1e-6`, `beta_*`) see exactly the defaults' samples, since the collection uses the flat online estimate. "
           "With the default `selection='model'` a changed `beta` or kernel width is the first of the candidate trees. "
           if base_name == "defaults" else "")
        + (f"*collections with <= {harness.FEW_GOALS} goals*: share of the runs whose collection reached the goal at most "
           f"{harness.FEW_GOALS} times." if f"collections with <= {harness.FEW_GOALS} goals" in columns else ""), "",
        table, "",
    ]
    harness.write_report(path, "\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--env", default="MountainCar-HAPI-v0")
    parser.add_argument("--base", choices=["defaults", "paper"], default="defaults",
                        help="vary the library defaults (default) or the paper's settings")
    parser.add_argument("--variants", nargs="+", default=None, choices=list(ALL_VARIANTS),
                        help="a subset of the base's variants (default: all of them)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    variants = args.variants or list(VARIANTS if args.base == "defaults" else PAPER_VARIANTS)
    tasks = [{"variant": v, "env_id": args.env, "seed": s} for s in range(args.runs) for v in variants]
    harness.RECORDS.mkdir(parents=True, exist_ok=True)
    harness.RESULTS.mkdir(parents=True, exist_ok=True)
    name = args.env.split("-")[0].lower() + ("" if args.base == "defaults" else f"_{args.base}")
    start = time.perf_counter()
    records = run_sweep(tasks, run_one, harness.RECORDS / f"ablation_{name}.jsonl", workers=args.workers)
    wall = time.perf_counter() - start
    command = "python -m benchmarks.ablation " + " ".join(
        [f"--runs {args.runs}"] + ([f"--env {args.env}"] if args.env != "MountainCar-HAPI-v0" else [])
        + ([f"--base {args.base}"] if args.base != "defaults" else []))
    report(records, args.env, args.runs, harness.RESULTS / f"ablation_{name}.md", wall, command, args.workers,
                 base_name=args.base if args.base == "defaults" else "paper")
    print(f"wrote {harness.RESULTS / f'ablation_{name}.md'} ({len(records)} runs, {wall:.0f} s)")


if __name__ == "__main__":
    main()

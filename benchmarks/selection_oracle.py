"""Selection oracle: HKLSPI's model-based choice of tree against each fixed candidate and the best one in hindsight.

    python -m benchmarks.selection_oracle --quick                      # under a minute: 2 seeds, N = 3, to a temp dir
    python -m benchmarks.selection_oracle --task MountainCar-HAPI-v0 --episodes 10 --seeds 100   # fits (resumes), report
    python -m benchmarks.selection_oracle --task MountainCar-HAPI-v0 --episodes 10 --seeds 100 --report-only
    python -m benchmarks.selection_oracle --import-records /tmp/oracle/mc10.jsonl --import-commit c0d77f8 \\
        --import-jitter 0.005                                          # parts 2-3 on records made elsewhere

HKLSPI's default fit (``selection="model"``) grows candidate trees from the same samples (the thresholds ``beta`` and a
kernel-width scale of :data:`sb3_hapi.core.config.KERNEL_CANDIDATES`, then the flat fit) and keeps the one whose greedy
policy reaches the goal with the fewest predicted failures, then steps, in a k-NN local-linear model of the samples,
rolled out from the collected episodes' starts and from each start displaced by +-a fraction of the observed range
along each axis (the *start jitter*, :func:`sb3_hapi.core.selection.jittered`). This benchmark measures what the
choice loses against the best candidate of each seed, found by rolling every candidate out in the true env.

1. **Fits**, per seed: ``HKLSPI(make_train_env(task), seed=s, collection_episodes=N, selection_threads=1,
   **<zoo_configs/hklspi.yml's task settings>).learn()``, as ``benchmarks.generality`` fits it (``selection_threads``
   changes the time, not the trees). Every tree the model-based choice compared (the candidates, then the flat fit, in
   the order of ``model.selection_report``) and the batch it compared them on (``model.last_fit.comparison``) are
   pickled to ``benchmarks/records/selection_oracle/<task>_<N>/<seed>.pkl``, and evaluated from the task's evaluation
   starts as ``benchmarks.generality`` evaluates (MountainCar-HAPI-v0: the 21 grid starts, whose optima are known),
   one greedy rollout per start. One JSON line per seed in
   ``benchmarks/records/selection_oracle/<task>_<N>.jsonl``, written by :func:`sb3_hapi.experiments.sweep.run_sweep`:
   a rerun skips the seeds already recorded.
2. **Offline** (no refit, no env): the choice rerun on the pickled trees at each start jitter fraction of ``--jitters``
   and the library's default, with the choice's model, starts (``episode_starts(batch)``) and horizon (the env's
   time limit, at most :data:`sb3_hapi.core.pipeline.SELECTION_HORIZON`). At the library's default the offline choice
   must be the recorded one; the report counts the seeds where it is (a mismatch means the recording used another
   jitter or another choice).
3. **Report**, ``docs/results/selection_oracle.md`` (other tasks or budgets: ``selection_oracle_<task>_<N>.md``): per
   fixed candidate, the recorded choice, each jitter's choice and the oracle (per seed, the candidate with the most
   successful starts, then the fewest mean steps to the goal over them; ties: the first), the success rate with a
   Wilson interval over seeds x starts, the steps to the goal and over the per-start optimum with t intervals over the
   successful rollouts, the seeds with a failed start, and the seeds where the choice is the recorded one / the oracle.

``--quick``: 2 seeds, ``benchmarks.generality``'s quick budget (N = 3 on MountainCar-HAPI-v0) and 5 starts; records and
report under ``--out`` (default: a new temporary directory). ``--import-records FILE`` runs parts 2 and 3 on records of the
same fields (``seed``, ``learn_s``, ``m``, ``cands``) with pickles ``FILE.<seed>.pkl`` beside them.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks import harness
from hapi_envs import register_envs
from sb3_hapi import HierarchyConfig
from sb3_hapi.core.pipeline import SELECTION_HORIZON
from sb3_hapi.core.selection import START_JITTER, TransitionModel, choose, episode_starts, jittered, predicted_steps
from sb3_hapi.core.solver import SampleBatch
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.experiments.compare import evaluate_starts, evaluation_starts
from sb3_hapi.experiments.sweep import load_records, markdown_table, run_sweep, wilson_interval
from sb3_hapi.save_util import atomic_write

Record = dict[str, Any]

ORACLE_RECORDS = harness.RECORDS / "selection_oracle"
DEFAULT_TASK, DEFAULT_EPISODES, DEFAULT_SEEDS = "MountainCar-HAPI-v0", 10, "100"
QUICK_SEEDS = "2"
JITTERS = (0.005, 0.01, 0.02, 0.03, 0.05)
#: The library's start jitter fraction: the choice calls ``jittered`` with its default.
LIBRARY_JITTER = START_JITTER


# ------------------------------------------------------------------------------------ 1. fits
def candidate_record(entry: Mapping[str, Any], rollouts: Sequence[Mapping[str, Any]]) -> Record:
    """A candidate's selection-report entry and its true rollouts, as parallel per-start lists."""
    return {"beta": entry["beta"], "width_scale": entry["width_scale"], "chosen": entry["chosen"],
            "pred_fail": entry["predicted_failures"], "pred_steps": entry["predicted_steps"], "nodes": entry["nodes"],
            "success": [r["success"] for r in rollouts], "steps": [r["steps"] for r in rollouts],
            "optimum": [r["optimum"] for r in rollouts]}


def run_seed(task: Mapping[str, Any], pickle_dir: str) -> Record:
    """One seed: learn HKLSPI, pickle the compared batch and trees, evaluate every candidate from the task's starts."""
    harness.one_thread()
    env_id, seed = task["env_id"], task["seed"]
    kwargs = {**harness.constructor_kwargs(env_id, "hklspi"), "selection_threads": 1}
    model, learn_s = harness.learn_hklspi(lambda: harness.make_train_env(env_id), seed,
                                          collection_episodes=task["episodes"], **kwargs)
    final = harness.compared_candidates(model, seed)
    report = model.selection_report or []
    env = harness.make_task_eval_env(env_id)
    starts = evaluation_starts(env_id, task["starts"])
    cands = [candidate_record(entry, evaluate_starts(harness.TreePolicy(tree), env, starts))
             for tree, entry in zip(final.trees, report, strict=True)]
    env.close()
    atomic_write(Path(pickle_dir) / f"{seed}.pkl",
                 lambda handle: pickle.dump({"batch": final.batch, "trees": final.trees}, handle))
    return {"learn_s": learn_s, "m": len(final.batch), "horizon": final.horizon, "n_actions": int(model.action_space.n),  # type: ignore[attr-defined]
            "model_neighbours": model.hierarchy.model_neighbours, "jitter": LIBRARY_JITTER, "commit": harness.git_commit(),
            "cands": cands}


# ------------------------------------------------------------------------------------ records
def selection_horizon(env_id: str) -> int:
    """The model rollouts' horizon ``learn`` gives the choice: the env's time limit, at most ``SELECTION_HORIZON``."""
    register_envs()
    steps = gym.spec(env_id).max_episode_steps
    if steps is None:
        raise ValueError(f"{env_id} has no time limit: the records do not say the choice's horizon")
    return min(int(steps), SELECTION_HORIZON)


def native_records(records_path: Path, pickle_dir: Path, task: Mapping[str, Any],
                   seeds: Sequence[int]) -> tuple[list[Record], list[Record]]:
    """``(ok, failed)`` records of ``seeds`` with the task's settings, each ok one with its ``pickle`` path."""
    wanted = set(seeds)
    mine = [r for r in load_records(records_path) if r["seed"] in wanted
            and all(r.get(key) == task[key] for key in ("env_id", "episodes", "starts"))]
    ok = [{**r, "pickle": str(pickle_dir / f"{r['seed']}.pkl")} for r in mine if r["status"] == "ok"]
    return sorted(ok, key=lambda r: r["seed"]), [r for r in mine if r["status"] != "ok"]


def imported_records(path: Path, env_id: str, episodes: int, seeds: Sequence[int], commit: str | None,
                     jitter: float | None) -> list[Record]:
    """Records of ``seeds`` from a JSONL file of ``{seed, learn_s, m, cands}`` lines, pickles at ``<path>.<seed>.pkl``.

    What those lines do not hold is filled in from the library (horizon, neighbours) and the env (actions).
    """
    env = harness.make_train_env(env_id)
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    env.close()
    filled = {"env_id": env_id, "episodes": episodes, "status": "ok", "horizon": selection_horizon(env_id),
              "n_actions": n_actions, "model_neighbours": HierarchyConfig().model_neighbours,
              "commit": commit or "unknown", "jitter": jitter}
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    wanted = set(seeds)
    return sorted(({**filled, "starts": len(row["cands"][0]["success"]), **row, "pickle": f"{path}.{row['seed']}.pkl"}
                   for row in rows if row["seed"] in wanted), key=lambda r: r["seed"])


# ------------------------------------------------------------------------------------ 2. offline choice
def model_choices(batch: SampleBatch, trees: Sequence[DecompositionTree], n_actions: int, horizon: int,
                  neighbours: int, fractions: Sequence[float]) -> list[int]:
    """The candidate the model-based choice keeps at each start jitter fraction: its k-NN model and rollouts, rebuilt
    from :mod:`sb3_hapi.core.selection` (the library's choice fits one model and rolls out at ``START_JITTER``)."""
    starts = episode_starts(batch)
    span = batch.obs.max(axis=0) - batch.obs.min(axis=0)
    span = np.where(span > 0, span, 1.0)
    model = TransitionModel.fit(batch, n_actions, 1.0 / span, neighbours)
    policies = [tree.predict for tree in trees]
    return [choose(predicted_steps(model, policies, jittered(starts, span, fraction), horizon)[0], horizon)
            for fraction in fractions]


def offline_choices(records: Sequence[Mapping[str, Any]], fractions: Sequence[float]) -> dict[float, list[int]]:
    """Per jitter fraction, the offline choice on each record's pickled batch and trees (in record order)."""
    choices: dict[float, list[int]] = {fraction: [] for fraction in fractions}
    begin = time.perf_counter()
    for done, record in enumerate(records, 1):
        with open(record["pickle"], "rb") as handle:
            saved = pickle.load(handle)
        picks = model_choices(saved["batch"], saved["trees"], record["n_actions"], record["horizon"],
                              record["model_neighbours"], fractions)
        for fraction, pick in zip(fractions, picks, strict=True):
            choices[fraction].append(pick)
        if done % 10 == 0 or done == len(records):
            print(f"offline choice: {done}/{len(records)} seeds, {time.perf_counter() - begin:.0f} s", flush=True)
    return choices


# ------------------------------------------------------------------------------------ 3. summaries
def recorded_pick(record: Mapping[str, Any]) -> int:
    """The index of the candidate the fit kept."""
    return next(i for i, cand in enumerate(record["cands"]) if cand["chosen"])


def _reached_steps(cand: Mapping[str, Any]) -> list[int]:
    return [steps for steps, success in zip(cand["steps"], cand["success"], strict=True) if success]


def oracle_pick(record: Mapping[str, Any]) -> int:
    """The best candidate in hindsight: the most successful starts, then the fewest mean steps; ties: the first."""
    def score(i: int) -> tuple[int, float, int]:
        reached = _reached_steps(record["cands"][i])
        return -len(reached), float(np.mean(reached)) if reached else math.inf, i

    return min(range(len(record["cands"])), key=score)


def candidate_label(cand: Mapping[str, Any]) -> str:
    """``"beta 0.4"``, ``"beta 0.3, widths x 1.25"`` or ``"flat fit (KLSPI)"``."""
    if cand["beta"] is None:
        return "flat fit (KLSPI)"
    widths = f", widths x {cand['width_scale']:g}" if cand["width_scale"] != 1.0 else ""
    return f"beta {cand['beta']:g}{widths}"


def summary_row(name: str, records: Sequence[Mapping[str, Any]], picks: Sequence[int]) -> Record:
    """Success, steps to goal and over the optimum, failing seeds and agreement of one candidate per record.

    Steps over the optimum are ``None`` unless every successful start has a known optimum.
    """
    chosen = [r["cands"][i] for r, i in zip(records, picks, strict=True)]
    successes = [bool(s) for cand in chosen for s in cand["success"]]
    reached = [(steps, optimum) for cand in chosen
               for steps, optimum, success in zip(cand["steps"], cand["optimum"], cand["success"], strict=True) if success]
    known = reached and all(optimum is not None for _, optimum in reached)
    lo, hi = wilson_interval(sum(successes), len(successes))
    steps, steps_lo, steps_hi = harness.mean_interval([float(steps) for steps, _ in reached])
    over, over_lo, over_hi = harness.mean_interval([steps - optimum for steps, optimum in reached] if known else [])
    return {"choice": name, "seeds": len(records), "episodes": len(successes), "successes": sum(successes),
            "success": sum(successes) / len(successes) if successes else math.nan, "success_lo": lo, "success_hi": hi,
            "steps": steps, "steps_lo": steps_lo, "steps_hi": steps_hi, "over": over, "over_lo": over_lo,
            "over_hi": over_hi, "failing_seeds": sum(not all(cand["success"]) for cand in chosen),
            "same_as_recorded": sum(i == recorded_pick(r) for r, i in zip(records, picks, strict=True)),
            "same_as_oracle": sum(i == oracle_pick(r) for r, i in zip(records, picks, strict=True))}


def jitter_label(fraction: float, recorded: float | None = None) -> str:
    notes = [note for note, value in (("library default", LIBRARY_JITTER), ("recorded with", recorded)) if fraction == value]
    return f"model-based choice, jitter {fraction:g}" + (f" ({', '.join(notes)})" if notes else "")


def summary_rows(records: Sequence[Mapping[str, Any]], choices: Mapping[float, Sequence[int]]) -> list[Record]:
    """The report's rows: each candidate fixed, the recorded choice, each jitter's choice, the oracle."""
    labels = [candidate_label(cand) for cand in records[0]["cands"]]
    if any([candidate_label(cand) for cand in r["cands"]] != labels for r in records):
        raise ValueError("the records do not all hold the same candidates")
    rows = [summary_row(f"fixed: {label}", records, [i] * len(records)) for i, label in enumerate(labels)]
    rows.append(summary_row("model-based choice as recorded", records, [recorded_pick(r) for r in records]))
    recorded = recorded_jitter(records)
    rows += [summary_row(jitter_label(fraction, recorded), records, picks) for fraction, picks in sorted(choices.items())]
    rows.append(summary_row("oracle (best candidate per seed)", records, [oracle_pick(r) for r in records]))
    return rows


COLUMNS: dict[str, str | Callable[[Mapping[str, Any]], Any]] = {
    "choice": "choice",
    "seeds x starts": lambda r: f"{r['seeds']} x {r['episodes'] // max(r['seeds'], 1)}",
    "success [95% CI]": lambda r: harness.interval_text(r["success"], r["success_lo"], r["success_hi"], ".3f"),
    "steps to goal [95% CI]": lambda r: harness.interval_text(r["steps"], r["steps_lo"], r["steps_hi"], ".1f"),
    "steps over optimum [95% CI]": lambda r: harness.interval_text(r["over"], r["over_lo"], r["over_hi"], ".2f"),
    "seeds with a failure": "failing_seeds",
    "same as recorded": lambda r: f"{r['same_as_recorded']}/{r['seeds']}",
    "same as oracle": lambda r: f"{r['same_as_oracle']}/{r['seeds']}",
}


def recorded_jitter(records: Sequence[Mapping[str, Any]]) -> float | None:
    """The start jitter the records were made with (``None`` if unknown or mixed)."""
    values = {r.get("jitter") for r in records}
    value = values.pop() if len(values) == 1 else None
    return None if value is None else float(value)


def agreement_line(records: Sequence[Mapping[str, Any]], choices: Mapping[float, Sequence[int]]) -> str:
    """Whether the offline choice at the records' jitter is the recorded one, seed by seed."""
    jitter = recorded_jitter(records)
    if jitter is None or jitter not in choices:
        return "The records' start jitter is unknown or mixed, so the offline choice is not checked against them."
    recorded = [recorded_pick(r) for r in records]
    differ = [r["seed"] for r, pick, kept in zip(records, choices[jitter], recorded, strict=True) if pick != kept]
    line = (f"At the start jitter the records were made with ({jitter:g}) the offline choice is the recorded one on "
            f"{len(records) - len(differ)} of {len(records)} seeds")
    return line + (f"; it differs on seeds {', '.join(map(str, differ))}." if differ else ".")


def _distinct(records: Sequence[Mapping[str, Any]], key: str) -> str:
    return ", ".join(sorted({"unknown" if r.get(key) is None else f"{r[key]:g}" if isinstance(r[key], float)
                             else str(r[key]) for r in records}))


def report(records: Sequence[Mapping[str, Any]], failed: Sequence[Mapping[str, Any]],
           choices: Mapping[float, Sequence[int]], path: Path, source: str, command: str, fit_command: str) -> Path:
    """Write the markdown report to ``path`` and return it; ``fit_command`` makes such records with this benchmark."""
    first = records[0]
    learn_s = [float(r["learn_s"]) for r in records]
    lines = [
        f"# Selection oracle: the model-based choice of tree on {first['env_id']} at N = {first['episodes']}", "",
        f"Records: {source}, {len(records)} seeds (seeds {records[0]['seed']} to {records[-1]['seed']}) x "
        f"{first['starts']} evaluation starts, recorded at commit {_distinct(records, 'commit')} with the start jitter "
        f"{_distinct(records, 'jitter')}; model horizon {_distinct(records, 'horizon')} steps, "
        f"{_distinct(records, 'model_neighbours')} neighbours; mean learn wall time {np.mean(learn_s):.1f} s per seed. "
        f"This file rendered by `{command}` (do not edit by hand); records of this kind come from `{fit_command}` "
        "(resumable; the report follows from the records and pickles).", "",
        "## What this measures", "",
        "HKLSPI fits several candidate trees on the same samples (the thresholds beta and a kernel-width scale, then "
        "the flat fit) and keeps one by a model-based choice: each candidate's greedy policy is rolled out in a k-NN "
        "local-linear model of the collected transitions from the collected episodes' starts, each also displaced by "
        "+-the start jitter fraction of the observed range along each axis, and the candidate with the fewest "
        "predicted failures, then the fewest predicted steps, is kept. Here every candidate of every seed is also "
        "rolled out in the true env from the task's evaluation starts, so that the choice can be compared with fixing "
        "one candidate on every seed and with the oracle, the best candidate of each seed in hindsight (the most "
        "successful starts, then the fewest mean steps to the goal). The jitter rows rerun the choice offline on the "
        "pickled trees (`benchmarks/selection_oracle.py`, part 2) with only the jitter fraction changed; nothing is "
        "refitted, so every row scores choices among the same trees.", "",
        "## Check", "", agreement_line(records, choices), "",
        "## Results", "", markdown_table(summary_rows(records, choices), COLUMNS),
        "Success: the rate over all seeds x starts, Wilson 95% interval (the starts of one seed share a policy, so "
        "this is narrower than an interval over seeds). Steps to goal and steps over the per-start optimum: means "
        "over the successful rollouts, Student t 95% intervals (\"-\" where the starts have no known optimum). "
        "*Seeds with a failure*: seeds whose choice fails from at least one start. *Same as recorded / oracle*: "
        "seeds whose choice is the candidate the fit kept / the oracle's.",
    ]
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- seed {r['seed']}: {str(r.get('error', ''))[:200]}" for r in failed]
    return harness.write_report(path, "\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------ command line
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=list(harness.TASKS), default=DEFAULT_TASK)
    parser.add_argument("--episodes", type=int, help=f"collection episodes N (default {DEFAULT_EPISODES}; --quick: "
                                                      "benchmarks.generality's quick budget)")
    parser.add_argument("--seeds", help=f"a count (seeds 0 to count - 1) or a range A-B (default {DEFAULT_SEEDS}; "
                                        f"--quick: {QUICK_SEEDS})")
    parser.add_argument("--starts", type=int, help=f"evaluation starts (default: the task's; --quick: {harness.QUICK_STARTS})")
    parser.add_argument("--jitters", type=float, nargs="+", default=list(JITTERS),
                        help="start jitter fractions of the offline choice (the library's default is always added)")
    parser.add_argument("--workers", type=int, default=1, help="parallel fits (default 1)")
    parser.add_argument("--report-only", action="store_true", help="parts 2-3 only: the offline choice and the report")
    parser.add_argument("--import-records", type=Path, metavar="FILE",
                        help="parts 2-3 on FILE's records (pickles FILE.<seed>.pkl) instead of this benchmark's")
    parser.add_argument("--import-commit", help="the commit the imported records were made at (for the report)")
    parser.add_argument("--import-jitter", type=float, help="the start jitter the imported records were made with")
    parser.add_argument("--records", type=Path, help="records directory (default benchmarks/records/selection_oracle; "
                                                     "--quick: <out>/records)")
    parser.add_argument("--out", type=Path, help="report directory (default docs/results; --quick: a new temp dir)")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 2 seeds, N = 3, 5 starts, to a temp dir")
    return parser.parse_args(argv)


def report_name(task: str, episodes: int, seeds: Sequence[int] = ()) -> str:
    """``selection_oracle.md`` for the default task and budget, else named by them; seeds not from 0 add their range."""
    default = (task, episodes) == (DEFAULT_TASK, DEFAULT_EPISODES)
    stem = "selection_oracle" if default else f"selection_oracle_{task}_{episodes}"
    return stem + (f"_seeds{min(seeds)}-{max(seeds)}" if seeds and min(seeds) > 0 else "") + ".md"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    command = harness.command_line("selection_oracle", argv)
    episodes = args.episodes or (harness.QUICK_EPISODES[args.task] if args.quick else DEFAULT_EPISODES)
    seeds = harness.parse_seeds(args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS))
    out = args.out or (Path(tempfile.mkdtemp(prefix="selection_oracle_")) if args.quick else harness.RESULTS)
    fractions = sorted({*args.jitters, LIBRARY_JITTER})
    if args.import_records is not None:
        records = imported_records(args.import_records, args.task, episodes, seeds, args.import_commit,
                                   args.import_jitter)
        failed: list[Record] = []
        source = f"imported from `{args.import_records}`"
    else:
        records_dir = args.records or (out / "records" if args.quick else ORACLE_RECORDS)
        name = f"{args.task}_{episodes}"
        records_path, pickle_dir = records_dir / f"{name}.jsonl", records_dir / name
        task = {"env_id": args.task, "episodes": episodes,
                "starts": args.starts or (harness.QUICK_STARTS if args.quick else harness.TASKS[args.task].starts)}
        if not args.report_only:
            run_sweep([{**task, "seed": seed} for seed in seeds], partial(run_seed, pickle_dir=str(pickle_dir)),
                      records_path, workers=args.workers)
        records, failed = native_records(records_path, pickle_dir, task, seeds)
        source = f"`{harness.relative(records_path)}`"
    if not records:
        raise SystemExit("no records to report on")
    jitter = recorded_jitter(records)
    choices = offline_choices(records, sorted({*fractions, *([] if jitter is None else [jitter])}))
    print(agreement_line(records, choices))
    fit_command = (f"python -m benchmarks.selection_oracle --task {args.task} --episodes {episodes} --seeds "
                   f"{args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)}")
    path = report(records, failed, choices, out / report_name(args.task, episodes, seeds), source, command, fit_command)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

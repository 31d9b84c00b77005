"""Selection oracle: HKLSPI's model-based choice of tree against each fixed candidate and the best one in hindsight.

    python benchmarks/selection_oracle.py --quick                      # under a minute: 2 seeds, N = 3, to a temp dir
    python benchmarks/selection_oracle.py --task MountainCar-HAPI-v0 --episodes 10 --seeds 100   # fits (resumes), report
    python benchmarks/selection_oracle.py --task MountainCar-HAPI-v0 --episodes 10 --seeds 100 --report-only
    python benchmarks/selection_oracle.py --import-records /tmp/oracle/mc10.jsonl --import-commit c0d77f8 \\
        --import-jitter 0.005                                          # parts 2-3 on records made elsewhere

HKLSPI's default fit (``selection="model"``) grows candidate trees from the same samples (the thresholds ``beta`` and a
kernel-width scale of :data:`sb3_hapi.core.config.KERNEL_CANDIDATES`, then the flat fit) and keeps the one whose greedy
policy reaches the goal with the fewest predicted failures, then steps, in a k-NN local-linear model of the samples,
rolled out from the collected episodes' starts and from each start displaced by +-a fraction of the observed range
along each axis (the *start jitter*, :func:`sb3_hapi.core.selection.jittered`). This benchmark measures what the
choice loses against the best candidate of each seed, found by rolling every candidate out in the true env.

1. **Fits**, per seed: ``HKLSPI(make_train_env(task), seed=s, collection_episodes=N, selection_threads=1,
   **<zoo_configs/hklspi.yml's task settings>).learn()``, as benchmarks/generality.py fits it (``selection_threads``
   changes the time, not the trees). Every tree :func:`sb3_hapi.core.pipeline.select_tree` compares (the candidates,
   then the flat fit, in the order of ``model.selection_report``) is captured with the batch it compared them on
   (:func:`capture_comparisons`), pickled to ``benchmarks/records/selection_oracle/<task>_<N>/<seed>.pkl``, and
   evaluated from the task's evaluation starts as generality.py evaluates (MountainCar-HAPI-v0: the 21 grid starts,
   whose optima are known), one greedy rollout per start. One JSON line per seed in
   ``benchmarks/records/selection_oracle/<task>_<N>.jsonl``, written by :func:`sb3_hapi.experiments.sweep.run_sweep`:
   a rerun skips the seeds already recorded.
2. **Offline** (no refit, no env): the choice rerun on the pickled trees at each start jitter fraction of ``--jitters``
   and the library's default, with ``select_tree``'s model, starts (``episode_starts(batch)``) and horizon (the env's
   time limit, at most ``pipeline.SELECTION_HORIZON``). At the library's default the offline choice must be the
   recorded one; the report counts the seeds where it is (a mismatch means the recording used another jitter or
   another ``select_tree``).
3. **Report**, ``docs/results/selection_oracle.md`` (other tasks or budgets: ``selection_oracle_<task>_<N>.md``): per
   fixed candidate, the recorded choice, each jitter's choice and the oracle (per seed, the candidate with the most
   successful starts, then the fewest mean steps to the goal over them; ties: the first), the success rate with a
   Wilson interval over seeds x starts, the steps to the goal and over the per-start optimum with t intervals over the
   successful rollouts, the seeds with a failed start, and the seeds where the choice is the recorded one / the oracle.

``--quick``: 2 seeds, generality.py's quick budget (N = 3 on MountainCar-HAPI-v0) and 5 starts; records and report
under ``--out`` (default: a new temporary directory). ``--import-records FILE`` runs parts 2 and 3 on records of the
same fields (``seed``, ``learn_s``, ``m``, ``cands``) with pickles ``FILE.<seed>.pkl`` beside them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import pickle
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "envs"), str(ROOT / "benchmarks")]  # benchmarks/: generality

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from generality import QUICK_EPISODES, QUICK_STARTS, TASKS, constructor_kwargs, make_task_eval_env, make_train_env  # noqa: E402

import sb3_hapi.core.pipeline as pipeline  # noqa: E402
from hapi_envs import register_envs  # noqa: E402
from sb3_hapi.core.config import HierarchyConfig  # noqa: E402
from sb3_hapi.core.selection import (  # noqa: E402
    START_JITTER,
    TransitionModel,
    choose,
    episode_starts,
    jittered,
    predicted_steps,
)
from sb3_hapi.core.solver import SampleBatch  # noqa: E402
from sb3_hapi.core.tree import DecompositionTree  # noqa: E402
from sb3_hapi.experiments.starts import evaluate_starts, evaluation_starts  # noqa: E402
from sb3_hapi.experiments.sweep import load_records, markdown_table, run_sweep, t_interval, wilson_interval  # noqa: E402
from sb3_hapi.save_util import atomic_write, write_text_atomic  # noqa: E402

Record = dict[str, Any]

RECORDS = ROOT / "benchmarks" / "records" / "selection_oracle"
OUT = ROOT / "docs" / "results"
DEFAULT_TASK, DEFAULT_EPISODES, DEFAULT_SEEDS = "MountainCar-HAPI-v0", 10, "100"
QUICK_SEEDS = "2"
JITTERS = (0.005, 0.01, 0.02, 0.03, 0.05)
#: The library's start jitter fraction: ``select_tree`` calls ``jittered`` with its default.
LIBRARY_JITTER = START_JITTER


# ------------------------------------------------------------------------------------ 1. fits
@dataclass(frozen=True)
class Comparison:
    """One call of ``select_tree``: the batch and candidate trees it compared, its settings and its result."""

    batch: SampleBatch
    trees: list[DecompositionTree]
    n_actions: int
    horizon: int
    neighbours: int
    chosen: int
    report: list[dict[str, Any]]


@contextlib.contextmanager
def capture_comparisons() -> Iterator[list[Comparison]]:
    """Record every call of :func:`sb3_hapi.core.pipeline.select_tree` inside the ``with`` block; restored on exit.

    :class:`~sb3_hapi.core.pipeline.FitResult` keeps only the chosen tree, so the candidates are taken where
    ``choose_tree`` hands them to ``select_tree`` (a module attribute it looks up at each call).
    """
    comparisons: list[Comparison] = []
    original = pipeline.select_tree

    def recording(batch: SampleBatch, trees: list[DecompositionTree], config: HierarchyConfig, n_actions: int,
                  horizon: int, timings: dict[str, float] | None = None,
                  starts: np.ndarray | None = None) -> tuple[int, list[dict[str, Any]]]:
        chosen, report = original(batch, trees, config, n_actions, horizon, timings, starts)
        comparisons.append(Comparison(batch, list(trees), n_actions, horizon, config.model_neighbours, chosen, report))
        return chosen, report

    pipeline.select_tree = recording
    try:
        yield comparisons
    finally:
        pipeline.select_tree = original


class TreePolicy:
    """``predict`` of one candidate tree on a raw observation, on float64 rows as :class:`~sb3_hapi.HAPIPolicy` acts."""

    def __init__(self, tree: DecompositionTree):
        self.tree = tree

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[int, None]:
        return int(self.tree.predict(np.asarray(obs, dtype=np.float64).reshape(1, -1))[0]), None


def candidate_record(entry: Mapping[str, Any], rollouts: Sequence[Mapping[str, Any]]) -> Record:
    """A candidate's selection-report entry and its true rollouts, as parallel per-start lists."""
    return {"beta": entry["beta"], "width_scale": entry["width_scale"], "chosen": entry["chosen"],
            "pred_fail": entry["predicted_failures"], "pred_steps": entry["predicted_steps"], "nodes": entry["nodes"],
            "success": [r["success"] for r in rollouts], "steps": [r["steps"] for r in rollouts],
            "optimum": [r["optimum"] for r in rollouts]}


def git_commit() -> str:
    """``git describe --always --dirty`` of the checkout ("unknown" outside git)."""
    result = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True,
                            check=False)
    return result.stdout.strip() or "unknown"


def run_seed(task: Mapping[str, Any], pickle_dir: str) -> Record:
    """One seed: learn HKLSPI, pickle the compared batch and trees, evaluate every candidate from the task's starts."""
    import torch

    from sb3_hapi import HKLSPI

    torch.set_num_threads(1)
    env_id, seed = task["env_id"], task["seed"]
    kwargs = {**constructor_kwargs(env_id, "hklspi"), "selection_threads": 1}
    begin = time.perf_counter()
    with capture_comparisons() as comparisons:
        model = HKLSPI(make_train_env(env_id), seed=seed, collection_episodes=task["episodes"], **kwargs).learn()
    learn_s = time.perf_counter() - begin
    if not comparisons:
        raise RuntimeError(f"no model-based choice ran for seed {seed}: fewer than {pipeline.MIN_MODEL_GOALS} goals "
                           "were collected, so one tree was fitted")
    final = comparisons[-1]  # the final fit (an evaluation callback's refits would come before it)
    if model.tree is not final.trees[final.chosen] and len(final.batch) <= pipeline.SELECTION_MAX_SAMPLES:
        raise RuntimeError("the learned tree is not the chosen candidate captured from select_tree")
    env = make_task_eval_env(env_id)
    starts = evaluation_starts(env_id, task["starts"])
    cands = [candidate_record(entry, evaluate_starts(TreePolicy(tree), env, starts))
             for tree, entry in zip(final.trees, final.report, strict=True)]
    env.close()
    atomic_write(Path(pickle_dir) / f"{seed}.pkl",
                 lambda handle: pickle.dump({"batch": final.batch, "trees": final.trees}, handle))
    return {"learn_s": learn_s, "m": len(final.batch), "horizon": final.horizon, "n_actions": final.n_actions,
            "model_neighbours": final.neighbours, "jitter": LIBRARY_JITTER, "commit": git_commit(), "cands": cands}


# ------------------------------------------------------------------------------------ records
def parse_seeds(text: str) -> list[int]:
    """``"100"``: seeds 0 to 99 (generality.py's ``--seeds``); ``"20-39"``: seeds 20 to 39."""
    if "-" in text:
        first, last = (int(part) for part in text.split("-", 1))
        return list(range(first, last + 1))
    return list(range(int(text)))


def selection_horizon(env_id: str) -> int:
    """The model rollouts' horizon ``learn`` gives the choice: the env's time limit, at most ``SELECTION_HORIZON``."""
    from sb3_hapi.base import DEFAULT_EPISODE_STEPS

    register_envs()
    steps = gym.spec(env_id).max_episode_steps
    return min(int(steps or DEFAULT_EPISODE_STEPS), pipeline.SELECTION_HORIZON)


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
    env = make_train_env(env_id)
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
    """The candidate ``select_tree`` keeps at each start jitter fraction: its k-NN model and rollouts, rebuilt."""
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


def _mean_interval(values: Sequence[float]) -> tuple[float | None, float, float]:
    if not values:
        return None, math.nan, math.nan
    lo, hi = t_interval(values)
    return float(np.mean(values)), lo, hi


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
    steps, steps_lo, steps_hi = _mean_interval([float(steps) for steps, _ in reached])
    over, over_lo, over_hi = _mean_interval([steps - optimum for steps, optimum in reached] if known else [])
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


def _format(mean: float | None, lo: float, hi: float, spec: str) -> str:
    if mean is None:
        return "-"
    return f"{mean:{spec}}" if math.isnan(lo) else f"{mean:{spec}} [{lo:{spec}}, {hi:{spec}}]"


COLUMNS: dict[str, str | Callable[[Mapping[str, Any]], Any]] = {
    "choice": "choice",
    "seeds x starts": lambda r: f"{r['seeds']} x {r['episodes'] // max(r['seeds'], 1)}",
    "success [95% CI]": lambda r: _format(r["success"], r["success_lo"], r["success_hi"], ".3f"),
    "steps to goal [95% CI]": lambda r: _format(r["steps"], r["steps_lo"], r["steps_hi"], ".1f"),
    "steps over optimum [95% CI]": lambda r: _format(r["over"], r["over_lo"], r["over_hi"], ".2f"),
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
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


# ------------------------------------------------------------------------------------ command line
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=list(TASKS), default=DEFAULT_TASK)
    parser.add_argument("--episodes", type=int, help=f"collection episodes N (default {DEFAULT_EPISODES}; --quick: "
                                                      "generality.py's quick budget)")
    parser.add_argument("--seeds", help=f"a count (seeds 0 to count - 1) or a range A-B (default {DEFAULT_SEEDS}; "
                                        f"--quick: {QUICK_SEEDS})")
    parser.add_argument("--starts", type=int, help=f"evaluation starts (default: the task's; --quick: {QUICK_STARTS})")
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
    command = "python benchmarks/selection_oracle.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    episodes = args.episodes or (QUICK_EPISODES[args.task] if args.quick else DEFAULT_EPISODES)
    seeds = parse_seeds(args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS))
    out = args.out or (Path(tempfile.mkdtemp(prefix="selection_oracle_")) if args.quick else OUT)
    fractions = sorted({*args.jitters, LIBRARY_JITTER})
    if args.import_records is not None:
        records = imported_records(args.import_records, args.task, episodes, seeds, args.import_commit,
                                   args.import_jitter)
        failed: list[Record] = []
        source = f"imported from `{args.import_records}`"
    else:
        records_dir = args.records or (out / "records" if args.quick else RECORDS)
        name = f"{args.task}_{episodes}"
        records_path, pickle_dir = records_dir / f"{name}.jsonl", records_dir / name
        task = {"env_id": args.task, "episodes": episodes,
                "starts": args.starts or (QUICK_STARTS if args.quick else TASKS[args.task].starts)}
        if not args.report_only:
            run_sweep([{**task, "seed": seed} for seed in seeds], partial(run_seed, pickle_dir=str(pickle_dir)),
                      records_path, workers=args.workers)
        records, failed = native_records(records_path, pickle_dir, task, seeds)
        source = f"`{records_path.relative_to(ROOT) if records_path.is_relative_to(ROOT) else records_path}`"
    if not records:
        raise SystemExit("no records to report on")
    jitter = recorded_jitter(records)
    choices = offline_choices(records, sorted({*fractions, *([] if jitter is None else [jitter])}))
    print(agreement_line(records, choices))
    fit_command = (f"python benchmarks/selection_oracle.py --task {args.task} --episodes {episodes} --seeds "
                   f"{args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)}")
    path = report(records, failed, choices, out / report_name(args.task, episodes, seeds), source, command, fit_command)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

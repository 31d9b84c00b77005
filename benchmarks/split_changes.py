"""What each split of Algorithm 1 changes: the evidence behind ``split_tolerance`` (issue 14).

    python -m benchmarks.split_changes              # the 2-D car at N = 10 (8 seeds), the 3-D car at N = 20 (1 seed)
    python -m benchmarks.split_changes --task MountainCar-HAPI-v0 --episodes 10 --seeds 8
    python -m benchmarks.split_changes --report-only

Per seed: ``HKLSPI(make_train_env(task), seed=s, collection_episodes=N, split_tolerance=0.0, selection_threads=1,
**<zoo_configs/hklspi.yml's task settings>).learn()`` (the paper's stopping rule), with every candidate tree of the
model-based choice (``model.last_fit.comparison``). For each candidate:

- each node's ``changed_actions``: the fraction of its samples ``D_i`` whose greedy action differs from its parent's
  (the quantity ``split_tolerance`` thresholds), and how many nodes fall below 0.5%, 1% and 2%;
- each *prefix* of the tree (its first j nodes, the j-th acting wherever no earlier node does) rolled out greedily on
  the env's own vectorised dynamics from the task's evaluation starts (``benchmarks.generality``'s), all starts in
  lockstep, so that a prefix's success and steps show whether the nodes after it helped; the whole tree is also
  rolled out in the env itself, as a check of the lockstep rollouts.

Records: ``benchmarks/records/split_changes/<task>_<N>.jsonl`` (one line per seed, resumable). Report:
``docs/results/split_changes.md`` (all the recorded tasks).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import harness
from hapi_envs.mountain_car import mountain_car_terminal, mountain_car_transition
from hapi_envs.mountain_car3d import mountain_car3d_terminal, mountain_car3d_transition
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.experiments.compare import evaluate_starts, evaluation_starts
from sb3_hapi.experiments.sweep import load_records, markdown_table, run_sweep

SPLIT_RECORDS = harness.RECORDS / "split_changes"
OUT = harness.RESULTS / "split_changes.md"
DEFAULT_RUNS = (("MountainCar-HAPI-v0", 10, 8, 21), ("MountainCar3D-HAPI-v0", 20, 1, 20))
LEVELS = (0.005, 0.01, 0.02)
Record = dict[str, Any]


def prefix(tree: DecompositionTree, length: int) -> DecompositionTree:
    """The tree's first ``length`` nodes, the last of them acting wherever no earlier node does (Algorithm 2)."""
    nodes = [dataclasses.replace(node) for node in tree.nodes[:length]]
    nodes[-1].threshold = -np.inf
    return DecompositionTree(nodes)


def prefix_lengths(n: int) -> list[int]:
    """Every prefix up to 16 nodes; beyond, 1-8 and every fourth, and the whole tree."""
    return list(range(1, n + 1)) if n <= 16 else sorted({*range(1, 9), *range(9, n + 1, 4), n})


def lockstep_rollouts(tree: DecompositionTree, env: Any, starts: Sequence[Any]) -> list[tuple[bool, int]]:
    """``(success, steps)`` of the tree's greedy policy from every start at once, on the env's vectorised dynamics.

    The same rollouts as the env's (the policy sees the float32 observations), without a Python step per start.
    """
    base, params = env.unwrapped, env.unwrapped.params
    states = []
    for start in starts:
        env.reset(seed=start.seed, options=start.options)
        states.append(np.array(base.state, dtype=np.float64))
    state = np.stack(states)
    if state.shape[1] == 2:
        def step(s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            p, v = mountain_car_transition(s[:, 0], s[:, 1], a, params)
            return np.column_stack([p, v]), mountain_car_terminal(p, params)
    else:
        def step(s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            nxt = mountain_car3d_transition(s, a, params)
            return nxt, mountain_car3d_terminal(nxt, params)
    steps = np.zeros(len(state), dtype=np.int64)
    done = np.zeros(len(state), dtype=bool)
    for t in range(1, int(env.spec.max_episode_steps) + 1):
        live = np.flatnonzero(~done)
        if not live.size:
            break
        actions = tree.predict(state[live].astype(np.float32).astype(np.float64))
        state[live], goal = step(state[live], actions)
        steps[live] = t
        done[live[goal]] = True
    return [(bool(d), int(n)) for d, n in zip(done, steps, strict=True)]


def run_seed(task: Mapping[str, Any]) -> Record:
    """One seed: learn at split_tolerance=0, then every candidate's node changes and prefixes' true rollouts."""
    harness.one_thread()
    env_id, seed = task["env_id"], task["seed"]
    kwargs = {**harness.constructor_kwargs(env_id, "hklspi"), "selection_threads": 1, "split_tolerance": 0.0}
    model, learn_s = harness.learn_hklspi(lambda: harness.make_train_env(env_id), seed,
                                          collection_episodes=task["episodes"], **kwargs)
    final = harness.compared_candidates(model, seed)
    env, starts = harness.make_task_eval_env(env_id), evaluation_starts(env_id, task["starts"])
    cands = []
    for tree, entry in zip(final.trees, model.selection_report or [], strict=True):
        prefixes = []
        for length in prefix_lengths(len(tree)):
            rollouts = lockstep_rollouts(prefix(tree, length), env, starts)
            reached = [steps for success, steps in rollouts if success]
            prefixes.append({"nodes": length, "success": float(np.mean([success for success, _ in rollouts])),
                             "steps": float(np.mean(reached)) if reached else None})
        in_env = evaluate_starts(harness.TreePolicy(tree), env, starts)
        if [(r["success"], r["steps"]) for r in in_env] != lockstep_rollouts(tree, env, starts):
            raise RuntimeError(f"seed {seed}: the lockstep rollouts of a tree differ from the env's")
        cands.append({"beta": entry["beta"], "width_scale": entry["width_scale"], "chosen": entry["chosen"],
                      "changes": [node.changed_actions for node in tree.nodes[1:]], "prefixes": prefixes})
    env.close()
    return {"learn_s": learn_s, "m": len(final.batch), "cands": cands}


def tasks_of(runs: Sequence[tuple[str, int, int, int]]) -> list[Record]:
    return [{"env_id": env_id, "episodes": episodes, "seed": seed, "starts": starts}
            for env_id, episodes, seeds, starts in runs for seed in range(seeds)]


def records_path(env_id: str, episodes: int) -> Path:
    return SPLIT_RECORDS / f"{env_id}_{episodes}.jsonl"


def summary(records: Sequence[Mapping[str, Any]]) -> list[Record]:
    """Per task: nodes, the spread of the changed fractions, nodes below each level, whole tree against best prefix."""
    rows = []
    for (env_id, episodes), group in _by_task(records).items():
        trees = [cand for r in group for cand in r["cands"] if cand["changes"]]
        inner = [c for cand in trees for c in cand["changes"][:-1]]  # the last node is the n_min fit, always last
        whole = [cand["prefixes"][-1] for cand in trees]
        best = [max(cand["prefixes"], key=lambda p: (p["success"], -(p["steps"] or np.inf))) for cand in trees]
        row: Record = {"task": f"{env_id}, N = {episodes}", "seeds": len(group), "trees": len(trees),
                       "nodes": f"{np.mean([len(c['changes']) + 1 for c in trees]):.1f}",
                       "changed: median [min, max]": f"{np.median(inner):.3f} [{min(inner):.3f}, {max(inner):.3f}]"}
        for level in LEVELS:
            row[f"inner nodes < {level:g}"] = f"{sum(c < level for c in inner)} of {len(inner)}"
        row["whole tree: success"] = f"{np.mean([p['success'] for p in whole]):.2f}"
        row["best prefix: success"] = f"{np.mean([p['success'] for p in best]):.2f}"
        rows.append(row)
    return rows


def _by_task(records: Sequence[Mapping[str, Any]]) -> dict[tuple[str, int], list[Mapping[str, Any]]]:
    groups: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env_id"], r["episodes"]), []).append(r)
    return groups


def tree_lines(records: Sequence[Mapping[str, Any]]) -> list[str]:
    """Per seed and candidate: the changed fractions node by node and each prefix's success / steps."""
    lines = []
    for (env_id, episodes), group in _by_task(records).items():
        lines += [f"### {env_id}, N = {episodes}", ""]
        for r in sorted(group, key=lambda r: r["seed"]):
            for cand in r["cands"]:
                if not cand["changes"]:
                    continue
                label = f"beta {cand['beta']:g}" + (f", widths x {cand['width_scale']:g}" if cand["width_scale"] != 1 else "")
                changes = " ".join(f"{c:.2f}" for c in cand["changes"])
                prefixes = " ".join(f"{p['nodes']}:{p['success']:.2f}" + (f"/{p['steps']:.0f}" if p["steps"] else "")
                                    for p in cand["prefixes"])
                lines.append(f"- seed {r['seed']}, {label}{' (chosen)' if cand['chosen'] else ''}: changed {changes}; "
                             f"prefixes (nodes: success/steps) {prefixes}")
        lines.append("")
    return lines


def report(records: Sequence[Mapping[str, Any]], command: str) -> Path:
    columns = {key: key for key in summary(records)[0]}
    lines = [
        "# What each split changes (split_tolerance)", "",
        f"`{command}` (records under `benchmarks/records/split_changes/`; do not edit by hand). Trees grown with the "
        "paper's stopping rule (`split_tolerance=0`), every candidate of the model-based choice. *Changed*: per node "
        "after the root, the fraction of its samples whose greedy action differs from its parent's; *inner nodes* "
        "leave out each tree's last node (the n_min fit). *Whole tree / best prefix*: success from the evaluation "
        "starts of the whole tree and of its best prefix (its first j nodes, the j-th acting wherever no earlier node "
        "does), averaged over the trees. The library stops a tree at the first node below `split_tolerance` (0.01).",
        "", markdown_table(summary(records), columns), "## Trees", "", *tree_lines(records),
    ]
    return harness.write_report(OUT, "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default=None, help="one task (default: the 2-D and the 3-D car)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--starts", type=int, default=None, help="evaluation starts (default: 21 on the 2-D car, else 20)")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args(argv)
    runs = DEFAULT_RUNS if args.task is None else (
        (args.task, args.episodes, args.seeds, args.starts or (21 if args.task == "MountainCar-HAPI-v0" else 20)),)
    if not args.report_only:
        for env_id, episodes, seeds, starts in runs:
            run_sweep(tasks_of([(env_id, episodes, seeds, starts)]), run_seed, records_path(env_id, episodes), workers=1)
    records = [{**r} for path in sorted(SPLIT_RECORDS.glob("*.jsonl")) for r in load_records(path) if r["status"] == "ok"]
    if not records:
        raise SystemExit("no records to report on")
    print(f"wrote {report(records, harness.command_line('split_changes', argv))}")


if __name__ == "__main__":
    main()

"""Speed benchmark (issue 5): ratios measured side by side in one run, so that they hold on a noisy machine.

Run from the repository root::

    python -m benchmarks.speed            # everything, about 10 minutes on 2 shared cores
    python -m benchmarks.speed --quick    # smoke run (about 1 minute), written to benchmarks/records/speed_quick/
    python -m benchmarks.speed --parts 1,5

Writes ``docs/results/speed.md`` (tables), ``speed_lstdq.png``, ``speed_collection.png``, ``speed_scale.png``
and ``speed_end_to_end.png``; the raw numbers go to ``benchmarks/records/speed.json``, rewritten atomically (a
temporary file beside it, fsynced, then renamed) as soon as each part is measured, so that a failing report or a
later part loses no measurement. The report (``benchmarks.speed_report``) is rendered from that file alone, and
can be rendered by itself::

    python -m benchmarks.speed --report-only            # speed.md and the plots again from benchmarks/records/speed.json
    python -m benchmarks.speed --parts 3,4 --update     # rerun parts 3 and 4, keep the other parts' records

1. **LSTDQ efficiency**: one full policy evaluation (block build, cross blocks of a policy, solve) against a plain
   numpy product ``F^T F'`` of the same shapes timed in alternation; the ratio is of throughputs (FLOP/s).
2. **mushroom-rl 1.10.2** (``benchmarks.speed_mushroom``): its LSPI, run in ``benchmarks/.venv-mushroom`` (created here on
   first use; it pins numpy 1.24.4 / torch 2.5.1 and never enters the project's environment), against ours on the same
   samples and features; weights are compared with a dense, textbook LSTDQ reference, with and without terminal
   samples.
3. **Adaptive collection**: the cost of every online re-solve of ``learn()`` against the samples collected so far.
4. **End to end**: ``HKLSPI("MountainCar-HAPI-v0").learn()`` at N = 10 and 30 episodes, split into collection,
   online re-solves and the final fit, against SB3's DQN at its rl-zoo budget (``zoo_configs/dqn.yml``).
5. **Scale** (``benchmarks.speed_scale``): ``HKLSPI.fit`` on 10^3 to 10^6 uniform random one-step transitions, each point
   in its own subprocess (its peak resident memory, ``VmHWM``), against m and the dictionary size.

Every BLAS and torch computation runs on one thread (``threadpoolctl``, ``torch.set_num_threads(1)``, and the
``*_NUM_THREADS`` variables of the subprocesses): on two shared cores, spinning thread pools slow each other
down by an order of magnitude, and one thread is what ``PolicyIterationAlgorithm(blas_threads=1)`` uses by default.
"""

from __future__ import annotations

import argparse
import ast
import cProfile
import json
import os
import platform
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from benchmarks.harness import ROOT, command_line
from benchmarks.speed_common import GAMMA, GIB, PART_TITLES, median, now, profile_summary, timed
from benchmarks.speed_mushroom import part_mushroom
from benchmarks.speed_report import render_report
from benchmarks.speed_scale import part_scale


# --------------------------------------------------------------------------------------------- helpers
def interleaved(fns: dict[str, Callable[[], Any]], repeats: int) -> dict[str, list[float]]:
    """Wall times of each function, called in turn ``repeats`` times (A B A B ...), so load swings hit all alike."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(timed(fn)[0])
    return times


def load_average() -> str:
    return " / ".join(f"{x:.1f}" for x in os.getloadavg())


# ------------------------------------------------------------------------------------ 1. LSTDQ efficiency
def part_lstdq(quick: bool) -> dict[str, Any]:
    """Throughput of one LSTDQ policy evaluation against a plain ``F^T F'`` of the same shapes."""
    if quick:
        grid, repeats = [(10_000, 20), (10_000, 100), (30_000, 100)], 2
    else:
        grid, repeats = [(m, k) for m in (10_000, 100_000, 1_000_000) for k in (20, 100, 300, 1000)], 3
    max_elements = 300_000_000  # m * k: F and F' need 2 * 8 * m * k bytes (LSTDQSystem keeps them without copies)
    rows: list[dict[str, Any]] = []
    for m, k in grid:
        if m * k > max_elements:
            rows.append({"m": m, "k": k, "skipped": f"F and F' alone are {16 * m * k / GIB:.0f} GiB, and one evaluation "
                         f"{4 * m * k * k / 1e12:.0f} TFLOP"})
            continue
        rows.append(lstdq_case(m, k, repeats))
        print(f"  [1] m={m:>9,} k={k:>5}: ratio {rows[-1]['ratio']:.2f} (reference {rows[-1]['reference_s']:.3f} s, "
              f"evaluation {rows[-1]['evaluation_s']:.3f} s)", flush=True)
    return {"rows": rows, "repeats": repeats, "backends": part_backends(quick)}


def lstdq_case(m: int, k: int, repeats: int, n_actions: int = 2) -> dict[str, Any]:
    """One ``(m, k)`` case of part 1: evaluation and warm-step times against ``F^T F'``, in alternation."""
    from sb3_hapi.core.lstdq import LSTDQSystem, greedy_actions

    rng = np.random.default_rng(m + k)
    features, next_features = rng.random((m, k)), rng.random((m, k))
    actions, rewards = rng.integers(0, n_actions, m), rng.random(m)
    no_terminal = np.zeros(m, dtype=bool)  # the terminated mask every caller has (api.build_system passes it)
    weights = rng.standard_normal((n_actions, k))
    nudged = weights + 0.05 * rng.standard_normal((n_actions, k))  # a next policy that differs on some samples

    def reference() -> None:
        features.T @ next_features

    def evaluation() -> LSTDQSystem:
        system = LSTDQSystem(features, actions, rewards, next_features, n_actions, GAMMA, absorbing=no_terminal)
        system.set_policy(greedy_actions(next_features, weights))
        system.solve()
        return system

    times: dict[str, list[float]] = {"reference": [], "evaluation": [], "iteration": []}
    if m * k * k <= 1e9:  # cheap shapes: one untimed pair first (first touch of the blocks), then more pairs
        reference()
        evaluation()
    pairs = 3 * repeats if m * k * k <= 1e9 else repeats if m * k * k <= 1e10 else min(repeats, 2)
    changed = 0
    for _ in range(pairs):
        times["reference"].append(timed(reference)[0])
        seconds, system = timed(evaluation)
        times["evaluation"].append(seconds)
        start = now()
        changed = system.set_policy(greedy_actions(next_features, nudged))
        system.solve()
        times["iteration"].append(now() - start)
    flops_reference = 2.0 * m * k * k
    # Nominal operations of one evaluation: G_a and C blocks as products (2 m k^2 each), b_a, the greedy actions
    # Q(x') = F' W^T, and an LU solve of the (n_a k)-square system.
    flops_evaluation = 4.0 * m * k * k + 2.0 * m * k + 2.0 * m * k * n_actions + (2.0 / 3.0) * (n_actions * k) ** 3
    t_ref, t_eval, t_iter = median(times["reference"]), median(times["evaluation"]), median(times["iteration"])
    pair_ratios = [(flops_evaluation / e) / (flops_reference / r)
                   for r, e in zip(times["reference"], times["evaluation"], strict=True)]
    return {"m": m, "k": k, "reference_s": t_ref, "evaluation_s": t_eval, "iteration_s": t_iter,
            "reference_gflops": flops_reference / t_ref / 1e9, "evaluation_gflops": flops_evaluation / t_eval / 1e9,
            "ratio": median(pair_ratios), "pairs": pairs, "ratio_min": min(pair_ratios), "ratio_max": max(pair_ratios),
            "changed_fraction": changed / m}


def part_backends(quick: bool) -> dict[str, Any]:
    """numpy and torch (CPU) policy iteration on the same problem: same weights, time ratio."""
    import torch

    from sb3_hapi.core.backends import torch_policy_iteration
    from sb3_hapi.core.lstdq import LSTDQSystem
    from sb3_hapi.core.policy_iteration import policy_iteration

    m, k = (20_000, 50) if quick else (200_000, 100)
    rng = np.random.default_rng(0)
    features, next_features = rng.random((m, k)), rng.random((m, k))
    actions, rewards = rng.integers(0, 2, m), rng.standard_normal(m)
    initial = rng.standard_normal((2, k))
    out: dict[str, Any] = {}

    def numpy_run() -> None:
        system = LSTDQSystem(features, actions, rewards, next_features, 2, GAMMA)
        out["numpy"] = policy_iteration(system, initial)

    def torch_run() -> None:
        out["torch"] = torch_policy_iteration(features, actions, rewards, next_features, 2, GAMMA, initial, device="cpu")

    times = interleaved({"numpy": numpy_run, "torch": torch_run}, 2 if quick else 3)
    w_np, info_np = out["numpy"]
    w_t, info_t = out["torch"]
    return {
        "m": m, "k": k, "numpy_s": median(times["numpy"]), "torch_s": median(times["torch"]),
        "iterations": info_np.iterations, "stop_reason": info_np.stop_reason, "torch_iterations": info_t.iterations,
        "relative_difference": float(np.linalg.norm(w_t - w_np) / np.linalg.norm(w_np)),
        "cuda": bool(torch.cuda.is_available()),
    }


# ---------------------------------------------------------------------------------- 3. adaptive collection
def learn_record(seed: int, episodes: int, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
    """A default ``HKLSPI("MountainCar-HAPI-v0").learn()`` (with ``kwargs``) and its record from ``model.timings``."""
    from sb3_hapi import HKLSPI

    model = HKLSPI("MountainCar-HAPI-v0", seed=seed, collection_episodes=episodes, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        total, _ = timed(model.learn)
    fit = model.last_fit
    report = model.selection_report or []
    return model, {
        "total_s": total, "collection_s": model.timings.get("collection_s", 0.0),
        "online_s": model.timings.get("online_s", 0.0), "final_fit_s": model.timings.get("fit_total_s", 0.0),
        "fit_stages": dict(fit.timings) if fit is not None else {},
        "samples": int(model.replay_buffer.pos) if model.replay_buffer is not None else 0,
        "episodes": int(model._episode_num), "nodes": len(model.tree) if model.tree is not None else 0,
        "chosen": next((i for i, row in enumerate(report) if row["chosen"]), -1),
    }


def replay_online(batch: Any, solver: Any, seed: int, train_freq: int, growth: float) -> list[dict[str, Any]]:
    """``OnlinePolicyIteration`` fed ``batch`` ``train_freq`` samples at a time, re-solved on ``learn()``'s schedule;
    one record per call.

    The schedule of ``PolicyIterationAlgorithm.train``: re-solve when the samples queued since the last solve reach
    ``growth`` times
    the samples solved (``growth=0``: at every call). Same samples, order and generator as ``learn()``'s online estimate.
    """
    from sb3_hapi.core.online import OnlinePolicyIteration

    online = OnlinePolicyIteration(solver, np.random.default_rng([seed, 3]))
    records = []
    for lo in range(0, len(batch), train_freq):
        start = now()
        online.add(batch.subset(slice(lo, lo + train_freq)))
        due = not online.n_solved or online.n_pending >= growth * online.n_solved
        if due:
            online.solve()
        records.append({"samples": min(lo + train_freq, len(batch)), "seconds": now() - start, "solved": due,
                        "features": 0 if online.feature_map is None else online.feature_map.n_features,
                        "iterations": 0 if online.info is None else online.info.iterations})
    return records


def resolve_summary(calls: list[dict[str, Any]]) -> dict[str, Any]:
    """Cost curves of the online re-solves: per call, per re-solve, the growth exponent over the second half."""
    call_samples = np.array([r["samples"] for r in calls], dtype=float)
    # Cost per collected sample: all the calls' time so far (re-solves and skipped calls) / samples.
    per_sample = np.cumsum([r["seconds"] for r in calls]) / np.maximum(call_samples, 1)
    resolves = [r for r in calls if r["solved"]]
    samples = np.array([r["samples"] for r in resolves], dtype=float)
    seconds = np.array([r["seconds"] for r in resolves])
    features = np.array([r["features"] for r in resolves], dtype=float)
    # Growth of one re-solve's cost over the second half of the run, t ~ m^e (the dictionary has mostly stopped
    # growing by then): e = 0 keeps the total linear in the samples, e = 1 makes it quadratic.
    half = slice(len(samples) // 2, None)
    ok = (samples[half] > 0) & (seconds[half] > 0)
    exponent = (float(np.polyfit(np.log(samples[half][ok]), np.log(seconds[half][ok]), 1)[0])
                if ok.sum() > 3 and np.ptp(samples[half][ok]) > 0 else float("nan"))
    quarter = max(len(resolves) // 4, 1)

    def stats(part: slice) -> dict[str, float]:
        return {"samples": median(samples[part].tolist()), "seconds": median(seconds[part].tolist()),
                "features": median(features[part].tolist())}

    return {"n_resolves": len(resolves), "online_s": float(sum(r["seconds"] for r in calls)), "exponent": exponent,
            "early": stats(slice(None, quarter)), "late": stats(slice(-quarter, None)),
            "features_curve": features.tolist(), "samples_curve": samples.tolist(), "seconds_curve": seconds.tolist(),
            "call_samples_curve": call_samples.tolist(), "per_sample_curve": per_sample.tolist(), "n_calls": len(calls)}


def part_collection(quick: bool) -> dict[str, Any]:
    """Cost of the online re-solves against the samples collected, and learn()'s stage totals per collection config."""
    from sb3_hapi import batch_from_buffer

    episodes = 5 if quick else 30
    configs: dict[str, dict[str, Any]] = {
        "defaults (train_freq=100, resolve_growth=0.2: geometric)": {},
        "every train_freq (resolve_growth=0: the earlier default)": {"resolve_growth": 0.0},
        "tree collection (collection_policy='tree', train_freq=50, tree_refit_freq=250)":
            {"collection_policy": "tree", "train_freq": 50, "tree_refit_freq": 250},
    }
    runs: dict[str, Any] = {}
    batch, solver = None, None
    for name, kwargs in configs.items():
        model, runs[name] = learn_record(3, episodes, **kwargs)
        if batch is None:
            batch, solver = batch_from_buffer(model.replay_buffer), model.solver
        print(f"  [3] learn() {name}: {runs[name]['total_s']:.2f} s (online {runs[name]['online_s']:.2f} s, "
              f"{runs[name]['samples']} samples)", flush=True)
    schedules: dict[str, Any] = {}
    assert batch is not None
    for name, growth in (("geometric (resolve_growth=0.2)", 0.2), ("every call (resolve_growth=0)", 0.0)):
        schedules[name] = resolve_summary(replay_online(batch, solver, 3, 100, growth))
        print(f"  [3] {name}: {schedules[name]['n_resolves']} re-solves up to {len(batch)} samples, "
              f"{schedules[name]['online_s']:.2f} s; one re-solve ~ m^{schedules[name]['exponent']:.2f}", flush=True)
    return {"runs": runs, "schedules": schedules, "episodes": episodes, "samples": len(batch or [])}


# ---------------------------------------------------------------------------------------- 4. end to end
def dqn_zoo_kwargs() -> tuple[int, dict[str, Any]]:
    """rl-zoo's DQN hyperparameters for MountainCar from ``zoo_configs/dqn.yml`` (budget, constructor kwargs)."""
    import yaml

    entry = dict(yaml.safe_load((ROOT / "zoo_configs" / "dqn.yml").read_text())["MountainCar-HAPI-v0"])
    budget = int(float(entry.pop("n_timesteps")))
    policy_kwargs = entry.pop("policy_kwargs", None)
    if isinstance(policy_kwargs, str):  # rl-zoo writes "dict(net_arch=[256, 256])"
        call = ast.parse(policy_kwargs, mode="eval").body
        assert isinstance(call, ast.Call)
        policy_kwargs = {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    entry["policy_kwargs"] = policy_kwargs
    return budget, entry


def dqn_budget_time(dqn_steps: int | None) -> dict[str, Any]:
    """SB3's DQN at its zoo budget: timed for ``dqn_steps`` steps, extrapolated linearly past them."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    budget, kwargs = dqn_zoo_kwargs()
    steps = budget if dqn_steps is None else min(dqn_steps, budget)
    marks: list[tuple[int, float]] = []

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % 1000 == 0:
                marks.append((self.num_timesteps, now()))
            return True

    dqn = DQN(env="MountainCar-HAPI-v0", seed=0, device="cpu", verbose=0, **kwargs)
    start = now()
    marks.append((0, start))
    dqn.learn(steps, callback=Clock())
    measured = now() - start
    if steps < budget:  # the steady rate of the second half of the run (after learning_starts)
        half = [mark for mark in marks if mark[0] >= steps // 2]
        rate = (half[-1][1] - half[0][1]) / max(half[-1][0] - half[0][0], 1)
        total = measured + rate * (budget - steps)
    else:
        rate, total = measured / steps, measured
    print(f"  [4] DQN: {steps} steps in {measured:.1f} s -> {budget} steps {'~' if steps < budget else ''}{total:.0f} s",
          flush=True)
    return {"budget": budget, "steps_timed": steps, "measured_s": measured, "seconds_per_step": rate, "budget_s": total,
            "extrapolated": steps < budget, "kwargs": kwargs}


def learn_profile(episodes: int) -> list[tuple[str, int, float, float]]:
    """cProfile of one default N = ``episodes`` learn(): the functions with the most own time."""
    from sb3_hapi import HKLSPI

    profiler = cProfile.Profile()
    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=episodes, selection_threads=1)
    profiler.enable()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn()
    profiler.disable()
    return profile_summary(profiler, 16)


def part_end_to_end(quick: bool, dqn_steps: int | None) -> dict[str, Any]:
    """HKLSPI.learn() at N = 10 and 30 (defaults, and one tree beside) against DQN at its zoo budget."""
    import torch

    torch.set_num_threads(1)
    seeds = [0] if quick else [0, 1, 2, 3, 4]
    episodes = [3] if quick else [10, 30]
    learn_record(99, 1)  # warm-up: imports, caches
    # The defaults, and beside them one tree (selection=None: no model-based choice), so that its cost is a ratio.
    variants = {f"{n}{label}": (n, kwargs) for n in episodes
                for label, kwargs in (("", {}), (", one tree", {"selection": None}))}
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in variants}
    for seed in seeds:  # N = 10 and 30, with and without the choice, in alternation, so that load swings hit all
        for name, (n, kwargs) in variants.items():
            run = learn_record(seed, n, **kwargs)[1]
            runs[name].append(run)
            print(f"  [4] HKLSPI N={name} seed={seed}: {run['total_s']:.2f} s (collection {run['collection_s']:.2f}, online "
                  f"{run['online_s']:.2f}, final fit {run['final_fit_s']:.2f}; {run['samples']} samples)", flush=True)
    return {"runs": runs, "profile": learn_profile(episodes[0]), "profile_episodes": episodes[0],
            "dqn": dqn_budget_time(dqn_steps), "load": load_average()}


# ------------------------------------------------------------------------------------------------ records


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` so that a reader sees the old file or the new one, never a part of it
    (:func:`sb3_hapi.save_util.write_text_atomic`: a temporary file beside it, fsynced, then renamed)."""
    from sb3_hapi.save_util import write_text_atomic

    write_text_atomic(path, json.dumps(data, indent=1, default=str))


# ------------------------------------------------------------------------------------------------ command line
# How each part is measured: a plain dict of records (its report: speed_report.REPORTS). The lambdas look the part
# functions up when called, so that a test can replace them.
PARTS: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "1": lambda args: part_lstdq(args.quick),
    "2": lambda args: part_mushroom(args.quick, install=args.install_mushroom or not args.quick),
    "3": lambda args: part_collection(args.quick),
    "4": lambda args: part_end_to_end(args.quick, 2_000 if args.quick else (args.dqn_steps or None)),
    "5": lambda args: part_scale(args.quick, args.memory_limit_gib),
}


def measure_part(part: str, args: argparse.Namespace) -> dict[str, Any]:
    """Return the results of one part (``"1"`` to ``"5"``) measured with the command line's settings."""
    if part not in PARTS:
        raise ValueError(f"unknown part {part!r}: the parts are {', '.join(PARTS)}")
    return PARTS[part](args)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: small sizes, written to benchmarks/records/speed_quick")
    parser.add_argument("--parts", default="1,2,3,4,5", help="comma-separated parts to run (1-5)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default docs/results)")
    parser.add_argument("--records", type=Path, default=None,
                        help="the records file (default benchmarks/records/speed.json, speed_quick.json with --quick)")
    parser.add_argument("--dqn-steps", type=int, default=20_000,
                        help="DQN steps to time before extrapolating to the zoo budget (0: the whole budget)")
    parser.add_argument("--memory-limit-gib", type=float, default=8.0, help="kill a scale point past this resident memory")
    parser.add_argument("--install-mushroom", action="store_true", help="create the mushroom venv even with --quick")
    parser.add_argument("--update", action="store_true",
                        help="rerun only --parts and keep the other parts' results from the records file")
    parser.add_argument("--report-only", action="store_true",
                        help="measure nothing: render speed.md and the plots again from the records file")
    return parser.parse_args(argv)


def run_meta(argv: list[str] | None) -> dict[str, Any]:
    import torch

    return {
        "command": command_line("speed", argv),
        "date": time.strftime("%Y-%m-%d %H:%M"), "load_start": load_average(),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        "numpy": np.__version__, "torch": torch.__version__,
    }


def measure(parts: list[str], args: argparse.Namespace, records_path: Path, argv: list[str] | None) -> float:
    """Measure ``parts``, recording each in ``records_path`` (atomically) as soon as it is measured; returns the wall time."""
    import torch

    torch.set_num_threads(1)
    meta, start = run_meta(argv), now()
    results: dict[str, Any] = {}
    if args.update and records_path.exists():
        kept = json.loads(records_path.read_text())
        results = {k: v for k, v in kept["results"].items() if k not in parts}
        meta["kept_parts"] = ", ".join(f"{k} ({kept['meta'].get('date', '?')})" for k in sorted(results))
    with threadpool_limits(limits=1):
        for part in sorted(set(parts)):
            print(f"{part}. {PART_TITLES[part]}", flush=True)
            results[part] = measure_part(part, args)
            meta["wall_s"], meta["load_end"] = now() - start, load_average()
            # recorded at once, atomically: a later part or the report failing loses nothing measured
            write_json_atomic(records_path, {"meta": meta, "results": results})
            print(f"   recorded part {part} in {records_path}", flush=True)
    return float(meta["wall_s"])


def parts_dropped(records_path: Path, parts: list[str], update: bool) -> list[str]:
    """The parts recorded in ``records_path`` that a run of ``parts`` would drop: those not rerun, unless ``update``."""
    if update or not records_path.is_file():
        return []
    try:
        recorded = json.loads(records_path.read_text()).get("results", {})
    except (ValueError, AttributeError):  # not a records file: nothing measured to keep
        return []
    return sorted(set(recorded) - set(parts))


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    out_dir = args.out or (ROOT / "benchmarks" / "records" / "speed_quick" if args.quick else ROOT / "docs" / "results")
    records_path = args.records or ROOT / "benchmarks" / "records" / ("speed_quick.json" if args.quick else "speed.json")
    if args.report_only:
        if not records_path.is_file():
            raise SystemExit(f"--report-only renders {records_path}, which does not exist: measure some --parts first")
        plots = render_report(records_path, out_dir)
        print(f"wrote {out_dir / 'speed.md'} and {', '.join(plots)} from {records_path}")
        return
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown or not parts:
        raise SystemExit(f"--parts: unknown part(s) {', '.join(unknown)}; the parts are {', '.join(PARTS)}")
    if (dropped := parts_dropped(records_path, parts, args.update)):
        raise SystemExit(f"{records_path} holds the finished measurements of part(s) {', '.join(dropped)}, which "
                         f"--parts {args.parts} without --update would drop (from it and from the report): pass --update "
                         "to rerun only these parts and keep the others, or --records (and --out) for a new records file")
    wall = measure(parts, args, records_path, argv)
    try:
        plots = render_report(records_path, out_dir)
    except Exception:
        print(f"the report failed; every measured part is in {records_path}: fix the report and run "
              "`python -m benchmarks.speed --report-only" + (" --quick" if args.quick else "") + "` to render it alone",
              file=sys.stderr, flush=True)
        raise
    print(f"wrote {out_dir / 'speed.md'} and {', '.join(plots)} in {wall:.0f} s")


if __name__ == "__main__":
    main()

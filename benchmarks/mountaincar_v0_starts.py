"""``MountainCar-v0`` at its own 200-step limit, at the defaults, over its whole start distribution: greedy steps
from evenly spaced starts against the searched optimum from each of them.

    python -m benchmarks.mountaincar_v0_starts      # docs/results/mountaincar_v0_starts.md, about 10 min on 2 cores

``HKLSPI(GoalReward(gym.make("MountainCar-v0")), seed=s).learn()`` (no other argument), seeds 0-4; each model is
rolled out greedily from ``--starts`` evenly spaced starts ``(p0, 0)``, ``p0`` in ``[-0.6, -0.4]`` (the env's start
distribution is ``p0 ~ U[-0.6, -0.4]``, ``v0 = 0``, so their mean stands for the distribution's). The optimum from
each start is the merged breadth-first search of :func:`benchmarks.suite.optima.mountain_car_optima` (1800 x 1400
cells), an upper bound on the true fewest steps.
"""

from __future__ import annotations

import argparse
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from scipy import stats

from benchmarks.harness import one_thread
from benchmarks.suite.optima import mountain_car_optima
from sb3_hapi import HKLSPI, GoalReward, HAPIWarning
from sb3_hapi.save_util import write_text_atomic

__all__ = ["main", "rollout_from"]

ROOT = Path(__file__).resolve().parents[1]
CELLS = (1800, 1400)


def rollout_from(model: Any, env: gym.Env, position: float) -> int | None:
    """Greedy steps to the flag from ``(position, 0)`` (``None``: the 200-step limit came first)."""
    env.reset(seed=0)
    base: Any = env.unwrapped
    base.state = np.array([position, 0.0])
    obs = np.asarray(base.state, dtype=np.float32)
    for step in range(1, 10_000):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated:
            return step
        if truncated:
            return None
    return None


def _optimum(position: float) -> int | None:
    one_thread()
    return mountain_car_optima("MountainCar-v0", np.array([position]), CELLS)[0]


def _learn(seed: int, starts: np.ndarray) -> dict[str, Any]:
    one_thread()
    gym.logger.min_level = 40
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        model = HKLSPI(GoalReward(gym.make("MountainCar-v0")), seed=seed).learn()
    seconds = time.perf_counter() - start
    env = gym.make("MountainCar-v0")
    steps = [rollout_from(model, env, float(p)) for p in starts]
    env.close()
    return {"seed": seed, "steps": steps, "env_steps": int(model.num_timesteps), "learn_s": seconds}


def _interval(values: list[float], digits: int = 1) -> str:
    mean = float(np.mean(values))
    if len(values) < 2:
        return f"{mean:.{digits}f}"
    half = float(stats.t.ppf(0.975, len(values) - 1) * stats.sem(values))
    return f"{mean:.{digits}f} [{mean - half:.{digits}f}, {mean + half:.{digits}f}]"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mountaincar_v0_starts", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--starts", type=int, default=51)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "mountaincar_v0_starts.md")
    args = parser.parse_args(argv)
    starts = np.linspace(-0.6, -0.4, args.starts)
    began = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        runs = [pool.submit(_learn, seed, starts) for seed in range(args.seeds)]
        optima = list(pool.map(_optimum, [float(p) for p in starts]))
        results = [run.result() for run in runs]
    best = np.array([np.nan if s is None else s for s in optima], dtype=float)
    lines = ["# MountainCar-v0 at the defaults over its start distribution", "",
             "Command: `python -m benchmarks.mountaincar_v0_starts`", "", __doc__.split("\n\n", 2)[2].strip(), "",
             f"This run: {args.starts} starts, optimum mean {np.nanmean(best):.2f} steps "
             f"({time.perf_counter() - began:.0f} s with {args.workers} workers).", "",
             "| seed | success | mean steps | steps / optimum (per start, summed) | env steps | learn s |",
             "|---|---|---|---|---|---|"]
    means, ratios = [], []
    for r in results:
        reached = np.array([s is not None for s in r["steps"]])
        steps = np.array([np.nan if s is None else s for s in r["steps"]], dtype=float)
        mean = float(np.nanmean(steps)) if reached.any() else float("nan")
        ratio = float(np.nansum(steps[reached]) / np.nansum(best[reached])) if reached.any() else float("nan")
        means.append(mean)
        ratios.append(ratio)
        lines.append(f"| {r['seed']} | {reached.mean():.2f} | {mean:.1f} | {ratio:.3f} | {r['env_steps']:,} | "
                     f"{r['learn_s']:.1f} |")
    success = np.mean([[s is not None for s in r["steps"]] for r in results])
    lines += [f"| all | {success:.3f} | {_interval(means)} | {_interval(ratios, 3)} | "
              f"{np.mean([r['env_steps'] for r in results]):,.0f} | {np.mean([r['learn_s'] for r in results]):.1f} |", "",
              "Mean steps and ratios: 95% t intervals over the seeds. Learn times with the workers running side by "
              "side on the 2-core machine.", ""]
    write_text_atomic(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

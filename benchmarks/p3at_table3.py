"""Table III and Fig. 10: the P3-AT path tracker, KLSPI vs HKLSPI vs the best fixed PD gain.

Three independent sample sets of 1,000 collection episodes (10 steps each, uniformly random gains
from the paper's start distribution, as section IV-C); both algorithms fit the same set. Policies
are evaluated from (0, 0, 0) on `P3ATTrackerEval-HAPI-v0` (noise-free): steps to the goal set (52)
and the summed absolute tracking error E_total.

    python -m benchmarks.p3at_table3            # writes docs/results/p3at_table3_paper.md and p3at_fig10_paper.png
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.harness import RESULTS, flat_kwargs, write_report
from sb3_hapi import HKLSPI, KLSPI, replay_buffer_from_arrays
from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.save_util import save_figure_atomic

OUT = RESULTS
# The paper's settings: gamma 0.9, N_min 50, ALD threshold 0.01, RBF width 4 (in every state dimension); one tree.
PAPER = dict(kernel_widths=(4.0, 4.0), gamma=0.9, ald_threshold=0.01, selection=None)
PAPER_TABLE = {"KLSPI": ((79, 183.7), (58, 116.3), (52, 116.1)), "HKLSPI": ((55, 106.3), (50, 101.7), (48, 100.9))}
CONFIGS: dict[str, dict[str, Any]] = {"paper": PAPER, "default": {}}


def collect(seed: int, episodes: int = 1000) -> tuple[gym.Env, Any]:
    """``episodes`` random-gain episodes of at most 10 steps from the paper's start distribution."""
    env = gym.make("P3ATTracker-HAPI-v0")
    rng = np.random.default_rng(seed)
    rows: list[tuple[np.ndarray, int, float, np.ndarray, bool]] = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 100_000 + episode)
        for _ in range(10):
            action = int(rng.integers(0, 3))
            next_obs, reward, terminated, truncated, _ = env.step(action)
            rows.append((obs, action, float(reward), next_obs, bool(terminated)))
            obs = next_obs
            if terminated or truncated:
                break
    obs_a, act_a, rew_a, next_a, term_a = (np.array(col) for col in zip(*rows, strict=True))
    return env, replay_buffer_from_arrays(obs_a, act_a, rew_a, next_a, term_a, env.observation_space, env.action_space)


class FixedGain:
    """A constant PD-gain policy, with the ``predict`` interface of an SB3 model."""

    def __init__(self, action: int):
        self.action = action

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.full(np.shape(obs)[:-1] or (), self.action), None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", choices=sorted(CONFIGS), default="paper")
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    config = CONFIGS[args.config]
    OUT.mkdir(parents=True, exist_ok=True)
    fixed = {f"PD {gain}": goal_rollout(FixedGain(a), "P3ATTrackerEval-HAPI-v0")
             for a, gain in enumerate([(1, 60), (3, 50), (5, 40)])}
    best_name = min((k for k, r in fixed.items() if r.success), key=lambda k: fixed[k].steps)
    rows, trajectories = [], {}
    for data_set in (1, 2, 3):
        env, buffer = collect(seed=data_set, episodes=args.episodes)
        start = time.perf_counter()
        flat = KLSPI("HAPIPolicy", env, seed=data_set, **flat_kwargs(config)).fit(buffer)  # without selection=
        flat_s = time.perf_counter() - start
        start = time.perf_counter()
        hapi = HKLSPI("HAPIPolicy", env, seed=data_set, n_min=50, **config).fit(buffer)
        hapi_s = time.perf_counter() - start
        results = {"KLSPI": goal_rollout(flat, "P3ATTrackerEval-HAPI-v0"),
                   "HKLSPI": goal_rollout(hapi, "P3ATTrackerEval-HAPI-v0")}
        trajectories[data_set] = results
        rows.append((data_set, buffer.size(), results, flat_s, hapi_s, len(hapi.tree or []),
                     hapi.tree.nodes[0].q_function.features.n_features if hapi.tree else 0))

    def cell(result: Any) -> str:
        if result.success:
            return f"{result.steps} / {result.tracking_error:.1f}"
        return f"fail ({result.steps} steps) / {result.tracking_error:.1f}"

    lines = [f"# P3-AT path tracking, Table III (`{args.config}` settings: `{config or 'library defaults'}`)", "",
             "N_goal / E_total from (0, 0, 0), deterministic evaluation; paper values in parentheses.", "",
             "| data set | samples | KLSPI (API) | HKLSPI (HAPI) | tree nodes | dictionary | KLSPI fit s | HKLSPI fit s |",
             "|---|---|---|---|---|---|---|---|"]
    for data_set, samples, results, flat_s, hapi_s, nodes, dic in rows:
        paper_api, paper_hapi = PAPER_TABLE["KLSPI"][data_set - 1], PAPER_TABLE["HKLSPI"][data_set - 1]
        lines.append(f"| {data_set} | {samples} | {cell(results['KLSPI'])} ({paper_api[0]} / {paper_api[1]}) | "
                     f"{cell(results['HKLSPI'])} ({paper_hapi[0]} / {paper_hapi[1]}) | {nodes} | {dic} | "
                     f"{flat_s:.2f} | {hapi_s:.2f} |")
    lines += ["", "Fixed PD gains from (0, 0, 0):", "", "| gains | N_goal / E_total |", "|---|---|"]
    lines += [f"| {name}{' (best)' if name == best_name else ''} | {cell(r)} |" for name, r in fixed.items()]
    write_report(OUT / f"p3at_table3_{args.config}.md", "\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    curves = (("KLSPI (set 1)", trajectories[1]["KLSPI"], "b-"), ("HKLSPI (set 1)", trajectories[1]["HKLSPI"], "r-"),
              (f"best fixed {best_name}", fixed[best_name], "k--"))
    for label, result, style in curves:
        xs = _positions(result)
        ax.plot(xs[:, 0], xs[:, 1], style, label=f"{label}: {result.steps} steps")
    ax.axhspan(4.8, 5.2, color="green", alpha=0.15, label="|y - 5| < 0.2")
    ax.axhline(5.0, color="green", lw=1)
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Fig. 10: path tracking from (0, 0, 0)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    save_figure_atomic(fig, OUT / f"p3at_fig10_{args.config}.png", dpi=110)
    print((OUT / f"p3at_table3_{args.config}.md").read_text())


def _positions(result: Any) -> np.ndarray:
    """(x, y) along a rollout: the observation is (y, theta), so x is re-integrated at v = 0.3 m/s, dt = 0.5 s."""
    y, theta = result.trajectory[:, 0], result.trajectory[:, 1]
    x = np.concatenate([[0.0], np.cumsum(0.3 * 0.5 * np.cos(theta[:-1]))])
    return np.column_stack([x, y])


if __name__ == "__main__":
    main()

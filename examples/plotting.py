"""The figures of sb3_hapi.experiments.plotting: the guide's plotting section is drawn by this script.

    python examples/plotting.py --out docs/guide/figures     # the guide's PNGs (about 10 s)
    python examples/plotting.py --episodes 3 --out /tmp/figs # quicker

Mountain car (HKLSPI, ``--episodes`` collection episodes): the regions where each node acts (Figs. 1 and 2), the
combined policy's actions, and a greedy rollout over the regions (Fig. 10). The chain (HKLSPI on its 400
state-action pairs): each local policy and the combined one (Fig. 5), and each node's value curve. Needs matplotlib
(the ``plot`` extra).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")  # files only: no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from hapi_envs.chain import chain_optimal_actions, chain_states, chain_transitions  # noqa: E402
from sb3_hapi import HKLSPI, replay_buffer_from_arrays  # noqa: E402
from sb3_hapi.evaluation import goal_rollout  # noqa: E402
from sb3_hapi.experiments.plotting import (  # noqa: E402
    plot_local_policies_1d,
    plot_node_values_1d,
    plot_policy,
    plot_regions,
    plot_trajectory,
)


def save(ax: Axes, path: Path) -> None:
    """Write the figure of ``ax`` (each plot drew on a new one) to ``path``."""
    figure = ax.figure
    assert isinstance(figure, Figure)
    figure.savefig(path, dpi=100, bbox_inches="tight")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10, help="mountain-car collection episodes (default 10)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    car = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=args.episodes).learn()
    ax = plot_regions(car)  # bounds from the model's observation space; nodes numbered as the paper's pi_1, pi_2, ...
    ax.set_title(f"Mountain car: where each of the {len(car.tree or [])} nodes acts")
    save(ax, args.out / "plot_regions.png")
    ax = plot_policy(car, action_names=("left", "right"))
    ax.set_title("Mountain car: the combined policy (eq. 18)")
    save(ax, args.out / "plot_policy.png")
    rollout = goal_rollout(car, "MountainCar-HAPI-v0", seed=0, options={"state": np.array([-0.5, 0.0])})
    ax = plot_trajectory(rollout.trajectory, car, label=f"HKLSPI, {rollout.steps} steps")
    ax.set_title("Mountain car: a rollout from (-0.5, 0) (Fig. 10)")
    save(ax, args.out / "plot_trajectory.png")

    env = gym.make("Chain-HAPI-v0")
    data = chain_transitions()
    buffer = replay_buffer_from_arrays(data.obs, data.actions, data.rewards, data.next_obs, data.terminated,
                                       env.observation_space, env.action_space)
    chain = HKLSPI(env, seed=0, n_min=20, kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0).fit(buffer)
    states = chain_states()
    ax = plot_local_policies_1d(chain, states, optimal_actions=chain_optimal_actions(states))
    ax.set_title("Chain: the local policies and the combined one (Fig. 5)")
    save(ax, args.out / "plot_local_policies_1d.png")
    ax = plot_node_values_1d(chain, states)
    ax.set_title("Chain: each node's value, bold where it acts")
    save(ax, args.out / "plot_node_values_1d.png")
    plt.close("all")
    print(f"wrote 5 figures to {args.out}")


if __name__ == "__main__":
    main()

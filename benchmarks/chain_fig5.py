"""Reproduce the paper's Fig. 5 and section IV-A: LSPI, KLSPI, HLSPI and HKLSPI on the 201-state chain.

Run from the repository root::

    python -m benchmarks.chain_fig5 --update     # 10 seeds, about 20 s on one core: rewrites docs/results/
    python -m benchmarks.chain_fig5 --seeds 3    # quicker, into benchmarks/records/chain_fig5/ (not committed)

Writes ``chain_fig5.md`` (tables), ``chain_fig5_deterministic.png`` and ``chain_fig5_stochastic.png`` (local and
combined policies, Fig. 5 (a) and (b)) and ``chain_fig5_values.png`` (the value curves behind them) into
``benchmarks/records/chain_fig5/`` by default; ``--update`` writes the committed ``docs/results/`` files instead, and
``--out DIR`` any folder.

Protocol (section IV-A): gamma 0.9; the deterministic chain is fitted from its 400 state-action pairs
(``chain_transitions()``), the stochastic one (slip 0.1) from 10,000 uniform samples; LSPI uses the quartic
basis of eq. (46) (``feature_scale=10/201``), KLSPI the Gaussian kernel of width 10 over the fixed dictionary
``{10 i | i = -9..9}`` of eq. (47); HLSPI and HKLSPI decompose with ``beta=0.3`` and ``n_min=20``. A seed is the
random initial policy of every API solve and, on the stochastic chain, also the sample set. Every other
hyperparameter is the library default (notably the relative LSTDQ ridge, 1e-3; a last table repeats the runs
with ridge 1e-9, close to the paper's unregularised LSTDQ).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")  # files only: no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.harness import RECORDS, RESULTS  # noqa: E402
from hapi_envs.chain import (  # noqa: E402
    CHAIN_HALF_LENGTH,
    ChainParams,
    chain_optimal_actions,
    chain_states,
    chain_transitions,
    chain_uniform_samples,
)
from hapi_envs.core import Transitions  # noqa: E402
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, DecompositionTree, PolicyIterationAlgorithm, replay_buffer_from_arrays  # noqa: E402
from sb3_hapi.experiments.plotting import plot_local_policies_1d, plot_node_values_1d  # noqa: E402
from sb3_hapi.save_util import save_figure_atomic, write_text_atomic  # noqa: E402

SCRATCH = RECORDS / "chain_fig5"  # benchmarks/records/ is git-ignored
GAMMA = 0.9
STOCHASTIC_SLIP = 0.1
STOCHASTIC_SAMPLES = 10_000
N_MIN = 20
DICTIONARY = np.arange(-9, 10) * 10.0  # eq. (47)
POLYNOMIAL: dict[str, Any] = {"feature_scale": 10 / 201}  # eq. (46)
KERNEL: dict[str, Any] = {"kernel_widths": (10.0,), "dictionary": DICTIONARY}  # eq. (47)
ALGORITHMS: dict[str, tuple[type[PolicyIterationAlgorithm], dict[str, Any]]] = {
    "LSPI": (LSPI, POLYNOMIAL),
    "KLSPI": (KLSPI, KERNEL),
    "HLSPI": (HLSPI, {**POLYNOMIAL, "n_min": N_MIN}),
    "HKLSPI": (HKLSPI, {**KERNEL, "n_min": N_MIN}),
}
CHAINS = {"deterministic": 0.0, "stochastic": STOCHASTIC_SLIP}
PAPER = {  # what section IV-A / Fig. 5 report (no numbers are given for the flat algorithms)
    ("HKLSPI", "deterministic"): "optimal",
    ("HKLSPI", "stochastic"): "optimal, 11 sub-spaces",
    ("LSPI", "stochastic"): "fails",
    ("KLSPI", "stochastic"): "fails",
}
STATES = chain_states().astype(np.float32).reshape(-1, 1)
OPTIMAL = chain_optimal_actions(STATES.reshape(-1))


@dataclass(frozen=True)
class Run:
    """One fit: the algorithm, chain, seed and ridge, the number of optimal states and of tree nodes."""

    algorithm: str
    chain: str
    seed: int
    ridge: float
    optimal: int
    nodes: int
    root_max_value: float


def chain_data(chain: str, seed: int) -> Transitions:
    """The paper's sample set: all 400 pairs (deterministic), or 10,000 uniform samples drawn with ``seed``."""
    if chain == "deterministic":
        return chain_transitions()
    return chain_uniform_samples(STOCHASTIC_SAMPLES, STOCHASTIC_SLIP, np.random.default_rng(seed))


def fit(algorithm: str, chain: str, seed: int, data: Transitions, ridge: float = 1e-3) -> PolicyIterationAlgorithm:
    """``algorithm`` fitted on ``data`` with the section IV-A hyperparameters."""
    env = gym.make("Chain-HAPI-v0")
    buffer = replay_buffer_from_arrays(data.obs, data.actions, data.rewards, data.next_obs, data.terminated,
                                       env.observation_space, env.action_space)
    cls, kwargs = ALGORITHMS[algorithm]
    return cls("HAPIPolicy", env, gamma=GAMMA, ridge=ridge, seed=seed, **kwargs).fit(buffer)


def optimal_count(model: PolicyIterationAlgorithm) -> int:
    """Number of the 200 non-absorbing states where the combined policy (``model.predict``) is optimal."""
    actions, _ = model.predict(STATES, deterministic=True)
    return int((np.asarray(actions).reshape(-1) == OPTIMAL).sum())


def tree_of(model: PolicyIterationAlgorithm) -> DecompositionTree:
    assert model.tree is not None
    return model.tree


# ------------------------------------------------------------------------------------------ exact values
def _outcomes(states: np.ndarray, action: int, slip: float) -> list[tuple[float, np.ndarray]]:
    """``[(probability, next_states)]`` of ``action`` in ``states`` (the intended move, then the slip)."""
    move = 1 if action == 1 else -1
    intended = np.clip(states + move, -CHAIN_HALF_LENGTH, CHAIN_HALF_LENGTH)
    reversed_move = np.clip(states - move, -CHAIN_HALF_LENGTH, CHAIN_HALF_LENGTH)
    return [(1.0 - slip, intended)] + ([(slip, reversed_move)] if slip > 0 else [])


def exact_q(slip: float, boundary: np.ndarray | None = None, iterations: int = 2000) -> np.ndarray:
    """Optimal ``Q(x, a)`` of the chain by value iteration, ``(201, 2)`` over states -100..100.

    ``boundary`` ``(201,)`` marks extra absorbing successors paid ``r_T`` = 100 (a sub-MDP's boundary, eq. 16).
    """
    params = ChainParams(slip=slip)
    states = np.arange(-CHAIN_HALF_LENGTH, CHAIN_HALF_LENGTH + 1)
    values = np.zeros(len(states))
    q = np.zeros((len(states), 2))
    for _ in range(iterations):
        for action in (0, 1):
            q[:, action] = 0.0
            for probability, next_states in _outcomes(states, action, slip):
                absorbed = next_states == 0
                if boundary is not None:
                    absorbed = absorbed | boundary[next_states + CHAIN_HALF_LENGTH]
                successor_values = values[next_states + CHAIN_HALF_LENGTH]
                backup = np.where(absorbed, params.goal_reward, params.step_reward + GAMMA * successor_values)
                q[:, action] += probability * backup
        new_values = q.max(axis=1)
        if np.max(np.abs(new_values - values)) < 1e-10:
            break
        values = new_values
    return q


def _chain_index(states: np.ndarray) -> np.ndarray:
    return np.asarray(states, dtype=np.int64).reshape(-1) + CHAIN_HALF_LENGTH


def sub_mdp_values(tree: DecompositionTree, slip: float) -> list[np.ndarray]:
    """Exact optimal value of each node's sub-MDP on the 200 states (NaN outside the states it may act on).

    Node ``i`` sees the states not claimed by nodes ``< i`` (``D_i``); a move into a claimed state is absorbing
    and paid ``r_T`` (eq. 16), exactly the relabelling of eq. (22) applied to every possible transition.
    """
    all_states = np.arange(-CHAIN_HALF_LENGTH, CHAIN_HALF_LENGTH + 1)
    region = np.full(len(all_states), -1)
    region[_chain_index(STATES)] = tree.region(STATES.astype(np.float64))
    values = []
    for index in range(len(tree)):
        claimed = (region >= 0) & (region < index)
        q = exact_q(slip, boundary=claimed)
        node_values = q.max(axis=1)[_chain_index(STATES)]
        values.append(np.where(region[_chain_index(STATES)] >= index, node_values, np.nan))
    return values


# --------------------------------------------------------------------------------------------- figures
def figure_policies(models: dict[str, PolicyIterationAlgorithm], chain: str, path: Path) -> None:
    """Fig. 5: HKLSPI's and HLSPI's local and combined policies, and the flat LSPI and KLSPI policies below."""
    panels = [("HKLSPI", True), ("HLSPI", True), ("KLSPI", False), ("LSPI", False)]
    rows = [len(tree_of(models[name])) + 1 if local else 1 for name, local in panels]
    fig, axes = plt.subplots(len(panels), 1, figsize=(11.0, 0.33 * sum(rows) + 0.9 * len(panels) + 0.8), sharex=True,
                             height_ratios=[r + 1.6 for r in rows], layout="constrained")
    for ax, (name, local) in zip(axes, panels, strict=True):
        model = models[name]
        plot_local_policies_1d(tree_of(model), STATES, ax, optimal_actions=OPTIMAL, show_local=local,
                               combined_label=r"$\pi_c$" if local else name, legend=ax is axes[0])
        ax.axvline(0.0, color="k", linestyle=":", linewidth=0.8)  # the absorbing state
        n_nodes = len(tree_of(model))
        sub = f", {n_nodes} sub-space{'s' if n_nodes > 1 else ''}" if local else ""
        ax.set_title(f"{name}: {optimal_count(model)}/200 states optimal{sub}", loc="left", fontsize="medium")
        if ax is not axes[-1]:
            ax.set_xlabel("")
    axes[-1].set_xlabel("chain state x (0 is absorbing; optimal: right for x < 0, left for x > 0)")
    fig.suptitle(f"Fig. 5 ({'a' if chain == 'deterministic' else 'b'}): local and combined policies, {chain} chain"
                 f" (gamma {GAMMA}, N_min {N_MIN}; row level up = right, down = left)")
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def figure_values(models: dict[str, dict[str, PolicyIterationAlgorithm]], path: Path) -> None:
    """Value curves: flat V against V*, HKLSPI's node values against their exact sub-MDP values, and Q(R) - Q(L)."""
    fig, axes = plt.subplots(len(CHAINS), 3, figsize=(17.0, 8.5), layout="constrained")
    x = STATES.reshape(-1)
    index = _chain_index(STATES)
    for row, (chain, slip) in enumerate(CHAINS.items()):
        q_star = exact_q(slip)[index]
        flat_ax, node_ax, gap_ax = axes[row]
        flat_ax.plot(x, q_star.max(axis=1), color="k", linewidth=2.2, label="exact $V^*$")
        for name, colour in (("KLSPI", "tab:red"), ("LSPI", "tab:orange")):
            flat_ax.plot(x, tree_of(models[chain][name]).nodes[0].value(STATES), color=colour, linewidth=1.4,
                         label=f"{name} $V$")
        flat_ax.set_title(f"{chain}: flat API must fit the whole $V^*$ at once", loc="left", fontsize="medium")
        flat_ax.set_xlabel("state x")
        flat_ax.set_ylabel("value")
        flat_ax.legend(fontsize="small")

        tree = tree_of(models[chain]["HKLSPI"])
        plot_node_values_1d(tree, STATES, node_ax, outside_alpha=0.0)
        acting = tree.region(STATES)
        for node_index, values in enumerate(sub_mdp_values(tree, slip)):
            node_ax.plot(x, np.where(acting == node_index, values, np.nan), color="k", linestyle=":", linewidth=1.2)
        node_ax.plot([], [], color="k", linestyle=":", label="exact, per sub-MDP")
        legend = node_ax.get_legend()
        if legend is not None:  # a colour per node is enough here: the nodes are ordered from the goal outwards
            legend.remove()
        node_ax.plot([], [], color="0.3", linewidth=2.0, label=f"learned $V_i$, {len(tree)} nodes ($\\pi_1$ at the goal)")
        node_ax.legend(handles=node_ax.get_lines()[-2:], fontsize="small", loc="lower center")
        node_ax.set_ylim(bottom=0.0)  # room for the legend under the curves (acting values are >= mu_i > 0)
        node_ax.set_xlabel("state x")
        node_ax.set_title(f"{chain}: HKLSPI node values $V_i$ where $\\pi_i$ acts (dashed: $\\mu_i$)", loc="left",
                          fontsize="medium")

        gap_ax.axhline(0.0, color="0.5", linewidth=0.8)
        gap_ax.plot(x, q_star[:, 1] - q_star[:, 0], color="k", linewidth=2.2, label="exact")
        flat_q = tree_of(models[chain]["KLSPI"]).nodes[0].q_function(STATES)
        gap_ax.plot(x, flat_q[:, 1] - flat_q[:, 0], color="tab:red", linewidth=1.4, label="KLSPI")
        hier_q = np.stack([node.q_function(STATES) for node in tree.nodes])[acting, np.arange(len(x))]
        gap_ax.plot(x, hier_q[:, 1] - hier_q[:, 0], color="tab:blue", linewidth=1.4, label="HKLSPI (acting node)")
        gap_ax.set_title(f"{chain}: action gap $Q(x,$right$) - Q(x,$left$)$ (sign = action; symlog)", loc="left",
                         fontsize="medium")
        gap_ax.set_xlabel("state x")
        # the exact gap of M_0 shrinks like gamma^|x|, below the flat fit's error; each sub-MDP restores it
        gap_ax.set_yscale("symlog", linthresh=1e-3)
        gap_ax.legend(fontsize="small", loc="upper right")
    save_figure_atomic(fig, path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- tables
def _summary(runs: list[Run], algorithm: str, chain: str, ridge: float) -> str:
    chosen = [r for r in runs if r.algorithm == algorithm and r.chain == chain and r.ridge == ridge]
    counts = np.array([r.optimal for r in chosen])
    nodes = np.array([r.nodes for r in chosen])
    node_text = f"{nodes.mean():.1f} ({nodes.min()}-{nodes.max()})" if nodes.min() != nodes.max() else f"{nodes[0]}"
    return (f"{counts.mean():.1f} | {counts.min()} | {counts.max()} | {int((counts == 200).sum())}/{len(counts)} | "
            f"{node_text}")


def write_report(runs: list[Run], seeds: int, elapsed: float, path: Path) -> None:
    seed0 = {(r.algorithm, r.chain): r for r in runs if r.seed == 0 and r.ridge == 1e-3}
    unregularised = {(r.algorithm, r.chain): r for r in runs if r.seed == 0 and r.ridge == 1e-9}
    lines = [
        "# Chain MDP: Fig. 5 and section IV-A",
        "",
        "Generated by `python -m benchmarks.chain_fig5 --update` (do not edit by hand); "
        f"{len(runs)} fits in {elapsed:.0f} s.",
        "",
        f"Setup: gamma {GAMMA}; deterministic chain from its 400 state-action pairs, stochastic chain (slip "
        f"{STOCHASTIC_SLIP}) from {STOCHASTIC_SAMPLES:,} uniform samples; LSPI: quartic basis of eq. (46) "
        "(`feature_scale=10/201`); KLSPI: Gaussian kernel, width 10, fixed dictionary {10 i | i = -9..9} (eq. 47); "
        f"HLSPI/HKLSPI: beta 0.3, N_min {N_MIN}. Other hyperparameters are the library defaults (relative ridge 1e-3, "
        "at most 30 policy iterations). *Optimal* counts the 200 non-absorbing states where the combined policy "
        "(`model.predict`) takes the optimal action; *nodes* is the number of sub-spaces (1 for LSPI/KLSPI).",
        "",
        "## Seed 0 (the fits in the figures)",
        "",
        "| algorithm | deterministic: optimal | nodes | stochastic: optimal | nodes | paper |",
        "|---|---|---|---|---|---|",
    ]
    for algorithm in ALGORITHMS:
        det, sto = seed0[(algorithm, "deterministic")], seed0[(algorithm, "stochastic")]
        paper = "; ".join(f"{chain}: {text}" for (name, chain), text in PAPER.items() if name == algorithm) or "-"
        lines.append(f"| {algorithm} | {det.optimal}/200 | {det.nodes} | {sto.optimal}/200 | {sto.nodes} | {paper} |")
    lines += [
        "",
        f"## Over {seeds} seeds",
        "",
        "Deterministic chain: the seed changes only the random initial policy (the 400 samples are fixed). "
        "Stochastic chain: it changes the initial policy and the 10,000-sample set.",
        "",
        "| algorithm | chain | optimal: mean | min | max | runs with 200/200 | nodes: mean (min-max) |",
        "|---|---|---|---|---|---|---|",
    ]
    for chain in CHAINS:
        for algorithm in ALGORITHMS:
            lines.append(f"| {algorithm} | {chain} | {_summary(runs, algorithm, chain, 1e-3)} |")
    lines += [
        "",
        f"## Sensitivity to the LSTDQ ridge (ridge 1e-9, {seeds} seeds)",
        "",
        "The library's relative ridge (1e-3 times the mean diagonal of Phi^T Phi) is large for the eq. (46) basis: "
        "with `feature_scale=10/201` the quartic feature reaches 5^4 = 625, so the mean diagonal is dominated by it "
        "and the ridge shrinks the constant feature strongly. Root max V (seed 0, deterministic) with ridge 1e-3 / "
        f"1e-9: LSPI {seed0[('LSPI', 'deterministic')].root_max_value:.2f} / "
        f"{unregularised[('LSPI', 'deterministic')].root_max_value:.2f}"
        " (exact V* peaks at 100). When max V <= 0 HAPI cannot split (tree.py), so HLSPI stays one node.",
        "",
        "| algorithm | chain | optimal: mean | min | max | runs with 200/200 | nodes: mean (min-max) |",
        "|---|---|---|---|---|---|---|",
    ]
    for chain in CHAINS:
        for algorithm in ALGORITHMS:
            lines.append(f"| {algorithm} | {chain} | {_summary(runs, algorithm, chain, 1e-9)} |")
    lines += [
        "",
        "## Figures",
        "",
        "* `chain_fig5_deterministic.png`, `chain_fig5_stochastic.png`: Fig. 5 (a), (b). Each row is a policy over "
        "the states -100..100; the line is up for *right* (action 1) and down for *left* (action 0) (the paper "
        "plots 1 for left and -1 for right). Grey marks where a local policy acts in the combined policy; red "
        "triangles mark states where the combined policy is not optimal.",
        "* `chain_fig5_values.png`: left, the flat LSPI/KLSPI value against the exact V*; middle, HKLSPI's node "
        "values on the states where each acts, against the exact optimal value of that node's sub-MDP (dotted; "
        "boundary moves paid r_T = 100, eq. 16) and its threshold mu_i (dashed); right, Q(right) - Q(left), whose "
        "sign is the greedy action, for the exact Q*, flat KLSPI and HKLSPI's acting node.",
        "",
    ]
    write_text_atomic(path, "\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per algorithm and chain (default 10)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default benchmarks/records/chain_fig5, not committed)")
    parser.add_argument("--update", action="store_true", help="write the committed docs/results/ files")
    args = parser.parse_args()
    if args.update and args.out is not None:
        parser.error("--update writes docs/results/; --out names another folder: give one of them")
    args.out = RESULTS if args.update else (SCRATCH if args.out is None else args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    runs: list[Run] = []
    figure_models: dict[str, dict[str, PolicyIterationAlgorithm]] = {chain: {} for chain in CHAINS}
    for chain in CHAINS:
        for seed in range(args.seeds):
            data = chain_data(chain, seed)
            for ridge in (1e-3, 1e-9):
                for algorithm in ALGORITHMS:
                    model = fit(algorithm, chain, seed, data, ridge)
                    tree = tree_of(model)
                    runs.append(Run(algorithm, chain, seed, ridge, optimal_count(model), len(tree), tree.nodes[0].max_value))
                    if seed == 0 and ridge == 1e-3:
                        figure_models[chain][algorithm] = model
        print(f"{chain}: {args.seeds} seeds fitted ({time.perf_counter() - start:.1f} s)")
    for chain in CHAINS:
        figure_policies(figure_models[chain], chain, args.out / f"chain_fig5_{chain}.png")
        for algorithm, model in figure_models[chain].items():
            print(f"  {chain:13s} {algorithm:6s} seed 0: {optimal_count(model)}/200 optimal, {len(tree_of(model))} nodes")
    figure_values(figure_models, args.out / "chain_fig5_values.png")
    elapsed = time.perf_counter() - start
    write_report(runs, args.seeds, elapsed, args.out / "chain_fig5.md")
    print(f"wrote {args.out}/chain_fig5.md and 3 PNGs in {elapsed:.1f} s")


if __name__ == "__main__":
    main()

"""The fitting pipeline: a batch of samples in, the final tree out (Algorithm 1, or one flat API fit).

:func:`fit_tree` is a pure function of the batch and the settings (and a seeded generator): the SB3 algorithms call
it from ``learn``/``fit``, and it runs without an environment. What the fit had to work around comes back as
messages in :attr:`FitResult.warnings`, for the caller to warn with.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_hapi.core.bounds import value_bounds
from sb3_hapi.core.choice import (
    at_horizon,
    candidate_label,
    candidate_solver,
    fit_and_choose,
    horizon_refit_gamma,
    refit_at_horizon,
)
from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.features import FeatureMap, KernelFeatures, gaussian_kernel
from sb3_hapi.core.goal import COST_FORM_GOAL_STEPS, cost_form_goal_reward, terminal_looks_like_failure, with_goal_reward
from sb3_hapi.core.lstdq import NumericalError
from sb3_hapi.core.selection import episode_starts
from sb3_hapi.core.solver import PolicyIterationSolver, SampleBatch
from sb3_hapi.core.stages import FitProgress, FitResult, StageResult, TreeStage, flat_fit_tree, timed
from sb3_hapi.core.tree import DecompositionTree, TreeNode, decompose, fit_root

__all__ = ["SELECTION_HORIZON", "NoTerminalSamples", "diagnose", "feature_condition",
           "fit_goal_task", "fit_tree", "flat_fit", "node_action_counts", "one_tree"]


#: The model-based choice needs at least this many terminal samples: with one, the k-NN model's terminal fit (over the
#: 16 nearest successors) cannot predict a goal, every candidate fails in the model and the tie keeps the first one,
#: the tree a single fit gives, so that tree is fitted alone (without the rollouts' cost).
MIN_MODEL_GOALS = 2
#: The longest model rollout of a candidate tree (``learn`` passes the env's time limit, if shorter).
SELECTION_HORIZON = 1_000
DIAGNOSTIC_ROWS = 65_536  # rows featurised at a time by the diagnostics (a multiple of the kernel's row block)
ILL_CONDITIONED = 1e12  # condition number above which a fit's feature matrix is reported as near-singular


class NoTerminalSamples(ValueError):
    """HAPI cannot decompose a batch without a terminal transition (eq. 16 needs a terminal reward)."""


def flat_fit(batch: SampleBatch, solver: PolicyIterationSolver, rng: np.random.Generator,
             progress: FitProgress | None = None) -> TreeStage:
    """One flat API fit (LSPI/KLSPI) on ``batch`` as a one-node tree (timed as ``root_s``)."""
    out = TreeStage()
    if progress is not None:
        progress(f"flat fit on {len(batch)} samples", passing=True)
    q_function, info = timed(out.timings, "root_s", lambda: solver.solve(batch, rng))
    out.tree = flat_fit_tree(q_function, info, q_function.value(batch.obs), batch)
    if progress is not None:
        progress(f"flat fit on {len(batch)} samples: {q_function.features.n_features} features, {info.iterations} "
                 f"iterations ({info.stop_reason})")
    return out


def one_tree(batch: SampleBatch, solver: PolicyIterationSolver, rng: np.random.Generator, config: HierarchyConfig,
             progress: FitProgress | None = None) -> TreeStage:
    """Algorithm 1 once with ``config``'s settings: the root (``root_s``, shared features), then the tree (``tree_s``);
    :func:`~sb3_hapi.core.tree.fit_root` then ``decompose`` from it is the same tree as ``decompose`` alone."""
    out = TreeStage()
    if progress is not None:
        progress(f"tree on {len(batch)} samples: root", passing=True)
    root = timed(out.timings, "root_s", lambda: fit_root(batch, solver, rng)) if config.shared_features else None
    grown = None if progress is None else lambda node: progress(f"tree: node {node.index + 1}", passing=True)
    out.tree = timed(out.timings, "tree_s", lambda: decompose(batch, solver, rng, config, on_node=grown, root=root))
    if progress is not None:
        progress(f"tree on {len(batch)} samples: {len(out.tree)} nodes (stopped: {out.tree.stop_reason or 'flat'}), "
                 f"{out.tree.nodes[0].q_function.features.n_features} features")
    return out


def fit_tree(
    batch: SampleBatch,
    solver: PolicyIterationSolver,
    hierarchy: HierarchyConfig | None,
    rng: np.random.Generator,
    *,
    width_solver: Callable[[float], PolicyIterationSolver] | None = None,
    seed: int = 0,
    horizon: int = SELECTION_HORIZON,
    on_node: Callable[[TreeNode], None] | None = None,
    flat_fallback: bool = False,
    progress: FitProgress | None = None,
) -> FitResult:
    """Fit the final tree on ``batch``: HAPI's decomposition when ``hierarchy`` is given, else one flat API fit.

    The stages (:func:`flat_fit`, :func:`one_tree` or :func:`~sb3_hapi.core.choice.fit_and_choose`, then
    :func:`diagnose`) return what they report; :meth:`FitResult.merge` gathers it. A solver with
    ``gamma_rule="horizon"`` fits at the batch's horizon (:func:`~sb3_hapi.core.choice.at_horizon`); with
    ``gamma_rule="auto"`` a model-based choice that cannot rank its candidates is followed by
    :func:`~sb3_hapi.core.choice.refit_at_horizon`, else by rollouts of up to :data:`SELECTION_HORIZON` steps
    (``long_horizon``). ``hapi/gamma`` records the discount of the fit.

    :param width_solver: the solver of a candidate whose kernel widths are scaled by a factor (model-based choice).
    :param seed: seeds the generators of the candidates after the first (the first draws from ``rng``).
    :param horizon: the longest model rollout of the model-based choice (``learn`` passes the env's time limit).
    :param on_node: called with each node of the returned tree, in order.
    :param flat_fallback: without a terminal sample, fit one flat node (with a warning) instead of raising
        :class:`NoTerminalSamples`.
    :param progress: called with a line per stage of a long fit (the candidates, the choice, the tree).
    """
    start = time.perf_counter()
    if len(batch) == 0:
        raise ValueError("no samples to fit: collect some (learn) or pass a non-empty replay buffer")
    solver, hierarchy, width_solver = at_horizon(batch, solver, hierarchy, width_solver)
    first_rng = copy.deepcopy(rng) if solver.gamma_rule == "auto" else None  # what the first candidate draws from
    result = FitResult()
    result.diagnostics["hapi/gamma"] = solver.gamma
    undecomposable = hierarchy is not None and isinstance(hierarchy.terminal_reward, str) and not batch.terminated.any()
    if undecomposable and not flat_fallback:
        raise NoTerminalSamples(
            f"none of the {len(batch)} samples is terminal, so HAPI cannot decompose them (eq. 16 needs a terminal "
            "reward): fit with samples that reach the goal at least once, pass terminal_reward= explicitly, or use "
            "the flat algorithm (LSPI/KLSPI)"
        )
    if undecomposable:
        result.warn("no_terminal",
            f"none of the {len(batch)} collected transitions is terminal (the goal was never reached), so HAPI cannot "
            "decompose (eq. 16 needs a terminal reward): a single flat node was fitted instead. Collect more (raise "
            "max_collection_steps or total_timesteps, or sticky_steps for longer exploratory moves) or pass "
            "terminal_reward= explicitly")
    choosing = hierarchy is not None and not undecomposable and hierarchy.selection == "model" and \
        len(hierarchy.candidates) > 1 and batch.terminated.sum() >= MIN_MODEL_GOALS
    starts = timed(result.timings, "starts_s", lambda: episode_starts(batch)) if choosing else np.zeros((0, 0))
    if hierarchy is None or undecomposable:
        result.merge(flat_fit(batch, solver, rng, progress))
    elif len(starts):  # a goal and starts to count the steps between: the model-based choice
        solvers = {(scale, gamma): candidate_solver(solver, scale, gamma, width_solver)
                   for _, scale, gamma in hierarchy.candidates}
        if progress is not None:
            progress(f"fitting {len(hierarchy.candidates)} candidate trees and the flat fit on {len(batch)} samples")
        refit_gamma = horizon_refit_gamma(batch, solver, hierarchy)  # None: longer model rollouts instead
        result.merge(fit_and_choose(batch, solvers, hierarchy, rng, starts, seed, horizon, progress,
                                    None if (refits := refit_gamma is not None) else SELECTION_HORIZON, first_alone=refits))
        if refit_gamma is not None and first_rng is not None and (at_long_horizon := refit_at_horizon(
                batch, solver, hierarchy, width_solver, result, first_rng, refit_gamma, progress)) is not None:
            result.merge(at_long_horizon)
        kept = next(c for c in result.selection_report or [] if c["chosen"])
        label = "the flat fit" if kept["flat"] else candidate_label((kept["beta"], kept["width_scale"], kept["gamma"]))
        failures = "not ranked" if kept["predicted_failures"] is None else f"{kept['predicted_failures']} predicted failures"
        if progress is not None:
            progress(f"kept {label}: {len(result.tree)} nodes (stopped: {result.tree.stop_reason or 'flat'}), {failures}")
    else:  # one tree, or nothing to choose between (no start or goal to count steps between)
        result.merge(one_tree(batch, solver, rng, hierarchy, progress))
    if on_node is not None:
        for node in result.tree.nodes:
            on_node(node)
    result.merge(timed(result.timings, "diagnostics_s", lambda: diagnose(
        result.tree, batch, solver.ridge, hierarchical=hierarchy is not None, fallback=undecomposable)))
    result.timings["total_s"] = time.perf_counter() - start
    return result


def fit_goal_task(batch: SampleBatch, solver: PolicyIterationSolver, hierarchy: HierarchyConfig | None,
                  rng: np.random.Generator, **options: Any) -> FitResult:
    """:func:`fit_tree` on ``batch`` in goal form: a cost-form batch first gets its goal reward
    (:func:`~sb3_hapi.core.goal.cost_form_goal_reward`). The result's notes and diagnostics
    (``hapi/gamma``, ``hapi/goal_reward``, ``hapi/raised_ridge_nodes``) and warnings say what was done, also where a
    node's values left what the rewards allow and it was re-solved with a larger ridge (``solver.bound_values``).

    :param options: :func:`fit_tree`'s keyword arguments.
    """
    goal_reward = cost_form_goal_reward(batch.rewards, batch.terminated)
    batch = with_goal_reward(batch, goal_reward)
    result, extra = fit_tree(batch, solver, hierarchy, rng, **options), StageResult()
    raised = {i: node.info.ridge_factor for i, node in enumerate(result.tree.nodes) if node.info.ridge_factor != 1.0}
    extra.diagnostics["hapi/raised_ridge_nodes"] = len(raised)
    if raised:
        low, high = value_bounds(batch.rewards, batch.terminated, float(result.diagnostics["hapi/gamma"]))
        nodes = ", ".join(f"node {i}: {factor:g} x" for i, factor in raised.items())
        extra.warn("raised_ridge",
            f"the values of some nodes left the range the rewards allow, [{low:.4g}, {high:.4g}] (LSTDQ diverged on "
            f"their samples), so they were re-solved with a larger ridge than ridge={solver.ridge:g} ({nodes}). More "
            "samples, or a larger ridge= from the start, avoid the re-solve")
    if goal_reward is not None:
        extra.notes.append(f"every reward is <= 0 and the episodes end at a goal (cost form): the fit rewards the "
                            f"{int(batch.terminated.sum())} goal transitions with {goal_reward:g} "
                            f"({COST_FORM_GOAL_STEPS:g} x the step cost)")
        extra.diagnostics["hapi/goal_reward"] = goal_reward
    result.merge(extra)
    return result


def diagnose(tree: DecompositionTree, batch: SampleBatch, ridge: float, *, hierarchical: bool,
             fallback: bool) -> StageResult:
    """Check ``tree`` (finite weights) and say what the fit worked around (messages, logger values)."""
    result = StageResult()
    for position, node in enumerate(tree.nodes):
        if not np.all(np.isfinite(node.q_function.weights)):
            raise NumericalError(f"node {position} of the fit has non-finite weights: the LSTDQ system is degenerate; "
                                 f"raise ridge (now {ridge:g}) or check the samples' rewards")
    n_actions = int(tree.nodes[0].q_function.weights.shape[0])
    missing: dict[int, list[int]] = {}
    for position, counts in enumerate(node_action_counts(tree, batch, n_actions)):
        if counts.any() and (counts == 0).any():
            missing[position] = np.flatnonzero(counts == 0).tolist()
    if missing:
        nodes = ", ".join(f"node {i}: action(s) {acts}" for i, acts in missing.items())
        result.warn("missing_actions",
            f"some actions never occur in a node's samples ({nodes}); the ridge (ridge={ridge:g}) keeps the solve finite "
            "and sets their Q-values to 0 there. Collect more varied samples (raise exploration_rate or "
            "collection_episodes)" + (" or raise n_min" if hierarchical else ""))
    root = tree.nodes[0]
    failure = terminal_looks_like_failure(batch.rewards, batch.terminated) if hierarchical else None
    if failure is not None:
        result.warn("terminal_failure", failure)
    if hierarchical and not fallback and len(tree) == 1 and root.max_value <= 0.0:
        fix = ("none of the samples is terminal (the goal was never reached): collect more (raise collection_episodes "
               "or total_timesteps)" if not batch.terminated.any() else "HAPI needs a positive terminal reward (a goal "
               "reward): check the env's rewards, wrap the env with sb3_hapi.wrappers.GoalReward (-1 per step, +100 at "
               "the goal) or pass a positive terminal_reward=")
        result.warn("no_split_value",
            f"the value function's maximum over the samples is {root.max_value:.4g} <= 0, so HAPI has no threshold "
            f"mu = beta * max V to split at (eq. 19) and the tree is a single flat node. {fix[0].upper()}{fix[1:]}")
    cycled = [i for i, node in enumerate(tree.nodes) if node.info.stop_reason == "cycled"]
    if cycled:
        result.notes.append(f"policy iteration cycled (a greedy policy came back) in node(s) {cycled} and stopped there "
                            "with the last weights; if the policy is poor, raise ridge or collect more samples")
    maps = {id(n.q_function.features): n.q_function.features for n in tree.nodes}
    condition = max(feature_condition(fmap, batch.obs) for fmap in maps.values())
    if condition > ILL_CONDITIONED:
        kernel = isinstance(root.q_function.features, KernelFeatures)
        regularised = (f"the relative ridge (ridge={ridge:g}) regularises every solve" if ridge > 0 else
                       "ridge=0 leaves the solves unregularised: pass ridge > 0 (default 1e-3)")
        cause = "the ALD dictionary's kernel matrix" if kernel else "the feature Gram matrix"
        fix = "raise ald_threshold or the kernel widths" if kernel else "lower degree or set feature_scale"
        result.warn("ill_conditioned", f"{cause} is near-singular (condition number {condition:.2e}); {regularised}. For a "
                               f"better-conditioned basis, {fix}")
    reasons: dict[str, int] = {}
    for node in tree.nodes:
        reasons[node.info.stop_reason] = reasons.get(node.info.stop_reason, 0) + 1
    result.diagnostics.update({
        "hapi/cycled_nodes": len(cycled),
        "hapi/stop_reasons": " ".join(f"{reason}={count}" for reason, count in sorted(reasons.items())),
        "hapi/nodes_missing_actions": len(missing),
        "hapi/feature_condition": condition,
        "hapi/flat_fallback": int(fallback),
    })
    return result


def node_action_counts(tree: DecompositionTree, batch: SampleBatch, n_actions: int) -> list[np.ndarray]:
    """Per node ``i``, the samples of ``D_i`` per action ``(n_actions,)``: as :func:`decompose` recorded them, else counted.

    ``D_i`` holds the samples that no earlier node claims (eqs. 20-21): ``region(x) >= i``. Counting it featurises the
    batch a block of rows at a time, so that the features of a large batch are never all in memory.
    """
    recorded = [node.action_counts for node in tree.nodes]
    if all(counts is not None and len(counts) == n_actions for counts in recorded):
        return [np.asarray(counts) for counts in recorded]
    if len(tree) == 1:
        return [np.bincount(batch.actions, minlength=n_actions)]
    region = np.concatenate([tree.region(batch.obs[lo : lo + DIAGNOSTIC_ROWS])
                             for lo in range(0, len(batch), DIAGNOSTIC_ROWS)])
    return [np.bincount(batch.actions[region >= position], minlength=n_actions) for position in range(len(tree))]


def feature_condition(feature_map: FeatureMap, obs: np.ndarray) -> float:
    """Condition number of a dictionary's kernel matrix (kernel features) or of the feature Gram matrix on ``obs``."""
    if isinstance(feature_map, KernelFeatures):
        gram = gaussian_kernel(feature_map.centres, feature_map.centres, feature_map.widths, periods=feature_map.periods)
    else:
        features = feature_map(obs[:: max(1, len(obs) // 2000)])
        gram = features.T @ features
    if gram.size == 0:
        return 1.0
    eigenvalues = np.linalg.eigvalsh(gram)
    top = float(eigenvalues[-1])
    return top / max(float(eigenvalues[0]), top * 1e-17) if top > 0 else float("inf")

"""The model-based choice among candidate trees (beyond the paper): fit every candidate on the samples, rank them
in a k-NN model of the samples (:mod:`sb3_hapi.core.selection`), keep the one with the fewest predicted steps; and the
discount rules that act on it (``gamma="horizon"``: :func:`at_horizon`, ``gamma="auto"``: :func:`refit_at_horizon`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sb3_hapi.core import streams
from sb3_hapi.core.config import PAPER_GAMMA, Candidate, HierarchyConfig
from sb3_hapi.core.horizon import horizon_gamma
from sb3_hapi.core.selection import TransitionModel, choose, episode_starts, informative, jittered, predicted_steps
from sb3_hapi.core.solver import FixedFeatureSpec, PolicyIterationSolver, SampleBatch
from sb3_hapi.core.stages import Comparison, FitProgress, FitResult, StageResult, TreeStage, flat_fit_tree, timed
from sb3_hapi.core.tree import DecompositionTree, RootFit, decompose, fit_root

__all__ = ["PARALLEL_GROUPS_MAX_SAMPLES", "SELECTION_MAX_SAMPLES", "CandidateTrees", "Ranking", "SolverKey",
           "at_horizon", "candidate_label", "candidate_solver", "fit_and_choose", "fit_candidates", "rank_in_model",
           "horizon_refit_gamma", "refit_at_horizon"]

#: Batches above this many samples compare the candidates on a random subsample of this size (the trees and the k-NN
#: model), then refit the chosen candidate on the whole batch: the choice's cost stops growing with the batch.
SELECTION_MAX_SAMPLES = 50_000
#: Batches up to this many samples fit their width groups' roots side by side; larger ones one group at a time, so
#: that one group's LSTDQ system (two ``(m, k)`` feature matrices) is in memory at once.
PARALLEL_GROUPS_MAX_SAMPLES = 100_000


#: A candidate's solver: ``(width_scale, gamma)``, ``gamma=None`` for the model's own discount.
SolverKey = tuple[float, float | None]


@dataclass
class CandidateTrees(StageResult):
    """:func:`fit_candidates`: one tree per candidate, and the flat fit of the first candidate's root; with
    ``first=``, also the roots fitted, for a later call that grows the other candidates (``prior=``)."""

    trees: list[DecompositionTree] = field(default_factory=list)
    flat: DecompositionTree | None = None
    roots: dict[SolverKey, RootFit | None] = field(default_factory=dict)


@dataclass
class Ranking(StageResult):
    """:func:`rank_in_model`: the chosen candidate and the per-candidate report."""

    chosen: int = 0
    report: list[dict[str, Any]] = field(default_factory=list)


def candidate_label(candidate: Candidate) -> str:
    """``beta=0.3, width_scale=1`` and, where the candidate sets one, ``gamma=0.9``."""
    beta, scale, gamma = candidate
    return f"beta={beta:g}, width_scale={scale:g}" + ("" if gamma is None else f", gamma={gamma:g}")


def candidate_solver(solver: PolicyIterationSolver, width_scale: float, gamma: float | None,
                     width_solver: Callable[[float], PolicyIterationSolver] | None) -> PolicyIterationSolver:
    """``solver`` with its kernel widths scaled by ``width_scale`` (through ``width_solver``) and its discount set."""
    scaled = solver if width_scale == 1.0 or width_solver is None else width_solver(width_scale)
    return scaled if gamma is None or gamma == scaled.gamma else replace(scaled, gamma=gamma)



def fit_candidates(batch: SampleBatch, solvers: dict[SolverKey, PolicyIterationSolver], config: HierarchyConfig,
                   rngs: list[np.random.Generator], progress: FitProgress | None = None, first: int | None = None,
                   prior: CandidateTrees | None = None) -> CandidateTrees:
    """One tree per ``(beta, width_scale, gamma)`` candidate of ``config`` on ``batch``, and the flat fit.

    Candidates with the same solver (kernel widths and discount) share one root fit
    (:func:`~sb3_hapi.core.tree.fit_root`); the first candidate draws from ``rngs[0]`` exactly as a single fit would,
    so it is the tree ``selection=None`` gives. The timings are ``root_s`` (the roots) and ``candidate_<i>_s`` (each
    tree's growth after its root). The flat fit is the one-node tree of the first candidate's root: flat API (KLSPI)
    on the same samples.

    :param first: fit only the first ``first`` candidates (and the flat fit), keeping their roots in the result.
    :param prior: such a result: its trees, flat fit and roots are reused, and only the other candidates are fitted
        (the trees are those of one call for every candidate).
    """
    out = CandidateTrees()
    candidates = list(config.candidates)
    wanted = range(len(candidates) if first is None else min(first, len(candidates)))
    groups: dict[SolverKey, list[int]] = {}
    for i, (_, scale, gamma) in enumerate(candidates):
        groups.setdefault((scale, gamma), []).append(i)
    threads = config.selection_threads or min(len(candidates), os.cpu_count() or 1)
    trees: list[DecompositionTree | None] = [None] * len(candidates)
    known: dict[SolverKey, RootFit | None] = {}
    if prior is not None:
        trees[: len(prior.trees)] = prior.trees
        out.flat, known = prior.flat, prior.roots

    def root_of(key: SolverKey) -> RootFit | None:
        if key in known:
            return known[key]
        if not config.shared_features:
            return None
        return timed(out.timings, "root_s", lambda: fit_root(batch, solvers[key], rngs[groups[key][0]]))

    def grow(i: int, root: RootFit | None) -> DecompositionTree:
        beta, scale, gamma = candidates[i]
        on_node = None if progress is None else \
            lambda node: progress(f"candidate {i + 1}/{len(candidates)}: node {node.index + 1}", passing=True)
        tree = timed(out.timings, f"candidate_{i}_s", lambda: decompose(batch, solvers[scale, gamma], rngs[i], config,
                                                                         beta, on_node=on_node, root=root))
        if progress is not None:
            progress(f"candidate {i + 1}/{len(candidates)} ({candidate_label(candidates[i])}): {len(tree)} nodes, "
                     f"{tree.nodes[0].q_function.features.n_features} features, {out.timings[f'candidate_{i}_s']:.1f} s")
        return tree

    todo = {key: [i for i in members if i in wanted and trees[i] is None] for key, members in groups.items()}
    todo = {key: members for key, members in todo.items() if members}
    # Large batches: one width group at a time, its system released before the next group's is built.
    batches = [list(todo)] if len(batch) <= PARALLEL_GROUPS_MAX_SAMPLES else [[key] for key in todo]
    with ThreadPoolExecutor(max_workers=threads) if threads > 1 else nullcontext() as pool:
        run: Callable[..., Any] = pool.map if pool is not None else map
        for scales in batches:
            roots = dict(zip(scales, run(root_of, scales), strict=True))
            first_root = roots.get(candidates[0][1:])
            if out.flat is None and first_root is not None:  # the root of the model's own widths is the flat fit
                out.flat = flat_fit_tree(first_root.q_function, first_root.info, first_root.values, batch)
            members = [i for scale in scales for i in todo[scale]]
            grown = run(lambda i, roots=roots: grow(i, roots[candidates[i][1:]]), members)
            for i, tree in zip(members, grown, strict=True):
                trees[i] = tree
            if first is not None:
                out.roots.update(roots)
            del roots, grown
    out.trees = [tree for tree in trees if tree is not None]
    return out


def rank_in_model(batch: SampleBatch, trees: list[DecompositionTree], config: HierarchyConfig, n_actions: int,
                  horizon: int, starts: np.ndarray | None = None) -> Ranking:
    """Roll every tree out in a k-NN model of ``batch`` and rank them (:func:`~sb3_hapi.core.selection.choose`: the
    fewest predicted failures, then steps to the goal), with the per-candidate report.

    :param starts: the rollouts' start states (default: ``episode_starts(batch)``).
    The timings are ``model_s`` (the starts and the k-NN model) and ``rollouts_s`` (the model rollouts).
    """
    out = Ranking()
    start = time.perf_counter()
    starts = episode_starts(batch) if starts is None else starts
    span = batch.obs.max(axis=0) - batch.obs.min(axis=0)
    span = np.where(span > 0, span, 1.0)
    model = TransitionModel.fit(batch, n_actions, 1.0 / span, config.model_neighbours)
    out.timings["model_s"] = time.perf_counter() - start
    steps, exact = timed(out.timings, "rollouts_s", lambda: predicted_steps(
        model, [tree.predict for tree in trees], model.wrap(jittered(starts, span)), horizon))
    out.chosen, ranked = choose(steps, horizon), informative(steps, horizon)
    labels = [*config.candidates, *[(None, 1.0, None)] * (len(trees) - len(config.candidates))]  # then the flat fit
    # predicted_steps: mean over the (jittered) starts that reach the goal in the model; a lower bound where not exact
    out.report = [
        {"beta": beta, "width_scale": scale, "gamma": gamma, "flat": beta is None, "nodes": len(tree),
         "chosen": i == out.chosen, "informative_model": ranked, "model_horizon": horizon,
         "predicted_failures": int((row > horizon).sum()),
         "exact": bool(ok.all()), "predicted_steps": float(row[row <= horizon].mean()) if (row <= horizon).any() else None,
         "first_start_steps": int(row[0]) if row[0] <= horizon else None, "first_start_exact": bool(ok[0])}
        for i, ((beta, scale, gamma), tree, row, ok) in enumerate(zip(labels, trees, steps, exact, strict=True))
    ]
    if not ranked:
        out.notes.append("every candidate fails from most starts in the model of the samples, so the model cannot "
                         "rank them: the first candidate (the tree selection=None fits) was kept")
    return out


def _fit_and_rank(batch: SampleBatch, solvers: dict[SolverKey, PolicyIterationSolver], config: HierarchyConfig,
                  rngs: list[np.random.Generator], starts: np.ndarray, horizon: int, out: StageResult,
                  progress: FitProgress | None, first_alone: bool) -> tuple[CandidateTrees, list[DecompositionTree],
                                                                            Ranking]:
    """:func:`fit_and_choose`'s candidates and their ranking within ``horizon`` steps (timed into ``out``); with
    ``first_alone``, the first candidate and the flat fit alone where neither can be ranked."""
    n_actions = next(iter(solvers.values())).n_actions
    prior = None
    if first_alone and len(config.candidates) > 1:
        alone = replace(config, candidates=config.candidates[:1])
        prior = timed(out.timings, "candidates_s", lambda: fit_candidates(batch, solvers, config, rngs, progress, first=1))
        probed = [*prior.trees, *([prior.flat] if prior.flat is not None else [])]
        if progress is not None:
            progress("the first candidate and the flat fit: model rollouts", passing=True)
        probe = timed(out.timings, "selection_s", lambda: rank_in_model(batch, probed, alone, n_actions, horizon, starts))
        if not probe.report[0]["informative_model"]:
            probe.notes.insert(0, "the first candidate and the flat fit fail from most starts in the model of the "
                                  f"samples, so the other {len(config.candidates) - 1} candidates were not fitted")
            return prior, probed, probe
        # the probe's cost; every candidate is ranked below, the first one's tree and root reused
        out.merge(StageResult(timings=prior.timings))
        out.merge(StageResult(timings=probe.timings))
    fitted = timed(out.timings, "candidates_s", lambda: fit_candidates(batch, solvers, config, rngs, progress,
                                                                       prior=prior))
    # The flat fit is a candidate too (last: a tie keeps a tree), so the choice never predicts worse than KLSPI.
    trees = [*fitted.trees, *([fitted.flat] if fitted.flat is not None else [])]
    if progress is not None:
        progress(f"choosing among {len(trees)} fits: model rollouts", passing=True)
    ranking = timed(out.timings, "selection_s", lambda: rank_in_model(batch, trees, config, n_actions, horizon, starts))
    return fitted, trees, ranking


def fit_and_choose(batch: SampleBatch, solvers: dict[SolverKey, PolicyIterationSolver], config: HierarchyConfig,
                   rng: np.random.Generator, starts: np.ndarray, seed: int, horizon: int,
                   progress: FitProgress | None = None, long_horizon: int | None = None,
                   first_alone: bool = False) -> TreeStage:
    """The model-based choice (beyond the paper): fit every candidate (:func:`fit_candidates`), rank them in a model
    of the samples (:func:`rank_in_model`), keep the one with the fewest predicted steps.

    Where the model cannot rank the candidates within ``horizon`` steps (every one fails from most starts) and
    ``long_horizon`` is longer, they are ranked again by rollouts of up to ``long_horizon`` steps, and that ranking
    is kept where it can rank them: the env's time limit (``horizon``) can be shorter than the way to the goal, as
    the paper's 10-step collection episodes on the P3-AT tracker are.

    Above :data:`SELECTION_MAX_SAMPLES` samples the candidates are compared on a random subsample of that size (from
    their own generators) and the chosen one is refitted on ``batch`` from the generator a whole-batch fit uses, with
    the features (ALD dictionary) of its compared fit: a dictionary over a random subsample of that size covers the
    visited states as one over every sample does, without an ALD pass over the whole batch. The choice then costs a
    bounded amount beside one whole-batch tree.

    With ``first_alone`` (a refit at the horizon follows where the model cannot rank: ``gamma="auto"``), the first
    candidate and the flat fit are fitted and ranked first; where both fail from most starts in the model, the other
    candidates are not fitted (the refit needs none of them), else they are, and all are ranked as without it.
    """
    n_actions = next(iter(solvers.values())).n_actions
    rngs = [rng] + [streams.candidate(seed, i) for i in range(1, len(config.candidates))]
    compared, compare_rngs = batch, rngs
    if len(batch) > SELECTION_MAX_SAMPLES:
        rows = np.sort(streams.subsample(seed).choice(len(batch), SELECTION_MAX_SAMPLES, replace=False))
        if batch.terminated[rows].any():
            compared = batch.subset(rows)
            compare_rngs = [streams.compared_candidate(seed, i) for i in range(len(config.candidates))]
    out = TreeStage()
    fitted, trees, ranking = _fit_and_rank(compared, solvers, config, compare_rngs, starts, horizon, out, progress,
                                           first_alone)
    if long_horizon is not None and long_horizon > horizon and not ranking.report[0]["informative_model"]:
        if progress is not None:
            progress(f"every fit fails from most starts within {horizon} steps in the model: rollouts of up to "
                     f"{long_horizon} steps", passing=True)
        longer = timed(out.timings, "selection_s", lambda: rank_in_model(compared, trees, config, n_actions,
                                                                          long_horizon, starts))
        if longer.report[0]["informative_model"]:
            longer.notes.insert(0, f"every candidate fails from most starts within {horizon} steps (the env's time "
                                   f"limit) in the model of the samples, so they were ranked by model rollouts of up "
                                   f"to {long_horizon} steps")
            ranking, longer, horizon = longer, ranking, long_horizon
        out.merge(StageResult(timings=longer.timings))  # the discarded ranking's cost
    out.merge(fitted)
    out.merge(ranking)
    out.report, out.comparison, chosen = ranking.report, Comparison(compared, trees, horizon), ranking.chosen
    if compared is batch:
        out.tree = trees[chosen]
        return out
    if progress is not None:
        progress(f"refitting the chosen fit on all {len(batch)} samples", passing=True)

    def reusing(solver: PolicyIterationSolver) -> PolicyIterationSolver:  # the compared fit's features, for the refit
        return replace(solver, feature_spec=FixedFeatureSpec(trees[chosen].nodes[0].q_function.features))

    if chosen >= len(config.candidates):  # the flat fit, refitted on the whole batch
        q_function, info = timed(out.timings, "refit_s", lambda: reusing(solvers[1.0, None]).solve(batch, rngs[0]))
        out.notes.append(f"the candidates were compared on {len(compared)} of the {len(batch)} samples; the chosen "
                         "flat fit was refitted on all of them")
        out.tree = flat_fit_tree(q_function, info, q_function.value(batch.obs), batch)
        return out
    beta, scale, gamma = config.candidates[chosen]
    out.notes.append(f"the {len(config.candidates)} candidate trees were compared on {len(compared)} of the "
                     f"{len(batch)} samples (a random subsample); the chosen one "
                     f"({candidate_label(config.candidates[chosen])}) was refitted on all of them")
    out.tree = timed(out.timings, "refit_s", lambda: decompose(batch, reusing(solvers[scale, gamma]), rngs[chosen],
                                                                config, beta))
    return out


def at_horizon(batch: SampleBatch, solver: PolicyIterationSolver, hierarchy: HierarchyConfig | None,
               width_solver: Callable[[float], PolicyIterationSolver] | None) -> tuple[
                   PolicyIterationSolver, HierarchyConfig | None, Callable[[float], PolicyIterationSolver] | None]:
    """A fit's solver, hierarchy and width solver with ``gamma="horizon"``: every solver at the discount of
    ``batch``'s horizon (:func:`~sb3_hapi.core.horizon.horizon_gamma`), and, where that is longer than the paper's,
    the paper's discount as one more candidate of the model-based choice. Otherwise they are returned as they are."""
    if solver.gamma_rule != "horizon":
        return solver, hierarchy, width_solver
    gamma = horizon_gamma(batch)
    solver = replace(solver, gamma=gamma, gamma_rule=None)
    scaled = width_solver

    def width_solver_at_horizon(scale: float) -> PolicyIterationSolver:
        assert scaled is not None
        return replace(scaled(scale), gamma=gamma, gamma_rule=None)

    if hierarchy is not None and hierarchy.selection == "model" and gamma > PAPER_GAMMA:
        hierarchy = replace(hierarchy, candidates=(*hierarchy.candidates, (hierarchy.beta, 1.0, PAPER_GAMMA)))
    return solver, hierarchy, None if scaled is None else width_solver_at_horizon


def horizon_refit_gamma(batch: SampleBatch, solver: PolicyIterationSolver, hierarchy: HierarchyConfig) -> float | None:
    """The discount :func:`refit_at_horizon` refits at where the model cannot rank the candidates: the horizon's
    (:func:`~sb3_hapi.core.horizon.horizon_gamma`) with ``gamma="auto"``, a first candidate that keeps the model's
    discount and a horizon longer than ``solver``'s; else ``None`` (no refit)."""
    if solver.gamma_rule != "auto" or hierarchy.candidates[0][2] is not None:
        return None
    gamma = horizon_gamma(batch)
    return gamma if gamma > solver.gamma else None


def refit_at_horizon(batch: SampleBatch, solver: PolicyIterationSolver, hierarchy: HierarchyConfig,
                     width_solver: Callable[[float], PolicyIterationSolver] | None, chosen: FitResult,
                     rng: np.random.Generator, gamma: float, progress: FitProgress | None = None) -> TreeStage | None:
    """``gamma="auto"``: where the model-based choice of ``chosen`` could not rank its candidates (every one fails
    from most starts in the model, :func:`~sb3_hapi.core.selection.informative`), the first candidate refitted on
    ``batch`` at ``gamma`` (the horizon's, :func:`horizon_refit_gamma`), with the features (ALD dictionary) of its
    compared fit. Its root's policy iteration starts from that fit's root weights (with ``shared_features``; else
    from a random policy drawn from ``rng``, the generator the first candidate drew from).

    ``None`` where the model could rank the candidates. The stage's report and comparison are ``chosen``'s with the
    refitted tree added last (timed as ``horizon_s``).
    """
    report, comparison = chosen.selection_report, chosen.comparison
    beta, scale, _ = hierarchy.candidates[0]
    if not report or comparison is None or report[0]["informative_model"]:
        return None
    if progress is not None:
        progress(f"every candidate fails from most starts in the model: refitting at the horizon's gamma={gamma:.3f}",
                 passing=True)
    first = comparison.trees[0].nodes[0].q_function
    refit = replace(candidate_solver(solver, scale, None, width_solver), gamma=gamma, gamma_rule=None,
                    feature_spec=FixedFeatureSpec(first.features))

    def grow() -> DecompositionTree:
        if not hierarchy.shared_features:
            return decompose(batch, refit, rng, hierarchy, beta)
        return decompose(batch, refit, rng, hierarchy, beta, root=fit_root(batch, refit, rng, initial_weights=first.weights))

    out = TreeStage()
    out.tree = timed(out.timings, "horizon_s", grow)
    out.report = [{**row, "chosen": False} for row in report] + [{
        "beta": beta, "width_scale": scale, "gamma": gamma, "flat": False, "nodes": len(out.tree), "chosen": True,
        "informative_model": False, "model_horizon": comparison.horizon, "horizon_refit": True,
        "predicted_failures": None, "exact": False, "predicted_steps": None, "first_start_steps": None,
        "first_start_exact": False}]
    out.comparison = Comparison(comparison.batch, [*comparison.trees, out.tree], comparison.horizon)
    out.diagnostics["hapi/gamma"] = gamma
    out.notes.append(f"every candidate failed from most starts in the model of the samples at gamma={solver.gamma:g}, "
                     f"a discount too short for goals this far: the first candidate was refitted at the horizon's "
                     f"gamma={gamma:.3f} (gamma='auto')")
    return out

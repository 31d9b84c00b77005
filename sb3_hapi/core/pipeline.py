"""The fitting pipeline: a batch of samples in, the final tree out (Algorithm 1, or one flat API fit).

:func:`fit_tree` is a pure function of the batch and the settings (and a seeded generator): the SB3 algorithms call
it from ``learn``/``fit``, and it runs without an environment. What the fit had to work around comes back as
messages in :attr:`FitResult.warnings`, for the caller to warn with.
"""

from __future__ import annotations

import copy
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple, Protocol

import numpy as np

from sb3_hapi.core import streams
from sb3_hapi.core.bounds import value_bounds
from sb3_hapi.core.config import PAPER_GAMMA, Candidate, HierarchyConfig
from sb3_hapi.core.features import FeatureMap, KernelFeatures, gaussian_kernel
from sb3_hapi.core.goal import COST_FORM_GOAL_STEPS, cost_form_goal_reward, terminal_looks_like_failure, with_goal_reward
from sb3_hapi.core.horizon import horizon_gamma
from sb3_hapi.core.lstdq import NumericalError
from sb3_hapi.core.policy_iteration import PolicyIterationInfo
from sb3_hapi.core.selection import TransitionModel, choose, episode_starts, informative, jittered, predicted_steps
from sb3_hapi.core.solver import FixedFeatureSpec, PolicyIterationSolver, QFunction, SampleBatch
from sb3_hapi.core.tree import DecompositionTree, RootFit, TreeNode, decompose, fit_root, flat_tree

__all__ = ["SELECTION_HORIZON", "CandidateTrees", "Comparison", "FitProgress", "FitResult", "FitWarning",
           "NoTerminalSamples", "Ranking", "StageResult", "TreeStage", "at_horizon", "diagnose", "fit_and_choose",
           "fit_candidates", "refit_at_horizon", "fit_goal_task", "fit_tree", "flat_fit", "one_tree", "rank_in_model"]


class FitProgress(Protocol):
    """Where a long fit reports its stages: one line per stage (the candidates, the choice, the tree), and with
    ``passing=True`` the nodes as they are grown (a progress bar shows them; a log may skip them)."""

    def __call__(self, message: str, *, passing: bool = False) -> None: ...

#: The model-based choice needs at least this many terminal samples: with one, the k-NN model's terminal fit (over the
#: 16 nearest successors) cannot predict a goal, every candidate fails in the model and the tie keeps the first one,
#: the tree a single fit gives, so that tree is fitted alone (without the rollouts' cost).
MIN_MODEL_GOALS = 2
#: The longest model rollout of a candidate tree (``learn`` passes the env's time limit, if shorter).
SELECTION_HORIZON = 1_000
#: Batches above this many samples compare the candidates on a random subsample of this size (the trees and the k-NN
#: model), then refit the chosen candidate on the whole batch: the choice's cost stops growing with the batch.
SELECTION_MAX_SAMPLES = 50_000
DIAGNOSTIC_ROWS = 65_536  # rows featurised at a time by the diagnostics (a multiple of the kernel's row block)
ILL_CONDITIONED = 1e12  # condition number above which a fit's feature matrix is reported as near-singular


class FitWarning(NamedTuple):
    """A message for a :class:`~sb3_hapi.core.validation.HAPIWarning` and the condition it reports: ``no_terminal``
    (no goal in the samples: one flat node), ``raised_ridge`` (values out of bounds, re-solved), ``missing_actions``,
    ``terminal_failure`` (terminations look like failures), ``no_split_value`` (max V <= 0: no split) or
    ``ill_conditioned`` (a near-singular basis)."""

    kind: str
    message: str


class NoTerminalSamples(ValueError):
    """HAPI cannot decompose a batch without a terminal transition (eq. 16 needs a terminal reward)."""


@dataclass(frozen=True)
class Comparison:
    """What the model-based choice compared: for benchmarks that score every candidate, not only the kept one."""

    #: The samples the candidates were ranked on: the fit's batch (in goal form), or its random subsample above
    #: ``SELECTION_MAX_SAMPLES`` (50,000) samples.
    batch: SampleBatch
    #: The candidate trees, then the flat fit, in the order of :attr:`FitResult.selection_report`.
    trees: list[DecompositionTree]
    #: The longest model rollout.
    horizon: int


@dataclass
class StageResult:
    """What a stage of the fit reports beside its value; :meth:`FitResult.merge` gathers the stages in one place."""

    #: Wall time of each stage in seconds (see :attr:`FitResult.timings`).
    timings: dict[str, float] = field(default_factory=dict)
    #: Messages for the log only (not warnings).
    notes: list[str] = field(default_factory=list)
    #: Messages for a :class:`~sb3_hapi.core.validation.HAPIWarning`, each with the condition it reports.
    warnings: list[FitWarning] = field(default_factory=list)
    #: Logger values (``hapi/...``).
    diagnostics: dict[str, float | str] = field(default_factory=dict)

    def warn(self, kind: str, message: str) -> None:
        """Add a warning message about the condition ``kind`` (one of :data:`FitWarning`'s kinds)."""
        self.warnings.append(FitWarning(kind, message))

    def merge(self, stage: StageResult) -> None:
        """Add a later stage's timings (summed), notes, warnings and logger values to these."""
        for key, seconds in stage.timings.items():
            self.timings[key] = self.timings.get(key, 0.0) + seconds
        self.notes += stage.notes
        self.warnings += stage.warnings
        self.diagnostics.update(stage.diagnostics)


@dataclass
class CandidateTrees(StageResult):
    """:func:`fit_candidates`: one tree per candidate, and the flat fit of the first candidate's root."""

    trees: list[DecompositionTree] = field(default_factory=list)
    flat: DecompositionTree | None = None


@dataclass
class Ranking(StageResult):
    """:func:`rank_in_model`: the chosen candidate and the per-candidate report."""

    chosen: int = 0
    report: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class TreeStage(StageResult):
    """A stage that gives the fit's tree: the flat fit, one tree, or the model-based choice (with its report)."""

    tree: DecompositionTree = field(default_factory=lambda: DecompositionTree())
    report: list[dict[str, Any]] | None = None
    comparison: Comparison | None = None


@dataclass
class FitResult(StageResult):
    """A fitted tree with what the fit measured and reported.

    :attr:`timings` holds ``root_s`` (root fits: features, system, API), ``tree_s`` (one tree's growth after its root)
    or ``candidates_s`` (all candidates, roots included) with ``candidate_<i>_s`` (each candidate's growth),
    ``starts_s`` (the episode starts), ``selection_s`` with ``model_s`` (k-NN model) and ``rollouts_s``, ``refit_s``
    (the chosen candidate on the whole batch, when compared on a subsample), ``diagnostics_s`` and ``total_s``.
    Stages run in threads sum their threads' times.
    """

    tree: DecompositionTree = field(default_factory=lambda: DecompositionTree())
    #: One dict per candidate of the model-based choice (``None`` when one tree was fitted).
    selection_report: list[dict[str, Any]] | None = None
    #: The trees and samples of the model-based choice (``None`` when one tree was fitted).
    comparison: Comparison | None = None

    def merge(self, stage: StageResult) -> None:
        """:meth:`StageResult.merge`; a :class:`TreeStage` also gives the tree, the report and the comparison."""
        super().merge(stage)
        if isinstance(stage, TreeStage):
            self.tree, self.selection_report, self.comparison = stage.tree, stage.report, stage.comparison


#: Batches up to this many samples fit their width groups' roots side by side; larger ones one group at a time, so
#: that one group's LSTDQ system (two ``(m, k)`` feature matrices) is in memory at once.
PARALLEL_GROUPS_MAX_SAMPLES = 100_000


_TIMINGS_LOCK = threading.Lock()


def _timed(timings: dict[str, float], key: str, fn: Callable[[], Any]) -> Any:
    """``fn()``, adding its wall time to ``timings[key]`` (summed: calls from several threads add up)."""
    start = time.perf_counter()
    try:
        return fn()
    finally:
        seconds = time.perf_counter() - start
        with _TIMINGS_LOCK:
            timings[key] = timings.get(key, 0.0) + seconds


#: A candidate's solver: ``(width_scale, gamma)``, ``gamma=None`` for the model's own discount.
SolverKey = tuple[float, float | None]


def candidate_label(candidate: Candidate) -> str:
    """``beta=0.3, width_scale=1`` and, where the candidate sets one, ``gamma=0.9``."""
    beta, scale, gamma = candidate
    return f"beta={beta:g}, width_scale={scale:g}" + ("" if gamma is None else f", gamma={gamma:g}")


def candidate_solver(solver: PolicyIterationSolver, width_scale: float, gamma: float | None,
                     width_solver: Callable[[float], PolicyIterationSolver] | None) -> PolicyIterationSolver:
    """``solver`` with its kernel widths scaled by ``width_scale`` (through ``width_solver``) and its discount set."""
    scaled = solver if width_scale == 1.0 or width_solver is None else width_solver(width_scale)
    return scaled if gamma is None or gamma == scaled.gamma else replace(scaled, gamma=gamma)


def flat_fit_tree(q_function: QFunction, info: PolicyIterationInfo, values: np.ndarray,
                  batch: SampleBatch) -> DecompositionTree:
    """:func:`~sb3_hapi.core.tree.flat_tree` of a flat API fit on ``batch`` with values ``values`` at its states."""
    return flat_tree(q_function, info, len(batch), float(values.max()),
                     np.bincount(batch.actions, minlength=int(q_function.weights.shape[0])))


def fit_candidates(batch: SampleBatch, solvers: dict[SolverKey, PolicyIterationSolver], config: HierarchyConfig,
                   rngs: list[np.random.Generator], progress: FitProgress | None = None) -> CandidateTrees:
    """One tree per ``(beta, width_scale, gamma)`` candidate of ``config`` on ``batch``, and the flat fit.

    Candidates with the same solver (kernel widths and discount) share one root fit
    (:func:`~sb3_hapi.core.tree.fit_root`); the first candidate draws from ``rngs[0]`` exactly as a single fit would,
    so it is the tree ``selection=None`` gives. The timings are ``root_s`` (the roots) and ``candidate_<i>_s`` (each
    tree's growth after its root). The flat fit is the one-node tree of the first candidate's root: flat API (KLSPI)
    on the same samples.
    """
    out = CandidateTrees()
    candidates = list(config.candidates)
    groups: dict[SolverKey, list[int]] = {}
    for i, (_, scale, gamma) in enumerate(candidates):
        groups.setdefault((scale, gamma), []).append(i)
    threads = config.selection_threads or min(len(candidates), os.cpu_count() or 1)
    trees: list[DecompositionTree | None] = [None] * len(candidates)

    def root_of(key: SolverKey) -> RootFit | None:
        if not config.shared_features:
            return None
        return _timed(out.timings, "root_s", lambda: fit_root(batch, solvers[key], rngs[groups[key][0]]))

    def grow(i: int, root: RootFit | None) -> DecompositionTree:
        beta, scale, gamma = candidates[i]
        on_node = None if progress is None else \
            lambda node: progress(f"candidate {i + 1}/{len(candidates)}: node {node.index + 1}", passing=True)
        tree = _timed(out.timings, f"candidate_{i}_s", lambda: decompose(batch, solvers[scale, gamma], rngs[i], config,
                                                                         beta, on_node=on_node, root=root))
        if progress is not None:
            progress(f"candidate {i + 1}/{len(candidates)} ({candidate_label(candidates[i])}): {len(tree)} nodes, "
                     f"{tree.nodes[0].q_function.features.n_features} features, {out.timings[f'candidate_{i}_s']:.1f} s")
        return tree

    # Large batches: one width group at a time, its system released before the next group's is built.
    batches = [list(groups)] if len(batch) <= PARALLEL_GROUPS_MAX_SAMPLES else [[scale] for scale in groups]
    with ThreadPoolExecutor(max_workers=threads) if threads > 1 else nullcontext() as pool:
        run: Callable[..., Any] = pool.map if pool is not None else map
        for scales in batches:
            roots = dict(zip(scales, run(root_of, scales), strict=True))
            first = roots.get(candidates[0][1:])
            if out.flat is None and first is not None:  # the root of the model's own widths is the flat fit
                out.flat = flat_fit_tree(first.q_function, first.info, first.values, batch)
            members = [i for scale in scales for i in groups[scale]]
            grown = run(lambda i, roots=roots: grow(i, roots[candidates[i][1:]]), members)
            for i, tree in zip(members, grown, strict=True):
                trees[i] = tree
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
    steps, exact = _timed(out.timings, "rollouts_s", lambda: predicted_steps(
        model, [tree.predict for tree in trees], jittered(starts, span), horizon))
    out.chosen, ranked = choose(steps, horizon), informative(steps, horizon)
    labels = [*config.candidates, *[(None, 1.0, None)] * (len(trees) - len(config.candidates))]  # then the flat fit
    # predicted_steps: mean over the (jittered) starts that reach the goal in the model; a lower bound where not exact
    out.report = [
        {"beta": beta, "width_scale": scale, "gamma": gamma, "flat": beta is None, "nodes": len(tree),
         "chosen": i == out.chosen, "informative_model": ranked, "predicted_failures": int((row > horizon).sum()),
         "exact": bool(ok.all()), "predicted_steps": float(row[row <= horizon].mean()) if (row <= horizon).any() else None,
         "first_start_steps": int(row[0]) if row[0] <= horizon else None, "first_start_exact": bool(ok[0])}
        for i, ((beta, scale, gamma), tree, row, ok) in enumerate(zip(labels, trees, steps, exact, strict=True))
    ]
    if not ranked:
        out.notes.append("every candidate fails from most starts in the model of the samples, so the model cannot "
                         "rank them: the first candidate (the tree selection=None fits) was kept")
    return out


def fit_and_choose(batch: SampleBatch, solvers: dict[SolverKey, PolicyIterationSolver], config: HierarchyConfig,
                   rng: np.random.Generator, starts: np.ndarray, seed: int, horizon: int,
                   progress: FitProgress | None = None) -> TreeStage:
    """The model-based choice (beyond the paper): fit every candidate (:func:`fit_candidates`), rank them in a model
    of the samples (:func:`rank_in_model`), keep the one with the fewest predicted steps.

    Above :data:`SELECTION_MAX_SAMPLES` samples the candidates are compared on a random subsample of that size (from
    their own generators) and the chosen one is refitted on ``batch`` from the generator a whole-batch fit uses, with
    the features (ALD dictionary) of its compared fit: a dictionary over a random subsample of that size covers the
    visited states as one over every sample does, without an ALD pass over the whole batch. The choice then costs a
    bounded amount beside one whole-batch tree.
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
    fitted = _timed(out.timings, "candidates_s", lambda: fit_candidates(compared, solvers, config, compare_rngs, progress))
    # The flat fit is a candidate too (last: a tie keeps a tree), so the choice never predicts worse than KLSPI.
    trees = [*fitted.trees, *([fitted.flat] if fitted.flat is not None else [])]
    if progress is not None:
        progress(f"choosing among {len(trees)} fits: model rollouts", passing=True)
    ranking = _timed(out.timings, "selection_s", lambda: rank_in_model(compared, trees, config, n_actions, horizon,
                                                                         starts))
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
        q_function, info = _timed(out.timings, "refit_s", lambda: reusing(solvers[1.0, None]).solve(batch, rngs[0]))
        out.notes.append(f"the candidates were compared on {len(compared)} of the {len(batch)} samples; the chosen "
                         "flat fit was refitted on all of them")
        out.tree = flat_fit_tree(q_function, info, q_function.value(batch.obs), batch)
        return out
    beta, scale, gamma = config.candidates[chosen]
    out.notes.append(f"the {len(config.candidates)} candidate trees were compared on {len(compared)} of the "
                     f"{len(batch)} samples (a random subsample); the chosen one "
                     f"({candidate_label(config.candidates[chosen])}) was refitted on all of them")
    out.tree = _timed(out.timings, "refit_s", lambda: decompose(batch, reusing(solvers[scale, gamma]), rngs[chosen],
                                                                config, beta))
    return out


def flat_fit(batch: SampleBatch, solver: PolicyIterationSolver, rng: np.random.Generator,
             progress: FitProgress | None = None) -> TreeStage:
    """One flat API fit (LSPI/KLSPI) on ``batch`` as a one-node tree (timed as ``root_s``)."""
    out = TreeStage()
    if progress is not None:
        progress(f"flat fit on {len(batch)} samples", passing=True)
    q_function, info = _timed(out.timings, "root_s", lambda: solver.solve(batch, rng))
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
    root = _timed(out.timings, "root_s", lambda: fit_root(batch, solver, rng)) if config.shared_features else None
    grown = None if progress is None else lambda node: progress(f"tree: node {node.index + 1}", passing=True)
    out.tree = _timed(out.timings, "tree_s", lambda: decompose(batch, solver, rng, config, on_node=grown, root=root))
    if progress is not None:
        progress(f"tree on {len(batch)} samples: {len(out.tree)} nodes (stopped: {out.tree.stop_reason or 'flat'}), "
                 f"{out.tree.nodes[0].q_function.features.n_features} features")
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


def refit_at_horizon(batch: SampleBatch, solver: PolicyIterationSolver, hierarchy: HierarchyConfig,
                     width_solver: Callable[[float], PolicyIterationSolver] | None, chosen: FitResult,
                     rng: np.random.Generator, progress: FitProgress | None = None) -> TreeStage | None:
    """``gamma="auto"``: where the model-based choice of ``chosen`` could not rank its candidates (every one fails
    from most starts in the model, :func:`~sb3_hapi.core.selection.informative`), the first candidate refitted on
    ``batch`` at the discount of the batch's horizon (:func:`~sb3_hapi.core.horizon.horizon_gamma`), with the
    features (ALD dictionary) of its compared fit and from ``rng`` (the generator the first candidate drew from).

    ``None`` where the model could rank the candidates, the horizon's discount is not longer than ``solver``'s, or
    the first candidate sets its own discount. The stage's report and comparison are ``chosen``'s with the refitted
    tree added last (timed as ``horizon_s``).
    """
    report, comparison = chosen.selection_report, chosen.comparison
    beta, scale, own_gamma = hierarchy.candidates[0]
    if not report or comparison is None or report[0]["informative_model"] or own_gamma is not None:
        return None
    gamma = horizon_gamma(batch)
    if gamma <= solver.gamma:
        return None
    if progress is not None:
        progress(f"every candidate fails from most starts in the model: refitting at the horizon's gamma={gamma:.3f}",
                 passing=True)
    features = comparison.trees[0].nodes[0].q_function.features
    refit = replace(candidate_solver(solver, scale, None, width_solver), gamma=gamma, gamma_rule=None,
                    feature_spec=FixedFeatureSpec(features))
    out = TreeStage()
    out.tree = _timed(out.timings, "horizon_s", lambda: decompose(batch, refit, rng, hierarchy, beta))
    out.report = [{**row, "chosen": False} for row in report] + [{
        "beta": beta, "width_scale": scale, "gamma": gamma, "flat": False, "nodes": len(out.tree), "chosen": True,
        "informative_model": False, "horizon_refit": True, "predicted_failures": None, "exact": False,
        "predicted_steps": None, "first_start_steps": None, "first_start_exact": False}]
    out.comparison = Comparison(comparison.batch, [*comparison.trees, out.tree], comparison.horizon)
    out.diagnostics["hapi/gamma"] = gamma
    out.notes.append(f"every candidate failed from most starts in the model of the samples at gamma={solver.gamma:g}, "
                     f"a discount too short for goals this far: the first candidate was refitted at the horizon's "
                     f"gamma={gamma:.3f} (gamma='auto')")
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

    The stages (:func:`flat_fit`, :func:`one_tree` or :func:`fit_and_choose`, then :func:`diagnose`) return what
    they report; :meth:`FitResult.merge` gathers it. A solver with ``gamma_rule="horizon"`` fits at the batch's
    horizon (:func:`at_horizon`); with ``gamma_rule="auto"`` a model-based choice that cannot rank its candidates is
    followed by :func:`refit_at_horizon`. ``hapi/gamma`` records the discount of the fit.

    :param width_solver: the solver of a candidate whose kernel widths are scaled by a factor (model-based choice).
    :param seed: seeds the generators of the candidates after the first (the first draws from ``rng``).
    :param horizon: the longest model rollout of the model-based choice.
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
    starts = _timed(result.timings, "starts_s", lambda: episode_starts(batch)) if choosing else np.zeros((0, 0))
    if hierarchy is None or undecomposable:
        result.merge(flat_fit(batch, solver, rng, progress))
    elif len(starts):  # a goal and starts to count the steps between: the model-based choice
        solvers = {(scale, gamma): candidate_solver(solver, scale, gamma, width_solver)
                   for _, scale, gamma in hierarchy.candidates}
        if progress is not None:
            progress(f"fitting {len(hierarchy.candidates)} candidate trees and the flat fit on {len(batch)} samples")
        result.merge(fit_and_choose(batch, solvers, hierarchy, rng, starts, seed, horizon, progress))
        at_long_horizon = None if first_rng is None else \
            refit_at_horizon(batch, solver, hierarchy, width_solver, result, first_rng, progress)
        if at_long_horizon is not None:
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
    result.merge(_timed(result.timings, "diagnostics_s", lambda: diagnose(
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
        gram = gaussian_kernel(feature_map.centres, feature_map.centres, feature_map.widths)
    else:
        features = feature_map(obs[:: max(1, len(obs) // 2000)])
        gram = features.T @ features
    if gram.size == 0:
        return 1.0
    eigenvalues = np.linalg.eigvalsh(gram)
    top = float(eigenvalues[-1])
    return top / max(float(eigenvalues[0]), top * 1e-17) if top > 0 else float("inf")

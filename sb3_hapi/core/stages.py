"""What the stages of a fit return (:class:`TreeStage`, :class:`FitResult`, ...), and the helpers they share.

A stage (:mod:`sb3_hapi.core.pipeline`'s flat fit and single tree, :mod:`sb3_hapi.core.choice`'s model-based choice)
returns its value with what it measured and reported; :meth:`FitResult.merge` gathers the stages in one place.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from sb3_hapi.core.policy_iteration import PolicyIterationInfo
from sb3_hapi.core.solver import QFunction, SampleBatch
from sb3_hapi.core.tree import DecompositionTree, flat_tree

__all__ = ["Comparison", "FitProgress", "FitResult", "FitWarning", "StageResult", "TreeStage", "flat_fit_tree", "timed"]


class FitProgress(Protocol):
    """Where a long fit reports its stages: one line per stage (the candidates, the choice, the tree), and with
    ``passing=True`` the nodes as they are grown (a progress bar shows them; a log may skip them)."""

    def __call__(self, message: str, *, passing: bool = False) -> None: ...


class FitWarning(NamedTuple):
    """A message for a :class:`~sb3_hapi.core.validation.HAPIWarning` and the condition it reports: ``no_terminal``
    (no goal in the samples: one flat node), ``raised_ridge`` (values out of bounds, re-solved), ``missing_actions``,
    ``terminal_failure`` (terminations look like failures), ``no_split_value`` (max V <= 0: no split) or
    ``ill_conditioned`` (a near-singular basis)."""

    kind: str
    message: str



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


_TIMINGS_LOCK = threading.Lock()


def timed(timings: dict[str, float], key: str, fn: Callable[[], Any]) -> Any:
    """``fn()``, adding its wall time to ``timings[key]`` (summed: calls from several threads add up)."""
    start = time.perf_counter()
    try:
        return fn()
    finally:
        seconds = time.perf_counter() - start
        with _TIMINGS_LOCK:
            timings[key] = timings.get(key, 0.0) + seconds


def flat_fit_tree(q_function: QFunction, info: PolicyIterationInfo, values: np.ndarray,
                  batch: SampleBatch) -> DecompositionTree:
    """:func:`~sb3_hapi.core.tree.flat_tree` of a flat API fit on ``batch`` with values ``values`` at its states."""
    return flat_tree(q_function, info, len(batch), float(values.max()),
                     np.bincount(batch.actions, minlength=int(q_function.weights.shape[0])))

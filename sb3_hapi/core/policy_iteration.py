"""Least-squares policy iteration (eq. 8): evaluate the greedy policy of the current weights until it repeats.

The loop asks a system only for what :class:`PolicyEvaluator` names, so it runs on
:class:`~sb3_hapi.core.lstdq.LSTDQSystem` and on the torch backend's system alike;
:func:`~sb3_hapi.core.bounds.bounded_policy_iteration` redoes it with a larger ridge where the values diverge.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sb3_hapi.core.config import SolverConfig

__all__ = ["PolicyEvaluator", "PolicyIterationInfo", "policy_iteration"]


@dataclass(frozen=True)
class PolicyIterationInfo:
    """Why and when policy iteration stopped.

    ``stop_reason`` is ``"converged"`` (greedy policy unchanged on the samples), ``"weights"``
    (relative weight change below ``tol``), ``"cycled"`` (a greedy policy seen before came back),
    ``"max_iterations"``, or ``"abandoned"`` (the caller's ``abandon`` test gave up on the run).
    """

    iterations: int
    stop_reason: str
    weight_change: float
    #: The factor on the ridge the weights were solved with (:func:`sb3_hapi.core.bounds.bounded_policy_iteration`).
    ridge_factor: float = 1.0


def _policy_key(next_actions: np.ndarray) -> bytes:
    return hashlib.blake2b(next_actions.astype(np.int8).tobytes(), digest_size=16).digest()


class PolicyEvaluator(Protocol):
    """What policy iteration needs of a system: :class:`~sb3_hapi.core.lstdq.LSTDQSystem`, or the torch backend's."""

    @property
    def next_actions(self) -> np.ndarray: ...

    def greedy(self, weights: np.ndarray) -> np.ndarray: ...

    def set_policy(self, next_actions: np.ndarray) -> int: ...

    def solve(self, ridge: float = ...) -> np.ndarray: ...


def policy_iteration(
    system: PolicyEvaluator,
    initial_weights: np.ndarray,
    max_iterations: int = SolverConfig.max_iterations,
    tol: float = SolverConfig.tol,
    ridge: float = SolverConfig.ridge,
    abandon: Callable[[int, np.ndarray], bool] | None = None,
) -> tuple[np.ndarray, PolicyIterationInfo]:
    """Least-squares policy iteration, eq. (8), from ``initial_weights`` ``(n_actions, k)``.

    Each iteration evaluates the greedy policy of the current weights (only samples whose greedy
    next action changed touch the system). Bounded by ``max_iterations``; a repeated policy is
    reported as cycling. ``abandon(iteration, weights)``, asked after each evaluation, ends the run early
    (``"abandoned"``) when it returns True.

    :return: final weights and a :class:`PolicyIterationInfo`.
    """
    weights = np.asarray(initial_weights, dtype=np.float64)
    seen: set[bytes] = set()
    reason, change = "max_iterations", float("inf")
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        next_actions = system.greedy(weights)
        key = _policy_key(next_actions)
        if iterations > 1 and np.array_equal(next_actions, system.next_actions):
            reason, change = "converged", 0.0
            iterations -= 1
            break
        if key in seen:
            reason = "cycled"
            iterations -= 1
            break
        seen.add(key)
        system.set_policy(next_actions)
        new_weights = system.solve(ridge)
        change = float(np.linalg.norm(new_weights - weights)) / max(float(np.linalg.norm(new_weights)), 1e-12)
        weights = new_weights
        if change < tol:
            reason = "weights"
            break
        if abandon is not None and abandon(iterations, weights):
            reason = "abandoned"
            break
    return weights, PolicyIterationInfo(iterations=iterations, stop_reason=reason, weight_change=change)

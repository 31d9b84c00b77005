"""Values within what the rewards allow: the bounds of a discounted return, and policy iteration that keeps to them.

LSTDQ on sparse samples can diverge (a node of a 2-D point task valued 23,693 where every return lies in
``[-10, 100]``). :func:`bounded_policy_iteration` re-solves such a fit with a larger ridge.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sb3_hapi.core.lstdq import LSTDQSystem
from sb3_hapi.core.policy_iteration import PolicyIterationInfo, policy_iteration

__all__ = ["DIVERGED_AFTER", "RIDGE_FACTORS", "VALUE_SLACK", "bounded_policy_iteration", "value_bounds",
           "values_within_bounds"]

#: Values may leave :func:`value_bounds` by this fraction of the bounds' range before a fit counts as diverged.
VALUE_SLACK = 0.25
#: Factors on the ridge tried in turn while a fit's values leave :func:`value_bounds`.
RIDGE_FACTORS = (1.0, 10.0, 100.0)
#: A run whose values still leave the bounds after this many policy iterations has diverged: it goes on to the next
#: ridge factor at once instead of running on to ``max_iterations`` (such runs rarely come back within the bounds).
DIVERGED_AFTER = 10


def value_bounds(rewards: np.ndarray, terminated: np.ndarray, gamma: float) -> tuple[float, float]:
    """The range the discounted values of the samples' task can take, ``(low, high)``.

    A return is at most the best terminal reward (collected at once) or the best step reward forever,
    ``r_max / (1 - gamma)``, whichever is higher, and at least the worst reward forever (or at once, if positive).
    """
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    terminated = np.asarray(terminated, dtype=bool).reshape(-1)
    horizon = 1.0 / (1.0 - gamma)
    steps = rewards[~terminated] if (~terminated).any() else rewards
    high = max(float(steps.max()) * (horizon if steps.max() > 0 else 1.0), float(rewards.max()))
    low = min(float(rewards.min()) * (horizon if rewards.min() < 0 else 1.0), float(rewards.min()))
    return low, high


def values_within_bounds(values: np.ndarray, bounds: tuple[float, float], slack: float = VALUE_SLACK) -> bool:
    """Whether every value lies within ``bounds`` widened by ``slack`` x their range (a fit that did not diverge)."""
    low, high = bounds
    margin = slack * max(high - low, 1e-12)
    values = np.asarray(values, dtype=np.float64)
    return bool(values.size == 0 or (values.min() >= low - margin and values.max() <= high + margin))


def bounded_policy_iteration(system: LSTDQSystem, initial_weights: np.ndarray, max_iterations: int, tol: float,
                             ridge: float, bounded: bool = True) -> tuple[np.ndarray, PolicyIterationInfo]:
    """:func:`~sb3_hapi.core.policy_iteration.policy_iteration`, redone from ``initial_weights`` with the next factor of
    :data:`RIDGE_FACTORS` on ``ridge`` while the values at the system's samples leave the :func:`value_bounds` of
    its rewards (``bounded=False``: solved once, the paper's LSPI).

    The info's ``ridge_factor`` says which factor the kept weights were solved with (the last one is kept whatever
    its values). A run at a factor before the last whose values leave the bounds at iteration :data:`DIVERGED_AFTER`
    or later is given up there.
    """
    bounds = value_bounds(system.rewards, system.absorbing, system.gamma) if bounded and len(system.rewards) else None

    def diverged(iteration: int, weights: np.ndarray) -> bool:
        assert bounds is not None
        return iteration >= DIVERGED_AFTER and not values_within_bounds(system.values(weights), bounds)

    for factor in RIDGE_FACTORS if bounds is not None else RIDGE_FACTORS[:1]:
        last = bounds is None or factor == RIDGE_FACTORS[-1]
        weights, info = policy_iteration(system, initial_weights, max_iterations, tol, ridge * factor,
                                         abandon=None if last else diverged)
        if bounds is None or last or (info.stop_reason != "abandoned"
                                      and values_within_bounds(system.values(weights), bounds)):
            break
    return weights, dataclasses.replace(info, ridge_factor=factor)

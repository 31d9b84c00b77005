"""The discount a goal task's horizon implies (``gamma="auto"``): how many steps the collected episodes took to reach
the goal, and the discount at which the goal reward still counts from that far away."""

from __future__ import annotations

import numpy as np

from sb3_hapi.core.config import PAPER_GAMMA
from sb3_hapi.core.selection import episode_start_rows, state_ids
from sb3_hapi.core.solver import SampleBatch

__all__ = ["GOAL_SHARE", "MAX_AUTO_GAMMA", "MIN_AUTO_GAMMA", "goal_episode_lengths", "horizon_gamma"]

#: ``gamma="auto"`` never goes below the paper's discount.
MIN_AUTO_GAMMA = PAPER_GAMMA
#: ... nor above this one: LSTDQ's error grows like ``1 / (1 - gamma)``.
MAX_AUTO_GAMMA = 0.97
#: The share of the goal reward that a start at the typical number of steps from the goal keeps after discounting:
#: ``gamma ** H = GOAL_SHARE``. A cost-form task's goal is worth 100 steps
#: (:data:`~sb3_hapi.core.goal.COST_FORM_GOAL_STEPS`), so there the goal still outweighs one step's cost.
GOAL_SHARE = 0.01


def goal_episode_lengths(batch: SampleBatch) -> np.ndarray:
    """Steps of each collected episode of ``batch`` that ended at the goal (a terminal transition), in start order.

    The episodes are followed from their starts (samples whose state is no sample's successor) through the next
    sample where its state is the successor (as one env's episode is stored), else the first sample from the
    successor. Data without that structure (every state also a successor, as in one-step
    samples of a chain) has no episodes: the result is empty.
    """
    n = len(batch)
    if n == 0 or not batch.terminated.any():
        return np.zeros(0, dtype=np.int64)
    own, successor = state_ids(batch)
    first = np.full(int(max(own.max(), successor.max())) + 1, -1, dtype=np.int64)
    distinct, index = np.unique(own, return_index=True)
    first[distinct] = index  # the first sample from each state
    following = first[successor]  # the sample from the successor (-1: none) ...
    in_order = np.flatnonzero(successor[:-1] == own[1:])
    following[in_order] = in_order + 1  # ... the next one where it is (one env's episode, in order)
    following[batch.terminated] = -1
    current = episode_start_rows(own, successor)  # every episode's first sample
    steps = np.ones(len(current), dtype=np.int64)
    walking = np.ones(len(current), dtype=bool)
    for _ in range(n):  # a walk that takes more steps than there are samples is a loop: it stops there
        if not walking.any():
            break
        nxt = following[current]
        walking &= nxt >= 0
        current = np.where(walking, nxt, current)
        steps += walking
    return steps[batch.terminated[current] & ~walking]


def horizon_gamma(batch: SampleBatch, low: float = MIN_AUTO_GAMMA, high: float = MAX_AUTO_GAMMA) -> float:
    """``gamma = GOAL_SHARE ** (1 / H)`` within ``[low, high]``, ``H`` the median steps of the episodes that reached
    the goal (:func:`goal_episode_lengths`); ``low`` where no episode reached it."""
    lengths = goal_episode_lengths(batch)
    if len(lengths) == 0:
        return float(low)
    return float(np.clip(GOAL_SHARE ** (1.0 / float(np.median(lengths))), low, high))

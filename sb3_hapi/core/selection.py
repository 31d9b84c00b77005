"""Choosing the final tree among candidates by a model of the samples (beyond the paper; **model-based**).

HAPI's trees fitted from the same samples with different thresholds ``beta`` (eq. 19) or kernel widths
differ mostly in how they leave the start: one swing back or two on mountain car, which differ by
tens of steps to the goal. At gamma = 0.9 the start-state value cannot rank them, but a model can: each candidate's greedy
policy is rolled out in a k-nearest-neighbour *local-linear* model of the collected transitions, from
the collected episodes' start states, and the candidate with the fewest predicted steps to a terminal
(goal) transition is kept. No environment interaction is used beyond the collection. Each start is also
rolled out displaced by +-3% of the observed range along each axis (:func:`jittered`): the rollouts then
cover a neighbourhood of each collected start, not the point, so a policy that reaches the goal in the
model only from the exact start (a knife-edge one, or one that fails from starts between the collected
ones) counts a failure.

The model: for a state ``s`` and action ``a``, the ``k`` nearest samples taken with ``a`` (in states scaled
to the observed range) give a least-squares affine fit of the step ``x' - x``, evaluated at ``s``. The
predicted successor is terminal when an affine fit of the terminal flag over its 16 nearest observed
successors exceeds 0.7: a local linear discriminant, which places the goal's edge between the terminal
and non-terminal successors instead of at the nearest one (with a handful of goal samples the nearest
successor of a slow car below the goal can be a terminal one).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from sb3_hapi.core.solver import SampleBatch

__all__ = [
    "START_JITTER",
    "TransitionModel",
    "choose",
    "episode_start_rows",
    "episode_starts",
    "informative",
    "jittered",
    "local_linear_predict",
    "periodic_dimensions",
    "predicted_steps",
    "row_ids",
    "state_ids",
]

#: Ridge of the local affine fits of the step (in scaled coordinates), so that collinear neighbours stay solvable.
LOCAL_RIDGE = 1e-6
#: Observed successors in the local fit of the terminal flag, and its ridge (the flags are 0/1, far from collinear).
TERMINAL_NEIGHBOURS = 16
TERMINAL_RIDGE = 1e-3
#: The fitted terminal flag above which a predicted successor is terminal: a margin on the goal side of the
#: midpoint, so that a car that only creeps up to the goal's edge in the model is not credited with reaching it
#: (Model 1, 100 seeds: 96.2 -> 94.8 steps with 0.5 -> 0.7; 0.9: 94.9; Model 5, 60 seeds: 96.7 / 96.8 / 97.9).
TERMINAL_LEVEL = 0.7
#: Displacement of the jittered starts, as a fraction of the observed range along each axis.
START_JITTER = 0.03
#: A model in which every candidate fails from more than this fraction of the starts cannot follow the dynamics well
#: enough to rank them (its rollouts drift off the data, as on the 4-D car): the first candidate is then kept.
UNINFORMATIVE_FAILURES = 0.5
#: A dimension is periodic when its ordinary steps stay within this fraction of its observed range and every step
#: across more than half the range lands, taken modulo the range, within the ordinary steps (times
#: :data:`WRAP_TOLERANCE`): it wrapped around.
WRAP_STEP_FRACTION = 0.1
WRAP_TOLERANCE = 1.25


def periodic_dimensions(obs: np.ndarray, next_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(period, low)`` per state dimension ``(d,)`` each: the observed range and its lower end where the dimension
    wraps around (an angle kept in ``[-pi, pi)``), a period of 0 where it does not.

    A wrap is a step across more than half the observed range that, taken modulo the range, is as short as the
    dimension's ordinary steps, and those are short (:data:`WRAP_STEP_FRACTION` of the range). A velocity reflected
    at its limit can look alike; that only changes how the model (which ranks candidates) follows it.
    """
    low = np.minimum(obs.min(axis=0), next_obs.min(axis=0)) if len(obs) else np.zeros(obs.shape[1])
    span = (np.maximum(obs.max(axis=0), next_obs.max(axis=0)) - low) if len(obs) else np.zeros(obs.shape[1])
    steps = np.abs(next_obs - obs)
    period = np.zeros(obs.shape[1])
    for j in np.flatnonzero(span > 0):
        jump = steps[:, j] > span[j] / 2
        if not jump.any() or jump.all():
            continue
        ordinary = float(steps[~jump, j].max())
        wrapped = float(np.abs(steps[jump, j] - span[j]).max())
        if ordinary <= WRAP_STEP_FRACTION * span[j] and wrapped <= WRAP_TOLERANCE * ordinary:
            period[j] = span[j]
    return period, low


def _wrapped(difference: np.ndarray, period: np.ndarray) -> np.ndarray:
    """Differences of states ``(..., d)`` taken into ``[-period / 2, period / 2)`` along the periodic dimensions."""
    periodic = period > 0
    if not periodic.any():
        return difference
    out = difference.copy()
    half = period[periodic] / 2
    out[..., periodic] = (out[..., periodic] + half) % period[periodic] - half
    return out


def local_linear_predict(query: np.ndarray, inputs: np.ndarray, targets: np.ndarray, ridge: float = LOCAL_RIDGE) -> np.ndarray:
    """Affine least squares through each query's neighbours, evaluated at the query.

    :param query: ``(n, d)`` scaled query states.
    :param inputs: ``(n, k, d)`` the neighbours' scaled states.
    :param targets: ``(n, k, t)`` the neighbours' targets.
    :return: ``(n, t)`` predictions (the fitted intercept in coordinates centred on each query).
    """
    local = inputs - query[:, None, :]
    design = np.concatenate([np.ones(local.shape[:2] + (1,)), local], axis=2)  # (n, k, d + 1)
    gram = design.transpose(0, 2, 1) @ design
    gram += ridge * np.eye(design.shape[2])
    coef = np.linalg.solve(gram, design.transpose(0, 2, 1) @ targets)  # (n, d + 1, t)
    return coef[:, 0, :]


@dataclass(frozen=True)
class TransitionModel:
    """A k-nearest-neighbour local-linear model of the transitions (used only to rank candidate trees)."""

    scale: np.ndarray  # (d,) state scale: 1 / observation range
    neighbours: int
    per_action: tuple[tuple[cKDTree, np.ndarray] | None, ...]  # (tree over the scaled states, their steps) per action
    successors: cKDTree  # over the scaled observed successors
    terminated: np.ndarray  # (m,) whether each observed successor was terminal
    period: np.ndarray | None = None  # (d,) scaled period of each periodic dimension, 0 elsewhere (None: none)
    low: np.ndarray | None = None  # (d,) scaled lower end of each periodic dimension's range

    @classmethod
    def fit(cls, batch: SampleBatch, n_actions: int, scale: np.ndarray, neighbours: int = 8) -> TransitionModel:
        scale = np.asarray(scale, dtype=np.float64)
        found, lowest = periodic_dimensions(batch.obs, batch.next_obs)
        period, low = (found * scale, lowest * scale) if found.any() else (None, None)
        per_action: list[tuple[cKDTree, np.ndarray] | None] = []
        for a in range(n_actions):
            sel = batch.actions == a
            if not sel.any():
                per_action.append(None)
                continue
            states = batch.obs[sel] * scale
            steps = (batch.next_obs[sel] - batch.obs[sel]) * scale
            if period is not None:
                steps = _wrapped(steps, period)
            per_action.append((cls._tree(states, period, low), steps))
        return cls(scale, int(neighbours), tuple(per_action), cls._tree(batch.next_obs * scale, period, low),
                   batch.terminated.copy(), period, low)

    @staticmethod
    def _tree(states: np.ndarray, period: np.ndarray | None, low: np.ndarray | None) -> cKDTree:
        """A k-d tree over scaled states, periodic along the periodic dimensions (:meth:`_on_torus` coordinates)."""
        return cKDTree(TransitionModel._on_torus(states, period, low), boxsize=period)

    @staticmethod
    def _on_torus(states: np.ndarray, period: np.ndarray | None, low: np.ndarray | None) -> np.ndarray:
        """Scaled states with each periodic dimension taken into ``[0, period)`` from its ``low`` (the k-d trees')."""
        if period is None or low is None:
            return states
        periodic = period > 0
        out = states.copy()
        out[:, periodic] = (out[:, periodic] - low[periodic]) % period[periodic]
        out[:, periodic] = np.where(out[:, periodic] >= period[periodic], 0.0, out[:, periodic])  # rounding at the top
        return out

    def _in_range(self, scaled: np.ndarray) -> np.ndarray:
        """Scaled states with each periodic dimension taken into its range ``[low, low + period)``."""
        if self.period is None or self.low is None:
            return scaled
        periodic = self.period > 0
        out = self._on_torus(scaled, self.period, self.low)
        out[:, periodic] += self.low[periodic]
        return out

    def wrap(self, states: np.ndarray) -> np.ndarray:
        """``states`` (unscaled) with each periodic dimension taken into its observed range."""
        if self.period is None:
            return states
        return np.where(self.period > 0, self._in_range(states * self.scale) / self.scale, states)

    def _near(self, query: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Neighbours ``(n, k, d)`` of queries ``(n, d)`` moved to the queries' side of each periodic wrap."""
        if self.period is None:
            return points
        return query[:, None, :] + _wrapped(points - query[:, None, :], self.period)

    def step(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted ``(next_states, terminated, known)``; ``known`` is False where the action has no sample.

        Neighbours and local fits are taken in torus coordinates (:meth:`_on_torus`), the same as the scaled states
        where no dimension is periodic.
        """
        scaled = states * self.scale
        queries = self._on_torus(scaled, self.period, self.low)
        out = scaled.copy()
        known = np.ones(len(states), dtype=bool)
        for a in np.unique(actions):
            idx = np.flatnonzero(actions == a)
            entry = self.per_action[int(a)]
            if entry is None:
                known[idx] = False
                continue
            tree, steps = entry
            k = min(self.neighbours, tree.n)
            _, nn = tree.query(queries[idx], k=k)
            nn = nn.reshape(len(idx), k)
            if k > states.shape[1]:
                out[idx] += local_linear_predict(queries[idx], self._near(queries[idx], tree.data[nn]), steps[nn])
            else:  # too few samples for an affine fit: their mean step
                out[idx] += steps[nn].mean(axis=1)
        out = self._in_range(out)
        successors = self._on_torus(out, self.period, self.low)
        k = min(TERMINAL_NEIGHBOURS, len(self.terminated))
        _, nn = self.successors.query(successors, k=k)
        nn = nn.reshape(len(out), k)
        flags = self.terminated[nn].astype(np.float64)[:, :, None]
        if k > states.shape[1]:
            near = self._near(successors, self.successors.data[nn])
            terminal = local_linear_predict(successors, near, flags, TERMINAL_RIDGE)[:, 0] > TERMINAL_LEVEL
        else:
            terminal = flags[:, :, 0].mean(axis=1) > TERMINAL_LEVEL
        return out / self.scale, terminal & known, known


def row_ids(rows: np.ndarray) -> np.ndarray:
    """An integer per row of ``rows`` ``(n, d)``, equal for equal rows: their rank among the distinct rows.

    The ids of ``np.unique(rows, axis=0, return_inverse=True)``, from one numeric ``lexsort`` of the columns instead
    of the slower sort of the rows as structured records.
    """
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    new = np.empty(len(rows), dtype=bool)
    new[0] = True
    np.any(ordered[1:] != ordered[:-1], axis=1, out=new[1:])
    ids = np.empty(len(rows), dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def state_ids(batch: SampleBatch) -> tuple[np.ndarray, np.ndarray]:
    """An id per sample's state and per sample's successor ``(m,)`` each, equal for equal states (:func:`row_ids`)."""
    ids = row_ids(np.concatenate([batch.obs, batch.next_obs]))
    return ids[: len(batch)], ids[len(batch) :]


def episode_start_rows(own: np.ndarray, successor: np.ndarray) -> np.ndarray:
    """The samples whose state is no sample's successor (:func:`state_ids`): each collected episode's first sample."""
    return np.flatnonzero(~np.isin(own, successor))


def episode_starts(batch: SampleBatch, limit: int = 16) -> np.ndarray:
    """States that are no sample's successor: the collected episodes' starts (first ``limit``, in sample order).

    Exact on trajectory data in continuous spaces; on data where every state is also a successor (the chain's
    one-step samples) it is empty.
    """
    if len(batch) == 0:
        return batch.obs[:0]
    own, successor = state_ids(batch)
    starts = episode_start_rows(own, successor)
    first = np.unique(own[starts], return_index=True)[1]  # one row per distinct start state
    return batch.obs[starts[np.sort(first)]][:limit]


def jittered(starts: np.ndarray, span: np.ndarray, fraction: float = START_JITTER) -> np.ndarray:
    """Each start, then the start displaced by ``+-fraction * span`` along each axis: ``(n * (1 + 2 d), d)``."""
    starts = np.asarray(starts, dtype=np.float64)
    shifts = np.concatenate([np.zeros((1, starts.shape[1])), np.kron(np.eye(starts.shape[1]), [[1.0], [-1.0]])])
    return (starts[:, None, :] + fraction * shifts[None] * np.asarray(span, dtype=np.float64)).reshape(-1, starts.shape[1])


def predicted_steps(model: TransitionModel, policies: Sequence[Callable[[np.ndarray], np.ndarray]], starts: np.ndarray,
                    horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Steps each policy needs from each start to a predicted terminal (``horizon + 1``: never).

    All rollouts advance in lockstep. A policy whose partial total can no longer beat the best finished
    policy stops early; its unfinished entries then hold a lower bound (the steps taken plus one).

    :return: ``(steps, exact)``, both ``(n_policies, n_starts)``; ``exact`` is False for the lower bounds.
    """
    n_pol, n_start = len(policies), len(starts)
    states = np.repeat(np.asarray(starts, dtype=np.float64)[None], n_pol, axis=0)  # (n_pol, n_start, d)
    steps = np.full((n_pol, n_start), horizon + 1, dtype=np.int64)
    alive = np.ones((n_pol, n_start), dtype=bool)
    exact = np.ones((n_pol, n_start), dtype=bool)
    for t in range(1, horizon + 1):
        actions = np.zeros((n_pol, n_start), dtype=np.int64)
        for i, policy in enumerate(policies):
            if alive[i].any():
                actions[i, alive[i]] = policy(states[i, alive[i]])
        pol, start = np.nonzero(alive)
        nxt, terminal, known = model.step(states[pol, start], actions[pol, start])
        states[pol, start] = nxt
        steps[pol[terminal], start[terminal]] = t
        alive[pol[terminal], start[terminal]] = False
        alive[pol[~known], start[~known]] = False  # an action never sampled: the model cannot follow it
        finished = ~alive.any(axis=1) & (steps <= horizon).all(axis=1)
        if finished.any() and t < horizon:
            best = steps[finished].sum(axis=1).min()
            bound = np.where(alive, t + 1, steps).sum(axis=1)  # unfinished rollouts need at least t + 1 steps
            stop = alive.any(axis=1) & (bound > best)
            cut = stop[:, None] & alive
            steps[cut] = t + 1
            exact[cut] = False
            alive[stop] = False
        if not alive.any():
            break
    return steps, exact


def informative(steps: np.ndarray, horizon: int) -> bool:
    """Whether some candidate fails from at most :data:`UNINFORMATIVE_FAILURES` of the starts in the model."""
    return bool((steps > horizon).mean(axis=1).min() <= UNINFORMATIVE_FAILURES)


def choose(steps: np.ndarray, horizon: int) -> int:
    """The candidate with the fewest predicted failures (``> horizon``), then the fewest total steps; ties: the first.

    The first candidate also when the model is not :func:`informative`.
    """
    if not informative(steps, horizon):
        return 0
    failures = (steps > horizon).sum(axis=1)
    total = np.where(steps > horizon, 0, steps).sum(axis=1)
    return int(np.lexsort((np.arange(len(steps)), total, failures))[0])

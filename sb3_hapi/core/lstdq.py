"""LSTDQ (eq. 8) in per-action blocks: the normal equations of a batch, kept up to date as the policy changes.

With state-action features ``phi(x, a) = e_a (x) f(x)``:

* ``Phi^T Phi`` is block-diagonal, blocks ``G_a = F_a^T F_a``, fixed across policy iterations;
* ``Phi^T Phi'`` has blocks ``C[a, a'] = sum_{i: a_i = a, pi(x'_i) = a'} f(x_i) f(x'_i)^T``: only
  these change with the policy, and only through the samples whose greedy next action changed,
  so they are updated with the changed samples alone (when a matrix is next formed);
* ``Phi^T R`` has blocks ``b_a = F_a^T r_a``.

Within one policy iteration only the cross blocks change, a low-rank change of ``A`` (one rank-one term per
changed sample), so a system keeps its last LU factorisation and solves the next policy's system by the
Woodbury identity (:func:`~sb3_hapi.core.linalg.low_rank_solve`, checked by its residual) while few samples
changed; those solves need no cross blocks, so their updates wait for the next factorisation and net out. The
factorisations and solves are :mod:`sb3_hapi.core.linalg`'s (float32 with refinement for large systems).

Next-state features are zero on terminated samples (true absorbing transitions and HAPI boundary
samples); time-limit truncations are not termination and bootstrap.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np

from sb3_hapi.core.config import SolverConfig
from sb3_hapi.core.linalg import (
    LOW_RANK_FRACTION,
    Factor,
    LowRankUpdate,
    factor_and_solve,
    low_rank_solve,
    refined_solve,
)

__all__ = [
    "LSTDQSystem",
    "NumericalError",
    "greedy_actions",
    "low_rank_solve",
    "lstdq",
    "q_values",
]

logger = logging.getLogger(__name__)

_CHUNK_BYTES = 4 << 20  # gathered rows per block product: a few MiB stay in cache and below malloc's mmap threshold


def _chunk_rows(n_features: int) -> int:
    return max(1024, _CHUNK_BYTES // (8 * max(n_features, 1)))


def _as_float64(rows: np.ndarray) -> np.ndarray:
    """Gathered feature rows as float64 (float32 storage of a large batch; no copy when already float64)."""
    return rows.astype(np.float64, copy=False)


def _stored_q(store: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``q_values(store, weights)`` for features stored as float32 or float64; float32 is cast a chunk at a time."""
    if store.dtype == np.float64:
        return q_values(store, weights)
    step = _chunk_rows(store.shape[1])
    out = np.empty((len(store), len(weights)))
    for lo in range(0, len(store), step):
        out[lo : lo + step] = q_values(_as_float64(store[lo : lo + step]), weights)
    return out


class NumericalError(ArithmeticError):
    """The least-squares system could not be solved to finite weights."""


def q_values(features: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Q-values ``(m, n_actions)`` of eq. (6) from state features ``(m, k)`` and weights ``(n_actions, k)``."""
    return features @ weights.T


def greedy_actions(features: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Greedy actions ``(m,)`` of eq. (8) (ties go to the lowest action index)."""
    return np.argmax(q_values(features, weights), axis=1)


def _grouped_chunks(rows: np.ndarray, code: np.ndarray, chunk: int) -> Iterator[tuple[int, np.ndarray]]:
    """``(code value, rows)`` for the rows grouped by ``code`` (stable order), at most ``chunk`` rows at a time."""
    order = np.argsort(code, kind="stable")
    rows, code = rows[order], code[order]
    starts = np.flatnonzero(np.r_[True, code[1:] != code[:-1]]) if len(code) else np.zeros(0, dtype=np.int64)
    for start, end in zip(starts, [*starts[1:], len(rows)], strict=True):
        for lo in range(start, end, chunk):
            yield int(code[start]), rows[lo : min(lo + chunk, end)]


def _absorbing_rows(next_features: np.ndarray, absorbing: np.ndarray | None) -> np.ndarray:
    """Rows with zero next-state features; ``absorbing`` (the terminated mask) skips scanning them."""
    if absorbing is None:
        return np.asarray(~next_features.any(axis=1))
    absorbing = np.asarray(absorbing, dtype=bool).reshape(-1)
    if absorbing.shape != (len(next_features),):
        raise ValueError(f"absorbing has shape {absorbing.shape}, expected ({len(next_features)},)")
    return absorbing.copy()


class _GrowingRows:
    """A 2-D array that grows by rows (and columns) with amortised doubling, so appends never copy everything."""

    def __init__(self, data: np.ndarray):
        # No copy: the system owns the arrays it is given (appends reallocate before they write).
        self._data = np.asarray(data)
        self.rows = len(data)
        self.cols = data.shape[1] if data.ndim == 2 else 0

    @property
    def view(self) -> np.ndarray:
        return self._data[: self.rows, : self.cols] if self._data.ndim == 2 else self._data[: self.rows]

    def append(self, block: np.ndarray) -> None:
        need = self.rows + len(block)
        if need > len(self._data):
            grown = np.zeros((max(need, 2 * len(self._data)), *self._data.shape[1:]), dtype=self._data.dtype)
            grown[: self.rows] = self._data[: self.rows]
            self._data = grown
        if block.ndim == 2:
            self._data[self.rows : need, : self.cols] = block
        else:
            self._data[self.rows : need] = block
        self.rows = need

    def append_columns(self, block: np.ndarray) -> None:
        need = self.cols + block.shape[1]
        if need > self._data.shape[1]:
            grown = np.zeros((len(self._data), max(need, 2 * self._data.shape[1])), dtype=self._data.dtype)
            grown[: self.rows, : self.cols] = self._data[: self.rows, : self.cols]
            self._data = grown
        self._data[: self.rows, self.cols : need] = block
        self.cols = need


class LSTDQSystem:
    """The normal equations ``A W = b`` of eq. (8), kept in per-action blocks.

    Samples can be appended (:meth:`add_samples`) and features appended (:meth:`add_features`, an
    ALD dictionary that gained centres) without rebuilding: only the new rows or columns are
    multiplied into the blocks.

    :param features: state features of the samples, ``(m, k)``.
    :param actions: actions ``(m,)`` in ``0..n_actions-1``.
    :param rewards: rewards ``(m,)``.
    :param next_features: next-state features ``(m, k)``; rows of terminated samples must be zero. Features given
        as float32 (a large batch) are stored so; every product over them is taken in float64.
    :param n_actions: number of discrete actions.
    :param gamma: discount factor.
    """

    def __init__(self, features: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_features: np.ndarray,
                 n_actions: int, gamma: float, absorbing: np.ndarray | None = None):
        dtype = np.float32 if np.asarray(features).dtype == np.float32 else np.float64
        features = np.asarray(features, dtype=dtype)
        m, k = features.shape
        self.n_actions, self.gamma = int(n_actions), float(gamma)
        self._features = _GrowingRows(features)
        self._next_features = _GrowingRows(np.asarray(next_features, dtype=dtype))
        self._rows: np.ndarray | None = None  # a HAPI child's rows of the shared storage (None: all of it)
        self._actions = _GrowingRows(np.asarray(actions, dtype=np.int64).reshape(-1))
        self._rewards = _GrowingRows(np.asarray(rewards, dtype=np.float64).reshape(-1))
        self._next_actions = _GrowingRows(np.full(m, -1, dtype=np.int64))
        # The next actions the cross blocks hold while they lag behind the policy's (None: they hold the policy's):
        # solves by low-rank updates need no cross blocks, so set_policy defers moving samples between them.
        self._held: np.ndarray | None = None
        # Terminated samples have zero next features: they never enter the cross blocks.
        self._absorbing = _GrowingRows(_absorbing_rows(self._next_features.view, absorbing))
        self.gram = np.zeros((self.n_actions, k, k))
        self.rhs = np.zeros((self.n_actions, k))
        # Stored as A's (n_actions, k, n_actions, k) layout, so matrix() is one scaled copy; cross[a, b] is a view.
        self._cross = np.zeros((self.n_actions, k, self.n_actions, k))
        self._factored: tuple[Factor, np.ndarray, np.ndarray, float] | None = None  # see _solve_updated
        self._add_fixed_blocks(self.features, self.actions, self.rewards)

    @property
    def cross(self) -> np.ndarray:
        """The policy-dependent blocks ``C[a, a']`` ``(n_actions, n_actions, k, k)`` (a view: writes go through)."""
        self._sync()
        return self._blocks

    @property
    def _blocks(self) -> np.ndarray:
        """The cross blocks as stored (for the held next actions: see :meth:`_sync`)."""
        return self._cross.transpose(0, 2, 1, 3)

    def _held_actions(self) -> np.ndarray:
        """The next actions the cross blocks hold."""
        return self.next_actions if self._held is None else self._held

    def _sync(self) -> None:
        """Move the samples whose next action changed since the cross blocks were last updated (deferred moves)."""
        if self._held is None:
            return
        changed = np.flatnonzero((self.next_actions != self._held) & ~self.absorbing)
        if changed.size:
            self._move(changed, self._held[changed], self.next_actions[changed])
        self._held = None

    @property
    def features(self) -> np.ndarray:
        """State features of this system's samples ``(m, k)`` (a HAPI child: a gathered copy; prefer :meth:`values`)."""
        return self._features.view if self._rows is None else self._features.view[self._rows]

    @property
    def next_features(self) -> np.ndarray:
        """Next-state features as stored (a child's relabelled boundary rows keep theirs: see :attr:`absorbing`)."""
        return self._next_features.view if self._rows is None else self._next_features.view[self._rows]

    @property
    def n_samples(self) -> int:
        return int(self._actions.rows)

    def _store_rows(self, idx: np.ndarray) -> np.ndarray:
        """This system's rows ``idx`` as rows of the (possibly shared) feature stores."""
        return idx if self._rows is None else self._rows[idx]

    def _take(self, store: _GrowingRows, idx: np.ndarray) -> np.ndarray:
        """Rows ``idx`` (this system's numbering) of a shared feature store, gathered (as float64)."""
        return _as_float64(store.view[self._store_rows(idx)])

    def _q_at(self, store: _GrowingRows, weights: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Q-values ``(len(rows), n_actions)`` at this system's ``rows`` (None: all) of a shared feature store.

        A child holding most of the store's rows takes one contiguous product over the store and picks its
        rows from the small ``(m, n_actions)`` result; a small child gathers its rows in chunks instead.
        """
        if self._rows is None and rows is None:
            return _stored_q(store.view, weights)
        wanted = self._store_rows(np.arange(self.n_samples) if rows is None else np.asarray(rows))
        if 2 * len(wanted) >= store.rows:
            return _stored_q(store.view, weights)[wanted]
        step = _chunk_rows(self.n_features)
        out = np.empty((len(wanted), len(weights)))
        for lo in range(0, len(wanted), step):
            out[lo : lo + step] = q_values(_as_float64(store.view[wanted[lo : lo + step]]), weights)
        return out

    def values(self, weights: np.ndarray, *, next_states: bool = False, rows: np.ndarray | None = None) -> np.ndarray:
        """``V(x) = max_a Q(x, a)`` (eq. 20) at the samples' states (or successors, ``next_states``), at ``rows``."""
        return self._q_at(self._next_features if next_states else self._features, weights, rows).max(axis=1)

    def state_q_values(self, weights: np.ndarray) -> np.ndarray:
        """Q-values ``(m, n_actions)`` (eq. 6) at the samples' states; their row maxima are :meth:`values`."""
        return self._q_at(self._features, weights)

    @property
    def actions(self) -> np.ndarray:
        return self._actions.view

    @property
    def rewards(self) -> np.ndarray:
        return self._rewards.view

    @property
    def next_actions(self) -> np.ndarray:
        """The policy's next actions the cross blocks currently hold (-1: not yet counted)."""
        return self._next_actions.view

    @property
    def absorbing(self) -> np.ndarray:
        """Rows whose next-state features are zero (terminated or relabelled boundary samples)."""
        return self._absorbing.view

    @property
    def n_features(self) -> int:
        return int(self._features.cols)

    @property
    def action_counts(self) -> np.ndarray:
        return np.bincount(self.actions, minlength=self.n_actions)

    def _add_fixed_blocks(self, features: np.ndarray, actions: np.ndarray, rewards: np.ndarray, sign: float = 1.0) -> None:
        """Add (``sign=-1``: remove) rows' contributions to the fixed blocks ``G_a`` and ``b_a``."""
        chunk = _chunk_rows(features.shape[1])
        for a in range(self.n_actions):
            rows = np.flatnonzero(actions == a)
            for lo in range(0, len(rows), chunk):
                f_a = _as_float64(features[rows[lo : lo + chunk]])
                self.gram[a] += sign * (f_a.T @ f_a)
                self.rhs[a] += sign * (f_a.T @ rewards[rows[lo : lo + chunk]])

    def add_samples(self, features: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_features: np.ndarray,
                    absorbing: np.ndarray | None = None) -> None:
        """Append samples: only their rows enter the fixed blocks; the cross blocks pick them up at the
        next :meth:`set_policy` (their next action is unset)."""
        self._require_root("add_samples")
        self._sync()
        self._factored = None
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        self._add_fixed_blocks(features, actions, rewards)
        self._features.append(features)
        self._next_features.append(next_features)
        self._actions.append(actions)
        self._rewards.append(rewards)
        self._next_actions.append(np.full(len(actions), -1, dtype=np.int64))
        self._absorbing.append(_absorbing_rows(next_features, absorbing))

    def add_features(self, new_features: np.ndarray, new_next_features: np.ndarray) -> None:
        """Append feature columns ``(m, dk)`` for every stored sample (e.g. new ALD centres).

        Costs ``O(m k dk)``: the old ``k x k`` blocks are kept and bordered with the new rows/columns.
        """
        self._require_root("add_features")
        self._sync()
        self._factored = None
        k, dk = self.n_features, new_features.shape[1]
        n_a = self.n_actions
        f, f2, acts, nxt = self.features, self.next_features, self.actions, self.next_actions
        gram = np.zeros((n_a, k + dk, k + dk))
        gram[:, :k, :k] = self.gram
        rhs = np.zeros((n_a, k + dk))
        rhs[:, :k] = self.rhs
        storage = np.zeros((n_a, k + dk, n_a, k + dk))
        cross = storage.transpose(0, 2, 1, 3)
        cross[:, :, :k, :k] = self.cross
        for a in range(n_a):
            rows = np.flatnonzero(acts == a)
            g_new = new_features[rows]
            border = f[rows].T @ g_new
            gram[a, :k, k:] = border
            gram[a, k:, :k] = border.T
            gram[a, k:, k:] = g_new.T @ g_new
            rhs[a, k:] = g_new.T @ self.rewards[rows]
            for b in range(n_a):
                sel = rows[nxt[rows] == b]
                if sel.size == 0:
                    continue
                g, g2 = new_features[sel], new_next_features[sel]
                cross[a, b, :k, k:] = f[sel].T @ g2
                cross[a, b, k:, :k] = g.T @ f2[sel]
                cross[a, b, k:, k:] = g.T @ g2
        self.gram, self.rhs, self._cross = gram, rhs, storage
        self._features.append_columns(new_features)
        self._next_features.append_columns(new_next_features)

    def _require_root(self, what: str) -> None:
        if self._rows is not None:
            raise RuntimeError(f"{what} needs the root system: a HAPI child (restrict) shares its parent's feature rows")

    def restrict(self, keep: np.ndarray, boundary: np.ndarray, boundary_reward: float) -> LSTDQSystem:
        """The system of a HAPI sub-MDP (eqs. 16, 21-22) derived from this one, which is left unchanged.

        ``keep`` (over this system's rows) selects ``D_{i+1}``; ``boundary`` (over the kept rows) marks the
        samples relabelled terminal with reward ``boundary_reward``. Only the removed and relabelled rows
        are multiplied out of the blocks, so a child costs ``O((removed + boundary) k^2)``; it shares the
        feature rows (an index, no copy: boundary rows become absorbing instead of zeroed) and inherits this
        system's next actions (the parent's policy), which warm-starts its policy iteration.
        """
        keep_idx = np.flatnonzero(keep)
        drop_idx = np.flatnonzero(~np.asarray(keep, dtype=bool))
        relabel_local = np.flatnonzero(boundary)
        relabel_idx = keep_idx[relabel_local]
        child = object.__new__(LSTDQSystem)
        child.n_actions, child.gamma = self.n_actions, self.gamma
        child.gram, child.rhs, child._cross = self.gram.copy(), self.rhs.copy(), self._cross.copy()
        child._factored = None
        held = self._held_actions()  # the cross blocks' next actions: the copy lags as this system's do
        child._held = None if self._held is None else self._held[keep_idx]
        child._features, child._next_features = self._features, self._next_features
        child._rows = keep_idx if self._rows is None else self._rows[keep_idx]
        step = _chunk_rows(self.n_features)
        for lo in range(0, drop_idx.size, step):  # gathered a chunk at a time
            idx = drop_idx[lo : lo + step]
            child._add_fixed_blocks(self._take(self._features, idx), self.actions[idx], self.rewards[idx], -1.0)
        live = ~self.absorbing & (held >= 0)
        for rows in (drop_idx, relabel_idx):  # their successor features leave the cross blocks
            rows = rows[live[rows]]
            if rows.size:
                child._accumulate_from(self, rows, held[rows], -np.ones(len(rows)))
        rewards = self.rewards[keep_idx]
        delta = boundary_reward - rewards[relabel_local]
        for a in range(self.n_actions):
            sel = self.actions[relabel_idx] == a
            if sel.any():
                child.rhs[a] += self._take(self._features, relabel_idx[sel]).T @ delta[sel]
        rewards[relabel_local] = boundary_reward
        absorbing = self.absorbing[keep_idx]
        absorbing[relabel_local] = True
        child._actions = _GrowingRows(self.actions[keep_idx])
        child._rewards = _GrowingRows(rewards)
        child._next_actions = _GrowingRows(self.next_actions[keep_idx])
        child._absorbing = _GrowingRows(absorbing)
        return child

    def _accumulate_from(self, source: LSTDQSystem, rows: np.ndarray, next_actions: np.ndarray, signs: np.ndarray) -> None:
        """Add ``s_i f(x_i) f(x'_i)^T`` (rows of ``source``, signs ``s_i``) to block ``(a_i, next_actions_i)``: one signed
        product per block."""
        code = source.actions[rows] * self.n_actions + next_actions
        for value, at in _grouped_chunks(np.arange(len(rows)), code, _chunk_rows(source.n_features)):
            a, b = divmod(value, self.n_actions)
            sel = rows[at]
            signed_next = source._take(source._next_features, sel) * signs[at, None]
            self._blocks[a, b] += source._take(source._features, sel).T @ signed_next

    def _move(self, rows: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
        """Move ``f(x_i) f(x'_i)^T`` from block ``(a_i, old_i)`` (``-1``: not counted) to ``(a_i, new_i)``: the samples
        entering a block minus those leaving it, in one product per block."""
        counted = old >= 0
        self._accumulate_from(self, np.concatenate([rows, rows[counted]]), np.concatenate([new, old[counted]]),
                              np.concatenate([np.ones(len(rows)), -np.ones(int(counted.sum()))]))

    def greedy(self, weights: np.ndarray) -> np.ndarray:
        """Greedy next actions ``(m,)`` of ``weights`` at every sample's successor (eq. 8's improvement step)."""
        return np.argmax(self._q_at(self._next_features, weights), axis=1)

    def set_policy(self, next_actions: np.ndarray) -> int:
        """Point the system at a new policy's next actions; returns how many samples changed.

        The cross blocks follow when they are next needed (:meth:`matrix`, :meth:`restrict`): a solve by a low-rank
        update of the last factorisation needs none, and the moves of several policies then net out.
        """
        next_actions = np.asarray(next_actions, dtype=np.int64)
        changed = np.flatnonzero((next_actions != self.next_actions) & ~self.absorbing)
        if changed.size == 0:
            return 0
        if self._held is None:
            self._held = self.next_actions.copy()
        self.next_actions[:] = next_actions
        return int(changed.size)

    def matrix(self) -> np.ndarray:
        """The dense ``A = Phi^T (Phi - gamma Phi')``, ``(n_actions * k, n_actions * k)``."""
        self._sync()
        n_a, k = self.n_actions, self.n_features
        a_mat = (-self.gamma) * self._cross.reshape(n_a * k, n_a * k)
        for a in range(n_a):
            a_mat[a * k : (a + 1) * k, a * k : (a + 1) * k] += self.gram[a]
        return a_mat

    def _solve_updated(self, b: np.ndarray, lam: float) -> np.ndarray | None:
        """The solve as a low-rank update of the last factorisation (None: factorise afresh).

        Within one policy iteration only the cross blocks change, and only in the samples whose next action
        changed since the matrix was factorised: sample ``i`` moves ``-gamma f(x_i) f(x'_i)^T`` from block
        ``(a_i, old_i)`` to ``(a_i, new_i)``, a rank-one change ``u_i v_i^T`` of ``A``. Its residuals are taken
        against the factorised matrix plus the update, so the cross blocks are not needed.
        """
        if self._factored is None:
            return None
        factor, factored_matrix, factored_actions, factored_lam = self._factored
        if factored_lam != lam or len(factored_actions) != self.n_samples:
            return None
        changed = np.flatnonzero((self.next_actions != factored_actions) & ~self.absorbing)
        if changed.size == 0:
            return refined_solve(factor, factored_matrix, b)
        n = len(b)
        if changed.size > n // LOW_RANK_FRACTION:
            return None
        u, v = policy_change_update(self._take(self._features, changed), self._take(self._next_features, changed),
                                    self.actions[changed], factored_actions[changed], self.next_actions[changed],
                                    self.gamma, n)
        return low_rank_solve(factor, u, v, LowRankUpdate(factored_matrix, u, v), b)

    def solve(self, ridge: float = SolverConfig.ridge) -> np.ndarray:
        """Weights ``(n_actions, k)`` solving ``(A + lambda I) W = b`` with ``lambda = ridge * mean(diag(Phi^T Phi))``."""
        n_a, k = self.n_actions, self.n_features
        scale = float(np.mean(np.einsum("aii->ai", self.gram))) if k else 1.0
        lam = ridge * (scale if scale > 0 else 1.0)
        b = self.rhs.reshape(-1)
        w = self._solve_updated(b, lam)
        a_mat: np.ndarray | None = None
        if w is None:
            a_mat = with_ridge(self.matrix(), lam)
            factor, solved = factor_and_solve(a_mat, b) if np.all(np.isfinite(a_mat)) else (None, None)
            w = np.full_like(b, np.nan) if solved is None else solved
            keep = factor is not None and bool(np.all(np.isfinite(w)))
            self._factored = (factor, a_mat, self.next_actions.copy(), lam) if keep and factor is not None else None
        if not np.all(np.isfinite(w)):
            logger.warning("LSTDQ system singular at ridge %.3g; falling back to least squares", ridge)
            w = np.linalg.lstsq(with_ridge(self.matrix(), lam) if a_mat is None else a_mat, b, rcond=None)[0]
        if not np.all(np.isfinite(w)):
            raise NumericalError(
                "LSTDQ produced non-finite weights: the samples or rewards contain inf/NaN or the features are degenerate; "
                "check the data and increase `ridge`."
            )
        return w.reshape(n_a, k)


def with_ridge(matrix: np.ndarray, lam: float) -> np.ndarray:
    """``matrix + lambda I``, in place (``matrix`` is a fresh array: :meth:`LSTDQSystem.matrix`)."""
    matrix[np.diag_indices_from(matrix)] += lam
    return matrix


def policy_change_update(features: np.ndarray, next_features: np.ndarray, actions: np.ndarray, old: np.ndarray,
                         new: np.ndarray, gamma: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The change of ``A`` (eq. 8, ``(n, n)``) when samples with features ``(c, k)`` and successor features move
    their next action from ``old`` (``-1``: not counted) to ``new``: ``U V^T`` with ``U, V`` of shape ``(n, c)``,
    one rank-one term ``f_i (gamma f'_i [old_i] - gamma f'_i [new_i])^T`` per sample in action ``a_i``'s block row."""
    c, k = features.shape
    cols, block = np.arange(c), np.arange(k)
    u, v = np.zeros((n, c)), np.zeros((n, c))
    u[actions[:, None] * k + block, cols[:, None]] = features
    v[new[:, None] * k + block, cols[:, None]] = -gamma * next_features
    counted = old >= 0
    v[old[counted][:, None] * k + block, cols[counted][:, None]] += gamma * next_features[counted]
    return u, v


def lstdq(
    features: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    next_features: np.ndarray,
    next_actions: np.ndarray,
    n_actions: int,
    gamma: float,
    ridge: float,
) -> np.ndarray:
    """One policy evaluation, eq. (8): weights ``(n_actions, k)`` of ``Q^pi`` for the next actions ``pi(x')``."""
    system = LSTDQSystem(features, actions, rewards, next_features, n_actions, gamma)
    system.set_policy(next_actions)
    return system.solve(ridge)

"""State features for (kernel) least-squares policy iteration.

Every feature map here maps a batch of states ``(m, d)`` to state features ``(m, k)``.
State-action features are the per-action blocks ``phi(x, a) = e_a (x) f(x)`` (the kernel
``k(x, x') * [a == a']``), so they are never materialised: a Q-function is ``f(x) @ W[a]``
with ``W`` of shape ``(n_actions, k)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.linalg import solve_triangular

__all__ = [
    "COVERING_POOL",
    "FLOAT32_MIN_ENTRIES",
    "AldDictionary",
    "FeatureMap",
    "KernelFeatures",
    "PolynomialFeatures",
    "ald_dictionary",
    "ald_residuals",
    "as_states",
    "covering_dictionary",
    "feature_dtype",
    "featurise",
    "gaussian_kernel",
    "pivoted_dictionary",
    "wrapped_embedding",
]

FloatArray = np.ndarray
_KERNEL_CUTOFF = 50.0  # squared scaled distance beyond which the Gaussian kernel is exactly zero
_KERNEL_ROWS = 512  # rows of x per block of gaussian_kernel: its ~1 MiB temporaries stay in cache


def as_states(states: FloatArray) -> FloatArray:
    """States as a float64 ``(m, d)`` array; a 1-D input is read as ``m`` one-dimensional states."""
    x = np.asarray(states, dtype=np.float64)
    if x.ndim == 2:
        return x
    if x.ndim == 1:
        return x.reshape(-1, 1)
    return x.reshape(x.shape[0], math.prod(x.shape[1:]))


@runtime_checkable
class FeatureMap(Protocol):
    """A map from states ``(m, d)`` to state features ``(m, n_features)``."""

    @property
    def n_features(self) -> int: ...

    def __call__(self, states: FloatArray) -> FloatArray: ...


@dataclass(frozen=True)
class PolynomialFeatures:
    """Polynomial basis of eq. (46), per state dimension: ``(1, s x, (s x)^2, ..., (s x)^degree)``.

    The paper's chain uses ``degree=4`` and ``scale=10/201`` (5 entries per action; the printed
    eq. 46 has 6 for the left action, a typo). For ``d > 1`` dimensions the powers of every
    dimension are stacked after one shared constant: ``1 + d * degree`` features.

    :param degree: highest power.
    :param scale: factor ``s`` applied to the state before taking powers (scalar or one per dimension).
    """

    degree: int = 4
    scale: float | tuple[float, ...] = 10.0 / 201.0
    n_dims: int = 1

    def __post_init__(self) -> None:
        if int(self.degree) != self.degree or self.degree < 1:
            raise ValueError(f"degree must be a positive integer, got {self.degree!r}")
        if self.n_dims < 1:
            raise ValueError(f"n_dims must be at least 1, got {self.n_dims!r}")

    @property
    def n_features(self) -> int:
        return 1 + self.n_dims * self.degree

    def __call__(self, states: FloatArray) -> FloatArray:
        x = as_states(states) * np.asarray(self.scale, dtype=np.float64)
        powers = x[:, :, None] ** np.arange(1, self.degree + 1)  # (m, d, degree)
        return np.hstack([np.ones((len(x), 1)), powers.reshape(len(x), -1)])


def _periodic(periods: FloatArray | None) -> bool:
    return periods is not None and bool(np.any(np.asarray(periods) > 0))


def wrapped_embedding(states: FloatArray, widths: FloatArray, periods: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """``states`` ``(m, d)`` with each periodic dimension (``periods[j] > 0``) replaced by its point
    ``(R cos t, R sin t)``, ``t = 2 pi x_j / P``, on the circle of circumference ``P = periods[j]``
    (``R = P / (2 pi)``), and ``widths`` with that dimension's width repeated for both coordinates.

    The Gaussian kernel (eq. 50) of the embedded states takes the chord ``2 R sin(pi |x_j - y_j| / P)`` along such a
    dimension: about ``|x_j - y_j|`` for close states, and continuous where an angle wraps from ``P/2`` to ``-P/2``.
    """
    states = np.asarray(states, dtype=np.float64)
    widths = np.asarray(widths, dtype=np.float64)
    if not _periodic(periods):
        return states, widths
    periods = np.asarray(periods, dtype=np.float64)
    wrapped = np.flatnonzero(periods > 0)
    angles = states[:, wrapped] * (2.0 * np.pi / periods[wrapped])
    radii = periods[wrapped] / (2.0 * np.pi)
    plain = np.flatnonzero(~(periods > 0))
    embedded = np.hstack([states[:, plain], radii * np.cos(angles), radii * np.sin(angles)])
    return embedded, np.concatenate([widths[plain], widths[wrapped], widths[wrapped]])


def gaussian_kernel(x: FloatArray, y: FloatArray, widths: FloatArray, dtype: type = np.float64,
                    periods: FloatArray | None = None) -> FloatArray:
    """Gaussian kernel matrix of eqs. (47) and (50): ``exp(-sum_j ((x_j - y_j) / sigma_j)^2)``.

    :param x: states ``(m, d)``.
    :param y: states ``(n, d)``.
    :param widths: kernel widths ``sigma`` ``(d,)``, one per state dimension.
    :param dtype: of the result (``np.float32``: computed in float64 a block at a time, stored rounded).
    :param periods: per dimension, its period where it wraps (an angle), else 0 (:func:`wrapped_embedding`);
        ``None``: no dimension wraps.
    :return: kernel matrix ``(m, n)``.
    """
    if _periodic(periods):
        (x, _), (y, widths) = wrapped_embedding(x, widths, periods), wrapped_embedding(y, widths, periods)
    x = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64) / widths
    y_sq = (ys * ys).sum(1)
    k: FloatArray = np.empty((len(x), len(ys)), dtype=dtype)
    scratch = None if k.dtype == np.float64 else np.empty((min(_KERNEL_ROWS, len(x)), len(ys)))
    # Row blocks keep the temporaries in cache: full-size ones (m x n each) page-fault on every allocation. The values
    # do not depend on the block size (each entry's operations are the same).
    for lo in range(0, len(x), _KERNEL_ROWS):
        xs = x[lo : lo + _KERNEL_ROWS] / widths
        # |x - y|^2 = |x|^2 + |y|^2 - 2 x.y: one matrix product instead of an (m, n, d) tensor.
        sq = (xs * xs).sum(1)[:, None] + y_sq[None, :]
        cross = xs @ ys.T
        cross *= 2.0
        sq -= cross  # in place, the same operations in the same order as |x|^2 + |y|^2 - 2 x.y
        np.maximum(sq, 0.0, out=sq)
        block = k[lo : lo + _KERNEL_ROWS] if scratch is None else scratch[: len(sq)]
        np.negative(sq, out=block)
        np.exp(block, out=block)
        # Values below e^-50 are zeroed: left in, their products are subnormal numbers, which make every
        # later matrix product of the features about two orders of magnitude slower.
        # A multiply by the mask is a third of the cost of a masked assignment.
        np.multiply(block, sq <= _KERNEL_CUTOFF, out=block)
        if scratch is not None:
            k[lo : lo + _KERNEL_ROWS] = block
    return k


#: Batches whose feature matrix has at least this many entries store the LSTDQ system's features in float32 (half
#: the memory and memory traffic; every product over them is taken in float64, a cache-sized chunk at a time).
FLOAT32_MIN_ENTRIES = 1 << 25


def feature_dtype(n_samples: int, n_features: int) -> type:
    """``np.float32`` for the features of a batch of at least :data:`FLOAT32_MIN_ENTRIES` entries, else float64."""
    return np.float32 if n_samples * n_features >= FLOAT32_MIN_ENTRIES else np.float64


def featurise(feature_map: FeatureMap, states: FloatArray, dtype: type = np.float64) -> FloatArray:
    """``feature_map(states)`` stored as ``dtype``; float32 is filled a block of rows at a time (no float64 copy)."""
    if np.dtype(dtype) == np.float64:
        return feature_map(states)
    states = as_states(states)
    if isinstance(feature_map, KernelFeatures) and len(states) > 4:
        return gaussian_kernel(states, feature_map.centres, feature_map.widths, dtype, feature_map.periods)
    out: FloatArray = np.empty((len(states), feature_map.n_features), dtype=dtype)
    step = max(_KERNEL_ROWS, (1 << 19) // max(feature_map.n_features, 1))
    for lo in range(0, len(states), step):
        out[lo : lo + step] = feature_map(states[lo : lo + step])
    return out


@dataclass(frozen=True)
class KernelFeatures:
    """Kernel features ``f(x) = (k(x, c_1), ..., k(x, c_n))`` over a dictionary of centres (KLSPI).

    :param centres: dictionary states ``(n, d)``.
    :param widths: Gaussian widths ``(d,)``.
    :param periods: per dimension, its period where it wraps, else 0 (``None``: none wraps; :func:`gaussian_kernel`).
    """

    centres: FloatArray
    widths: FloatArray
    periods: FloatArray | None = None

    @property
    def n_features(self) -> int:
        return int(len(self.centres))

    @cached_property
    def _scaled_centres(self) -> FloatArray:
        centres, widths = wrapped_embedding(self.centres, self.widths, self.periods)
        return centres / widths

    def __call__(self, states: FloatArray) -> FloatArray:
        states = as_states(states)
        if len(states) <= 4:  # the per-step path of sample collection: a direct difference beats the GEMM trick
            states, widths = wrapped_embedding(states, self.widths, self.periods)
            diff = (states / widths)[:, None, :] - self._scaled_centres
            sq = np.einsum("mnd,mnd->mn", diff, diff)
            out = np.exp(-sq)
            out[sq > _KERNEL_CUTOFF] = 0.0
            return out
        return gaussian_kernel(states, self.centres, self.widths, periods=self.periods)


@dataclass
class AldDictionary:
    """An approximately-linearly-dependent (ALD) dictionary and the Cholesky factor of its kernel matrix.

    ``cholesky`` is lower triangular with ``cholesky @ cholesky.T = K_DD + jitter * I``.
    """

    centres: FloatArray
    cholesky: FloatArray
    widths: FloatArray
    threshold: float
    indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    #: Per dimension, its period where it wraps, else 0 (``None``: none wraps; :func:`gaussian_kernel`).
    periods: FloatArray | None = None

    @property
    def size(self) -> int:
        return int(len(self.centres))

    def features(self) -> KernelFeatures:
        return KernelFeatures(self.centres, self.widths, self.periods)


def ald_residuals(states: FloatArray, dictionary: AldDictionary) -> FloatArray:
    """ALD residuals ``delta(x) = k(x, x) - k_D(x)^T K_DD^{-1} k_D(x)`` of states ``(m, d)`` against a dictionary."""
    states = as_states(states)
    if dictionary.size == 0:
        return np.ones(len(states))
    k = gaussian_kernel(dictionary.centres, states, dictionary.widths, periods=dictionary.periods)  # (n, m)
    z = solve_triangular(dictionary.cholesky, k, lower=True, check_finite=False)
    return np.maximum(1.0 - (z * z).sum(0), 0.0)


def ald_dictionary(
    states: FloatArray,
    widths: FloatArray,
    threshold: float,
    max_size: int | None = None,
    initial: AldDictionary | None = None,
    index_offset: int = 0,
    chunk_size: int = 8192,
    jitter: float = 1e-10,
    periods: FloatArray | None = None,
) -> AldDictionary:
    """Sparsify ``states`` by approximate linear dependence (Engel et al.; KLSPI's dictionary).

    Samples are scanned in order; a state joins the dictionary when its residual against the
    current dictionary exceeds ``threshold``. This is exactly the sequential ALD test, computed as
    an incomplete Cholesky factorisation: residuals of a whole chunk are updated with one rank-one
    step per added centre, so the Python loop runs once per centre, never once per sample.

    :param states: candidate states ``(m, d)``.
    :param widths: Gaussian widths ``(d,)``.
    :param threshold: ALD threshold ``delta`` in (0, 1).
    :param max_size: cap on the dictionary size (``None``: no cap).
    :param initial: a dictionary to extend (incremental use during sample collection).
    :param index_offset: added to the recorded sample indices of new centres.
    :param periods: per dimension, its period where it wraps, else 0 (``initial``'s when given; :func:`gaussian_kernel`).
    :return: the dictionary; every scanned state has residual ``<= threshold`` unless the cap was hit.
    """
    states = as_states(states)
    widths = np.asarray(widths, dtype=np.float64)
    cap = np.inf if max_size is None else int(max_size)
    if initial is not None:
        periods = initial.periods
        centres = list(initial.centres)
        chol = initial.cholesky.copy()
        indices = list(initial.indices)
    else:
        centres, chol, indices = [], np.zeros((0, 0)), []
    n_dim = states.shape[1]
    points, point_widths = wrapped_embedding(states, widths, periods)  # embedded once: plain kernels over them
    centre_points = list(wrapped_embedding(np.asarray(centres).reshape(len(centres), n_dim), widths, periods)[0])
    for start in range(0, len(states), chunk_size):
        if len(centres) >= cap:
            break
        chunk, chunk_points = states[start : start + chunk_size], points[start : start + chunk_size]
        n = len(centres)
        # z[:, j] = L^{-1} k_D(x_j): the chunk's coordinates on the current (orthogonalised) dictionary.
        cols = max(n, 1) + 64
        z = np.zeros((cols, len(chunk)))
        if n:
            kd = gaussian_kernel(np.asarray(centre_points).reshape(n, points.shape[1]), chunk_points, point_widths)
            z[:n] = solve_triangular(chol, kd, lower=True, check_finite=False)
        residual = 1.0 - (z[:n] ** 2).sum(0)
        pos = 0
        while len(centres) < cap:
            above = np.flatnonzero(residual[pos:] > threshold)
            if above.size == 0:
                break
            i = pos + int(above[0])
            n = len(centres)
            pivot = np.sqrt(max(residual[i], jitter))
            # New Cholesky row: [z[:n, i]^T, pivot]; new coordinate of the remaining chunk states.
            k_new = gaussian_kernel(chunk_points[i:], chunk_points[i : i + 1], point_widths)[:, 0]
            z_new = (k_new - z[:n, i:].T @ z[:n, i]) / pivot
            if n + 1 > len(z):
                z = np.vstack([z, np.zeros((len(z), len(chunk)))])
            z[n, i:] = z_new
            residual[i:] -= z_new * z_new
            residual[i] = 0.0
            new_chol = np.zeros((n + 1, n + 1))
            new_chol[:n, :n] = chol
            new_chol[n, :n] = z[:n, i]
            new_chol[n, n] = pivot
            chol = new_chol
            centres.append(chunk[i].copy())
            centre_points.append(chunk_points[i].copy())
            indices.append(index_offset + start + i)
            pos = i + 1
    centre_array = np.asarray(centres, dtype=np.float64).reshape(len(centres), n_dim)
    return AldDictionary(centre_array, chol, widths, float(threshold), np.asarray(indices, dtype=np.int64),
                         _kept_periods(periods))


#: :func:`covering_dictionary` chooses its centres among at most this many states (evenly strided over the batch).
COVERING_POOL = 20_000


def _kept_periods(periods: FloatArray | None) -> FloatArray | None:
    """``periods`` as stored by a dictionary: ``None`` where no dimension wraps."""
    return np.asarray(periods, dtype=np.float64) if _periodic(periods) else None


def pivoted_dictionary(states: FloatArray, widths: FloatArray, threshold: float, max_size: int,
                       jitter: float = 1e-10, periods: FloatArray | None = None) -> AldDictionary:
    """Up to ``max_size`` centres among ``states``, each the state worst represented by the centres before it.

    Greedy pivoted Cholesky of the kernel matrix: from the state nearest the mean, every step adds the state of largest
    ALD residual and updates the residuals of all states (one kernel column, one rank-one step), until ``max_size``
    centres or every residual is at most ``threshold``. Unlike :func:`ald_dictionary`'s scan it does not depend on
    the order of ``states``.
    """
    states = as_states(states)
    widths = np.asarray(widths, dtype=np.float64)
    size = min(int(max_size), len(states))
    residual = np.ones(len(states))
    rows = np.zeros((size, len(states)))  # rows[j] = (L^{-1} k_D(x))_j for every state x
    chosen: list[int] = []
    # Equal residuals (1 wherever the kernel is cut off) go to the state farthest from the mean, so the choice does
    # not depend on the order; the first centre is the state nearest the mean.
    spread = (((states - states.mean(axis=0)) / widths) ** 2).sum(axis=1) if len(states) else np.zeros(0)
    tie = 1e-9 * spread / max(float(spread.max(initial=0.0)), 1e-300)
    points, point_widths = wrapped_embedding(states, widths, periods)  # the kernel's coordinates, embedded once
    for j in range(size):
        i = int(np.argmin(spread)) if j == 0 else int(np.argmax(residual + tie))
        if residual[i] <= threshold:
            break
        pivot = np.sqrt(max(residual[i], jitter))
        column = gaussian_kernel(points, points[i : i + 1], point_widths)[:, 0]
        rows[j] = (column - rows[:j].T @ rows[:j, i]) / pivot
        residual -= rows[j] ** 2
        residual[i] = 0.0
        chosen.append(i)
    index = np.asarray(chosen, dtype=np.int64)
    cholesky = np.ascontiguousarray(rows[: len(index)][:, index].T)
    return AldDictionary(states[index].copy(), cholesky, widths, float(threshold), index, _kept_periods(periods))


def covering_dictionary(states: FloatArray, widths: FloatArray, threshold: float,
                        max_size: int | None = None, periods: FloatArray | None = None) -> AldDictionary:
    """:func:`ald_dictionary`, and where ``max_size`` cuts its scan short, :func:`pivoted_dictionary` instead.

    A capped scan keeps the first novel states in sample order, so the states collected last (in goal tasks, often
    the greedy paths near the goal) get no centres; the pivoted choice spreads the capped centres over the whole
    batch (among at most :data:`COVERING_POOL` states, evenly strided).
    """
    dictionary = ald_dictionary(states, widths, threshold, max_size, periods=periods)
    if max_size is None or dictionary.size < max_size:
        return dictionary
    states = as_states(states)
    stride = max(1, math.ceil(len(states) / COVERING_POOL))
    covering = pivoted_dictionary(states[::stride], widths, threshold, max_size, periods=periods)
    covering.indices *= stride
    return covering

"""Dense LU factorisations and solves for the LSTDQ systems: float32 with iterative refinement, low-rank updates.

Pure functions of numpy arrays (:mod:`sb3_hapi.core.lstdq` builds the systems and calls them): an LU
(:func:`lu_factor`, float32 for large systems), its refinement to float64 accuracy (:func:`refined_solve`), and a
solve of the factorised matrix plus a low-rank change by the Woodbury identity (:func:`low_rank_solve`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lu_solve
from scipy.linalg.lapack import dgetrf, sgetrf

__all__ = [
    "Factor",
    "LowRankUpdate",
    "factor_and_solve",
    "low_rank_solve",
    "lu_factor",
    "refined_solve",
]

#: A low-rank update (:func:`low_rank_solve`) is tried while the samples whose next action changed since the last
#: factorisation number at most ``n / LOW_RANK_FRACTION`` (``n``: unknowns); beyond that a new factorisation is
#: cheaper. Its ``(n, r)`` triangular solves cost about ``3 r / n`` of a factorisation.
LOW_RANK_FRACTION = 6
#: A low-rank or refined solve is accepted at this relative residual ``|b - A w| / |b|``.
LOW_RANK_RTOL = 1e-12
#: Systems with at least this many unknowns are factorised in float32 and solved to float64 accuracy by iterative
#: refinement (:func:`refined_solve`): LAPACK's ``sgetrf`` takes about half of ``dgetrf``'s time from there on (2.2x
#: at 1,000 unknowns, 2.0x at 2,100), while below it the refinement's products eat most of the gain (1.3x at 434).
MIXED_PRECISION_MIN_UNKNOWNS = 600
#: Refinement steps at most (LAPACK ``dsgesv``'s ITERMAX); each shrinks the error by about ``cond(A) * 6e-8``.
REFINEMENT_STEPS = 30


@dataclass(frozen=True)
class Factor:
    """An LU factorisation ``P L U`` of a square matrix (LAPACK's ``getrf`` output), in float64 or float32."""

    lu: np.ndarray
    piv: np.ndarray

    @property
    def single(self) -> bool:
        """Whether the factors are float32: its solves are approximate, for :func:`refined_solve`."""
        return self.lu.dtype == np.float32

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """``A^-1 rhs`` in float64 (from float32 factors: to float32 accuracy)."""
        if not self.single:
            return np.asarray(lu_solve((self.lu, self.piv), rhs, check_finite=False))
        scale = float(np.max(np.abs(rhs))) if rhs.size else 0.0
        if not np.isfinite(scale) or scale == 0.0:
            return np.zeros_like(rhs, dtype=np.float64) if scale == 0.0 else np.full(rhs.shape, np.nan)
        # scaled into float32's range: a refinement's residuals are many orders below the right-hand side
        solved = lu_solve((self.lu, self.piv), (rhs / scale).astype(np.float32), check_finite=False)
        return solved.astype(np.float64) * scale


def lu_factor(a_mat: np.ndarray, single: bool | None = None) -> Factor | None:
    """LAPACK's LU of ``a_mat`` (as :func:`scipy.linalg.lu_factor`), or None when it is exactly singular.

    :param single: factorise in float32 (``None``: from :data:`MIXED_PRECISION_MIN_UNKNOWNS` unknowns on); solve
        with :func:`refined_solve` then.

    Called directly so that a singular matrix is an answer, not a ``LinAlgWarning`` (the caller falls back to
    least squares and says so), and without the thread-unsafe ``warnings.catch_warnings``.
    """
    single = len(a_mat) >= MIXED_PRECISION_MIN_UNKNOWNS if single is None else single
    if single:
        with np.errstate(over="ignore"):
            lu, piv, info = sgetrf(a_mat.astype(np.float32))
        if info != 0 or not np.all(np.isfinite(lu)):
            return None
        return Factor(lu, piv)
    lu, piv, info = dgetrf(a_mat)
    return None if info != 0 else Factor(lu, piv)


def refined_solve(factor: Factor, a_mat: np.ndarray | LowRankUpdate, b: np.ndarray,
                  apply: Callable[[np.ndarray], np.ndarray] | None = None, rtol: float = LOW_RANK_RTOL) -> np.ndarray | None:
    """``w`` with ``a_mat w = b`` by iterative refinement of the approximate solves ``apply`` (default ``factor.solve``).

    Each step solves for the float64 residual ``r = b - a_mat w`` and stops at ``|r| <= rtol |b|`` (the low-rank
    solves' test), or from a float32 factor also at float64's rounding level ``|r| <= |w| |A| eps sqrt(n)`` (LAPACK
    ``dsgesv``'s test, in the Frobenius norm), whichever comes first: at most :data:`REFINEMENT_STEPS` steps from a
    float32 factor, two from a float64 one (a low-rank ``apply``). ``None`` when it does not get there (the caller
    then factorises in float64). A float64 factor's own solve is returned as it is.
    """
    apply = factor.solve if apply is None else apply
    w = apply(b)
    if apply == factor.solve and not factor.single:
        return w
    limit = rtol * max(float(np.linalg.norm(b)), np.finfo(float).tiny)
    # float64's rounding level (dsgesv's test, in the Frobenius norm: one pass over A without a temporary)
    level = _matrix_norm(a_mat) * np.finfo(np.float64).eps * np.sqrt(len(b)) if factor.single else 0.0
    for _ in range(REFINEMENT_STEPS if factor.single else 2):
        residual = b - a_mat @ w
        size = float(np.linalg.norm(residual))
        if not np.isfinite(size):
            return None
        if size <= max(limit, float(np.linalg.norm(w)) * level):
            return w
        w = w + apply(residual)
    return None


def factor_and_solve(a_mat: np.ndarray, b: np.ndarray) -> tuple[Factor | None, np.ndarray | None]:
    """The LU of ``a_mat`` (:func:`lu_factor`) and ``a_mat^-1 b``; a float32 factor that refinement cannot bring to
    float64 accuracy is replaced by a float64 one. ``(None, None)`` when ``a_mat`` is exactly singular."""
    factor = lu_factor(a_mat)
    w = None if factor is None else refined_solve(factor, a_mat, b)
    if w is None and len(a_mat) >= MIXED_PRECISION_MIN_UNKNOWNS:  # the float32 attempt was not enough
        factor = lu_factor(a_mat, single=False)
        w = None if factor is None else factor.solve(b)
    return factor, w


@dataclass(frozen=True)
class LowRankUpdate:
    """The matrix ``base + u v^T`` as an operator: its products, without forming it (``base`` ``(n, n)``, ``u``, ``v``
    ``(n, r)``)."""

    base: np.ndarray
    u: np.ndarray
    v: np.ndarray

    def __matmul__(self, w: np.ndarray) -> np.ndarray:
        return np.asarray(self.base @ w + self.u @ (self.v.T @ w))


def _matrix_norm(a_mat: np.ndarray | LowRankUpdate) -> float:
    """Frobenius norm of ``a_mat`` (of a low-rank update's base: the scale of float64's rounding level)."""
    return float(np.linalg.norm(a_mat.base if isinstance(a_mat, LowRankUpdate) else a_mat))


def low_rank_solve(factor: Factor, u: np.ndarray, v: np.ndarray, a_mat: np.ndarray | LowRankUpdate, b: np.ndarray,
                   rtol: float = LOW_RANK_RTOL) -> np.ndarray | None:
    """``w`` with ``a_mat w = b``, where ``a_mat = A0 + u v^T`` and ``factor`` is the LU of ``A0`` (Woodbury identity).

    ``a_mat`` may be the :class:`LowRankUpdate` itself (its residuals then need no formed matrix).
    ``(A0 + U V^T)^-1 b = y - Z (I + V^T Z)^-1 V^T y`` with ``y = A0^-1 b`` and ``Z = A0^-1 U``: ``r`` triangular
    solves and an ``r x r`` system instead of a new ``O(n^3)`` factorisation. Iterative refinement follows
    (:func:`refined_solve`); ``None`` when the true residual stays above ``rtol * |b|`` (the caller then factorises
    ``a_mat``).
    """
    z = factor.solve(u)
    capacitance = v.T @ z
    capacitance[np.diag_indices_from(capacitance)] += 1.0
    inner = lu_factor(capacitance, single=False) if np.all(np.isfinite(capacitance)) else None
    if inner is None:
        return None

    def apply(rhs: np.ndarray) -> np.ndarray:
        y = factor.solve(rhs)
        return y - z @ inner.solve(v.T @ y)

    return refined_solve(factor, a_mat, b, apply, rtol)

"""A torch backend for batch LSTDQ policy iteration (eq. 8), on a GPU when one is present.

:func:`torch_policy_iteration` is :func:`sb3_hapi.core.policy_iteration.policy_iteration` over an
:class:`sb3_hapi.core.lstdq.LSTDQSystem`, step for step, on torch tensors: the same per-action blocks
``G_a = F_a^T F_a``, ``b_a = F_a^T r_a`` and ``C[a, a'] = sum_{i: a_i = a, pi(x'_i) = a'} f(x_i) f(x'_i)^T``
(updated only for the samples whose greedy next action changed), the same relative ridge
``ridge * mean(diag(G_a))``, the same stopping rules (unchanged policy, weight change, cycling, cap) and
float64 throughout, so on the CPU both give the same weights to rounding (``tests/test_backends.py``).
The numpy path stays the default; this one pays off when the ``m x k`` products run on a GPU.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import torch

from sb3_hapi.core.config import SolverConfig
from sb3_hapi.core.lstdq import NumericalError
from sb3_hapi.core.policy_iteration import PolicyIterationInfo, policy_iteration

__all__ = ["resolve_device", "torch_policy_iteration"]

logger = logging.getLogger(__name__)

_CHUNK = 65536  # samples per block product: bounds the gathered temporaries to _CHUNK x n_features


def resolve_device(device: str | torch.device) -> torch.device:
    """The torch device to run on: ``device``, or the CPU (with a warning) when CUDA is asked for but absent."""
    resolved = torch.device(device)
    if resolved.type == "cuda" and not torch.cuda.is_available():
        warnings.warn(f"device {str(device)!r} requested but CUDA is not available: the torch backend runs on the CPU",
                      RuntimeWarning, stacklevel=3)
        return torch.device("cpu")
    return resolved


class _TorchSystem:
    """The per-action block normal equations of :class:`~sb3_hapi.core.lstdq.LSTDQSystem` on torch tensors."""

    def __init__(self, features: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, next_features: torch.Tensor,
                 n_actions: int, gamma: float):
        m, k = features.shape
        self.features, self.next_features, self.actions = features, next_features, actions
        self.n_actions, self.gamma, self.n_features = n_actions, gamma, k
        dtype, device = torch.float64, features.device
        self._next_actions = torch.full((m,), -1, dtype=torch.int64, device=features.device)
        # Terminated samples have zero next features: they never enter the cross blocks.
        self.absorbing = ~torch.any(next_features != 0.0, dim=1)
        self.gram = torch.zeros((n_actions, k, k), dtype=dtype, device=device)
        self.rhs = torch.zeros((n_actions, k), dtype=dtype, device=device)
        self.cross = torch.zeros((n_actions, n_actions, k, k), dtype=dtype, device=device)
        for a in range(n_actions):
            rows = torch.nonzero(actions == a).flatten()
            for lo in range(0, len(rows), _CHUNK):
                sel = rows[lo : lo + _CHUNK]
                f_a = features[sel]
                self.gram[a] += f_a.T @ f_a
                self.rhs[a] += f_a.T @ rewards[sel]

    def _accumulate(self, rows: torch.Tensor, next_actions: torch.Tensor, sign: float) -> None:
        """Add ``sign * f(x_i) f(x'_i)^T`` to block ``(a_i, next_actions_i)``."""
        code = self.actions[rows] * self.n_actions + next_actions
        order = torch.argsort(code, stable=True)
        rows, code = rows[order], code[order]
        values, counts = torch.unique_consecutive(code, return_counts=True)
        start = 0
        for value, count in zip(values.tolist(), counts.tolist(), strict=True):
            a, b = divmod(int(value), self.n_actions)
            for lo in range(start, start + count, _CHUNK):
                sel = rows[lo : min(lo + _CHUNK, start + count)]
                self.cross[a, b] += sign * (self.features[sel].T @ self.next_features[sel])
            start += count

    @property
    def next_actions(self) -> np.ndarray:
        """The next actions the cross blocks currently hold (-1: not yet counted), on the host."""
        return self._next_actions.cpu().numpy()

    def greedy(self, weights: np.ndarray) -> np.ndarray:
        """Greedy next actions of ``weights`` (ties: the first maximum, as numpy), computed on the device."""
        w = torch.as_tensor(weights, dtype=torch.float64, device=self.features.device)
        return torch.argmax(self.next_features @ w.T, dim=1).cpu().numpy()

    def set_policy(self, next_actions: np.ndarray) -> int:
        """Point the cross blocks at a new policy's next actions; returns how many samples changed."""
        new = torch.as_tensor(np.asarray(next_actions, dtype=np.int64), device=self.features.device)
        changed = torch.nonzero((new != self._next_actions) & ~self.absorbing).flatten()
        if changed.numel() == 0:
            return 0
        old = self._next_actions[changed]
        had = old >= 0
        if bool(had.any()):
            self._accumulate(changed[had], old[had], -1.0)
        self._accumulate(changed, new[changed], +1.0)
        self._next_actions.copy_(new)
        return int(changed.numel())

    def solve(self, ridge: float = SolverConfig.ridge) -> np.ndarray:
        """Weights ``(n_actions, k)`` solving ``(A + lambda I) W = b``, ``lambda = ridge * mean(diag(G_a))``."""
        n_a, k = self.n_actions, self.n_features
        a_mat = -self.gamma * self.cross.permute(0, 2, 1, 3).reshape(n_a * k, n_a * k)
        for a in range(n_a):
            a_mat[a * k : (a + 1) * k, a * k : (a + 1) * k] += self.gram[a]
        scale = float(torch.diagonal(self.gram, dim1=1, dim2=2).mean()) if k else 1.0
        lam = ridge * (scale if scale > 0 else 1.0)
        a_mat.diagonal().add_(lam)
        b = self.rhs.reshape(-1)
        w, status = torch.linalg.solve_ex(a_mat, b)
        if int(status) != 0 or not bool(torch.isfinite(w).all()):
            logger.warning("LSTDQ system singular at ridge %.3g; falling back to least squares", ridge)
            if not (bool(torch.isfinite(a_mat).all()) and bool(torch.isfinite(b).all())):
                w = torch.full_like(b, float("nan"))  # LAPACK rejects non-finite input; numpy's lstsq returns NaN here
            elif a_mat.device.type == "cpu":
                w = torch.linalg.lstsq(a_mat, b.unsqueeze(1), driver="gelsd").solution.squeeze(1)
            else:  # CUDA's lstsq assumes full rank: the pseudo-inverse is the minimum-norm solution, as gelsd's
                w = torch.linalg.pinv(a_mat) @ b
        if not bool(torch.isfinite(w).all()):
            raise NumericalError(
                "LSTDQ produced non-finite weights: the samples or rewards contain inf/NaN or the features are degenerate; "
                "check the data and increase `ridge`."
            )
        return w.reshape(n_a, k).cpu().numpy()


def torch_policy_iteration(
    features: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    next_features: np.ndarray,
    n_actions: int,
    gamma: float,
    initial_weights: np.ndarray,
    max_iterations: int = SolverConfig.max_iterations,
    tol: float = SolverConfig.tol,
    ridge: float = SolverConfig.ridge,
    device: str | torch.device = "cpu",
) -> tuple[np.ndarray, PolicyIterationInfo]:
    """Final weights ``(n_actions, k)`` of LSTDQ policy iteration (eq. 8) run in torch on ``device``, and its info.

    Mirrors :func:`sb3_hapi.core.policy_iteration.policy_iteration` on an
    :class:`~sb3_hapi.core.lstdq.LSTDQSystem`: greedy next actions of the current weights (ties to the lowest
    action), delta updates of the cross blocks, a relative ridge, and the stop reasons ``"converged"``,
    ``"weights"``, ``"cycled"`` and ``"max_iterations"``.

    :param features: state features ``(m, k)``.
    :param actions: actions ``(m,)`` in ``0..n_actions-1``.
    :param rewards: rewards ``(m,)``.
    :param next_features: next-state features ``(m, k)``; rows of terminated samples must be zero.
    :param n_actions: number of discrete actions.
    :param gamma: discount factor.
    :param initial_weights: weights ``(n_actions, k)`` whose greedy policy is evaluated first.
    :param max_iterations: cap on policy iterations.
    :param tol: relative weight-change tolerance.
    :param ridge: relative ridge of every solve.
    :param device: ``"cuda"`` (falls back to the CPU with a warning when absent) or ``"cpu"``.
    :raises NumericalError: when a solve gives non-finite weights.
    """
    dev = resolve_device(device)

    def tensor(array: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array), dtype=dtype, device=dev)

    features_t = tensor(np.asarray(features, dtype=np.float64), torch.float64)
    m, k = features_t.shape
    system = _TorchSystem(
        features_t,
        tensor(np.asarray(actions, dtype=np.int64).reshape(-1), torch.int64),
        tensor(np.asarray(rewards, dtype=np.float64).reshape(-1), torch.float64),
        tensor(np.asarray(next_features, dtype=np.float64).reshape(m, k), torch.float64),
        int(n_actions),
        float(gamma),
    )
    # The loop itself is the numpy one: only the system's products and solves run in torch.
    return policy_iteration(system, np.asarray(initial_weights, dtype=np.float64).reshape(int(n_actions), k),
                            max_iterations, tol, ridge)

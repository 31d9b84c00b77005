"""Approximate policy iteration solvers (LSPI and KLSPI) on batches of samples.

Data flows one way: a :class:`SampleBatch` (``obs, actions, rewards, next_obs, terminated``) is
featurised by a :class:`FeatureSpec`, solved by LSTDQ policy iteration, and returned as a
:class:`QFunction`. Nothing here knows about Stable-Baselines3.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sb3_hapi.core.bounds import bounded_policy_iteration
from sb3_hapi.core.config import PAPER_GAMMA, KernelConfig, SolverConfig, default_width_fraction
from sb3_hapi.core.features import FeatureMap, as_states, covering_dictionary, feature_dtype, featurise
from sb3_hapi.core.lstdq import LSTDQSystem, q_values
from sb3_hapi.core.policy_iteration import PolicyIterationInfo

__all__ = [
    "AldKernelSpec",
    "PolicyIterationSolver",
    "FeatureSpec",
    "FixedFeatureSpec",
    "QFunction",
    "SampleBatch",
    "LOOSE_BOUND_SPAN",
    "data_widths",
    "loose_bound_widths",
    "WRAP_EDGE",
    "CIRCLE_TOLERANCE",
    "circle_pairs",
    "circle_widths",
    "wrapped_periods",
]


@dataclass(frozen=True)
class SampleBatch:
    """Transitions ``(x, a, r, x', terminated)`` as arrays; ``obs``/``next_obs`` are ``(m, d)`` float64."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray

    def __post_init__(self) -> None:
        m = len(self.obs)
        for name in ("actions", "rewards", "next_obs", "terminated"):
            if len(getattr(self, name)) != m:
                raise ValueError(f"SampleBatch.{name} has {len(getattr(self, name))} rows, obs has {m}")

    @classmethod
    def from_arrays(
        cls,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> SampleBatch:
        """Build a batch, coercing dtypes and shapes, and reject non-finite values with the offending row."""
        obs = as_states(obs)
        next_obs = as_states(next_obs)
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        for name, arr in (("observations", obs), ("next observations", next_obs), ("rewards", rewards)):
            bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
            if bad.any():
                raise ValueError(
                    f"non-finite {name} in the samples (first at sample {int(np.flatnonzero(bad)[0])}); "
                    "fix the environment or wrap it with a gymnasium observation/reward transform"
                )
        return cls(
            obs,
            np.asarray(actions, dtype=np.int64).reshape(-1),
            rewards,
            next_obs,
            np.asarray(terminated, dtype=bool).reshape(-1),
        )

    def __len__(self) -> int:
        return len(self.obs)

    def subset(self, mask: np.ndarray | slice) -> SampleBatch:
        """The samples selected by a boolean mask or index array (copies)."""
        return SampleBatch(self.obs[mask], self.actions[mask], self.rewards[mask], self.next_obs[mask], self.terminated[mask])

    def relabel_terminal(self, mask: np.ndarray, reward: float) -> SampleBatch:
        """A copy in which the masked samples become terminal with reward ``reward`` (eq. 16)."""
        rewards = self.rewards.copy()
        terminated = self.terminated.copy()
        rewards[mask] = reward
        terminated[mask] = True
        return replace(self, rewards=rewards, terminated=terminated)


@dataclass(frozen=True)
class QFunction:
    """A linear action-value function ``Q(x, a) = f(x)^T W[a]`` (eq. 6)."""

    features: FeatureMap
    weights: np.ndarray  # (n_actions, n_features)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Q-values ``(m, n_actions)``."""
        return q_values(self.features(as_states(obs)), self.weights)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """``V(x) = max_a Q(x, a)`` (eq. 20), ``(m,)``."""
        return self(obs).max(axis=1)

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions ``(m,)``."""
        return np.argmax(self(obs), axis=1)


class FeatureSpec:
    """How a solver builds its state features from a batch (a fixed basis, or an ALD dictionary)."""

    def build(self, batch: SampleBatch) -> FeatureMap:
        raise NotImplementedError


@dataclass(frozen=True)
class FixedFeatureSpec(FeatureSpec):
    """Always the same feature map (LSPI's polynomial basis, or KLSPI with a fixed dictionary as in eq. 47)."""

    feature_map: FeatureMap

    def build(self, batch: SampleBatch) -> FeatureMap:
        return self.feature_map


@dataclass(frozen=True)
class AldKernelSpec(FeatureSpec):
    """Gaussian kernel features over an ALD dictionary built from the batch's states (KLSPI).

    ``data_fractions``: per dimension, ``None`` keeps ``widths``; a fraction sets the width to that fraction of the
    batch's observed range there (:func:`data_widths`; for dimensions whose observation space is unbounded).
    ``wrap_bounds``: per dimension, its observation bounds ``(low, high)`` (``None``: unbounded); a dimension whose
    samples wrap around them (an angle) gets a periodic kernel (:func:`wrapped_periods`).
    ``default_fraction``: the fraction of each range default ``widths`` were taken at (``None``: given widths, never
    changed). With it, where a whole batch's samples span less than :data:`LOOSE_BOUND_SPAN` of a bounded dimension's
    range (:attr:`bound_ranges`), :meth:`build` narrows the width to the same fraction of their span
    (:func:`loose_bound_widths`), and it counts a pair of dimensions that are an angle's cosine and sine as one
    dimension (:func:`circle_widths`).
    """

    widths: tuple[float, ...]
    threshold: float = KernelConfig.ald_threshold
    max_size: int | None = KernelConfig.max_dictionary_size
    data_fractions: tuple[float | None, ...] | None = None
    wrap_bounds: tuple[tuple[float, float] | None, ...] | None = None
    default_fraction: float | None = None

    @property
    def bound_ranges(self) -> tuple[float | None, ...] | None:
        """Per bounded dimension, the observation range default ``widths`` were taken from; ``None`` for given widths."""
        if self.default_fraction is None or self.wrap_bounds is None:
            return None
        return tuple(None if bound is None else bound[1] - bound[0] for bound in self.wrap_bounds)

    def resolved_widths(self, obs: np.ndarray) -> np.ndarray:
        """The widths for states like ``obs`` (``(m, d)``): ``widths``, with the data-range ones filled in."""
        return data_widths(np.asarray(self.widths, dtype=np.float64), self.data_fractions, obs)

    def periods(self, batch: SampleBatch) -> np.ndarray | None:
        """Per dimension, its period where ``batch``'s transitions wrap (else 0); ``None`` where none wraps."""
        return None if self.wrap_bounds is None else wrapped_periods(batch.obs, batch.next_obs, self.wrap_bounds)

    def build(self, batch: SampleBatch) -> FeatureMap:
        widths, ranges = self.resolved_widths(batch.obs), self.bound_ranges
        if self.default_fraction is not None and ranges is not None:
            widths = circle_widths(widths, self.default_fraction, ranges, circle_pairs(batch.obs))
        widths = loose_bound_widths(widths, ranges, batch.obs)
        return covering_dictionary(batch.obs, widths, self.threshold, self.max_size, self.periods(batch)).features()


#: Quantiles of the observed values whose distance is a dimension's range for :func:`data_widths` (robust to outliers).
DATA_RANGE_QUANTILES = (0.01, 0.99)


#: A bounded dimension whose samples span less than this fraction of its observation range has a loose bound (a
#: Gymnasium ``Box`` declared far wider than the task goes: Acrobot's velocities): :func:`loose_bound_widths`.
LOOSE_BOUND_SPAN = 0.5


def _observed_spans(obs: np.ndarray, dims: list[int] | np.ndarray) -> np.ndarray:
    """The ``q99 - q1`` range of ``obs`` along each of ``dims`` (:data:`DATA_RANGE_QUANTILES`)."""
    low, high = np.quantile(np.asarray(obs, dtype=np.float64)[:, dims], DATA_RANGE_QUANTILES, axis=0)
    return np.asarray(high - low)


def loose_bound_widths(widths: np.ndarray, ranges: tuple[float | None, ...] | None, obs: np.ndarray) -> np.ndarray:
    """``widths`` with each dimension whose samples span less than :data:`LOOSE_BOUND_SPAN` of its range (``ranges``;
    ``None``: not checked) scaled by ``span / range``: the same fraction of the observed range as of the bound range.

    A bound the samples stay far from says nothing of the task's scale, so such a dimension is treated as unbounded
    (:func:`data_widths`); one the samples approach keeps the width of its bound range.
    """
    out = np.array(widths, dtype=np.float64)
    sizes = np.array([np.nan if size is None else size for size in ranges or ()], dtype=np.float64)
    dims = np.flatnonzero(sizes > 0)
    if dims.size == 0 or len(obs) == 0:
        return out
    spans, sizes = _observed_spans(obs, dims), sizes[dims]
    loose = (spans > 0) & (spans < LOOSE_BOUND_SPAN * sizes)
    out[dims[loose]] *= spans[loose] / sizes[loose]
    return out


#: A transition wraps around a dimension's bounds when it jumps from within this fraction of the range of one bound to
#: within it of the other (:func:`wrapped_periods`).
WRAP_EDGE = 0.1


def wrapped_periods(obs: np.ndarray, next_obs: np.ndarray,
                    bounds: tuple[tuple[float, float] | None, ...]) -> np.ndarray | None:
    """Per dimension, its range ``high - low`` where the transitions ``obs -> next_obs`` wrap around its ``bounds``
    (an angle kept in ``[-pi, pi)`` that turns past ``pi``), else 0; ``None`` where no dimension wraps.

    A transition wraps when it jumps by more than half the range, from within :data:`WRAP_EDGE` of the range of one
    bound to within it of the other. A dimension wraps when some transition does and at least half of its jumps of more
    than half the range are such wraps (a value that also jumps elsewhere is reset or re-drawn, not an angle).
    Unlike the model's test from the samples alone (:func:`sb3_hapi.core.selection.periodic_dimensions`), it needs no
    short ordinary steps, so it also finds an angle that turns fast (Acrobot's links).
    """
    dims = np.array([i for i, bound in enumerate(bounds) if bound is not None], dtype=np.int64)
    if dims.size == 0 or len(obs) == 0:
        return None
    low = np.array([bounds[i][0] for i in dims])  # type: ignore[index]
    high = np.array([bounds[i][1] for i in dims])  # type: ignore[index]
    size = high - low
    before, after = np.asarray(obs, dtype=np.float64)[:, dims], np.asarray(next_obs, dtype=np.float64)[:, dims]
    jumps = np.abs(after - before) > 0.5 * size
    near_low, near_high = (before - low < WRAP_EDGE * size), (high - before < WRAP_EDGE * size)
    lands_low, lands_high = (after - low < WRAP_EDGE * size), (high - after < WRAP_EDGE * size)
    wraps = (jumps & ((near_low & lands_high) | (near_high & lands_low))).sum(axis=0)
    periodic = (size > 0) & np.isfinite(size) & (wraps > 0) & (2 * wraps >= jumps.sum(axis=0))
    if not periodic.any():
        return None
    periods = np.zeros(len(bounds))
    periods[dims[periodic]] = size[periodic]
    return periods


#: Two dimensions are the cosine and sine of one angle when ``x_i^2 + x_j^2`` is within this of 1 on every sample.
CIRCLE_TOLERANCE = 1e-4


def circle_pairs(obs: np.ndarray) -> list[tuple[int, int]]:
    """The pairs ``(i, j)`` of dimensions that are the cosine and sine of one angle, ``x_i^2 + x_j^2 = 1`` on every
    sample (within :data:`CIRCLE_TOLERANCE`), each dimension in at most one pair, first ones first."""
    squares = np.asarray(obs, dtype=np.float64) ** 2
    if len(squares) == 0:
        return []
    # only dimensions within [-1, 1] can be a cosine or a sine: one (m, k) comparison per candidate, not (m, d, d)
    candidates = np.flatnonzero(squares.max(axis=0) <= 1.0 + CIRCLE_TOLERANCE)
    pairs: list[tuple[int, int]] = []
    used: set[int] = set()
    for n, i in enumerate(candidates):
        if i in used:
            continue
        rest = candidates[n + 1 :]
        rest = rest[[j not in used for j in rest]]
        on_circle = np.abs(squares[:, [i]] + squares[:, rest] - 1.0).max(axis=0, initial=0.0) <= CIRCLE_TOLERANCE
        if on_circle.any():
            j = int(rest[np.flatnonzero(on_circle)[0]])
            pairs.append((int(i), j))
            used.update((int(i), j))
    return pairs


def circle_widths(widths: np.ndarray, fraction: float, ranges: tuple[float | None, ...],
                  pairs: list[tuple[int, int]]) -> np.ndarray:
    """Default ``widths`` (taken at ``fraction`` of each range) where ``pairs`` of dimensions are one angle each: the
    fraction of :func:`~sb3_hapi.core.config.default_width_fraction` for one dimension per pair, and each pair's
    width that fraction of the angle's period ``2 pi`` (the kernel of the angle observed directly, periodic)."""
    if not pairs:
        return widths
    scaled = default_width_fraction(len(widths) - len(pairs)) / fraction
    out = np.array(widths, dtype=np.float64) * scaled
    for pair in pairs:
        for i in pair:
            size = ranges[i]
            if size:
                out[i] *= 2.0 * np.pi / size
    return out


def data_widths(widths: np.ndarray, fractions: tuple[float | None, ...] | None, obs: np.ndarray) -> np.ndarray:
    """``widths`` with each dimension that has a fraction set to ``fraction * (q99 - q1)`` of ``obs`` there.

    A dimension whose observed values do not spread keeps its width (or 1 times the fraction where it has none).
    """
    out = np.array(widths, dtype=np.float64)
    if fractions is None or len(obs) == 0:
        return out
    dims = [i for i, fraction in enumerate(fractions) if fraction is not None]
    if dims:
        for i, span in zip(dims, _observed_spans(obs, dims), strict=True):
            fraction = float(fractions[i])  # type: ignore[arg-type]
            out[i] = fraction * span if span > 0 else (out[i] if np.isfinite(out[i]) and out[i] > 0 else fraction)
    return out


@dataclass(frozen=True)
class PolicyIterationSolver:
    """Approximate policy iteration (LSPI / KLSPI) on a batch: features, then bounded LSTDQ iterations.

    :param feature_spec: how the state features are built.
    :param n_actions: number of discrete actions.
    :param gamma: discount factor (the paper's 0.9 by default).
    :param ridge: relative ridge of the LSTDQ solve.
    :param max_iterations: cap on policy iterations.
    :param tol: relative weight-change tolerance.
    :param backend: ``"numpy"`` (default) or ``"torch"`` (:mod:`sb3_hapi.core.backends`, on ``device``) for batch fits.
    :param device: torch device of the torch backend (``"cuda"`` or ``"cpu"``).
    :param bound_values: redo a solve whose values leave what its rewards allow with a larger ridge
        (:func:`~sb3_hapi.core.bounds.bounded_policy_iteration`); ``False`` solves once (the paper's LSPI), as the
        torch backend always does.
    :param gamma_rule: ``"auto"`` or ``"horizon"`` (the ``gamma`` hyperparameter): how the final fit
        (:func:`~sb3_hapi.core.pipeline.fit_tree`) may replace ``gamma`` with the discount of its batch's horizon
        (:func:`~sb3_hapi.core.horizon.horizon_gamma`); ``None``: it keeps ``gamma``. ``solve`` itself, and so the
        online estimate, uses ``gamma``.

    The defaults are the configs' (:class:`~sb3_hapi.core.config.SolverConfig`,
    :class:`~sb3_hapi.core.config.KernelConfig`).
    """

    feature_spec: FeatureSpec
    n_actions: int
    gamma: float = PAPER_GAMMA
    ridge: float = SolverConfig.ridge
    max_iterations: int = SolverConfig.max_iterations
    tol: float = SolverConfig.tol
    backend: str = "numpy"
    device: str = "cpu"
    bound_values: bool = SolverConfig.bound_values
    gamma_rule: str | None = None

    def solve(
        self,
        batch: SampleBatch,
        rng: np.random.Generator,
        feature_map: FeatureMap | None = None,
        initial_weights: np.ndarray | None = None,
    ) -> tuple[QFunction, PolicyIterationInfo]:
        """Fit a Q-function on ``batch`` from a random initial policy (seeded by ``rng``) or ``initial_weights``."""
        fmap = self.feature_spec.build(batch) if feature_map is None else feature_map
        if self.backend == "torch":
            from sb3_hapi.core.backends import torch_policy_iteration

            features, next_features = fmap(batch.obs), fmap(batch.next_obs)
            next_features[batch.terminated] = 0.0
            shape = (self.n_actions, fmap.n_features)
            if initial_weights is None or initial_weights.shape != shape:
                initial_weights = rng.standard_normal(shape)
            weights, info = torch_policy_iteration(features, batch.actions, batch.rewards, next_features, self.n_actions,
                                                   self.gamma, initial_weights, self.max_iterations, self.tol, self.ridge,
                                                   self.device)
            return QFunction(fmap, weights), info
        return self.solve_system(self.build_system(batch, fmap), fmap, rng, initial_weights)

    def build_system(self, batch: SampleBatch, feature_map: FeatureMap) -> LSTDQSystem:
        """The LSTDQ normal equations of ``batch`` under ``feature_map`` (next features zeroed where terminated).

        Large batches store their features in float32 (:func:`~sb3_hapi.core.features.feature_dtype`).
        """
        dtype = feature_dtype(len(batch), feature_map.n_features)
        features = featurise(feature_map, batch.obs, dtype)
        next_features = featurise(feature_map, batch.next_obs, dtype)
        next_features[batch.terminated] = 0.0
        return LSTDQSystem(features, batch.actions, batch.rewards, next_features, self.n_actions, self.gamma,
                           absorbing=batch.terminated)

    def solve_system(
        self,
        system: LSTDQSystem,
        feature_map: FeatureMap,
        rng: np.random.Generator,
        initial_weights: np.ndarray | None = None,
    ) -> tuple[QFunction, PolicyIterationInfo]:
        """Policy iteration on a built system, from ``initial_weights`` or a random policy drawn from ``rng``."""
        shape = (self.n_actions, feature_map.n_features)
        if initial_weights is None or initial_weights.shape != shape:
            initial_weights = rng.standard_normal(shape)
        weights, info = bounded_policy_iteration(system, initial_weights, self.max_iterations, self.tol, self.ridge,
                                                 self.bound_values)
        return QFunction(feature_map, weights), info


"""The online API estimate used during adaptive sample collection (section III-B-1).

Samples arrive a few at a time; re-solving must not rebuild everything. New samples are featurised once and added to
the fixed blocks of the normal equations; the policy-dependent blocks are updated only for samples whose greedy next
action changed; each solve is warm-started from the previous weights (with ``resolve_iterations``, a re-solve stops
after that many iterations: optimistic policy iteration). An ALD dictionary grows with the data: when it gains
centres, only the new feature columns of the stored samples are computed and bordered onto the blocks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sb3_hapi.core.bounds import bounded_policy_iteration
from sb3_hapi.core.features import AldDictionary, FeatureMap, KernelFeatures, ald_dictionary
from sb3_hapi.core.lstdq import LSTDQSystem
from sb3_hapi.core.policy_iteration import PolicyIterationInfo
from sb3_hapi.core.solver import AldKernelSpec, PolicyIterationSolver, QFunction, SampleBatch

__all__ = ["OnlinePolicyIteration"]


@dataclass
class OnlinePolicyIteration:
    """Incremental LSPI/KLSPI over a growing sample set."""

    solver: PolicyIterationSolver
    rng: np.random.Generator
    #: Policy iterations per solve after the first (``None``: to convergence, at most the solver's ``max_iterations``).
    resolve_iterations: int | None = None
    batch: SampleBatch | None = None
    dictionary: AldDictionary | None = None
    feature_map: FeatureMap | None = None
    system: LSTDQSystem | None = None
    weights: np.ndarray | None = None
    info: PolicyIterationInfo | None = None
    n_feature_updates: int = 0
    _pending: list[SampleBatch] = field(default_factory=list)
    _extended: bool = False

    def add(self, batch: SampleBatch) -> None:
        """Queue new samples; they are featurised at the next :meth:`solve`."""
        if len(batch):
            self._pending.append(batch)

    @property
    def n_solved(self) -> int:
        """Samples in the last solve."""
        return 0 if self.batch is None else len(self.batch)

    @property
    def n_pending(self) -> int:
        """Samples queued since the last solve."""
        return sum(len(b) for b in self._pending)

    def _concat(self, batches: list[SampleBatch]) -> SampleBatch:
        fields = ("obs", "actions", "rewards", "next_obs", "terminated")
        return SampleBatch(*(np.concatenate([getattr(b, name) for b in batches]) for name in fields))

    def _features(self, batch: SampleBatch) -> tuple[np.ndarray, np.ndarray]:
        assert self.feature_map is not None
        features = self.feature_map(batch.obs)
        next_features = self.feature_map(batch.next_obs)
        next_features[batch.terminated] = 0.0
        return features, next_features

    def extend(self) -> None:
        """Move the queued samples into :attr:`batch` without featurising or solving them.

        For a caller that no longer needs the estimate, only the samples (the collection tree's refits);
        :meth:`solve` refuses to run afterwards, as its system no longer matches the batch.
        """
        if self._pending:
            self.batch = self._concat(self._pending if self.batch is None else [self.batch, *self._pending])
            self._pending.clear()
            self._extended = True

    def solve(self) -> QFunction | None:
        """Re-solve on all samples so far (warm-started; after the first solve at most ``resolve_iterations`` policy
        iterations); ``None`` while there are no samples."""
        if self._extended:
            raise RuntimeError("OnlinePolicyIteration.solve after extend(): the batch holds samples its system never saw")
        if self._pending:
            new = self._concat(self._pending)
            self._pending.clear()
            old_size = 0 if self.batch is None else len(self.batch)
            self.batch = new if self.batch is None else self._concat([self.batch, new])
            spec = self.solver.feature_spec
            if isinstance(spec, AldKernelSpec):
                # Widths from the data where the spec asks for them: fixed at the first solve, as the dictionary grows.
                widths = self.dictionary.widths if self.dictionary is not None else spec.resolved_widths(new.obs)
                grown = ald_dictionary(new.obs, widths, spec.threshold, spec.max_size, initial=self.dictionary,
                                       index_offset=old_size)
                if self.system is not None and self.dictionary is not None and grown.size > self.dictionary.size:
                    # New centres: border the blocks with the new feature columns of the old samples.
                    centres = KernelFeatures(grown.centres[self.dictionary.size :], widths)
                    old = self.batch.subset(slice(0, old_size))
                    extra, extra_next = centres(old.obs), centres(old.next_obs)
                    extra_next[old.terminated] = 0.0
                    self.system.add_features(extra, extra_next)
                    self.n_feature_updates += 1
                self.dictionary, self.feature_map = grown, grown.features()
            elif self.feature_map is None:
                self.feature_map = spec.build(new)
            features, next_features = self._features(new)
            if self.system is None:
                self.system = LSTDQSystem(features, new.actions, new.rewards, next_features,
                                          self.solver.n_actions, self.solver.gamma, absorbing=new.terminated)
            else:
                self.system.add_samples(features, new.actions, new.rewards, next_features, absorbing=new.terminated)
        if self.system is None or self.feature_map is None:
            return None
        shape = (self.solver.n_actions, self.feature_map.n_features)
        if self.weights is None:
            self.weights = self.rng.standard_normal(shape)
        elif self.weights.shape != shape:
            # ALD only appends centres: keep the old weights, new centres start at zero.
            self.weights = np.pad(self.weights, ((0, 0), (0, shape[1] - self.weights.shape[1])))
        iterations = self.solver.max_iterations
        if self.info is not None and self.resolve_iterations is not None:
            iterations = min(iterations, self.resolve_iterations)
        self.weights, self.info = bounded_policy_iteration(self.system, self.weights, iterations,
                                                           self.solver.tol, self.solver.ridge, self.solver.bound_values)
        return QFunction(self.feature_map, self.weights)

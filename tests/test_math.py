"""Pure-math unit tests: kernels, ALD, LSTDQ against exact Q^pi, policy iteration, Algorithm 2."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_hapi.core import linalg
from sb3_hapi.core import lstdq as lstdq_module
from sb3_hapi.core.bounds import DIVERGED_AFTER, bounded_policy_iteration
from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.features import (
    KernelFeatures,
    PolynomialFeatures,
    ald_dictionary,
    ald_residuals,
    covering_dictionary,
    gaussian_kernel,
    pivoted_dictionary,
)
from sb3_hapi.core.lstdq import LSTDQSystem, low_rank_solve, lstdq
from sb3_hapi.core.policy_iteration import policy_iteration
from sb3_hapi.core.solver import FixedFeatureSpec, PolicyIterationSolver, QFunction, SampleBatch
from sb3_hapi.core.tree import DecompositionTree, combine_policies, decompose, split_samples


class OneHot:
    """Tabular features: the state index one-hot."""

    def __init__(self, n_states: int):
        self.n_features = n_states

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return np.eye(self.n_features)[np.asarray(states, dtype=np.int64).reshape(-1)]

def grow(batch: SampleBatch, solver: PolicyIterationSolver, rng: np.random.Generator, beta: float | None = None,
         root: object = None, **settings: object) -> DecompositionTree:
    """``decompose`` with the paper's rules by default (one dictionary per node, no split tolerance)."""
    config = HierarchyConfig(**{"shared_features": False, "split_tolerance": 0.0, **settings})  # type: ignore[arg-type]
    return decompose(batch, solver, rng, config, beta, root=root)  # type: ignore[arg-type]



def random_absorbing_mdp(rng: np.random.Generator, n_states: int = 6, n_actions: int = 2):
    """Deterministic transitions ``next[s, a]``; state 0 is absorbing (entering it terminates)."""
    nxt = rng.integers(0, n_states, size=(n_states, n_actions))
    reward = np.where(nxt == 0, 10.0, rng.uniform(-2, 0, size=(n_states, n_actions)))
    return nxt, reward


def exact_q(nxt: np.ndarray, reward: np.ndarray, policy: np.ndarray, gamma: float) -> np.ndarray:
    """Q^pi of the absorbing MDP by one linear solve of the Bellman equation over (s, a) pairs."""
    n_s, n_a = nxt.shape
    a_mat = np.eye(n_s * n_a)
    for s in range(n_s):
        for a in range(n_a):
            s2 = nxt[s, a]
            if s2 != 0:
                a_mat[s * n_a + a, s2 * n_a + policy[s2]] -= gamma
    return np.linalg.solve(a_mat, reward.reshape(-1)).reshape(n_s, n_a)


def tabular_batch(nxt: np.ndarray, reward: np.ndarray) -> SampleBatch:
    n_s, n_a = nxt.shape
    s = np.repeat(np.arange(1, n_s), n_a)
    a = np.tile(np.arange(n_a), n_s - 1)
    s2 = nxt[s, a]
    return SampleBatch.from_arrays(s[:, None], a, reward[s, a], s2[:, None], s2 == 0)


def goal_batch(rng: np.random.Generator, n: int = 2000) -> SampleBatch:
    """Mountain-car-like samples: position moves by the velocity, reward 100 and termination past 0.3."""
    obs = np.column_stack([rng.uniform(-1.5, 0.5, n), rng.uniform(-0.07, 0.07, n)])
    nxt = obs + np.column_stack([obs[:, 1], rng.normal(0, 0.002, n)])
    term = nxt[:, 0] >= 0.3
    return SampleBatch.from_arrays(obs, rng.integers(0, 2, n), np.where(term, 100.0, -1.0), nxt, term)


def test_gaussian_kernel_matches_definition() -> None:
    x = np.array([[0.0, 0.0], [1.0, 0.1]])
    y = np.array([[0.5, 0.05]])
    widths = np.array([0.5, 0.05])
    expected = np.exp(-(((x - y) / widths) ** 2).sum(1))[:, None]
    np.testing.assert_allclose(gaussian_kernel(x, y, widths), expected, rtol=1e-12)


def test_polynomial_features_are_eq46_with_five_entries() -> None:
    feats = PolynomialFeatures(degree=4, scale=10 / 201)
    x = np.array([[20.0]])
    s = 10 * 20 / 201
    np.testing.assert_allclose(feats(x), [[1, s, s**2, s**3, s**4]])
    assert feats.n_features == 5


@pytest.mark.parametrize("threshold", [0.3, 0.1, 0.01])
def test_ald_residuals_bounded_and_cholesky_exact(threshold: float) -> None:
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-1.5, 0.5, 3000), rng.uniform(-0.07, 0.07, 3000)])
    widths = np.array([0.5, 0.05])
    dic = ald_dictionary(states, widths, threshold, chunk_size=512)
    assert 3 < dic.size < 300
    assert np.all(ald_residuals(states, dic) <= threshold + 1e-9)
    kdd = gaussian_kernel(dic.centres, dic.centres, widths)
    np.testing.assert_allclose(dic.cholesky @ dic.cholesky.T, kdd, atol=1e-8)
    # Equivalent to the textbook sequential test, and incremental use gives the same dictionary.
    half = ald_dictionary(states[:1500], widths, threshold)
    both = ald_dictionary(states[1500:], widths, threshold, initial=half, index_offset=1500)
    np.testing.assert_array_equal(both.indices, dic.indices)


def test_ald_sequential_definition() -> None:
    rng = np.random.default_rng(1)
    states = rng.uniform(-1, 1, size=(200, 1))
    widths = np.array([0.3])
    threshold = 0.05
    chosen: list[int] = []
    for i, x in enumerate(states):
        if not chosen:
            chosen.append(i)
            continue
        c = states[chosen]
        k_dd = gaussian_kernel(c, c, widths)
        k_dx = gaussian_kernel(c, x[None], widths)[:, 0]
        if 1.0 - k_dx @ np.linalg.solve(k_dd, k_dx) > threshold:
            chosen.append(i)
    assert ald_dictionary(states, widths, threshold).indices.tolist() == chosen


def test_pivoted_dictionary_is_exact_and_does_not_depend_on_the_sample_order() -> None:
    rng = np.random.default_rng(2)
    states, widths = rng.uniform(-1, 1, size=(1500, 3)), np.array([0.3, 0.3, 0.3])
    dic = pivoted_dictionary(states, widths, 0.05, 40)
    assert dic.size == 40
    kdd = gaussian_kernel(dic.centres, dic.centres, widths)
    np.testing.assert_allclose(dic.cholesky @ dic.cholesky.T, kdd, atol=1e-8)
    np.testing.assert_array_equal(dic.centres, states[dic.indices])
    order = rng.permutation(len(states))
    shuffled = pivoted_dictionary(states[order], widths, 0.05, 40)
    np.testing.assert_array_equal(np.sort(order[shuffled.indices]), np.sort(dic.indices))
    # without a binding cap it stops where every residual is at most the threshold, as ALD does
    full = pivoted_dictionary(states, widths, 0.05, 10_000)
    assert full.size < 10_000 and np.all(ald_residuals(states, full) <= 0.05 + 1e-9)


def test_covering_dictionary_spreads_a_capped_dictionary_over_the_whole_batch() -> None:
    rng = np.random.default_rng(3)
    early = rng.uniform([-1.0, -1.0], [0.0, 1.0], size=(2000, 2))  # collected first
    late = rng.uniform([0.0, -1.0], [1.0, 1.0], size=(2000, 2))  # collected last: the scan's cap comes first
    states, widths = np.concatenate([early, late]), np.array([0.2, 0.2])
    uncapped = ald_dictionary(states, widths, 0.05)
    np.testing.assert_array_equal(covering_dictionary(states, widths, 0.05, None).indices, uncapped.indices)
    np.testing.assert_array_equal(covering_dictionary(states, widths, 0.05, uncapped.size + 1).indices, uncapped.indices)
    cap = uncapped.size // 2
    scanned, covering = ald_dictionary(states, widths, 0.05, cap), covering_dictionary(states, widths, 0.05, cap)
    assert scanned.size == covering.size == cap
    assert np.all(scanned.indices < 2000)  # the first half only
    assert np.mean(covering.indices >= 2000) > 0.4
    assert np.max(ald_residuals(late, covering)) < np.max(ald_residuals(late, scanned)) - 0.3


@pytest.mark.parametrize("seed", range(5))
def test_lstdq_equals_exact_q_on_tabular_absorbing_mdp(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nxt, reward = random_absorbing_mdp(rng)
    policy = rng.integers(0, 2, size=len(nxt))
    batch = tabular_batch(nxt, reward)
    feats = OneHot(len(nxt))
    f, f2 = feats(batch.obs), feats(batch.next_obs)
    f2[batch.terminated] = 0.0
    w = lstdq(f, batch.actions, batch.rewards, f2, policy[batch.next_obs[:, 0].astype(int)], 2, 0.9, ridge=0.0)
    q = exact_q(nxt, reward, policy, 0.9)
    np.testing.assert_allclose(w.T[1:], q[1:], rtol=1e-9, atol=1e-9)


def test_lstdq_ignores_next_features_of_terminal_samples() -> None:
    """A terminal sample's successor must not bootstrap (mushroom-rl's bug)."""
    rng = np.random.default_rng(3)
    nxt, reward = random_absorbing_mdp(rng)
    batch = tabular_batch(nxt, reward)
    # Overlapping features, so that the absorbing state's features touch the other states' weights.
    feats = KernelFeatures(np.arange(6, dtype=float)[:, None], np.array([1.5]))
    f, f2 = feats(batch.obs), feats(batch.next_obs)
    f2_bug = f2.copy()
    f2[batch.terminated] = 0.0
    policy = np.zeros(len(batch), dtype=int)
    right = lstdq(f, batch.actions, batch.rewards, f2, policy, 2, 0.9, ridge=0.0)
    wrong = lstdq(f, batch.actions, batch.rewards, f2_bug, policy, 2, 0.9, ridge=1e-9)
    assert batch.terminated.any()
    assert not np.allclose(right, wrong)


def test_incremental_policy_update_equals_fresh_system() -> None:
    rng = np.random.default_rng(4)
    f, f2 = rng.normal(size=(500, 7)), rng.normal(size=(500, 7))
    a, r = rng.integers(0, 3, 500), rng.normal(size=500)
    sys_a = LSTDQSystem(f, a, r, f2, 3, 0.9)
    sys_a.set_policy(rng.integers(0, 3, 500))
    pol = rng.integers(0, 3, 500)
    sys_a.set_policy(pol)
    sys_b = LSTDQSystem(f, a, r, f2, 3, 0.9)
    sys_b.set_policy(pol)
    np.testing.assert_allclose(sys_a.matrix(), sys_b.matrix(), atol=1e-10)
    # add_samples on top of a system equals a system built on all rows
    sys_c = LSTDQSystem(f[:300], a[:300], r[:300], f2[:300], 3, 0.9)
    sys_c.add_samples(f[300:], a[300:], r[300:], f2[300:])
    sys_c.set_policy(pol)
    np.testing.assert_allclose(sys_c.matrix(), sys_b.matrix(), atol=1e-10)
    np.testing.assert_allclose(sys_c.rhs, sys_b.rhs, atol=1e-10)


def test_low_rank_solve_is_the_woodbury_identity() -> None:
    rng = np.random.default_rng(7)
    a0 = rng.normal(size=(60, 60)) + 20 * np.eye(60)
    u, v, b = rng.normal(size=(60, 5)), rng.normal(size=(60, 5)), rng.normal(size=60)
    factor = linalg.lu_factor(a0)
    assert factor is not None
    w = low_rank_solve(factor, u, v, a0 + u @ v.T, b)
    assert w is not None
    np.testing.assert_allclose(w, np.linalg.solve(a0 + u @ v.T, b), rtol=1e-10)
    # a change that is not u v^T is caught by the residual check, not returned
    assert low_rank_solve(factor, u, v, a0 + u @ v.T + np.eye(60), b) is None
    assert linalg.lu_factor(np.zeros((4, 4))) is None  # exactly singular: no factor, no warning


def test_float32_factor_with_refinement_solves_to_float64_accuracy() -> None:
    """Large systems factorise in float32; refinement gives the float64 solution, and a float32 LU that cannot get there
    (an ill-conditioned matrix) falls back to a float64 one."""
    rng = np.random.default_rng(11)
    n = linalg.MIXED_PRECISION_MIN_UNKNOWNS
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    b = rng.normal(size=n)
    for condition, single in ((1e5, True), (1e13, False)):
        a_mat = (q * np.geomspace(1.0, 1.0 / condition, n)) @ q.T + 0.1 * rng.normal(size=(n, n)) / condition
        exact = np.linalg.solve(a_mat, b)
        factor = linalg.lu_factor(a_mat)
        assert factor is not None and factor.single
        refined = linalg.refined_solve(factor, a_mat, b)
        assert (refined is not None) == single
        if refined is not None:
            assert np.linalg.norm(refined - exact) <= 1e-10 * np.linalg.norm(exact)  # float64's forward error: cond * 1e-16
    # the system's solve takes the float32 path at this size, with weights equal to a float64 solve's
    f, f2 = rng.normal(size=(4000, n // 2)), rng.normal(size=(4000, n // 2))
    acts, rewards = rng.integers(0, 2, 4000), rng.normal(size=4000)
    system = LSTDQSystem(f, acts, rewards, f2, 2, 0.9)
    system.set_policy(rng.integers(0, 2, 4000))
    weights = system.solve(1e-3)
    assert system._factored is not None and system._factored[0].single
    a_mat = system.matrix()
    lam = 1e-3 * float(np.mean(np.einsum("aii->ai", system.gram)))
    a_mat[np.diag_indices_from(a_mat)] += lam
    np.testing.assert_allclose(weights.reshape(-1), np.linalg.solve(a_mat, system.rhs.reshape(-1)), rtol=1e-8, atol=1e-12)
    assert linalg.lu_factor(np.zeros((n, n))) is None


def test_policy_iteration_solves_by_low_rank_updates_equal_fresh_solves(monkeypatch: pytest.MonkeyPatch) -> None:
    """Successive policies' systems reuse one factorisation (Woodbury) and give the weights a fresh solve gives."""
    rng = np.random.default_rng(5)
    f, f2 = rng.normal(size=(3000, 20)), rng.normal(size=(3000, 20))
    a, r = rng.integers(0, 3, 3000), rng.normal(size=3000)
    system = LSTDQSystem(f, a, r, f2, 3, 0.9)
    policy = rng.integers(0, 3, 3000)
    system.set_policy(policy)
    system.solve()
    updates = []
    original = lstdq_module.low_rank_solve
    monkeypatch.setattr(lstdq_module, "low_rank_solve", lambda *args: updates.append(1) or original(*args))
    for changes in (3, 6):  # a few samples' next actions change: a rank-3, then rank-9 change of A
        rows = rng.choice(3000, changes, replace=False)
        policy = policy.copy()
        policy[rows] = (policy[rows] + 1) % 3
        system.set_policy(policy)
        fresh = LSTDQSystem(f, a, r, f2, 3, 0.9)
        fresh.set_policy(policy)
        np.testing.assert_allclose(system.solve(), fresh.solve(), rtol=1e-9, atol=1e-12)
    assert len(updates) == 2
    # the low-rank solves left the cross blocks behind the policy; a child and the matrix catch up to the fresh ones
    keep, boundary = rng.random(3000) < 0.7, None
    boundary = rng.random(int(keep.sum())) < 0.1
    fresh = LSTDQSystem(f, a, r, f2, 3, 0.9)
    fresh.set_policy(policy)
    np.testing.assert_allclose(system.restrict(keep, boundary, 5.0).matrix(), fresh.restrict(keep, boundary, 5.0).matrix(),
                               atol=1e-9)
    np.testing.assert_allclose(system.matrix(), fresh.matrix(), atol=1e-9)


def test_moving_more_samples_than_a_chunk_between_blocks_gives_the_fresh_cross_blocks() -> None:
    """Every sample changes its next action at once: each block's signed product runs over several row chunks."""
    rng = np.random.default_rng(9)
    f, f2 = rng.normal(size=(3000, 600)), rng.normal(size=(3000, 600))  # 600 features: 1,024-row chunks
    a, r = rng.integers(0, 2, 3000), rng.normal(size=3000)
    system = LSTDQSystem(f, a, r, f2, 2, 0.9)
    system.set_policy(np.zeros(3000, dtype=np.int64))
    system.cross  # noqa: B018  (the deferred moves happen here)
    system.set_policy(np.ones(3000, dtype=np.int64))
    fresh = LSTDQSystem(f, a, r, f2, 2, 0.9)
    fresh.set_policy(np.ones(3000, dtype=np.int64))
    np.testing.assert_allclose(system.cross, fresh.cross, atol=1e-9)
    assert np.abs(system.cross[:, 0]).max() < 1e-9  # every sample left the blocks of next action 0


def test_float32_kernel_features_are_the_float64_ones_rounded() -> None:
    from sb3_hapi.core.features import featurise

    rng = np.random.default_rng(2)
    states, centres = rng.uniform(-1, 1, (1500, 2)), rng.uniform(-1, 1, (40, 2))
    widths = np.array([0.3, 0.2])
    exact = gaussian_kernel(states, centres, widths)
    narrow = featurise(KernelFeatures(centres, widths), states, np.float32)
    assert narrow.dtype == np.float32
    np.testing.assert_array_equal(narrow, exact.astype(np.float32))
    poly = PolynomialFeatures(2, np.ones(2), 2)
    np.testing.assert_array_equal(featurise(poly, states, np.float32), poly(states).astype(np.float32))


def test_float32_feature_storage_gives_the_float64_weights(monkeypatch: pytest.MonkeyPatch) -> None:
    """A large batch stores its features in float32; its weights, values and splits match float64 storage."""
    from sb3_hapi.core import features as features_module
    from sb3_hapi.core.solver import AldKernelSpec

    batch = goal_batch(np.random.default_rng(3), 3000)
    solver = PolicyIterationSolver(AldKernelSpec((0.2, 0.014), 0.1), 2)
    fmap = solver.feature_spec.build(batch)
    wide = solver.build_system(batch, fmap)
    monkeypatch.setattr(features_module, "FLOAT32_MIN_ENTRIES", 1)
    narrow = solver.build_system(batch, fmap)
    assert wide._features.view.dtype == np.float64 and narrow._features.view.dtype == np.float32
    np.testing.assert_allclose(narrow.gram, wide.gram, rtol=1e-5, atol=1e-6)
    w_wide, _ = policy_iteration(wide, np.zeros((2, fmap.n_features)), 10)
    w_narrow, _ = policy_iteration(narrow, np.zeros((2, fmap.n_features)), 10)
    v_wide, v_narrow = wide.values(w_wide), narrow.values(w_narrow)
    np.testing.assert_allclose(v_narrow, v_wide, rtol=1e-3, atol=1e-2 * np.abs(v_wide).max())
    below = v_narrow < 0.3 * v_narrow.max()
    child = narrow.restrict(below, np.zeros(int(below.sum()), dtype=bool), 100.0)
    assert np.all(np.isfinite(child.solve()))


def value_iteration(nxt: np.ndarray, reward: np.ndarray, gamma: float) -> np.ndarray:
    v = np.zeros(len(nxt))
    for _ in range(2000):
        q = reward + gamma * np.where(nxt == 0, 0.0, v[nxt])
        v = q.max(1)
    return q


@pytest.mark.parametrize("seed", range(5))
def test_policy_iteration_finds_optimal_tabular_policy(seed: int) -> None:
    rng = np.random.default_rng(seed + 10)
    nxt, reward = random_absorbing_mdp(rng, n_states=8)
    batch = tabular_batch(nxt, reward)
    solver = PolicyIterationSolver(FixedFeatureSpec(OneHot(8)), 2, 0.9, ridge=0.0)
    q_fn, info = solver.solve(batch, np.random.default_rng(seed))
    q_star = value_iteration(nxt, reward, 0.9)
    states = np.arange(1, 8)[:, None]
    np.testing.assert_allclose(q_fn(states), q_star[1:], atol=1e-6)
    assert info.stop_reason in {"converged", "weights"}
    assert info.iterations <= 30


def test_policy_iteration_is_bounded_and_reports() -> None:
    rng = np.random.default_rng(0)
    f, f2 = rng.normal(size=(200, 4)), rng.normal(size=(200, 4))
    system = LSTDQSystem(f, rng.integers(0, 2, 200), rng.normal(size=200), f2, 2, 0.99)
    _, info = policy_iteration(system, rng.normal(size=(2, 4)), max_iterations=3)
    assert info.iterations <= 3
    assert info.stop_reason in {"converged", "weights", "cycled", "max_iterations"}


class _Diverging:
    """A stand-in system whose greedy policy never repeats and whose values stay far above the goal reward unless the
    ridge reaches ``stable_ridge``."""

    gamma = 0.9

    def __init__(self, stable_ridge: float, n: int = 40):
        self.rewards, self.absorbing = np.r_[-np.ones(n - 1), 100.0], np.r_[np.zeros(n - 1, dtype=bool), True]
        self.next_actions = np.zeros(n, dtype=np.int64)
        self.stable_ridge, self.solves = stable_ridge, []  # the ridge of every solve

    def greedy(self, weights: np.ndarray) -> np.ndarray:
        count = len(self.solves) + 1
        return (count >> np.arange(len(self.rewards))) & 1

    def set_policy(self, next_actions: np.ndarray) -> int:
        self.next_actions = np.asarray(next_actions)
        return 1

    def solve(self, ridge: float) -> np.ndarray:
        self.solves.append(ridge)
        value = 1.0 if ridge >= self.stable_ridge else 1e4
        return np.full((2, 1), value + 1e-3 * len(self.solves))

    def values(self, weights: np.ndarray) -> np.ndarray:
        return np.full(len(self.rewards), float(weights.max()))


@pytest.mark.parametrize(("stable_ridge", "kept_factor", "solves"), [(0.005, 10.0, [10, 30]), (0.05, 100.0, [10, 10, 30])])
def test_a_diverged_run_goes_on_to_the_next_ridge_after_diverged_after_iterations(
        stable_ridge: float, kept_factor: float, solves: list[int]) -> None:
    """Runs whose values leave the bounds at iteration DIVERGED_AFTER stop there; the last factor's run is kept."""
    system = _Diverging(stable_ridge)
    _, info = bounded_policy_iteration(system, np.zeros((2, 1)), 30, 1e-9, 1e-3)  # type: ignore[arg-type]
    ridges = sorted(set(system.solves))
    assert [system.solves.count(r) for r in ridges] == solves and solves[0] == DIVERGED_AFTER
    assert info.ridge_factor == kept_factor and info.stop_reason == "max_iterations"


def test_combine_policies_first_node_reaching_threshold_acts() -> None:
    q0 = np.array([[5.0, 1.0], [0.0, 0.5], [2.0, 3.0]])
    q1 = np.array([[0.0, 9.0], [9.0, 0.0], [0.0, 1.0]])
    q2 = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    region, actions = combine_policies([q0, q1, q2], np.array([3.0, 5.0, -np.inf]))
    assert region.tolist() == [0, 1, 0]
    assert actions.tolist() == [0, 0, 1]
    region, actions = combine_policies([q0, q1, q2], np.array([10.0, 50.0, -np.inf]))
    assert region.tolist() == [2, 2, 2]
    assert actions.tolist() == [0, 1, 0]


def test_split_marks_boundary_and_never_edits_input() -> None:
    rng = np.random.default_rng(0)
    states = np.array([s for s in range(-100, 101) if s != 0], dtype=float)
    acts = rng.integers(0, 2, len(states))
    nxt = states + np.where(acts == 1, 1, -1)
    batch = SampleBatch.from_arrays(states, acts, np.where(nxt == 0, 100.0, -1.0), nxt, nxt == 0)
    before = batch.rewards.copy()
    q = QFunction(KernelFeatures(np.arange(-9, 10)[:, None] * 10.0, np.array([10.0])), rng.normal(size=(2, 19)))
    mu, vmax, below, boundary = split_samples(batch, q, 0.3, 100.0)
    assert mu == pytest.approx(0.3 * vmax)
    np.testing.assert_array_equal(below, q.value(batch.obs) < mu)
    sub = batch.subset(below).relabel_terminal(boundary, 100.0)
    assert np.all(sub.rewards[boundary] == 100.0) and np.all(sub.terminated[boundary])
    np.testing.assert_array_equal(batch.rewards, before)


def test_decompose_stops_when_no_value_is_positive() -> None:
    """A value function with max V <= 0 cannot split: the root is the only (last) node."""
    states = np.arange(1, 50, dtype=float)
    batch = SampleBatch.from_arrays(states, np.zeros(49), -np.ones(49), states + 1, states == 49)
    solver = PolicyIterationSolver(FixedFeatureSpec(PolynomialFeatures(2, 0.02)), 2, 0.9)
    tree = grow(batch, solver, np.random.default_rng(0), terminal_reward=-1.0)
    assert len(tree) == 1 and tree.nodes[0].is_last


def test_decompose_without_terminal_samples_is_a_clear_error() -> None:
    states = np.arange(1, 20, dtype=float)
    batch = SampleBatch.from_arrays(states, np.zeros(19), -np.ones(19), states + 1, np.zeros(19, bool))
    solver = PolicyIterationSolver(FixedFeatureSpec(PolynomialFeatures(2, 0.02)), 2, 0.9)
    with pytest.raises(ValueError, match="needs terminal transitions"):
        grow(batch, solver, np.random.default_rng(0))


def test_non_finite_samples_are_rejected_with_the_row() -> None:
    obs = np.zeros((5, 2))
    obs[3, 1] = np.nan
    with pytest.raises(ValueError, match="sample 3"):
        SampleBatch.from_arrays(obs, np.zeros(5), np.zeros(5), np.zeros((5, 2)), np.zeros(5, bool))


def test_online_api_incremental_blocks_equal_a_fresh_build() -> None:
    """Appending samples and ALD centres must give the same normal equations as building from scratch."""
    from sb3_hapi.core.online import OnlinePolicyIteration
    from sb3_hapi.core.solver import AldKernelSpec

    rng = np.random.default_rng(7)
    obs = np.column_stack([rng.uniform(-1.5, 0.5, 3000), rng.uniform(-0.07, 0.07, 3000)])
    nxt = obs + rng.normal(0, 0.01, obs.shape)
    acts = rng.integers(0, 2, 3000)
    term = rng.random(3000) < 0.01
    rewards = np.where(term, 100.0, -1.0)
    solver = PolicyIterationSolver(AldKernelSpec((0.3, 0.03), 0.1, 500), 2, 0.9)
    online = OnlinePolicyIteration(solver, np.random.default_rng(0))
    for lo in range(0, 3000, 250):
        online.add(SampleBatch.from_arrays(obs[lo : lo + 250], acts[lo : lo + 250], rewards[lo : lo + 250],
                                           nxt[lo : lo + 250], term[lo : lo + 250]))
        online.solve()
    assert online.n_feature_updates > 0 and online.system is not None and online.feature_map is not None
    fmap = online.feature_map
    f, f2 = fmap(obs), fmap(nxt)
    f2[term] = 0.0
    fresh = LSTDQSystem(f, acts, rewards, f2, 2, 0.9)
    fresh.set_policy(online.system.next_actions)
    np.testing.assert_allclose(online.system.matrix(), fresh.matrix(), atol=1e-9)
    np.testing.assert_allclose(online.system.rhs, fresh.rhs, atol=1e-9)


def test_online_resolves_after_the_first_stop_at_resolve_iterations() -> None:
    """The first solve runs to convergence; later ones run at most ``resolve_iterations`` policy iterations from the
    previous weights, and the same samples solved to convergence (``None``) reach a fixed point."""
    from sb3_hapi.core.online import OnlinePolicyIteration
    from sb3_hapi.core.solver import AldKernelSpec

    rng = np.random.default_rng(7)
    obs = np.column_stack([rng.uniform(-1.5, 0.5, 2000), rng.uniform(-0.07, 0.07, 2000)])
    nxt = obs + rng.normal(0, 0.01, obs.shape)
    acts, term = rng.integers(0, 3, 2000), rng.random(2000) < 0.01
    batches = [SampleBatch.from_arrays(obs[lo : lo + 500], acts[lo : lo + 500], np.where(term, 100.0, -1.0)[lo : lo + 500],
                                       nxt[lo : lo + 500], term[lo : lo + 500]) for lo in range(0, 2000, 500)]
    solver = PolicyIterationSolver(AldKernelSpec((0.3, 0.03), 0.1, 300), 3, 0.9, max_iterations=30)
    runs = {}
    for cap in (2, None):
        online, iterations = OnlinePolicyIteration(solver, np.random.default_rng(0), resolve_iterations=cap), []
        for batch in batches:
            online.add(batch)
            online.solve()
            assert online.info is not None
            iterations.append(online.info.iterations)
        runs[cap] = iterations
    assert runs[2][0] == runs[None][0] > 2  # the first solve is the same, run to its end
    assert all(n <= 2 for n in runs[2][1:]) and max(runs[None][1:]) > 2


def test_restricted_system_equals_a_fresh_build_of_the_relabelled_subset() -> None:
    """A HAPI child system derived by removing and relabelling rows equals one built from scratch."""
    rng = np.random.default_rng(8)
    m, k = 800, 9
    f, f2 = rng.normal(size=(m, k)), rng.normal(size=(m, k))
    term = rng.random(m) < 0.05
    f2[term] = 0.0
    acts, rewards = rng.integers(0, 2, m), rng.normal(size=m)
    parent = LSTDQSystem(f, acts, rewards, f2, 2, 0.9)
    parent.set_policy(rng.integers(0, 2, m))
    keep = rng.random(m) < 0.8
    boundary = (rng.random(int(keep.sum())) < 0.1) & ~term[keep]
    child = parent.restrict(keep, boundary, 100.0)
    r_child = rewards[keep].copy()
    r_child[boundary] = 100.0
    f2_child = f2[keep].copy()
    f2_child[boundary] = 0.0
    fresh = LSTDQSystem(f[keep], acts[keep], r_child, f2_child, 2, 0.9)
    fresh.set_policy(parent.next_actions[keep])
    np.testing.assert_allclose(child.matrix(), fresh.matrix(), atol=1e-9)
    np.testing.assert_allclose(child.rhs, fresh.rhs, atol=1e-9)
    np.testing.assert_array_equal(child.absorbing, term[keep] | boundary)
    # the parent is untouched
    np.testing.assert_array_equal(parent.rewards, rewards)
    # The child shares the parent's feature rows (an index, no copy) and behaves as the fresh build under
    # policy changes, greedy steps, values and a further restrict (a grandchild).
    assert np.shares_memory(child._features.view, parent._features.view)
    weights = rng.normal(size=(2, k))
    np.testing.assert_array_equal(child.greedy(weights)[~child.absorbing], fresh.greedy(weights)[~child.absorbing])
    np.testing.assert_allclose(child.values(weights), fresh.values(weights))
    rows = np.flatnonzero(rng.random(len(r_child)) < 0.5)
    np.testing.assert_allclose(child.values(weights, next_states=True, rows=rows)[~child.absorbing[rows]],
                               fresh.values(weights, next_states=True, rows=rows)[~child.absorbing[rows]])
    new_policy = rng.integers(0, 2, len(r_child))
    assert child.set_policy(new_policy) == fresh.set_policy(new_policy)
    np.testing.assert_allclose(child.matrix(), fresh.matrix(), atol=1e-9)
    keep2 = rng.random(len(r_child)) < 0.7
    boundary2 = (rng.random(int(keep2.sum())) < 0.1) & ~child.absorbing[keep2]
    grandchild, fresh_grandchild = child.restrict(keep2, boundary2, 50.0), fresh.restrict(keep2, boundary2, 50.0)
    np.testing.assert_allclose(grandchild.matrix(), fresh_grandchild.matrix(), atol=1e-9)
    np.testing.assert_allclose(grandchild.rhs, fresh_grandchild.rhs, atol=1e-9)
    np.testing.assert_allclose(grandchild.solve(1e-6), fresh_grandchild.solve(1e-6), rtol=1e-8, atol=1e-10)


# ---------------------------------------------------------------------------- property tests (hypothesis)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_states=st.integers(3, 9), n_actions=st.integers(2, 3),
       gamma=st.floats(0.5, 0.95))
def test_property_lstdq_equals_exact_q(seed: int, n_states: int, n_actions: int, gamma: float) -> None:
    rng = np.random.default_rng(seed)
    nxt, reward = random_absorbing_mdp(rng, n_states, n_actions)
    policy = rng.integers(0, n_actions, size=n_states)
    batch = tabular_batch(nxt, reward)
    feats = OneHot(n_states)
    f, f2 = feats(batch.obs), feats(batch.next_obs)
    f2[batch.terminated] = 0.0
    w = lstdq(f, batch.actions, batch.rewards, f2, policy[batch.next_obs[:, 0].astype(int)], n_actions, gamma, ridge=0.0)
    q = exact_q(nxt, reward, policy, gamma)
    np.testing.assert_allclose(w.T[1:], q[1:], rtol=1e-7, atol=1e-7)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_states=st.integers(3, 9), n_actions=st.integers(2, 3))
def test_property_policy_iteration_is_optimal_on_tabular_mdps(seed: int, n_states: int, n_actions: int) -> None:
    rng = np.random.default_rng(seed)
    nxt, reward = random_absorbing_mdp(rng, n_states, n_actions)
    batch = tabular_batch(nxt, reward)
    solver = PolicyIterationSolver(FixedFeatureSpec(OneHot(n_states)), n_actions, 0.9, ridge=0.0, max_iterations=50)
    q_fn, info = solver.solve(batch, rng)
    q_star = value_iteration(nxt, reward, 0.9)
    states = np.arange(1, n_states)[:, None]
    # Optimal values are reached; the greedy action is optimal (up to ties).
    np.testing.assert_allclose(q_fn(states).max(1), q_star[1:].max(1), atol=1e-6)
    chosen = q_star[1:][np.arange(n_states - 1), q_fn.greedy(states)]
    np.testing.assert_allclose(chosen, q_star[1:].max(1), atol=1e-6)
    assert info.stop_reason != "max_iterations"


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), threshold=st.floats(0.005, 0.5), m=st.integers(1, 400))
def test_property_ald_residuals_at_most_threshold(seed: int, threshold: float, m: int) -> None:
    rng = np.random.default_rng(seed)
    states = rng.uniform(-1, 1, size=(m, 2))
    widths = np.array([0.4, 0.3])
    dic = ald_dictionary(states, widths, threshold, chunk_size=64)
    assert np.all(ald_residuals(states, dic) <= threshold + 1e-9)


def test_trees_grown_from_one_root_equal_separate_decompositions() -> None:
    """fit_root + decompose(root=) is decompose; one root serves several betas and is left unchanged."""
    from sb3_hapi.core.solver import AldKernelSpec
    from sb3_hapi.core.tree import fit_root

    batch = goal_batch(np.random.default_rng(9))
    solver = PolicyIterationSolver(AldKernelSpec((0.3, 0.03), 0.1, 500), 2, 0.9)
    root = fit_root(batch, solver, np.random.default_rng(1))
    # matrix() brings a system's cross blocks up to its policy, which changes later sums' rounding: take it from a twin
    before = fit_root(batch, solver, np.random.default_rng(1)).system.matrix()
    for beta in (0.3, 0.5):
        grown = grow(batch, solver, np.random.default_rng(2), beta=beta, shared_features=True, root=root)
        alone = grow(batch, solver, np.random.default_rng(1), beta=beta, shared_features=True)
        assert len(grown) == len(alone) > 1
        for a, b in zip(grown.nodes, alone.nodes, strict=True):
            np.testing.assert_allclose(a.q_function.weights, b.q_function.weights, rtol=1e-9, atol=1e-9)
            assert a.threshold == b.threshold or (np.isneginf(a.threshold) and np.isneginf(b.threshold))
    np.testing.assert_array_equal(root.system.matrix(), before)
    with pytest.raises(ValueError, match="shared_features"):
        grow(batch, solver, np.random.default_rng(2), root=root, shared_features=False)


@pytest.mark.parametrize("shared", [True, False])
def test_a_split_that_changes_too_few_actions_ends_the_tree(shared: bool) -> None:
    """split_tolerance: each node records the fraction of its samples whose greedy action its split changed; a
    node below the tolerance is the last one. 0 keeps the paper's rule (the same tree as without the option)."""
    from sb3_hapi.core.solver import AldKernelSpec

    batch = goal_batch(np.random.default_rng(9))
    solver = PolicyIterationSolver(AldKernelSpec((0.3, 0.03), 0.1, 500), 2, 0.9)
    paper = grow(batch, solver, np.random.default_rng(1), shared_features=shared)
    assert len(paper) > 2 and paper.stop_reason in ("n_min", "empty_split", "no_positive_value")
    assert paper.nodes[0].changed_actions is None
    changes = np.array([node.changed_actions for node in paper.nodes[1:]])
    assert np.all((changes >= 0) & (changes <= 1)) and changes.max() > 0
    # A node's fraction is what its greedy policy and its parent's disagree on over D_i (eqs. 20-21).
    region = paper.region(batch.obs)
    policies = paper.local_policies(batch.obs)
    for i in range(1, len(paper)):
        own = region >= i
        assert paper.nodes[i].changed_actions == pytest.approx(np.mean(policies[i][own] != policies[i - 1][own]))
    # Tolerance just above the first split's change: the tree ends at that node, with its own (root-side) weights.
    tolerance = float(changes[0]) + 1e-9
    stopped = grow(batch, solver, np.random.default_rng(1), shared_features=shared, split_tolerance=tolerance)
    assert len(stopped) == 2 and stopped.stop_reason == "split_tolerance" and stopped.nodes[-1].is_last
    np.testing.assert_array_equal(stopped.nodes[1].q_function.weights, paper.nodes[1].q_function.weights)
    assert "stopped: split_tolerance" in str(stopped) and "changed=" in str(stopped)
    # Below every change, nothing stops early.
    kept = grow(batch, solver, np.random.default_rng(1), shared_features=shared,
                     split_tolerance=float(changes[:-1].min()) - 1e-9)
    assert len(kept) == len(paper) and kept.stop_reason == paper.stop_reason


def test_stacked_node_features_give_the_node_by_node_q_values() -> None:
    """A dictionary per node: _q featurises once over the stacked centres, with the same numbers as each node alone."""
    import pickle

    from sb3_hapi.core.solver import AldKernelSpec

    rng = np.random.default_rng(11)
    batch = goal_batch(rng)
    tree = grow(batch, PolicyIterationSolver(AldKernelSpec((0.3, 0.03), 0.1, 500), 2, 0.9), np.random.default_rng(1),
                     shared_features=False)
    assert len(tree) > 2 and len({id(n.q_function.features) for n in tree.nodes}) == len(tree)
    states = np.column_stack([rng.uniform(-1.5, 0.5, 300), rng.uniform(-0.07, 0.07, 300)])
    for x in (states, states[:1], states[1:4]):  # the batched and the per-step kernel paths
        for node, q in zip(tree.nodes, tree._q(x), strict=True):
            np.testing.assert_array_equal(q, node.q_function(x))
    assert tree._plan is not None and len(tree._plan.stacked) == 1
    copy = pickle.loads(pickle.dumps(tree))
    assert copy._plan is None  # the plan is not saved with the tree, and is rebuilt on use
    np.testing.assert_array_equal(copy.predict(states), tree.predict(states))


def test_online_api_extend_grows_the_batch_and_then_refuses_to_solve() -> None:
    from sb3_hapi.core.online import OnlinePolicyIteration
    from sb3_hapi.core.solver import AldKernelSpec

    rng = np.random.default_rng(3)
    obs = rng.uniform(-1, 1, (200, 2))
    batch = SampleBatch.from_arrays(obs, rng.integers(0, 2, 200), -np.ones(200), obs, np.zeros(200, dtype=bool))
    solver = PolicyIterationSolver(AldKernelSpec((0.5, 0.5), 0.1, 100), 2, 0.9)
    online = OnlinePolicyIteration(solver, np.random.default_rng(0))
    online.add(batch.subset(slice(0, 100)))
    online.solve()
    online.add(batch.subset(slice(100, 150)))
    online.add(batch.subset(slice(150, 200)))
    online.extend()
    assert online.n_solved == 200 and online.n_pending == 0
    np.testing.assert_array_equal(online.batch.obs, obs)
    with pytest.raises(RuntimeError, match="extend"):
        online.solve()


def test_gaussian_kernel_does_not_depend_on_its_row_block(monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel's row blocks bound its temporaries; every entry is the same number whatever the block size.

    (Blocks of more than one row: a one-row block goes through BLAS's matrix-vector path, exact to the last bit or so.)
    """
    import sb3_hapi.core.features as features

    rng = np.random.default_rng(4)
    x, y, widths = rng.uniform(-1, 1, (3000, 2)), rng.uniform(-1, 1, (70, 2)), np.array([0.3, 0.05])
    reference = gaussian_kernel(x, y, widths)
    for rows in (97, 512, 4096):
        monkeypatch.setattr(features, "_KERNEL_ROWS", rows)
        np.testing.assert_array_equal(gaussian_kernel(x, y, widths), reference)


@pytest.mark.parametrize("shared", [True, False])
def test_decompose_records_each_nodes_action_counts(shared: bool) -> None:
    """A node's recorded action counts are those of D_i: the samples that no earlier node claims (eqs. 20-21)."""
    from sb3_hapi.core.pipeline import node_action_counts
    from sb3_hapi.core.solver import AldKernelSpec

    batch = goal_batch(np.random.default_rng(9))
    solver = PolicyIterationSolver(AldKernelSpec((0.3, 0.03), 0.1, 500), 2, 0.9)
    tree = grow(batch, solver, np.random.default_rng(1), shared_features=shared)
    assert len(tree) > 1
    region = tree.region(batch.obs)
    for position, node in enumerate(tree.nodes):
        assert node.action_counts is not None
        np.testing.assert_array_equal(node.action_counts, np.bincount(batch.actions[region >= position], minlength=2))
    for node in tree.nodes:  # a tree without the records (an older pickle) is counted from its regions
        node.action_counts = None
    counted = node_action_counts(tree, batch, 2)
    assert [c.tolist() for c in counted] == [np.bincount(batch.actions[region >= i], minlength=2).tolist()
                                             for i in range(len(tree))]

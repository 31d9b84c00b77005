"""The torch backend gives the numpy path's weights (to 1e-8 relative on the CPU) and the same stop reasons."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits

from hapi_envs.mountain_car import MountainCarParams, mountain_car_step
from sb3_hapi.core.backends import resolve_device, torch_policy_iteration
from sb3_hapi.core.features import ald_dictionary
from sb3_hapi.core.lstdq import LSTDQSystem, NumericalError
from sb3_hapi.core.policy_iteration import policy_iteration
from sb3_hapi.core.solver import AldKernelSpec, PolicyIterationSolver, SampleBatch

RTOL = 1e-8


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """One BLAS and one torch thread: on a shared 2-core machine their spinning thread pools slow each other 20-fold."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        torch.set_num_threads(threads)


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b)) / max(float(np.linalg.norm(b)), 1e-300)


def mountain_car_batch(m: int, seed: int) -> SampleBatch:
    """Uniform random one-step mountain-car transitions (eqs. 48-49), some of them terminal."""
    rng = np.random.default_rng(seed)
    params = MountainCarParams()
    obs = rng.uniform(params.low, params.high, size=(m, 2))
    actions = rng.integers(0, 2, m)
    next_p, next_v, rewards, terminated = mountain_car_step(obs[:, 0], obs[:, 1], actions, params)
    return SampleBatch.from_arrays(obs, actions, rewards, np.stack([next_p, next_v], axis=1), terminated)


def both(features: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_features: np.ndarray, n_actions: int,
         initial: np.ndarray, **options: Any) -> tuple[tuple[np.ndarray, Any], tuple[np.ndarray, Any]]:
    system = LSTDQSystem(features, actions, rewards, next_features, n_actions, 0.9)
    numpy_result = policy_iteration(system, initial, **options)
    torch_result = torch_policy_iteration(features, actions, rewards, next_features, n_actions, 0.9, initial,
                                          device="cpu", **options)
    return numpy_result, torch_result


@pytest.mark.parametrize("n_actions", [2, 3])
def test_torch_matches_numpy_on_a_random_problem(n_actions: int) -> None:
    rng = np.random.default_rng(n_actions)
    m, k = 3000, 12
    features = rng.standard_normal((m, k))
    next_features = rng.standard_normal((m, k))
    next_features[rng.random(m) < 0.05] = 0.0  # terminated samples
    actions = rng.integers(0, n_actions, m)
    rewards = rng.standard_normal(m)
    initial = rng.standard_normal((n_actions, k))
    (w_np, info_np), (w_t, info_t) = both(features, actions, rewards, next_features, n_actions, initial)
    assert w_t.shape == (n_actions, k) and w_t.dtype == np.float64
    assert relative_error(w_t, w_np) < RTOL
    assert (info_t.iterations, info_t.stop_reason) == (info_np.iterations, info_np.stop_reason)


def test_torch_matches_numpy_on_mountain_car_kernel_features() -> None:
    batch = mountain_car_batch(4000, seed=0)
    assert batch.terminated.any()
    fmap = ald_dictionary(batch.obs, np.array([0.2, 0.014]), 0.05, max_size=60).features()
    features, next_features = fmap(batch.obs), fmap(batch.next_obs)
    next_features[batch.terminated] = 0.0
    initial = np.random.default_rng(1).standard_normal((2, fmap.n_features))
    for options in ({}, {"ridge": 1e-6, "max_iterations": 5}):
        (w_np, info_np), (w_t, info_t) = both(features, batch.actions, batch.rewards, next_features, 2, initial, **options)
        assert relative_error(w_t, w_np) < RTOL
        assert (info_t.iterations, info_t.stop_reason) == (info_np.iterations, info_np.stop_reason)


def test_api_solver_torch_backend_matches_numpy() -> None:
    batch = mountain_car_batch(3000, seed=2)
    spec = AldKernelSpec((0.2, 0.014), threshold=0.05, max_size=50)
    # the torch backend solves once: compare with the numpy solve that is not re-solved on out-of-bounds values
    q_np, info_np = PolicyIterationSolver(spec, 2, bound_values=False).solve(batch, np.random.default_rng(7))
    torch_solver = PolicyIterationSolver(spec, 2, backend="torch", device="cpu", bound_values=False)
    q_t, info_t = torch_solver.solve(batch, np.random.default_rng(7))
    assert relative_error(q_t.weights, q_np.weights) < RTOL
    assert info_t.stop_reason == info_np.stop_reason and info_t.iterations == info_np.iterations
    np.testing.assert_array_equal(q_t.greedy(batch.obs), q_np.greedy(batch.obs))


def test_every_stop_reason_matches() -> None:
    # Few samples and no ridge to speak of: policy iteration cycles (seed 1) or converges; a cap and a loose
    # tolerance give the other two reasons. Both backends must stop at the same iteration for the same reason.
    cases: dict[str, tuple[int, dict[str, float]]] = {
        "cycled": (1, {}), "converged": (0, {}), "max_iterations": (1, {"max_iterations": 3}), "weights": (0, {"tol": 0.5}),
    }
    for reason, (seed, options) in cases.items():
        rng = np.random.default_rng(seed)
        m, k = 30, 8
        features, next_features = rng.standard_normal((m, k)), rng.standard_normal((m, k))
        actions, rewards = rng.integers(0, 2, m), rng.standard_normal(m)
        initial = rng.standard_normal((2, k))
        (w_np, info_np), (w_t, info_t) = both(features, actions, rewards, next_features, 2, initial,
                                              ridge=1e-9, **options)
        assert info_np.stop_reason == reason
        assert (info_t.iterations, info_t.stop_reason) == (info_np.iterations, info_np.stop_reason)
        assert info_t.weight_change == pytest.approx(info_np.weight_change, rel=1e-6)
        assert relative_error(w_t, w_np) < RTOL


def test_non_finite_rewards_raise_numerical_error() -> None:
    rng = np.random.default_rng(0)
    features = rng.standard_normal((50, 4))
    rewards = np.full(50, np.nan)
    with pytest.raises(NumericalError):
        torch_policy_iteration(features, rng.integers(0, 2, 50), rewards, features, 2, 0.9, np.zeros((2, 4)), device="cpu")


def test_missing_cuda_falls_back_to_cpu_with_a_warning() -> None:
    if torch.cuda.is_available():
        assert resolve_device("cuda").type == "cuda"
        return
    with pytest.warns(RuntimeWarning, match="CUDA is not available"):
        assert resolve_device("cuda").type == "cpu"

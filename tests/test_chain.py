"""Learning tests on the paper's chain (section IV-A, Fig. 5), fitted from the same fixed samples."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hapi_envs.chain import chain_optimal_actions, chain_states, chain_transitions, chain_uniform_samples
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, TreeRecorder, replay_buffer_from_arrays

DICTIONARY = np.arange(-9, 10) * 10.0  # eq. (47)
KERNEL = dict(kernel_widths=(10.0,), dictionary=DICTIONARY)


def chain_buffer(stochastic: bool):
    env = gym.make("StochasticChain-HAPI-v0" if stochastic else "Chain-HAPI-v0")
    data = chain_uniform_samples(10_000, 0.1, np.random.default_rng(0)) if stochastic else chain_transitions()
    return env, replay_buffer_from_arrays(*data, env.observation_space, env.action_space)


def optimal_count(model) -> int:
    states = chain_states().astype(np.float32).reshape(-1, 1)
    actions, _ = model.predict(states, deterministic=True)
    return int((actions == chain_optimal_actions(states.reshape(-1))).sum())


def test_hklspi_is_optimal_on_every_deterministic_chain_state() -> None:
    env, buffer = chain_buffer(stochastic=False)
    assert buffer.size() == 400
    recorder = TreeRecorder()
    model = HKLSPI("HAPIPolicy", env, n_min=20, seed=0, **KERNEL).fit(buffer, callback=recorder)
    assert optimal_count(model) == 200
    assert len(model.tree) > 1
    assert [n.index for n in recorder.nodes] == list(range(len(model.tree)))
    flat = KLSPI("HAPIPolicy", env, seed=0, **KERNEL).fit(buffer)
    print(f"deterministic chain: HKLSPI {optimal_count(model)}/200 with {len(model.tree)} sub-spaces, "
          f"KLSPI {optimal_count(flat)}/200")
    assert optimal_count(flat) < 200  # the paper's point: flat KLSPI fails here


def test_hklspi_is_near_optimal_on_the_stochastic_chain() -> None:
    env, buffer = chain_buffer(stochastic=True)
    model = HKLSPI("HAPIPolicy", env, n_min=20, seed=0, **KERNEL).fit(buffer)
    flat = KLSPI("HAPIPolicy", env, seed=0, **KERNEL).fit(buffer)
    print(f"stochastic chain: HKLSPI {optimal_count(model)}/200 with {len(model.tree)} sub-spaces, "
          f"KLSPI {optimal_count(flat)}/200")
    assert optimal_count(model) >= 198


@pytest.mark.parametrize("algo", [LSPI, HLSPI])
def test_polynomial_algorithms_fit_the_chain(algo) -> None:
    env, buffer = chain_buffer(stochastic=False)
    kwargs = dict(n_min=20) if algo is HLSPI else {}
    model = algo("HAPIPolicy", env, feature_scale=10 / 201, seed=0, **kwargs).fit(buffer)
    count = optimal_count(model)
    print(f"{algo.__name__} (eq. 46 basis): {count}/200 optimal, {len(model.tree)} sub-spaces")
    assert 100 <= count <= 200  # better than chance; the quartic basis is not expected to be exact

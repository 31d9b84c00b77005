"""Issue 17's cases on the model side: every way in is checked (load kwargs, buffers, predict, far-off observations)."""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_hapi import HKLSPI, KLSPI, HAPIWarning, replay_buffer_from_arrays

MC = "MountainCar-HAPI-v0"


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        path = tmp_path_factory.mktemp("gate") / "hklspi.zip"
        HKLSPI(MC, seed=0, collection_episodes=2).learn().save(path)
    return path


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"gamma": 2.0}, r"gamma must be a finite number in \(0, 1\), got 2.0"),
    ({"beta": 5.0}, r"beta must be a finite number in \(0, 1\), got 5.0"),
    ({"n_min": 0}, r"n_min must be a positive integer, got 0"),
    ({"ridge": "much"}, r"ridge must be a real number"),
    ({"betta": 0.4}, r"unknown keyword argument 'betta' \(did you mean 'beta'\?\)"),
])
def test_load_kwargs_pass_the_constructor_checks(saved: Path, kwargs, match) -> None:
    """Case 3: load(path, env, **kwargs) used to skip every check (gamma=2.0 trained; beta=5.0 became a stray attribute)."""
    with pytest.raises((ValueError, TypeError), match=match):
        HKLSPI.load(saved, env=MC, **kwargs)


def test_load_kwargs_reach_the_hierarchy(saved: Path) -> None:
    model = HKLSPI.load(saved, env=MC, beta=0.4, n_min=50, exploration_rate=0.2)
    assert model.hierarchy.beta == 0.4 and model.hierarchy.n_min == 50 and model.exploration_rate == 0.2
    assert model.hierarchy.candidates[0] == (0.4, 1.0)
    assert not hasattr(model, "beta")


def test_a_wrapping_buffer_feeds_no_duplicates_and_warns() -> None:
    """Case 4: a buffer of 400 wrapped over 3,000 steps grew an online batch of 8,800 samples, silently."""
    model = KLSPI(MC, seed=0, buffer_size=400)
    with pytest.warns(HAPIWarning, match=r"buffer_size=400.*final fit will see only the last"):
        model.learn(total_timesteps=3000)
    assert model._collector is not None and model._collector.online.batch is not None
    assert len(model._collector.online.batch) <= 3000


def test_fit_on_an_empty_buffer_says_so() -> None:
    """Case 7: `cannot reshape array of size 0` instead of the intended message."""
    env = gym.make(MC)
    empty = ReplayBuffer(10, env.observation_space, env.action_space, device="cpu")
    with pytest.raises(ValueError, match="replay buffer is empty"):
        HKLSPI(MC, seed=0).fit(empty)
    with pytest.raises(ValueError, match="obs is empty"):
        replay_buffer_from_arrays(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros((0, 2)), np.zeros(0),
                                  env.observation_space, env.action_space)


def test_predict_on_an_empty_batch_returns_no_actions() -> None:
    actions, _ = HKLSPI(MC, seed=0).predict(np.zeros((0, 2)), deterministic=True)
    assert actions.shape == (0,)


def test_far_off_observations_are_blamed_not_the_rewards() -> None:
    """Case 10: observations x 1000 with a fixed dictionary gave a constant policy and a warning about rewards."""
    env = gym.make(MC)
    rng = np.random.default_rng(0)
    low, high = env.observation_space.low, env.observation_space.high
    obs = rng.uniform(low, high, (600, 2))
    next_obs = np.clip(obs + rng.normal(0, 0.01, obs.shape), low, high)
    terminated = obs[:, 0] > 0.45
    rewards = np.where(terminated, 100.0, -1.0)
    buffer = replay_buffer_from_arrays(obs * 1000, rng.integers(0, 2, 600), rewards, next_obs * 1000, terminated,
                                       env.observation_space, env.action_space)
    centres = rng.uniform(low, high, (20, 2))
    with pytest.warns(HAPIWarning, match="outside the observation space") as caught:
        HKLSPI(MC, seed=0, dictionary=centres, selection=None).fit(buffer)
    assert not any("reward" in str(w.message) and "<= 0" in str(w.message) for w in caught)


def test_yaml_style_numeric_strings_are_numbers() -> None:
    """Case 9: PyYAML reads 1e-3 as the string '1e-3'; numeric strings are accepted as the numbers they spell."""
    model = HKLSPI(MC, seed=0, ridge="1e-3", buffer_size="1e6")
    assert model.ridge == 1e-3 and model.buffer_size == 1_000_000
    with pytest.raises(TypeError, match="ridge must be a real number, got str 'small'"):
        HKLSPI(MC, ridge="small")

"""Bad input gets a clear error that names it and the fix: unsupported spaces, VecNormalize'd observations,
non-finite env output or samples, empty buffers and batches, observations far outside the space.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers import CHAIN_KERNEL, MC, OneStepEnv, Walk, chain_buffer
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, HLSPI, KLSPI, HAPIWarning, replay_buffer_from_arrays

# -------------------------------------------------------------------------------------------------------- spaces


BOX = spaces.Box(-1.0, 1.0, (2,), np.float32)


@pytest.mark.parametrize(("observation_space", "action_space", "match"), [
    (BOX, spaces.Box(-1.0, 1.0, (1,), np.float32), r"action space Box.*only Discrete.*discretise"),
    (spaces.Dict({"x": BOX}), spaces.Discrete(2), r"Dict observation space.*FlattenObservation"),
    (BOX, spaces.MultiDiscrete([2, 3]), r"MultiDiscrete.*only Discrete.*Discrete\(n\)"),
    (spaces.Box(0, 255, (4, 4, 3), np.uint8), spaces.Discrete(2), r"shape \(4, 4, 3\).*FlattenObservation"),
])
@pytest.mark.parametrize("algo", [KLSPI, HLSPI])
def test_unsupported_spaces_fail_at_construction(algo, observation_space, action_space, match) -> None:
    with pytest.raises(ValueError, match=match):
        algo("HAPIPolicy", OneStepEnv(observation_space, action_space))


@pytest.mark.parametrize(("observation_space", "action_space", "match"), [
    (spaces.Box(-1.0, 1.0, (1,), np.float32), spaces.Box(-1.0, 1.0, (1,), np.float32), r"only Discrete action.*ActionWrapper"),
    (spaces.Dict({"x": spaces.Box(-1.0, 1.0, (1,))}), spaces.Discrete(2), r"Dict observation space.*FlattenObservation"),
])
def test_unsupported_spaces(observation_space, action_space, match) -> None:
    env = Walk()
    env.observation_space, env.action_space = observation_space, action_space
    with pytest.raises(ValueError, match=match):
        HKLSPI("HAPIPolicy", env)


def test_vec_normalize_of_observations_is_refused_with_the_fix() -> None:
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(MC)]), norm_obs=True)
    with pytest.raises(ValueError, match=r"VecNormalize\(norm_obs=True\).*norm_obs=False"):
        HKLSPI(venv)
    rewards_only = VecNormalize(DummyVecEnv([lambda: gym.make(MC)]), norm_obs=False, norm_reward=True)
    assert HKLSPI(rewards_only, seed=0).env is rewards_only


# ------------------------------------------------------------------------------------------------------- samples
@pytest.mark.parametrize("bad", ["observation", "reward"])
def test_non_finite_env_output_names_the_step(bad: str) -> None:
    model = KLSPI("HAPIPolicy", Walk(bad_step=27, bad=bad), seed=0)
    with pytest.raises(ValueError, match=rf"non-finite {bad} \[?(nan|inf)\]? at step 27 \(episode 2\): fix the environment"):
        model.learn(total_timesteps=100)
    assert model.replay_buffer.size() == 26  # the bad transition never reached the buffer


def test_non_finite_samples_in_fit_name_the_sample() -> None:
    obs, actions, rewards, next_obs, terminated = chain_transitions()
    rewards = rewards.copy()
    rewards[17] = np.nan
    with pytest.raises(ValueError, match=r"non-finite rewards in the samples \(first at sample 17\)"):
        chain_buffer((obs, actions, rewards, next_obs, terminated))


def test_fit_on_an_empty_buffer_says_so() -> None:
    """An empty buffer used to fail with `cannot reshape array of size 0` instead of the intended message."""
    env = gym.make(MC)
    empty = ReplayBuffer(10, env.observation_space, env.action_space, device="cpu")
    with pytest.raises(ValueError, match="replay buffer is empty"):
        HKLSPI(MC, seed=0).fit(empty)
    with pytest.raises(ValueError, match="obs is empty"):
        replay_buffer_from_arrays(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros((0, 2)), np.zeros(0),
                                  env.observation_space, env.action_space)


def test_far_off_observations_are_blamed_not_the_rewards() -> None:
    """Observations x 1000 with a fixed dictionary used to give a constant policy and a warning about rewards."""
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


# ------------------------------------------------------------------------------------------------------- predict
def test_predict_rejects_non_finite_observations() -> None:
    env, buffer = chain_buffer()
    model = KLSPI("HAPIPolicy", env, seed=0, **CHAIN_KERNEL).fit(buffer)
    with pytest.raises(ValueError, match=r"non-finite observation \(row 1\)"):
        model.predict(np.array([[3.0], [np.nan]], dtype=np.float32))


def test_predict_on_an_empty_batch_returns_no_actions() -> None:
    actions, _ = HKLSPI(MC, seed=0).predict(np.zeros((0, 2)), deterministic=True)
    assert actions.shape == (0,)

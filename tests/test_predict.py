"""Acting: predict() gives a valid action for any observation in the space (hypothesis) and at its corners;
evaluate_policy and goal_rollout run the fitted models.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from helpers import CHAIN_KERNEL, MC, chain_buffer
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_hapi import HKLSPI, HLSPI, LSPI, HAPIWarning
from sb3_hapi.evaluation import goal_rollout

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


@pytest.fixture(scope="module")
def fitted_models() -> list:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        env, buffer = chain_buffer()
        return [HKLSPI(MC, seed=0, collection_episodes=2).learn(), LSPI(MC, seed=0).learn(total_timesteps=300),
                HLSPI("HAPIPolicy", env, seed=0, n_min=20, feature_scale=10 / 201).fit(buffer),
                HKLSPI("HAPIPolicy", env, seed=0, n_min=20, **CHAIN_KERNEL).fit(buffer)]


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_predict_returns_a_valid_action_for_any_observation_in_the_space(fitted_models, data) -> None:
    model = data.draw(st.sampled_from(fitted_models))
    space = model.observation_space
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    m = data.draw(st.integers(1, 8))
    columns = [data.draw(hnp.arrays(np.float32, (m,), elements=st.floats(lo, hi, width=32)))
               for lo, hi in zip(low, high, strict=True)]
    states = np.stack(columns, axis=1)
    actions = model.predict(states, deterministic=True)[0]
    assert actions.shape == (m,) and np.all((actions >= 0) & (actions < model.action_space.n))


def test_predict_at_the_corners_of_the_space(fitted_models) -> None:
    for model in fitted_models:
        space = model.observation_space
        corners = np.array(np.meshgrid(*zip(space.low, space.high, strict=True))).reshape(len(space.low), -1).T
        for state in [*corners.astype(np.float32), space.low, space.high]:
            action = model.predict(state, deterministic=True)[0]
            assert 0 <= int(action) < model.action_space.n


def test_evaluate_policy(mountain_car_models) -> None:
    model = mountain_car_models[0]
    rewards, lengths = evaluate_policy(model, Monitor(gym.make(MC)), n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2 and all(np.isfinite(rewards)) and max(lengths) < 1000  # deterministic start: it succeeds


def test_goal_rollout_repr_is_short() -> None:
    result = goal_rollout(HKLSPI(MC, seed=0), MC, max_steps=5)
    assert len(repr(result)) < 100 and "trajectory" not in repr(result)

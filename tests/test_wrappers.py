"""Tests of sb3_hapi.wrappers: GoalReward's rewards and warnings, and the terminal-reward check on sample arrays."""

from __future__ import annotations

import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.envs.classic_control import CartPoleEnv
from gymnasium.wrappers import TimeLimit

from sb3_hapi import HKLSPI, HAPIWarning
from sb3_hapi.wrappers import GoalReward, failure_terminated_message, terminal_looks_like_failure


class _Corridor(gym.Env[np.ndarray, np.int64]):
    """Position 0..3 on a line; action 1 steps right, 0 stays; position 3 terminates. Raw reward 5 per step."""

    observation_space = spaces.Box(0.0, 3.0, shape=(1,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.position = 0
        return np.array([0.0], dtype=np.float32), {"raw": True}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.position += int(action)
        return np.array([self.position], dtype=np.float32), 5.0, self.position == 3, False, {"raw": True}


def test_goal_reward_rewrites_rewards_and_sets_is_success() -> None:
    env = GoalReward(_Corridor(), step_reward=-2.0, goal_reward=50.0)
    obs, info = env.reset(seed=0)
    assert obs.tolist() == [0.0] and info == {"raw": True}
    outcomes = [env.step(action)[1:] for action in (0, 1, 1, 1)]
    assert [reward for reward, *_ in outcomes] == [-2.0, -2.0, -2.0, 50.0]
    assert [terminated for _, terminated, *_ in outcomes] == [False, False, False, True]
    assert [info["is_success"] for *_, info in outcomes] == [False, False, False, True]
    assert all(info["raw"] for *_, info in outcomes)  # the wrapped env's info is kept


def test_goal_reward_defaults_are_the_papers() -> None:
    env = GoalReward(_Corridor())
    env.reset()
    assert (env.step(1)[1], env.step(1)[1], env.step(1)[1]) == (-1.0, -1.0, 100.0)


def test_truncation_is_untouched() -> None:
    env = GoalReward(TimeLimit(_Corridor(), max_episode_steps=2))
    env.reset()
    assert env.step(0)[1:4] == (-1.0, False, False)
    _, reward, terminated, truncated, info = env.step(0)
    assert (reward, terminated, truncated, info["is_success"]) == (-1.0, False, True, False)


def test_goal_reward_rejects_a_goal_reward_not_above_the_step_reward() -> None:
    with pytest.raises(ValueError, match="goal_reward"):
        GoalReward(_Corridor(), step_reward=1.0, goal_reward=1.0)
    with pytest.raises(ValueError, match="goal_reward"):
        GoalReward(_Corridor(), goal_reward=float("nan"))


def test_cartpole_warns() -> None:
    with pytest.warns(HAPIWarning, match=r"CartPole-v1.*pole fell.*terminal reward is the best"):
        GoalReward(gym.make("CartPole-v1"))
    with pytest.warns(HAPIWarning, match="CartPole"):
        GoalReward(CartPoleEnv())  # no spec: the class name is used


def test_goal_tasks_do_not_warn() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        wrapped = [GoalReward(gym.make("MountainCar-v0")), GoalReward(gym.make("Acrobot-v1")), GoalReward(_Corridor()),
                   GoalReward(gym.make("CartPole-v1"), warn=False)]
    assert [str(w.message) for w in caught if issubclass(w.category, HAPIWarning)] == []
    assert all(isinstance(env, GoalReward) for env in wrapped)


@pytest.mark.parametrize(
    ("task", "expected"),
    [("CartPole-v0", "pole"), ("Hopper-v5", "unhealthy"), ("Humanoid-v4", "unhealthy"), ("InvertedPendulum-v5", "pole"),
     ("LunarLander-v3", "crash"), ("FrozenLake-v1", "hole"), ("WalkerEnv", None), ("MountainCar-v0", None),
     ("MountainCar3D-HAPI-v0", None), ("not an id!", None)],
)
def test_failure_terminated_message(task: str, expected: str | None) -> None:
    message = failure_terminated_message(task)
    if expected is None:
        assert message is None
    else:
        assert message is not None and expected in message and task in message


def test_terminal_looks_like_failure_on_hand_made_samples() -> None:
    terminated = np.array([False, False, False, True])
    # the paper's goal reward: terminal 100 above every other reward
    assert terminal_looks_like_failure(np.array([-1.0, -1.0, -1.0, 100.0]), terminated) is None
    # CartPole: +1 everywhere, the failing step too
    cartpole = terminal_looks_like_failure(np.ones(4), terminated)
    assert cartpole is not None and "CartPole" in cartpole and "mean reward is 1" in cartpole and "flat solver" in cartpole
    # raw MountainCar-v0: -1 everywhere, the goal step too
    mountain_car = terminal_looks_like_failure(-np.ones(4), terminated)
    assert mountain_car is not None and "GoalReward" in mountain_car and "1 terminal of 4 samples" in mountain_car
    # the mean terminal reward (here 25) is compared with the best non-terminal one
    two_terminal = np.array([False, False, False, True, True])
    assert terminal_looks_like_failure(np.array([-1.0, 5.0, -1.0, 100.0, -50.0]), two_terminal) is None
    outlier = terminal_looks_like_failure(np.array([-1.0, 30.0, -1.0, 100.0, -50.0]), two_terminal)
    assert outlier is not None and "mean reward is 25, while a non-terminal sample reaches 30" in outlier


def test_terminal_looks_like_failure_edge_cases() -> None:
    assert terminal_looks_like_failure(np.ones(3), np.zeros(3, dtype=bool)) is None  # no terminal sample
    assert terminal_looks_like_failure(np.ones(3), np.ones(3, dtype=bool)) is None  # no other sample
    assert terminal_looks_like_failure(np.array([0.0, 1.0]), np.array([False, True])) is None
    with pytest.raises(ValueError, match="same length"):
        terminal_looks_like_failure(np.ones(3), np.ones(2, dtype=bool))


def test_hklspi_learns_on_wrapped_gymnasium_mountain_car() -> None:
    start = time.perf_counter()
    model = HKLSPI(GoalReward(gym.make("MountainCar-v0")), seed=0)
    model.learn(total_timesteps=3000)
    assert model.num_timesteps >= 3000
    assert model.policy.predict(np.array([-0.5, 0.0], dtype=np.float32))[0] in (0, 1, 2)
    assert time.perf_counter() - start < 60.0

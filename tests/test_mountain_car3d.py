"""Tests of MountainCar3D-HAPI-v0: API conformance, the dynamics by hand, goal and reward, starts, render, controllers."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from hapi_envs import (
    ACTION_THRUSTS,
    MountainCar3DEnv,
    MountainCar3DParams,
    mountain_car3d_reward,
    mountain_car3d_terminal,
    mountain_car3d_transition,
)
from hapi_envs.mountain_car3d import BEST_PLAN, BEST_PLAN_STEPS

ENV_ID = "MountainCar3D-HAPI-v0"
TIME_LIMIT = 2000


def _pump(obs: np.ndarray) -> int:
    """The energy-pumping controller: thrust the open axis (not yet past the goal) moving fastest, along its motion."""
    x, y, x_velocity, y_velocity = (float(value) for value in obs)
    axes = ((x, x_velocity), (y, y_velocity))
    open_axes = [(abs(v), axis, v) for axis, (p, v) in enumerate(axes) if not (p >= 0.5 and v >= 0)]
    if not open_axes:
        return 0
    _, axis, velocity = max(open_axes)
    if axis == 0:
        return 2 if velocity >= 0 else 1
    return 4 if velocity >= 0 else 3


def _steps_to_goal(env: gym.Env, actions: list[int]) -> int | None:
    for step, action in enumerate(actions, start=1):
        if env.step(action)[2]:
            return step
    return None


# ---------------------------------------------------------------- API conformance


def test_sb3_check_env() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gym.make(ENV_ID))


def test_gymnasium_check_env() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(ENV_ID, render_mode="rgb_array").unwrapped)


def test_registered_with_time_limit_and_spaces() -> None:
    env = gym.make(ENV_ID)
    assert gym.spec(ENV_ID).max_episode_steps == TIME_LIMIT
    assert isinstance(env.unwrapped, MountainCar3DEnv)
    assert env.action_space == gym.spaces.Discrete(5)
    np.testing.assert_allclose(env.observation_space.low, [-1.2, -1.2, -0.07, -0.07], rtol=1e-6)  # type: ignore[attr-defined]
    np.testing.assert_allclose(env.observation_space.high, [0.6, 0.6, 0.07, 0.07], rtol=1e-6)  # type: ignore[attr-defined]


# ---------------------------------------------------------------- dynamics by hand

# From (x, y, x', y') = (-0.5, 0.1, 0.01, -0.02): gravity adds -0.0025 cos(-1.5) = -0.0025 * 0.0707372 on x'
# and -0.0025 cos(0.3) = -0.0025 * 0.9553365 on y'; each action adds 0.001 times its thrust on one axis.
X_GRAVITY, Y_GRAVITY = -0.0025 * 0.0707372017, -0.0025 * 0.9553364891


@pytest.mark.parametrize(
    ("action", "x_thrust", "y_thrust"),
    [(0, 0, 0), (1, -1, 0), (2, 1, 0), (3, 0, -1), (4, 0, 1)],
)
def test_one_step_by_hand(action: int, x_thrust: int, y_thrust: int) -> None:
    env = gym.make(ENV_ID)
    env.reset(options={"state": [-0.5, 0.1, 0.01, -0.02]})
    obs, reward, terminated, truncated, info = env.step(action)
    x_velocity = 0.01 + 0.001 * x_thrust + X_GRAVITY
    y_velocity = -0.02 + 0.001 * y_thrust + Y_GRAVITY
    expected = [-0.5 + x_velocity, 0.1 + y_velocity, x_velocity, y_velocity]  # positions move by the new velocity
    np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=1e-8)
    assert (reward, terminated, truncated, info["is_success"]) == (-1.0, False, False, False)


def test_walls_are_inelastic_at_both_ends() -> None:
    env = gym.make(ENV_ID)
    # west wall: -1.19 - 0.02 - 0.001 + 0.0025 * 0.9096 < -1.2, so x is clipped and x' zeroed
    env.reset(options={"state": [-1.19, 0.0, -0.02, 0.0]})
    obs = env.step(1)[0]
    assert obs[0] == np.float32(-1.2) and obs[2] == 0.0
    # resting against it the car drives away east: x' = 0.001 + 0.0025 * 0.8968 (gravity also points east)
    obs = env.step(2)[0]
    assert obs[2] == pytest.approx(0.001 + 0.0025 * 0.8967584163, rel=1e-6) and obs[0] > -1.2
    # east wall: 0.59 + 0.03 + 0.0025 * 0.1979 > 0.6, so x is clipped and x' zeroed; y is untouched by it
    env.reset(options={"state": [0.59, -0.5, 0.03, 0.0]})
    obs = env.step(0)[0]
    assert obs[0] == np.float32(0.6) and obs[2] == 0.0 and obs[3] != 0.0
    # past the crest pi/6 the road falls to the east wall: a coasting axis stays pinned there
    for _ in range(50):
        obs = env.step(0)[0]
    assert obs[0] == np.float32(0.6) and obs[2] == 0.0


def test_velocities_are_bounded() -> None:
    env = gym.make(ENV_ID)
    env.reset(options={"state": [-0.5, -0.5, 0.07, -0.07]})
    obs = env.step(2)[0]  # x' = 0.07 + 0.001 - 0.00018 would exceed 0.07
    assert obs[2] == np.float32(0.07)
    obs = env.step(3)[0]
    assert obs[3] == np.float32(-0.07)


def test_each_axis_is_gymnasium_mountain_car() -> None:
    """Before x reaches the goal, x follows MountainCar-v0 under west/coast/east (whence the 102-step lower bound)."""
    reference = gym.make("MountainCar-v0").unwrapped
    reference.reset(seed=0)
    env = gym.make(ENV_ID)
    env.reset(options={"state": [-0.5, -0.3, 0.0, 0.0]})
    reference.state = np.array([-0.5, 0.0])  # type: ignore[attr-defined]
    rng = np.random.default_rng(1)
    for _ in range(300):
        thrust = int(rng.integers(-1, 2))
        reference_obs, _, done, *_ = reference.step(thrust + 1)  # MountainCar-v0: 0 left, 1 coast, 2 right
        obs = env.step({-1: 1, 0: 0, 1: 2}[thrust])[0]
        np.testing.assert_allclose(obs[[0, 2]], reference_obs, rtol=1e-5, atol=1e-7)
        if done:
            break


def test_array_dynamics_match_the_env() -> None:
    params = MountainCar3DParams()
    rng = np.random.default_rng(0)
    states = rng.uniform(params.low, params.high, size=(500, 4))
    actions = rng.integers(0, 5, size=500)
    next_states = mountain_car3d_transition(states, actions, params)
    assert next_states.shape == (500, 4)
    rewards, terminated = mountain_car3d_reward(next_states, params), mountain_car3d_terminal(next_states, params)
    env = MountainCar3DEnv()
    for i in range(0, 500, 7):
        env.reset(options={"state": states[i]})
        obs, reward, done, *_ = env.step(int(actions[i]))
        np.testing.assert_allclose(obs, next_states[i], rtol=1e-6, atol=1e-9)
        assert (reward, done) == (rewards[i], terminated[i])
    np.testing.assert_array_equal(ACTION_THRUSTS[actions].shape, (500, 2))
    with pytest.raises(ValueError, match="0..4"):
        mountain_car3d_transition(states[:2], np.array([0, 5]), params)
    with pytest.raises(ValueError, match="0..4"):
        mountain_car3d_transition(states[:2], np.array([-1, 0]), params)


# ---------------------------------------------------------------- goal and reward


def test_goal_needs_both_axes_and_pays_100() -> None:
    env = gym.make(ENV_ID)
    # x: 0.49 + 0.02 - 0.0025 * 0.1006 >= 0.5; y: 0.55 + 0.0025 * 0.0791 >= 0.5
    env.reset(options={"state": [0.49, 0.55, 0.02, 0.0]})
    obs, reward, terminated, truncated, info = env.step(0)
    assert obs[0] >= 0.5 and obs[1] >= 0.5
    assert (reward, terminated, truncated, info["is_success"]) == (100.0, True, False, True)
    # x alone in the goal is not the goal
    env.reset(options={"state": [0.55, 0.2, 0.0, 0.0]})
    obs, reward, terminated, _, info = env.step(2)
    assert obs[0] >= 0.5 and obs[1] < 0.5
    assert (reward, terminated, info["is_success"]) == (-1.0, False, False)


def test_time_limit_truncates_without_terminating() -> None:
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    for _ in range(TIME_LIMIT - 1):
        assert env.step(0)[2:4] == (False, False)
    assert env.step(0)[2:4] == (False, True)


# ---------------------------------------------------------------- start and reset options


def test_start_distribution() -> None:
    env = gym.make(ENV_ID)
    starts = np.array([env.reset(seed=seed)[0] for seed in range(200)])
    assert np.all(starts[:, :2] >= -0.6) and np.all(starts[:, :2] <= -0.4)
    assert np.all(starts[:, 2:] == 0.0)
    assert np.all(starts[:, 0] != starts[:, 1])  # the axes are drawn independently
    assert starts[:, :2].std() == pytest.approx(0.2 / math.sqrt(12), rel=0.15)
    narrow = gym.make(ENV_ID, start_range=(-0.5, -0.5))
    np.testing.assert_array_equal(narrow.reset(seed=1)[0], np.array([-0.5, -0.5, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="start_range"):
        MountainCar3DEnv(start_range=(-0.4, -0.6))


def test_seeded_rollouts_are_identical() -> None:
    actions = np.random.default_rng(3).integers(0, 5, size=300).tolist()

    def rollout(seed: int) -> np.ndarray:
        env = gym.make(ENV_ID)
        observations = [env.reset(seed=seed)[0]]
        observations += [env.step(action)[0] for action in actions]
        return np.array(observations)

    np.testing.assert_array_equal(rollout(11), rollout(11))
    assert not np.array_equal(rollout(11), rollout(12))


def test_reset_from_chosen_state() -> None:
    obs, info = gym.make(ENV_ID).reset(seed=0, options={"state": (0.1, -0.2, 0.03, -0.04)})
    np.testing.assert_allclose(obs, [0.1, -0.2, 0.03, -0.04], rtol=1e-6)
    assert obs.dtype == np.float32 and info["is_success"] is False


@pytest.mark.parametrize(
    "bad_state",
    [
        [-0.5, -0.5, 0.0],  # shape
        [[-0.5, -0.5], [0.0, 0.0]],  # shape
        [-0.5, float("nan"), 0.0, 0.0],  # non-finite
        [-0.5, -0.5, float("inf"), 0.0],
        [0.61, -0.5, 0.0, 0.0],  # out of bounds
        [-0.5, -1.21, 0.0, 0.0],
        [-0.5, -0.5, 0.0, 0.08],
        "not a state",
    ],
)
def test_reset_rejects_invalid_state(bad_state: object) -> None:
    with pytest.raises(ValueError, match=r"options\['state'\]"):
        gym.make(ENV_ID).reset(options={"state": bad_state})


# ---------------------------------------------------------------- render


def test_render_returns_rgb_top_view() -> None:
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    width, height = MountainCar3DEnv.screen_size
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8 and first.shape == (height, width, 3)
    assert first.std() > 0
    for _ in range(20):
        env.step(2)
    assert not np.array_equal(env.render(), first)  # the car moved
    assert MountainCar3DEnv().render() is None
    with pytest.raises(ValueError, match="render_mode"):
        MountainCar3DEnv(render_mode="human")


# ---------------------------------------------------------------- controllers and the best known plan


@pytest.mark.parametrize("seed", range(6))
def test_energy_pumping_reaches_goal_within_time_limit(seed: int) -> None:
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(_pump(obs))
        steps += 1
    assert terminated and not truncated and reward == 100.0 and info["is_success"]
    assert steps < 300  # 200 to 280 steps over seeds 0-29


def test_best_known_plan_from_the_standard_start() -> None:
    actions = [action for action, repeat in BEST_PLAN for _ in range(repeat)]
    assert len(actions) == BEST_PLAN_STEPS
    env = gym.make(ENV_ID)
    env.reset(options={"state": [-0.5, -0.5, 0.0, 0.0]})
    assert _steps_to_goal(env, actions) == BEST_PLAN_STEPS
    env.reset(options={"state": [-0.5, -0.5, 0.0, 0.0]})
    assert _steps_to_goal(env, actions[:-1]) is None

"""Tests of the hapi_envs environments: API conformance, determinism and the paper's dynamics by hand."""

from __future__ import annotations

import math
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import hapi_envs
from hapi_envs import (
    ENV_IDS,
    ChainEnv,
    MountainCarEnv,
    MountainCarParams,
    P3ATTrackerEnv,
    chain_optimal_actions,
    chain_states,
    chain_transitions,
    chain_uniform_samples,
    mountain_car_step,
    register_envs,
)

MC = "MountainCar-HAPI-v0"
CHAIN = "Chain-HAPI-v0"
RENDERABLE = [env_id for env_id in ENV_IDS if "rgb_array" in gym.make(env_id).metadata["render_modes"]]
NOISY_MOUNTAIN_CARS = [env_id for env_id in ENV_IDS
                       if env_id.startswith("MountainCar") and env_id not in ("MountainCar-HAPI-v0", "MountainCar3D-HAPI-v0")]
START_STATES = {
    "Chain": 37,
    "StochasticChain": -12,
    "MountainCar3D": [-0.9, 0.1, 0.01, -0.02],  # before "MountainCar": the first matching prefix wins
    "MountainCar": [-0.9, 0.01],
    "P3ATTracker": (0.5, 2.0, 0.3),
}


def _start_state(env_id: str) -> object:
    return next(state for prefix, state in START_STATES.items() if env_id.split("-")[0].startswith(prefix))


def _rollout(env: gym.Env, actions: list[int], **reset_kwargs: object) -> tuple[np.ndarray, np.ndarray, list[bool]]:
    obs, _ = env.reset(**reset_kwargs)  # type: ignore[arg-type]
    observations, rewards, ends = [obs], [], []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        ends.append(terminated or truncated)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), ends


# ---------------------------------------------------------------- API conformance


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gym.make(env_id))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id: str) -> None:
    render_mode = "rgb_array" if env_id in RENDERABLE else None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(env_id, render_mode=render_mode).unwrapped, skip_render_check=render_mode is None)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeded_rollouts_are_identical(env_id: str) -> None:
    actions = np.random.default_rng(3).integers(0, gym.make(env_id).action_space.n, size=300).tolist()  # type: ignore[attr-defined]
    first = _rollout(gym.make(env_id), actions, seed=11)
    second = _rollout(gym.make(env_id), actions, seed=11)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_from_chosen_state(env_id: str) -> None:
    env = gym.make(env_id)
    state = _start_state(env_id)
    obs, info = env.reset(seed=0, options={"state": state})
    expected = np.atleast_1d(np.asarray(state, dtype=np.float32))
    if env_id.startswith("P3AT"):
        expected = expected[1:]  # x is not observed
        assert info["x"] == pytest.approx(0.5)
    np.testing.assert_allclose(obs, expected, rtol=1e-6)
    assert info["is_success"] is False


@pytest.mark.parametrize(
    ("env_id", "bad_state"),
    [
        ("Chain-HAPI-v0", 0),
        ("Chain-HAPI-v0", 101),
        ("Chain-HAPI-v0", 2.5),
        ("MountainCar-HAPI-v0", [0.6, 0.0]),
        ("P3ATTracker-HAPI-v0", (0.0, 1.0)),
    ],
)
def test_reset_rejects_invalid_state(env_id: str, bad_state: object) -> None:
    with pytest.raises(ValueError):
        gym.make(env_id).reset(options={"state": bad_state})


@pytest.mark.parametrize(("env_id", "state", "problem"), [
    (MC, [math.nan, 0.0], "finite"),
    (MC, [0.0, math.inf], "finite"),
    (MC, "abc", "numbers"),
    (MC, ["a", 0.0], "numbers"),
    (MC, [-0.5], "2 numbers"),
    (MC, [1.0, 0.0], "within"),
    (CHAIN, math.nan, "finite"),
    (CHAIN, math.inf, "finite"),
    (CHAIN, "abc", "integer"),
    (CHAIN, 2.5, "integer"),
    (CHAIN, 0, "non-zero"),
    (CHAIN, 101, "[-100, 100]"),
    (CHAIN, [1, 2], "one"),
    ("P3ATTrackerEval-HAPI-v0", [math.nan, 0.0, 0.0], "finite"),
    ("P3ATTrackerEval-HAPI-v0", "abc", "3 finite numbers"),
    ("P3ATTrackerEval-HAPI-v0", [0.0, 0.0], "3 finite numbers"),
])
def test_reset_validates_options_state(env_id: str, state: Any, problem: str) -> None:
    """A NaN, infinite, non-numeric, misshapen or out-of-range start state is a ValueError naming options['state']."""
    env = gym.make(env_id)
    with pytest.raises(ValueError, match=r"options\['state'\]") as raised:
        env.reset(seed=0, options={"state": state})
    message = str(raised.value)
    assert problem in message and "pass" in message and repr(state) in message, message


@pytest.mark.parametrize(("env_id", "state", "expected"), [
    (MC, [-0.5, 0.0], [-0.5, 0.0]),
    (MC, np.array([0.1, -0.01], dtype=np.float32), [0.1, -0.01]),
    (CHAIN, -50, [-50.0]),
    (CHAIN, 7.0, [7.0]),
    (CHAIN, np.array([3.0], dtype=np.float32), [3.0]),  # an observation passed back
])
def test_reset_still_accepts_a_valid_start_state(env_id: str, state: Any, expected: list[float]) -> None:
    obs, _ = gym.make(env_id).reset(seed=0, options={"state": state})
    np.testing.assert_allclose(obs, expected, rtol=1e-6)


@pytest.mark.parametrize("env_id", RENDERABLE)
def test_render_returns_rgb_image(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(1)
    frame = env.render()
    width, height = env.unwrapped.screen_size  # type: ignore[attr-defined]
    assert isinstance(frame, np.ndarray)
    assert frame.dtype == np.uint8 and frame.shape == (height, width, 3)
    assert frame.std() > 0  # something was drawn


def test_register_envs_is_idempotent() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        register_envs()
    assert all(env_id in gym.envs.registry for env_id in ENV_IDS)
    assert hapi_envs.__all__


def test_registered_time_limits() -> None:
    limits = {env_id: gym.spec(env_id).max_episode_steps for env_id in ENV_IDS}
    assert limits["Chain-HAPI-v0"] == 200 and limits["MountainCar-HAPI-v0"] == 1000
    assert limits["P3ATTracker-HAPI-v0"] == 10 and limits["P3ATTrackerEval-HAPI-v0"] == 400


def test_main_help_lists_the_env_ids() -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "sb3_hapi", "--help"], capture_output=True, text=True, check=True).stdout
    assert "MountainCar-HAPI-v0" in out and "Chain-HAPI-v0" in out and "P3ATTracker-HAPI-v0" in out


# ---------------------------------------------------------------- chain (Section IV-A)


def test_chain_rewards_termination_and_ends() -> None:
    env = gym.make("Chain-HAPI-v0")
    obs, _ = env.reset(options={"state": 2})
    obs, reward, terminated, _, info = env.step(0)
    assert obs.tolist() == [1.0] and reward == -1.0 and not terminated and not info["is_success"]
    obs, reward, terminated, _, info = env.step(0)
    assert obs.tolist() == [0.0] and reward == 100.0 and terminated and info["is_success"]
    env.reset(options={"state": -1})
    assert env.step(1)[1:3] == (100.0, True)
    env.reset(options={"state": -100})
    assert env.step(0)[0].tolist() == [-100.0]
    env.reset(options={"state": 100})
    assert env.step(1)[0].tolist() == [100.0]


def test_chain_start_is_uniform_over_non_absorbing_states() -> None:
    env = gym.make("Chain-HAPI-v0")
    starts = np.array([env.reset(seed=seed)[0][0] for seed in range(400)])
    assert np.all(starts != 0) and np.all(np.abs(starts) <= 100) and np.all(starts == np.round(starts))
    assert (starts < 0).mean() == pytest.approx(0.5, abs=0.1)


def test_chain_time_limit_truncates() -> None:
    env = gym.make("Chain-HAPI-v0")
    env.reset(options={"state": 100})
    for _ in range(199):
        assert env.step(1)[3] is False
    assert env.step(1)[3] is True


def test_stochastic_chain_slip_frequency() -> None:
    env = gym.make("StochasticChain-HAPI-v0")
    env.reset(seed=5)
    reversed_moves = 0
    n_steps = 20_000
    for _ in range(n_steps):
        env.reset(options={"state": 50})
        obs, *_ = env.step(1)
        assert obs[0] in (49.0, 51.0)
        reversed_moves += obs[0] == 49.0
    assert reversed_moves / n_steps == pytest.approx(0.1, abs=0.01)
    # at the end the reversed move stays in place
    outcomes = set()
    for _ in range(200):
        env.reset(options={"state": 100})
        outcomes.add(float(env.step(0)[0][0]))
    assert outcomes == {99.0, 100.0}


def test_chain_transitions_enumerates_every_pair() -> None:
    samples = chain_transitions()
    assert samples.obs.shape == (400, 1) and samples.next_obs.shape == (400, 1)
    assert samples.actions.shape == samples.rewards.shape == samples.terminated.shape == (400,)
    assert samples.obs.dtype == np.float32 and samples.terminated.dtype == bool
    pairs = {(int(x), int(a)) for x, a in zip(samples.obs[:, 0], samples.actions, strict=True)}
    assert len(pairs) == 400 and 0 not in {x for x, _ in pairs}
    expected_next = np.clip(samples.obs[:, 0] + np.where(samples.actions == 1, 1, -1), -100, 100)
    np.testing.assert_array_equal(samples.next_obs[:, 0], expected_next)
    np.testing.assert_array_equal(samples.terminated, expected_next == 0)
    np.testing.assert_array_equal(samples.rewards, np.where(expected_next == 0, 100.0, -1.0))
    assert samples.terminated.sum() == 2  # (1, left) and (-1, right)


def test_chain_samples_agree_with_env() -> None:
    env = ChainEnv()
    for x, a, r, x_next, done in zip(*chain_transitions(), strict=True):
        env.reset(options={"state": int(x[0])})
        obs, reward, terminated, *_ = env.step(int(a))
        assert (obs[0], reward, terminated) == (x_next[0], r, done)


def test_chain_uniform_samples() -> None:
    samples = chain_uniform_samples(10_000, 0.1, np.random.default_rng(0))
    again = chain_uniform_samples(10_000, 0.1, np.random.default_rng(0))
    np.testing.assert_array_equal(samples.next_obs, again.next_obs)
    assert samples.obs.shape == (10_000, 1) and np.all(samples.obs != 0)
    intended = np.clip(samples.obs[:, 0] + np.where(samples.actions == 1, 1, -1), -100, 100)
    interior = np.abs(samples.obs[:, 0]) < 100
    slipped = samples.next_obs[interior, 0] != intended[interior]
    assert slipped.mean() == pytest.approx(0.1, abs=0.01)
    np.testing.assert_array_equal(samples.rewards, np.where(samples.next_obs[:, 0] == 0, 100.0, -1.0))


def test_chain_optimal_actions() -> None:
    states = chain_states()
    actions = chain_optimal_actions()
    assert states.shape == actions.shape == (200,)
    np.testing.assert_array_equal(actions, (states < 0).astype(int))
    # following them from any state reaches 0 in |x| steps
    env = ChainEnv()
    env.reset(options={"state": -7})
    steps = 0
    terminated = False
    while not terminated:
        terminated = env.step(int(chain_optimal_actions(np.array(env.state))))[2]
        steps += 1
    assert steps == 7


# ---------------------------------------------------------------- mountain car (Section IV-B)


def test_mountain_car_eq48_by_hand() -> None:
    env = gym.make("MountainCar-HAPI-v0")
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, np.array([-0.5, 0.0], dtype=np.float32))
    p, v = -0.5, 0.0
    for action, thrust in [(1, 1.0), (1, 1.0), (0, -1.0)]:
        v_new = min(max(v + 0.001 * thrust - 0.0025 * math.cos(3 * p), -0.07), 0.07)
        p, v = min(max(p + v, -1.5), 0.5), v_new  # eq. (48) as printed: the old velocity moves the car
        obs, reward, terminated, *_ = env.step(action)
        np.testing.assert_allclose(obs, [p, v], rtol=1e-6)
        assert reward == -1.0 and not terminated
    # first step by hand: v1 = 0.001 - 0.0025 cos(-1.5), p1 = -0.5
    p1, v1, *_ = mountain_car_step(np.array(-0.5), np.array(0.0), np.array(1), MountainCarParams())
    assert p1 == -0.5 and v1 == pytest.approx(0.001 - 0.0025 * math.cos(-1.5), abs=1e-15)


def test_mountain_car_new_velocity_ordering_by_hand() -> None:
    env = gym.make("MountainCar-HAPI-v0", position_update="new_velocity")
    env.reset()
    obs, *_ = env.step(1)
    v1 = 0.001 - 0.0025 * math.cos(-1.5)
    np.testing.assert_allclose(obs, [-0.5 + v1, v1], rtol=1e-6)


def test_mountain_car_left_wall_and_goal() -> None:
    assert gym.make("MountainCar-HAPI-v0").unwrapped.params.left_wall == "inelastic"
    env = gym.make("MountainCar-HAPI-v0")
    env.reset(options={"state": [-1.49, -0.05]})
    obs, *_ = env.step(0)
    assert obs.tolist() == [-1.5, 0.0]  # inelastic wall: the velocity is reset
    env.reset(options={"state": [0.44, 0.02]})
    obs, reward, terminated, _, info = env.step(1)
    assert obs[0] == pytest.approx(0.46) and reward == 100.0 and terminated and info["is_success"]


@pytest.mark.parametrize("left_wall", ["reset", "inelastic"])
def test_mountain_car_left_wall_traps_only_when_read_literally(left_wall: str) -> None:
    """'inelastic' (the default): a car resting against the wall drives away; 'reset': it never leaves it."""
    env = gym.make("MountainCar-HAPI-v0", left_wall=left_wall)
    env.reset(options={"state": [-1.49, -0.05]})
    obs, *_ = env.step(0)
    assert obs.tolist() == [-1.5, 0.0]  # either way, a car driving into the wall stops there
    positions = [float(env.step(1)[0][0]) for _ in range(50)]
    if left_wall == "reset":
        assert positions == [-1.5] * 50
    else:
        assert positions[0] == -1.5 and positions[-1] > -1.45 and np.all(np.diff(positions) >= 0)
    params = MountainCarParams(left_wall=left_wall)
    rng = np.random.default_rng(1)
    p, v = rng.uniform(-1.5, -1.4, 500), rng.uniform(-0.07, 0.07, 500)
    p[:100], v[:100] = -1.5, 0.0
    a = rng.integers(0, 2, 500)
    next_p, next_v, *_ = mountain_car_step(p, v, a, params)
    raw = MountainCarEnv(left_wall=left_wall)
    for i in range(0, 500, 7):  # the vectorised and the per-step paths agree
        raw.reset(options={"state": [p[i], v[i]]})
        obs, *_ = raw.step(int(a[i]))
        np.testing.assert_allclose(obs, [next_p[i], next_v[i]], rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="left_wall"):
        MountainCarParams(left_wall="elastic")


@pytest.mark.parametrize(
    ("position_update", "plan", "optimal_steps"),
    [("old_velocity", [(0, 32), (1, 200)], 86), ("new_velocity", [(1, 14), (0, 38), (1, 200)], 100)],
)
def test_mountain_car_optimal_plans(position_update: str, plan: list[tuple[int, int]], optimal_steps: int) -> None:
    env = gym.make("MountainCar-HAPI-v0", position_update=position_update)
    actions = [action for action, count in plan for _ in range(count)]
    _, rewards, ends = _rollout(env, actions)
    assert len(rewards) == optimal_steps and ends[-1] and not any(ends[:-1])
    assert rewards[-1] == 100.0 and np.all(rewards[:-1] == -1.0)


def test_mountain_car_step_is_vectorised_and_matches_env() -> None:
    rng = np.random.default_rng(0)
    params = MountainCarParams()
    positions = rng.uniform(-1.5, 0.5, size=1000)
    velocities = rng.uniform(-0.07, 0.07, size=1000)
    actions = rng.integers(0, 2, size=1000)
    next_p, next_v, rewards, terminated = mountain_car_step(positions, velocities, actions, params)
    assert next_p.shape == next_v.shape == rewards.shape == terminated.shape == (1000,)
    env = MountainCarEnv()
    for i in range(0, 1000, 97):
        env.reset(options={"state": [positions[i], velocities[i]]})
        obs, reward, done, *_ = env.step(int(actions[i]))
        np.testing.assert_allclose(obs, [next_p[i], next_v[i]], rtol=1e-6, atol=1e-9)
        assert (reward, done) == (rewards[i], terminated[i])
    with pytest.raises(ValueError):
        mountain_car_step(positions, velocities, actions, MountainCarParams(noise="gravity_uniform"))


@pytest.mark.parametrize("env_id", NOISY_MOUNTAIN_CARS)
def test_noisy_mountain_cars_differ_from_model_1(env_id: str) -> None:
    actions = [0] * 32 + [1] * 38  # stops short of the goal (step 86 without noise)
    deterministic, *_ = _rollout(gym.make("MountainCar-HAPI-v0"), actions, seed=0)
    noisy, *_ = _rollout(gym.make(env_id), actions, seed=0)
    other_seed, *_ = _rollout(gym.make(env_id), actions, seed=1)
    assert not np.array_equal(noisy, deterministic)
    assert not np.array_equal(noisy, other_seed)
    assert np.abs(noisy - deterministic).max() < 0.2  # a perturbation, not different dynamics


def test_mountain_car_noise_levels() -> None:
    rng = np.random.default_rng(0)
    n = 100_000
    p, v, a = np.zeros(n), np.zeros(n), np.ones(n, dtype=int)
    base_v = mountain_car_step(p, v, a, MountainCarParams())[1]
    gravity_noise = mountain_car_step(p, v, a, MountainCarParams(noise="gravity_gaussian"), rng)[1] - base_v
    assert gravity_noise.std() == pytest.approx(0.00025, rel=0.02)  # cos(0) = 1
    action_noise = (mountain_car_step(p, v, a, MountainCarParams(noise="action_uniform"), rng)[1] - base_v) / 0.001
    assert (
        action_noise.min() >= -0.2
        and action_noise.max() <= 0.2
        and action_noise.std() == pytest.approx(0.2 / 3**0.5, rel=0.02)
    )


# ---------------------------------------------------------------- P3-AT path tracking (Section IV-C)


def test_p3at_eq51_by_hand() -> None:
    env = P3ATTrackerEnv(start="evaluation", command_noise=0.0)
    env.reset()
    x, y, theta = 0.0, 0.0, 0.0
    for action, (kp, kd) in [(2, (5.0, 40.0)), (2, (5.0, 40.0)), (0, (1.0, 60.0))]:
        error, error_rate = 5.0 - y, -0.3 * math.sin(theta)
        omega = math.radians(kp * error + kd * error_rate)  # eq. (51), in deg/s
        omega = min(max(omega, -math.radians(40.0)), math.radians(40.0))
        for _ in range(5):  # five 0.1 s Euler steps per 0.5 s control period
            x, y, theta = x + 0.3 * math.cos(theta) * 0.1, y + 0.3 * math.sin(theta) * 0.1, theta + omega * 0.1
        obs, reward, terminated, _, info = env.step(action)
        np.testing.assert_allclose(obs, [y, theta], rtol=1e-6)
        assert info["x"] == pytest.approx(x) and info["tracking_error"] == pytest.approx(abs(y - 5.0))
        assert reward == -1.0 and not terminated
    # first command by hand: e = 5, de/dt = 0, so omega = 25 deg/s
    env.reset()
    env.step(2)
    assert env.state[2] == pytest.approx(math.radians(25.0) * 0.5)


def test_p3at_turn_rate_is_limited() -> None:
    env = P3ATTrackerEnv(command_noise=0.0)
    env.reset(options={"state": (0.0, -5.0, 0.0)})  # kp e = 50 deg/s > 40 deg/s
    env.step(2)
    assert env.state[2] == pytest.approx(math.radians(40.0) * 0.5)


def test_p3at_goal_reward_and_success() -> None:
    env = gym.make("P3ATTrackerEval-HAPI-v0")
    env.reset(options={"state": (3.0, 4.85, 0.0)})
    obs, reward, terminated, _, info = env.step(2)
    assert abs(obs[0] - 5.0) < 0.2 and abs(obs[1]) < 0.1
    assert reward == 100.0 and terminated and info["is_success"]


@pytest.mark.parametrize(("action", "steps", "total_error"), [(1, 84, 157.6), (2, 85, 122.3)])
def test_p3at_fixed_gains_from_origin(action: int, steps: int, total_error: float) -> None:
    env = gym.make("P3ATTrackerEval-HAPI-v0")
    env.reset()
    errors = []
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"])
    assert terminated and len(errors) == steps
    summed_error = sum(errors)
    assert summed_error == pytest.approx(total_error, abs=0.05)


def test_p3at_collection_starts_and_time_limit() -> None:
    env = gym.make("P3ATTracker-HAPI-v0")
    low = np.array([0.0, -1.0, -math.pi / 18])
    high = np.array([1.0, 6.0, 10 * math.pi / 18])
    for seed in range(50):
        env.reset(seed=seed)
        assert np.all(env.unwrapped.state >= low) and np.all(env.unwrapped.state <= high)  # type: ignore[attr-defined]
    env.reset(options={"state": (0.0, -1.0, 0.0)})
    ends = [env.step(0)[2:4] for _ in range(10)]
    assert ends[-1] == (False, True) and not any(any(end) for end in ends[:-1])


def test_p3at_command_noise_perturbs_the_robot() -> None:
    actions = [2] * 40
    quiet, *_ = _rollout(gym.make("P3ATTrackerEval-HAPI-v0"), actions, seed=0)
    noisy, *_ = _rollout(gym.make("P3ATTrackerEval-HAPI-v0", command_noise=1.0), actions, seed=0)
    assert not np.array_equal(quiet, noisy)
    assert np.abs(quiet - noisy).max() < 1.0

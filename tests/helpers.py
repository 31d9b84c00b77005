"""Shared test helpers: env ids, the chain's samples as a replay buffer, a walk without a goal, tree comparisons.

Test modules import it by name (``from helpers import chain_buffer``): pytest puts tests/ on ``sys.path``, as it
does for sweep_helpers.py. The fixtures shared between modules are in conftest.py.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hapi_envs.chain import chain_transitions
from sb3_hapi import replay_buffer_from_arrays
from sb3_hapi.core.tree import DecompositionTree

MC = "MountainCar-HAPI-v0"
CHAIN = "Chain-HAPI-v0"
START = {"state": [-0.5, 0.0]}
SEEDS = (0, 1, 2, 3, 4)
CHAIN_KERNEL = dict(kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0)
ROOT = Path(__file__).resolve().parents[1]


def chain_buffer(transitions=None):
    env = gym.make(CHAIN)
    data = chain_transitions() if transitions is None else transitions
    return env, replay_buffer_from_arrays(*data, env.observation_space, env.action_space)


class Walk(gym.Env):
    """A 1-D random walk without a goal: reward -1, truncated after 20 steps, never terminated.

    ``bad_step`` (counted over the env's whole life) returns a NaN ``bad`` ("observation" or "reward").
    """

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, bad_step: int | None = None, bad: str = "observation"):
        self.bad_step, self.bad, self.total_steps = bad_step, bad, 0
        self.position, self.t = 0.0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position, self.t = 0.0, 0
        return np.array([self.position], np.float32), {}

    def step(self, action):
        self.t += 1
        self.total_steps += 1
        self.position = float(np.clip(self.position + (0.1 if action == 1 else -0.1), -1.0, 1.0))
        obs, reward = np.array([self.position], np.float32), -1.0
        if self.total_steps == self.bad_step:
            if self.bad == "observation":
                obs[0] = np.nan
            else:
                reward = np.inf
        return obs, reward, False, self.t >= 20, {}


def tree_arrays(tree: DecompositionTree) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Per node: threshold, weights and (for kernel features) the dictionary."""
    return [(node.threshold, node.q_function.weights, getattr(node.q_function.features, "centres", np.zeros(0)))
            for node in tree.nodes]


def assert_same_tree(a: DecompositionTree, b: DecompositionTree) -> None:
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.thresholds, b.thresholds)
    for (mu_a, w_a, c_a), (mu_b, w_b, c_b) in zip(tree_arrays(a), tree_arrays(b), strict=True):
        assert mu_a == mu_b or (np.isneginf(mu_a) and np.isneginf(mu_b))
        np.testing.assert_array_equal(w_a, w_b)
        np.testing.assert_array_equal(c_a, c_b)


def random_states(space: spaces.Box, n: int = 1000, seed: int = 0) -> np.ndarray:
    space = spaces.Box(space.low, space.high, dtype=np.float32, seed=seed)
    return np.stack([space.sample() for _ in range(n)])


class OneStepEnv(gym.Env):
    """An env with the given spaces whose every step ends the episode (for construction tests)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[object, dict]:
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: object) -> tuple[object, float, bool, bool, dict]:
        return self.observation_space.sample(), 0.0, True, False, {}

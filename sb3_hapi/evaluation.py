"""Evaluate a policy the way the paper does: one deterministic rollout from the task's evaluation start."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["GoalRollout", "goal_rollout"]


@dataclass(frozen=True)
class GoalRollout:
    """Outcome of one rollout: reached the goal, steps taken, summed ``info["tracking_error"]`` if any."""

    success: bool
    steps: int
    tracking_error: float
    trajectory: np.ndarray = field(repr=False)


def goal_rollout(model: Any, env: gym.Env | str, seed: int = 0, options: dict[str, Any] | None = None,
                 max_steps: int | None = None) -> GoalRollout:
    """Run ``model.predict`` (deterministic) from ``env.reset(seed, options)`` until the episode ends.

    :param env: an environment or an id (made with ``gym.make``; its time limit bounds the rollout).
    :param max_steps: an extra step cap (``None``: the env's own limit).
    """
    owned = isinstance(env, str)
    env = gym.make(env) if isinstance(env, str) else env
    try:
        obs, _ = env.reset(seed=seed, options=options)
        trajectory, error, steps = [np.asarray(obs, dtype=np.float64)], 0.0, 0
        while max_steps is None or steps < max_steps:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            error += float(info.get("tracking_error", 0.0))
            trajectory.append(np.asarray(obs, dtype=np.float64))
            if terminated or truncated:
                return GoalRollout(bool(info.get("is_success", terminated)), steps, error, np.asarray(trajectory))
        return GoalRollout(False, steps, error, np.asarray(trajectory))
    finally:
        if owned:  # an env made here from an id is closed here
            env.close()

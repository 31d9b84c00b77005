"""Evaluate a policy the way the paper does: one deterministic rollout from the task's evaluation start."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_hapi.core.goal import cost_form_goal_reward, terminal_looks_like_failure

__all__ = ["GoalRollout", "goal_rollout", "reached_goal"]


@dataclass(frozen=True)
class GoalRollout:
    """Outcome of one rollout: reached the goal, steps taken, summed ``info["tracking_error"]`` if any, and whether
    the episode ended by termination (``terminated`` without ``success``: a termination that looks like a failure)."""

    success: bool
    steps: int
    tracking_error: float
    trajectory: np.ndarray = field(repr=False)
    terminated: bool = False


def reached_goal(info: dict[str, Any], rewards: list[float]) -> bool:
    """Whether a terminated episode reached its goal: ``info["is_success"]`` where the env reports it, else whether
    its rewards make the termination a goal, as the fit's warning decides it.

    A cost-form episode (``-1`` per step, the goal step too: ``MountainCar-v0``) is a goal
    (:func:`~sb3_hapi.core.goal.cost_form_goal_reward`); otherwise the last reward must be above the others
    (:func:`~sb3_hapi.core.goal.terminal_looks_like_failure`): CartPole's pole falling (+1 as on every step) and a
    terminal penalty are failures.

    :param info: the info dict of the terminal step
    :param rewards: the episode's rewards, the terminal step's last
    """
    if "is_success" in info:
        return bool(info["is_success"])
    terminated = np.zeros(len(rewards), dtype=bool)
    terminated[-1] = True
    if cost_form_goal_reward(np.asarray(rewards), terminated) is not None:
        return True
    return terminal_looks_like_failure(np.asarray(rewards), terminated) is None


def goal_rollout(model: Any, env: gym.Env | str, seed: int = 0, options: dict[str, Any] | None = None,
                 max_steps: int | None = None) -> GoalRollout:
    """Run ``model.predict`` (deterministic) from ``env.reset(seed, options)`` until the episode ends.

    The rollout succeeds when the episode terminates at a goal (:func:`reached_goal`): ``info["is_success"]``, or
    without it a termination whose reward is a goal's; a truncated episode is no success.

    :param env: an environment or an id (made with ``gym.make``; its time limit bounds the rollout).
    :param max_steps: an extra step cap (``None``: the env's own limit).
    """
    owned = isinstance(env, str)
    env = gym.make(env) if isinstance(env, str) else env
    try:
        obs, _ = env.reset(seed=seed, options=options)
        trajectory, error, steps = [np.asarray(obs, dtype=np.float64)], 0.0, 0
        rewards: list[float] = []
        while max_steps is None or steps < max_steps:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            rewards.append(float(reward))
            error += float(info.get("tracking_error", 0.0))
            trajectory.append(np.asarray(obs, dtype=np.float64))
            if terminated or truncated:
                success = reached_goal(info, rewards) if terminated else bool(info.get("is_success", False))
                return GoalRollout(success, steps, error, np.asarray(trajectory), bool(terminated))
        return GoalRollout(False, steps, error, np.asarray(trajectory))
    finally:
        if owned:  # an env made here from an id is closed here
            env.close()

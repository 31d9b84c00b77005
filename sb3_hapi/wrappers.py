"""Reward wrappers that put Gymnasium tasks into the form HAPI assumes: an absorbing goal with the best reward.

HAPI (Xu et al., Section III) splits the state space by the value of reaching the absorbing set, so it assumes that
a ``terminated`` transition reaches the goal and carries the best reward. :class:`GoalReward` rewrites the reward of a
goal-terminated task that way; :func:`terminal_looks_like_failure` checks collected samples for the assumption.

Example::

    import gymnasium as gym
    from sb3_hapi import HKLSPI
    from sb3_hapi.wrappers import GoalReward

    env = GoalReward(gym.make("MountainCar-v0"))  # -1 per step, +100 on the step that reaches the flag
    model = HKLSPI(env, seed=0).learn(total_timesteps=20_000)

This module imports nothing from ``sb3_hapi`` at import time (the warning category is looked up when a warning is
issued), so the fitting pipeline can import :func:`terminal_looks_like_failure` without an import cycle.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import parse_env_id

__all__ = ["FAILURE_TERMINATED_TASKS", "GoalReward", "failure_terminated_message", "terminal_looks_like_failure"]

_UNHEALTHY = "the body became unhealthy (fell or left its healthy range)"

#: Tasks (id without namespace and version) whose ``terminated`` means failure, or failure as well as success.
FAILURE_TERMINATED_TASKS: dict[str, str] = {
    "CartPole": "the pole fell or the cart left the track",
    "InvertedPendulum": "the pole fell",
    "InvertedDoublePendulum": "the pendulum fell",
    "Hopper": _UNHEALTHY,
    "Walker2d": _UNHEALTHY,
    "Ant": _UNHEALTHY,
    "Humanoid": _UNHEALTHY,
    "LunarLander": "a crash as well as a landing",
    "BipedalWalker": "a fall as well as reaching the end",
    "FrozenLake": "falling into a hole as well as reaching the goal",
    "Blackjack": "a lost hand as well as a won one",
}


def failure_terminated_message(task: str) -> str | None:
    """Return the warning for a task id (``"CartPole-v1"``) or name whose ``terminated`` means failure, else None."""
    try:
        _, name, _ = parse_env_id(task)
    except gym.error.Error:
        name = task
    name = name.removesuffix("Env")
    if name not in FAILURE_TERMINATED_TASKS:
        return None
    return (
        f"GoalReward: in {task}, `terminated` means {FAILURE_TERMINATED_TASKS[name]}, not (only) a reached goal, so "
        "goal_reward would pay the agent for failing. HAPI's decomposition assumes the terminal reward is the best one. "
        "Keep the task's own reward and use a flat solver (LSPI, KLSPI) instead of HLSPI/HKLSPI, or reformulate the "
        "task so that `terminated` marks a goal; pass warn=False if this env's termination is a goal after all."
    )


def terminal_looks_like_failure(rewards: np.ndarray, terminated: np.ndarray) -> str | None:
    """Return a warning message when the terminal samples do not carry the best reward, else None.

    HAPI assumes ``terminated`` marks a reached goal with the best reward (its sub-MDPs end in boundary states
    rewarded like the goal, eq. 16). The check fails when the mean reward of the terminal samples is not above the
    best reward of the others: CartPole (+1 for every step, the last one too, and the episode ends when the pole
    falls) and a raw MountainCar-v0 (-1 for every step, the goal step too). It says nothing without terminal or
    without non-terminal samples.

    :param rewards: the raw rewards of the collected samples, shape (n,)
    :param terminated: True where the sample's next state is absorbing, shape (n,)
    """
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    terminated = np.asarray(terminated, dtype=bool).reshape(-1)
    if rewards.shape != terminated.shape:
        raise ValueError(f"rewards and terminated must have the same length, got {rewards.shape} and {terminated.shape}")
    n_terminal = int(terminated.sum())
    if n_terminal == 0 or n_terminal == len(rewards):
        return None
    mean_terminal = float(rewards[terminated].mean())
    best_other = float(rewards[~terminated].max())
    if mean_terminal > best_other:
        return None
    if float(rewards[~terminated].mean()) > 0.0:
        diagnosis = ("The other rewards are positive, as in CartPole (+1 per surviving step until the pole falls): "
                     "termination looks like a failure, and GoalReward would pay for failing: use a flat solver "
                     "(LSPI, KLSPI) instead of HLSPI/HKLSPI.")
    else:
        diagnosis = ("The other rewards are not positive, as in a raw MountainCar-v0 (-1 per step, the goal step "
                     "included): if `terminated` means a reached goal, wrap the env in sb3_hapi.wrappers.GoalReward(env) "
                     "to give the goal step the best reward (it is not meant for failure terminations such as "
                     "CartPole's).")
    return (
        f"terminal samples do not carry the best reward: their mean reward is {mean_terminal:.4g}, while a non-terminal "
        f"sample reaches {best_other:.4g} ({n_terminal} terminal of {len(rewards)} samples). HAPI's decomposition assumes "
        f"the terminal (absorbing-goal) reward is the best one. {diagnosis}"
    )


def _warn(message: str) -> None:
    """Issue ``message`` as a :class:`sb3_hapi.HAPIWarning` at the caller of ``GoalReward(...)``."""
    from sb3_hapi import HAPIWarning  # here, not at import: sb3_hapi's fitting pipeline imports this module

    warnings.warn(message, HAPIWarning, stacklevel=3)


class GoalReward(gym.Wrapper[Any, Any, Any, Any]):
    """Give a goal-terminated task the paper's absorbing-goal reward: ``step_reward`` per step, ``goal_reward`` at the goal.

    Every step that does not terminate gets ``step_reward``; a terminated step gets ``goal_reward``. Truncation
    (a time limit) is passed through untouched, and a truncated step that does not terminate gets ``step_reward``.
    ``info["is_success"]`` is set to ``terminated`` (SB3's ``EvalCallback`` and the HAPI evaluation read it).

    Meant for tasks whose ``terminated`` means "goal reached" (MountainCar-v0, Acrobot-v1, ...). Wrapping a task
    whose ``terminated`` means failure (CartPole, the MuJoCo healthy-termination tasks, see
    :data:`FAILURE_TERMINATED_TASKS`) issues a ``HAPIWarning``: the wrapper would pay for failing.

    Example::

        env = GoalReward(gym.make("MountainCar-v0"))
        obs, info = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(2)  # reward -1.0, info["is_success"] False

    :param env: the task to wrap
    :param step_reward: reward of every non-terminal step (paper: -1)
    :param goal_reward: reward of a terminated step (paper: 100); must exceed ``step_reward``
    :param warn: warn when the task is a known failure-terminated one
    """

    def __init__(self, env: gym.Env, step_reward: float = -1.0, goal_reward: float = 100.0, *, warn: bool = True) -> None:
        super().__init__(env)
        if not (math.isfinite(step_reward) and math.isfinite(goal_reward)) or goal_reward <= step_reward:
            raise ValueError(f"goal_reward must be finite and above step_reward, got goal_reward={goal_reward!r}, "
                             f"step_reward={step_reward!r}")
        self.step_reward = float(step_reward)
        self.goal_reward = float(goal_reward)
        if warn:
            spec = env.spec
            message = failure_terminated_message(spec.id if spec is not None else type(env.unwrapped).__name__)
            if message is not None:
                _warn(message)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        reward = self.goal_reward if terminated else self.step_reward
        return obs, reward, terminated, truncated, {**info, "is_success": bool(terminated)}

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

The sample check itself lives in :mod:`sb3_hapi.core.goal` (the fitting pipeline warns with it).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, SupportsFloat

import gymnasium as gym
from gymnasium.envs.registration import parse_env_id

from sb3_hapi.core.goal import terminal_looks_like_failure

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

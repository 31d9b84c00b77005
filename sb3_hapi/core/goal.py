"""A task's terminal transitions as goals, as HAPI's decomposition assumes (eq. 16): the check, and the goal reward
given to a task written in cost form (``-1`` per step, ``terminated`` at the goal, no goal bonus)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sb3_hapi.core.solver import SampleBatch

__all__ = ["COST_FORM_GOAL_STEPS", "cost_form_goal_reward", "goal_reward_from", "terminal_looks_like_failure",
           "with_goal_reward"]

#: A cost-form task's goal transitions are rewarded with this many times its typical step cost (the paper's
#: -1 per step and +100 at the goal).
COST_FORM_GOAL_STEPS = 100.0


def cost_form_goal_reward(rewards: np.ndarray, terminated: np.ndarray) -> float | None:
    """The reward a cost-form task's goal transitions get in the fit, or ``None`` when the samples are not in cost form.

    Cost form: every reward is ``<= 0``, some transitions are terminal and some not, and the terminal rewards are
    no penalty (their mean is at least the lowest non-terminal reward). Such a task pays for time, so ending the
    episode is its goal, but its values are all ``<= 0``, which leaves HAPI no threshold ``mu = beta * max V``
    (eq. 19) to split at. With a goal reward of :data:`COST_FORM_GOAL_STEPS` x the median step cost on its
    terminal transitions, the order of the policies by steps to the goal is kept (for a constant step cost it is
    exactly the order of their discounted returns) and the values become positive near the goal.

    :param rewards: the samples' rewards, shape (n,)
    :param terminated: True where the sample's next state is absorbing, shape (n,)
    """
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    terminated = np.asarray(terminated, dtype=bool).reshape(-1)
    if not terminated.any() or terminated.all():
        return None
    steps = rewards[~terminated]
    return goal_reward_from(float(rewards.max()), float(steps.min()), float(rewards[terminated].mean()),
                            float(np.median(-steps)))


def goal_reward_from(highest: float, lowest_step: float, terminal_mean: float, step_cost: float) -> float | None:
    """:func:`cost_form_goal_reward` from the samples' highest reward, lowest non-terminal reward, mean terminal
    reward and median step cost (``-`` the median non-terminal reward), as a growing sample set can track them."""
    if highest > 0.0 or terminal_mean < lowest_step:  # a reward to seek, or a terminal penalty: not cost form
        return None
    return COST_FORM_GOAL_STEPS * (step_cost if step_cost > 0 else 1.0)


def with_goal_reward(batch: SampleBatch, goal_reward: float | None) -> SampleBatch:
    """``batch`` with its terminal transitions rewarded ``goal_reward`` (``batch`` itself when ``None``)."""
    if goal_reward is None or not batch.terminated.any():
        return batch
    return dataclasses.replace(batch, rewards=np.where(batch.terminated, goal_reward, batch.rewards))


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
        diagnosis = ("The other rewards are not positive, and the terminal ones are lower: a terminal penalty. If "
                     "`terminated` means a reached goal, give the goal step no penalty (a task in cost form, -1 per "
                     "step with the goal step included, gets its goal reward in the fit) or wrap the env in "
                     "sb3_hapi.wrappers.GoalReward(env); for failure terminations use a flat solver (LSPI, KLSPI).")
    return (
        f"terminal samples do not carry the best reward: their mean reward is {mean_terminal:.4g}, while a non-terminal "
        f"sample reaches {best_other:.4g} ({n_terminal} terminal of {len(rewards)} samples). HAPI's decomposition assumes "
        f"the terminal (absorbing-goal) reward is the best one. {diagnosis}"
    )

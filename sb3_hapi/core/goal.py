"""Checks that a task's terminal transitions are goals, as HAPI's decomposition assumes (eq. 16)."""

from __future__ import annotations

import numpy as np

__all__ = ["terminal_looks_like_failure"]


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

"""Shared pieces of the HAPI environments: a template ``step()`` over pure parts, and the sample container."""

from __future__ import annotations

import numbers
from abc import abstractmethod
from typing import Any, Generic, NamedTuple, TypeVar

import gymnasium as gym
import numpy as np

StateT = TypeVar("StateT")


def check_level(name: str, value: Any, high: float = np.inf, *, hint: str) -> float:
    """``value`` as a float in ``[0, high]``, or a TypeError/ValueError naming the env argument ``name`` and ``hint``.

    The envs check their constructor arguments with it, so that ``gym.make(id, **kwargs)`` fails at once: a NaN noise
    scale would otherwise give NaN observations (or none at all), a negative one fail at the first ``step()``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}; {hint}")
    number = float(value)
    if not (np.isfinite(number) and 0.0 <= number <= high):
        raise ValueError(f"{name} must be a finite number in [0, {high:g}], got {value!r}; {hint}")
    return number


class Transitions(NamedTuple):
    """One-step samples as arrays; row ``i`` is the transition ``(obs[i], actions[i]) -> (rewards[i], next_obs[i])``.

    Shapes: ``obs`` and ``next_obs`` (n, obs_dim) float32, ``actions`` (n,) int64, ``rewards`` (n,) float32,
    ``terminated`` (n,) bool (True where ``next_obs`` is absorbing).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray


class TemplateEnv(gym.Env[np.ndarray, np.int64], Generic[StateT]):
    """A discrete-action env whose ``step()`` is assembled from ``_transition``, ``_reward`` and ``_terminal``.

    Subclasses hold their constants in a parameters dataclass and implement the pure parts; randomness
    comes only from ``self.np_random``. ``truncated`` is always False: the time limit is set in
    ``register(max_episode_steps=...)``. ``reset(options={"state": s})`` starts from a chosen state.
    """

    state: StateT

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        chosen = None if options is None else options.get("state")
        self.state = self._initial() if chosen is None else self._parse_state(chosen)
        return self._observation(self.state), self._info(self.state, terminated=False)

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r} for {self.action_space}")
        action_index = int(action)
        next_state = self._transition(self.state, action_index)
        reward = self._reward(self.state, action_index, next_state)
        terminated = self._terminal(next_state)
        self.state = next_state
        return self._observation(next_state), reward, terminated, False, self._info(next_state, terminated)

    def _info(self, state: StateT, terminated: bool) -> dict[str, Any]:
        """Return the info dict; every goal of these tasks is the absorbing set, so success is termination."""
        return {"is_success": terminated}

    @abstractmethod
    def _initial(self) -> StateT:
        """Return a start state drawn from the start distribution."""

    @abstractmethod
    def _parse_state(self, value: Any) -> StateT:
        """Return the state given in ``reset(options={"state": value})``, validated."""

    @abstractmethod
    def _transition(self, state: StateT, action: int) -> StateT:
        """Return the next state (may draw from ``self.np_random``)."""

    @abstractmethod
    def _reward(self, state: StateT, action: int, next_state: StateT) -> float:
        """Return the reward of the transition."""

    @abstractmethod
    def _terminal(self, next_state: StateT) -> bool:
        """Return whether ``next_state`` is absorbing."""

    @abstractmethod
    def _observation(self, state: StateT) -> np.ndarray:
        """Return the float32 observation of a state."""

"""Reference steps of the suite's tasks: a plan search over the dynamics, or a hand-written controller.

:func:`plan_steps` is a breadth-first search over action sequences from one start, merging the states of one level
that fall in the same cell of a grid over the state box (and, past ``beam`` states a level, keeping the ``beam``
best by a task's ``score``). Every plan it returns is a real trajectory of the dynamics, so its length is an upper bound on the
optimum; on a lattice task (the 2-D point, whose states from a start lie on a grid of the step size) cells smaller
than the step make it exact. Controllers are rolled out on the env itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["acrobot_energy_pumping", "mountain_car_v0_transition", "plan_steps", "point_mass_controller",
           "point_controller", "rollout_controller"]

Transition = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def plan_steps(transition: Transition, start: np.ndarray, n_actions: int, low: np.ndarray, high: np.ndarray,
               cells: int | tuple[int, ...] | np.ndarray, horizon: int, beam: int | None = None,
               score: Callable[[np.ndarray], np.ndarray] | None = None) -> int | None:
    """Fewest steps from ``start`` to a goal found by a merged breadth-first search (``None``: none in ``horizon``).

    :param transition: vectorised dynamics, ``(states (n, d), actions (n,)) -> (next states, reached goal (n,))``.
    :param cells: grid cells per state dimension; the states of a level in one cell are merged (one is kept).
    :param beam: keep at most this many states per level, the highest ``score`` first.
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    cells = np.broadcast_to(np.asarray(cells, dtype=np.int64), low.shape)
    strides = np.cumprod(np.concatenate([[1], cells[:-1]]))
    # owner[cell]: the one state of this level kept in the cell (-1: none); reset after each level where it was set
    owner = np.full(int(np.prod(cells)), -1, dtype=np.int64)
    frontier = np.asarray(start, dtype=np.float64)[None]
    for depth in range(1, horizon + 1):
        states = np.repeat(frontier, n_actions, axis=0)
        actions = np.tile(np.arange(n_actions), len(frontier))
        nxt, goal = transition(states, actions)
        if goal.any():
            return depth
        index = np.clip(((nxt - low) / (high - low) * cells).astype(np.int64), 0, cells - 1) @ strides
        rows = np.arange(len(index))
        owner[index] = rows  # one of a cell's states wins the write: that one is kept
        frontier = nxt[owner[index] == rows]
        owner[index] = -1
        if beam is not None and len(frontier) > beam:
            order = np.argsort(-score(frontier)) if score is not None else np.arange(len(frontier))
            frontier = frontier[order[:beam]]
    return None


def mountain_car_v0_transition(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gymnasium's ``MountainCar-v0`` dynamics, vectorised (force 0.001, gravity 0.0025, goal 0.5, left wall)."""
    pos, vel = states[:, 0], states[:, 1]
    vel = np.clip(vel + (actions - 1) * 0.001 + np.cos(3 * pos) * (-0.0025), -0.07, 0.07)
    pos = np.clip(pos + vel, -1.2, 0.6)
    vel = np.where((pos == -1.2) & (vel < 0), 0.0, vel)
    return np.stack([pos, vel], axis=1), (pos >= 0.5) & (vel >= 0)


def mountain_car_energy(states: np.ndarray) -> np.ndarray:
    """Mechanical energy of the car (per unit mass, Gymnasium's units): the beam's score."""
    return 0.0025 / 3.0 * np.sin(3 * states[:, 0]) + 0.5 * states[:, 1] ** 2


def rollout_controller(env: gym.Env, controller: Callable[[np.ndarray], int], seed: int,
                       options: dict[str, object] | None = None) -> tuple[bool, int]:
    """One rollout of ``controller`` on ``env`` from ``reset(seed, options)``: (reached the goal, steps)."""
    obs, _ = env.reset(seed=seed, options=options)
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(controller(np.asarray(obs, dtype=np.float64)))
        steps += 1
        if terminated or truncated:
            return bool(info.get("is_success", terminated)), steps


def point_controller(goal: np.ndarray) -> Callable[[np.ndarray], int]:
    """The 2-D point's greedy rule: move along the axis with the larger distance to the goal."""
    def act(obs: np.ndarray) -> int:
        dx, dy = goal - obs[:2]
        if abs(dy) >= abs(dx):
            return 0 if dy > 0 else 1
        return 3 if dx > 0 else 2
    return act


def point_mass_controller(env: gym.Env, gain: float = 0.3,
                          waypoint: Callable[[np.ndarray], np.ndarray] | None = None) -> Callable[[np.ndarray], int]:
    """A point-mass rule: the action whose next velocity is closest to ``gain`` x (target - position), capped at the
    top speed; the target is the goal, or ``waypoint(position)`` (to go round an obstacle)."""
    base: Any = env.unwrapped
    d, friction, speed = base.dims, base.friction, base.max_speed

    def act(obs: np.ndarray) -> int:
        pos, vel = obs[:d], obs[d:]
        target = base.goal if waypoint is None else waypoint(pos)
        wanted = np.clip(gain * (target - pos), -speed, speed)
        nxt = (1.0 - friction) * vel + base.accelerations
        return int(np.argmin(np.linalg.norm(nxt - wanted, axis=1)))
    return act


def acrobot_energy_pumping(obs: np.ndarray) -> int:
    """Acrobot's energy-pumping rule: torque in the direction of the second joint's angular velocity."""
    return 2 if obs[5] > 0 else 0


def mountain_car3d_pumping(obs: np.ndarray) -> int:
    """A 3-D car rule: pump the axis with the less energy in the direction of its velocity (actions 1-4: +x, -x,
    +y, -y per :data:`hapi_envs.ACTION_THRUSTS`); from rest, push +x."""
    from hapi_envs import ACTION_THRUSTS

    energy = 0.0025 / 3.0 * np.sin(3 * obs[:2]) + 0.5 * obs[2:] ** 2
    axis = int(np.argmin(energy)) if obs[0] < 0.5 and obs[1] < 0.5 else int(obs[0] >= 0.5)
    sign = 1.0 if obs[2 + axis] >= 0 else -1.0
    wanted = np.zeros(2)
    wanted[axis] = sign
    return int(np.argmin(np.linalg.norm(ACTION_THRUSTS - wanted, axis=1)))

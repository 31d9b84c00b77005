"""The suite's own goal tasks, written as a user would: ``-1`` per step, ``terminated`` at the goal, no goal bonus.

Each env is plain Gymnasium (``Box`` observations, ``Discrete`` actions, a time limit from its registration) and
exposes its dynamics as a vectorised ``transition(states, actions) -> (next_states, goal)`` for the reference
search (:mod:`benchmarks.suite.references`). ``reset(options={"state": ...})`` starts anywhere.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["AcrobotAngles", "PendulumEnv", "PointEnv", "PointMassEnv", "UnicycleEnv", "register_suite_envs"]

GOAL_RADIUS = 0.15


class _GoalEnv(gym.Env[np.ndarray, np.int64]):
    """Shared reset/step of a deterministic-or-noisy goal task over a box of states."""

    metadata: dict[str, Any] = {"render_modes": []}
    low: np.ndarray
    high: np.ndarray

    def __init__(self, n_actions: int | None = None) -> None:
        """``n_actions``: set the spaces, ``Box(low, high)`` (float32) and ``Discrete(n_actions)``."""
        self.state = np.zeros(len(self.low))
        if n_actions is not None:
            self.observation_space = gym.spaces.Box(self.low.astype(np.float32), self.high.astype(np.float32))
            self.action_space = gym.spaces.Discrete(n_actions)

    def transition(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def sample_start(self) -> np.ndarray:
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and "state" in options:
            self.state = np.asarray(options["state"], dtype=np.float64).copy()
        else:
            self.state = self.sample_start()
        return self.state.astype(np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r} for {self.action_space}")
        nxt, goal = self.transition(self.state[None], np.asarray([int(action)]), self.np_random)
        self.state = nxt[0]
        return self.state.astype(np.float32), -1.0, bool(goal[0]), False, {}


class PointEnv(_GoalEnv):
    """A point in ``[-1, 1]^2`` moved by 4 steps of ``step`` (up, down, left, right); the goal is the disc of
    radius 0.15 at ``goal``. Uniform starts outside the goal. ``slip``: probability that a move goes in a random
    one of the 4 directions instead (noisy dynamics).
    """

    MOVES = np.array([[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])

    def __init__(self, step: float = 0.05, goal: tuple[float, float] = (0.0, 0.0), slip: float = 0.0) -> None:
        self.low, self.high = -np.ones(2), np.ones(2)
        self.step_size, self.goal, self.slip = float(step), np.asarray(goal, dtype=np.float64), float(slip)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(4)
        super().__init__()

    def transition(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        actions = np.asarray(actions).copy()
        if self.slip > 0 and rng is not None:
            slipped = rng.random(len(actions)) < self.slip
            actions[slipped] = rng.integers(0, 4, int(slipped.sum()))
        nxt = np.clip(states + self.step_size * self.MOVES[actions], self.low, self.high)
        return nxt, np.linalg.norm(nxt - self.goal, axis=1) < GOAL_RADIUS

    def sample_start(self) -> np.ndarray:
        while True:
            state = self.np_random.uniform(self.low, self.high)
            if np.linalg.norm(state - self.goal) >= GOAL_RADIUS:
                return state


class PointMassEnv(_GoalEnv):
    """A point mass in ``[-1, 1]^k`` (``k`` = 2 or 3) with velocities: state ``(position, velocity)``, ``2k + 1``
    actions (no thrust, or ``thrust`` along one axis, either sign). Each step ``v <- (1 - friction) v + a``,
    ``|v| <= max_speed`` per axis, ``p <- p + v``; a wall (the box's faces, or the ``obstacle`` box) stops the
    move and zeroes the velocity. The goal is the ball of radius 0.15 around ``goal`` (any velocity).
    ``thrust_noise``: standard deviation of Gaussian noise on each axis's acceleration, as a fraction of ``thrust``.
    ``compass`` (``k = 2``): 9 actions instead, no thrust or ``thrust`` towards one of the 8 compass directions.
    Starts: positions uniform in ``start_low``..``start_high`` (outside goal and obstacle), velocities 0.
    """

    def __init__(self, dims: int = 2, thrust: float = 0.01, friction: float = 0.1, max_speed: float = 0.1,
                 goal: tuple[float, ...] | None = None, obstacle: tuple[tuple[float, ...], tuple[float, ...]] | None = None,
                 start_low: tuple[float, ...] | None = None, start_high: tuple[float, ...] | None = None,
                 thrust_noise: float = 0.0, compass: bool = False) -> None:
        self.dims, self.thrust, self.friction, self.max_speed = int(dims), float(thrust), float(friction), float(max_speed)
        self.goal = np.zeros(dims) if goal is None else np.asarray(goal, dtype=np.float64)
        self.obstacle = None if obstacle is None else (np.asarray(obstacle[0]), np.asarray(obstacle[1]))
        self.start_low = -np.ones(dims) if start_low is None else np.asarray(start_low, dtype=np.float64)
        self.start_high = np.ones(dims) if start_high is None else np.asarray(start_high, dtype=np.float64)
        self.thrust_noise = float(thrust_noise)
        speed = np.full(dims, max_speed)
        self.low = np.concatenate([-np.ones(dims), -speed])
        self.high = np.concatenate([np.ones(dims), speed])
        accelerations = np.zeros((2 * dims + 1, dims))
        for axis in range(dims):
            accelerations[1 + 2 * axis, axis], accelerations[2 + 2 * axis, axis] = thrust, -thrust
        if compass:
            if dims != 2:
                raise ValueError(f"compass thrusts need dims=2, got dims={dims}")
            angles = np.arange(8) * np.pi / 4
            accelerations = np.vstack([np.zeros(2), thrust * np.column_stack([np.cos(angles), np.sin(angles)])])
        self.accelerations = accelerations
        super().__init__(len(accelerations))

    def _blocked(self, positions: np.ndarray) -> np.ndarray:
        if self.obstacle is None:
            return np.zeros(len(positions), dtype=bool)
        low, high = self.obstacle
        return np.all((positions >= low) & (positions <= high), axis=1)

    def transition(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        d = self.dims
        pos, vel = states[:, :d], states[:, d:]
        acc = self.accelerations[np.asarray(actions)]
        if self.thrust_noise > 0 and rng is not None:
            acc = acc + rng.normal(0.0, self.thrust_noise * self.thrust, acc.shape)
        vel = np.clip((1.0 - self.friction) * vel + acc, -self.max_speed, self.max_speed)
        new = pos + vel
        outside = np.any((new < -1.0) | (new > 1.0), axis=1) | self._blocked(new)
        new = np.where(outside[:, None], pos, new)
        vel = np.where(outside[:, None], 0.0, vel)
        nxt = np.concatenate([new, vel], axis=1)
        return nxt, np.linalg.norm(new - self.goal, axis=1) < GOAL_RADIUS

    def sample_start(self) -> np.ndarray:
        while True:
            pos = self.np_random.uniform(self.start_low, self.start_high)
            if np.linalg.norm(pos - self.goal) >= GOAL_RADIUS and not self._blocked(pos[None])[0]:
                return np.concatenate([pos, np.zeros(self.dims)])


class UnicycleEnv(_GoalEnv):
    """A car-like robot in ``[-1, 1]^2`` driving at a constant ``speed``, steering left, straight or right by
    ``turn`` rad per step (a turning radius of ``speed / turn``). The state is ``(x, y, heading)``, the heading in
    ``[-pi, pi)``; the walls stop the motion across them, not the turning. The goal is the disc of radius 0.15 at
    the origin (any heading). Starts: position uniform outside the goal, heading uniform.
    """

    def __init__(self, speed: float = 0.05, turn: float = 0.25) -> None:
        self.low, self.high = np.array([-1.0, -1.0, -np.pi]), np.array([1.0, 1.0, np.pi])
        self.speed, self.turn = float(speed), float(turn)
        super().__init__(3)

    def transition(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        heading = states[:, 2] + self.turn * (np.asarray(actions) - 1)
        heading = (heading + np.pi) % (2 * np.pi) - np.pi
        pos = np.clip(states[:, :2] + self.speed * np.stack([np.cos(heading), np.sin(heading)], axis=1), -1.0, 1.0)
        return np.column_stack([pos, heading]), np.linalg.norm(pos, axis=1) < GOAL_RADIUS

    def sample_start(self) -> np.ndarray:
        while True:
            state = self.np_random.uniform(self.low, self.high)
            if np.linalg.norm(state[:2]) >= GOAL_RADIUS:
                return state


class PendulumEnv(_GoalEnv):
    """Gymnasium's pendulum (``g = 10``, ``m = l = 1``, ``dt = 0.05``, speeds clipped to 8 rad/s) swung up with three
    torques ``(-2, 0, 2)``, too weak to lift it directly: state ``(angle, angular velocity)``, the angle from upright
    kept in ``[-pi, pi)``, as users write it. The goal is the pendulum near upright and slow, ``|angle| < 0.2`` and
    ``|velocity| < 1``. Starts: hanging down, ``angle = pi + U[-0.5, 0.5]`` (wrapped), ``velocity ~ U[-0.5, 0.5]``.
    """

    TORQUES = np.array([-2.0, 0.0, 2.0])

    def __init__(self) -> None:
        self.low, self.high = np.array([-np.pi, -8.0]), np.array([np.pi, 8.0])
        super().__init__(3)

    def transition(self, states: np.ndarray, actions: np.ndarray,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        angle, speed = states[:, 0], states[:, 1]
        speed = np.clip(speed + (15.0 * np.sin(angle) + 3.0 * self.TORQUES[np.asarray(actions)]) * 0.05, -8.0, 8.0)
        angle = (angle + speed * 0.05 + np.pi) % (2 * np.pi) - np.pi
        return np.column_stack([angle, speed]), (np.abs(angle) < 0.2) & (np.abs(speed) < 1.0)

    def sample_start(self) -> np.ndarray:
        angle = (np.pi + self.np_random.uniform(-0.5, 0.5) + np.pi) % (2 * np.pi) - np.pi
        return np.array([angle, self.np_random.uniform(-0.5, 0.5)])


class AcrobotAngles(gym.ObservationWrapper[np.ndarray, np.int64, np.ndarray]):
    """Gymnasium's ``Acrobot-v1`` observed as a user may write it: its two link angles (wrapped to ``[-pi, pi]``) and
    angular velocities, ``(theta1, theta2, dtheta1, dtheta2)``, instead of the angles' cosines and sines."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        high = np.array([np.pi, np.pi, 4 * np.pi, 9 * np.pi], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        cos1, sin1, cos2, sin2, speed1, speed2 = np.asarray(observation, dtype=np.float64)
        return np.array([np.arctan2(sin1, cos1), np.arctan2(sin2, cos2), speed1, speed2], dtype=np.float32)


#: id -> (constructor keyword arguments, time limit)
SUITE_ENVS: dict[str, tuple[type[_GoalEnv], dict[str, Any], int]] = {
    "SuitePoint2D-v0": (PointEnv, {}, 200),
    "SuiteSlipPoint2D-v0": (PointEnv, {"slip": 0.2}, 200),
    "SuitePointMass4D-v0": (PointMassEnv, {}, 200),
    "SuitePointMass6D-v0": (PointMassEnv, {"dims": 3}, 300),
    "SuiteNoisyPointMass4D-v0": (PointMassEnv, {"thrust_noise": 0.5}, 200),
    "SuiteCompassPointMass4D-v0": (PointMassEnv, {"compass": True}, 200),
    # A wall across the middle, the goal above it, starts below it: the way round is to either side.
    "SuiteObstacle4D-v0": (PointMassEnv, {"goal": (0.0, 0.7), "obstacle": ((-0.6, 0.05), (0.6, 0.25)),
                                          "start_low": (-1.0, -1.0), "start_high": (1.0, -0.4)}, 300),
    "SuiteUnicycle3D-v0": (UnicycleEnv, {}, 200),
    "SuitePendulum2D-v0": (PendulumEnv, {}, 200),
}


def register_suite_envs() -> None:
    """Register the suite's own envs with Gymnasium (idempotent)."""
    for env_id, (cls, kwargs, limit) in SUITE_ENVS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=cls, kwargs=kwargs, max_episode_steps=limit)  # type: ignore[arg-type]

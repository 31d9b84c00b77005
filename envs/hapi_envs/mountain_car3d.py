"""The 3-D mountain car of Taylor, Kuhlmann and Stone (AAMAS 2008), with the paper's absorbing-goal reward."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from hapi_envs.core import TemplateEnv

#: Thrust (on x, on y) of each action: 0 coast, 1 west (x-), 2 east (x+), 3 south (y-), 4 north (y+).
ACTION_THRUSTS = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.float64)
COAST, WEST, EAST, SOUTH, NORTH = range(5)

#: The best plan found from (-0.5, -0.5, 0, 0), as (action, repeats): 164 steps, pumping the axes in turn every
#: half swing. Found by a beam search over the five actions (60,000 states kept per step, ranked by the energy still
#: missing on the axes short of the goal, states merged on a 0.01 x 0.001 grid): an upper bound on the optimum, not a
#: proof (keeping 2,000 / 20,000 / 60,000 states found 195 / 170 / 164 steps).
BEST_PLAN: tuple[tuple[int, int], ...] = (
    (SOUTH, 15), (WEST, 22), (NORTH, 1), (WEST, 1), (NORTH, 15), (EAST, 17), (SOUTH, 1), (EAST, 2), (SOUTH, 1),
    (EAST, 1), (SOUTH, 21), (WEST, 14), (NORTH, 14), (EAST, 16), (NORTH, 1), (COAST, 3), (EAST, 13), (NORTH, 1),
    (EAST, 1), (COAST, 4),
)
BEST_PLAN_STEPS = sum(repeats for _, repeats in BEST_PLAN)


@dataclass(frozen=True)
class MountainCar3DParams:
    """Constants of the 3-D mountain car; the defaults are the RL-Library ``MountainCar3D`` ones."""

    force: float = 0.001
    gravity: float = -0.0025
    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.5
    start_range: tuple[float, float] = (-0.6, -0.4)
    """Each start position is drawn from U[start_range] (independently for x and y); start velocities are 0."""
    step_reward: float = -1.0
    goal_reward: float = 100.0

    def __post_init__(self) -> None:
        low, high = self.start_range
        if not self.min_position <= low <= high <= self.max_position:  # NaN fails every comparison
            raise ValueError(f"start_range must satisfy {self.min_position} <= low <= high <= {self.max_position}, "
                             f"got {self.start_range!r}; pass e.g. start_range=(-0.6, -0.4), the default")

    @property
    def low(self) -> np.ndarray:
        """Return the lower state bound (x, y, x', y')."""
        return np.array([self.min_position, self.min_position, -self.max_speed, -self.max_speed])

    @property
    def high(self) -> np.ndarray:
        """Return the upper state bound (x, y, x', y')."""
        return np.array([self.max_position, self.max_position, self.max_speed, self.max_speed])


def mountain_car3d_transition(state: np.ndarray, action: np.ndarray, params: MountainCar3DParams) -> np.ndarray:
    """Return the next states (..., 4) float64 of states (..., 4) = (x, y, x', y') under actions (...) in 0..4.

    Per axis ``v' = bound(v + force * thrust + gravity * cos(3 p))``, ``p' = bound(p + v')`` (Sutton and Barto's
    order, as the RL-Library), then a velocity pointing into the wall the car stands at (``p' = -1.2`` with
    ``v' < 0`` or ``p' = 0.6`` with ``v' > 0``) is zeroed. The thrust of each action is :data:`ACTION_THRUSTS`.
    """
    state = np.asarray(state, dtype=np.float64)
    action = np.asarray(action)
    if np.any((action < 0) | (action >= len(ACTION_THRUSTS))) or not np.issubdtype(action.dtype, np.integer):
        raise ValueError(f"actions must be integers in 0..{len(ACTION_THRUSTS) - 1}, got {action!r}")
    positions, velocities = state[..., :2], state[..., 2:]
    acceleration = params.force * ACTION_THRUSTS[action] + params.gravity * np.cos(3.0 * positions)
    next_velocities = np.clip(velocities + acceleration, -params.max_speed, params.max_speed)
    next_positions = np.clip(positions + next_velocities, params.min_position, params.max_position)
    into_wall = ((next_positions <= params.min_position) & (next_velocities < 0.0)) | (
        (next_positions >= params.max_position) & (next_velocities > 0.0)
    )
    return np.concatenate([next_positions, np.where(into_wall, 0.0, next_velocities)], axis=-1)


def mountain_car3d_terminal(next_state: np.ndarray, params: MountainCar3DParams) -> np.ndarray:
    """Return True where both new positions reached the goal, x >= 0.5 and y >= 0.5 (shape ``(...)``)."""
    return np.all(np.asarray(next_state)[..., :2] >= params.goal_position, axis=-1)


def mountain_car3d_reward(next_state: np.ndarray, params: MountainCar3DParams) -> np.ndarray:
    """Return the absorbing-goal rewards of MountainCar-HAPI-v0's eq. (49): 100 on reaching the goal, else -1."""
    return np.where(mountain_car3d_terminal(next_state, params), params.goal_reward, params.step_reward)


def _axis_step(position: float, velocity: float, thrust: float, params: MountainCar3DParams) -> tuple[float, float]:
    """One axis of :func:`mountain_car3d_transition` in Python floats: the env's per-step path."""
    next_velocity = velocity + params.force * thrust + params.gravity * math.cos(3.0 * position)
    next_velocity = min(max(next_velocity, -params.max_speed), params.max_speed)
    next_position = min(max(position + next_velocity, params.min_position), params.max_position)
    into_wall = (next_position <= params.min_position and next_velocity < 0.0) or (
        next_position >= params.max_position and next_velocity > 0.0
    )
    return next_position, 0.0 if into_wall else next_velocity


def _top_view(state: np.ndarray, params: MountainCar3DParams, width: int, height: int) -> np.ndarray:
    """Return an (height, width, 3) uint8 top view: terrain shaded by ``sin(3x) + sin(3y)``, goal, car, velocity."""
    span = params.max_position - params.min_position
    xs = params.min_position + (np.arange(width) + 0.5) / width * span
    ys = params.max_position - (np.arange(height) + 0.5) / height * span  # row 0 is the north edge
    terrain = np.sin(3.0 * xs)[None, :] + np.sin(3.0 * ys)[:, None]  # in [-2, 2]
    shade = 0.6 + 0.1 * terrain + 0.05 * np.cos(8.0 * np.pi * terrain)  # height, with contour bands
    frame = shade[..., None] * np.array([222.0, 204.0, 170.0])
    goal = (xs[None, :] >= params.goal_position) & (ys[:, None] >= params.goal_position)
    frame[goal] = 0.5 * frame[goal] + 0.5 * np.array([120.0, 200.0, 90.0])

    def to_pixels(x: float, y: float) -> tuple[float, float]:
        return (x - params.min_position) / span * width, (params.max_position - y) / span * height

    col, row = to_pixels(float(state[0]), float(state[1]))
    # the velocity as a line of dots, 0.07 (the top speed) drawn as 1/8 of the picture
    tip_col = col + float(state[2]) / params.max_speed * width / 8.0
    tip_row = row - float(state[3]) / params.max_speed * height / 8.0
    for fraction in np.linspace(0.0, 1.0, 40):
        r = int(round(row + fraction * (tip_row - row)))
        c = int(round(col + fraction * (tip_col - col)))
        frame[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = (30.0, 30.0, 160.0)
    rows, cols = np.ogrid[:height, :width]
    frame[(rows + 0.5 - row) ** 2 + (cols + 0.5 - col) ** 2 <= 8.0**2] = (200.0, 30.0, 30.0)
    return np.clip(frame, 0.0, 255.0).astype(np.uint8)


class MountainCar3DEnv(TemplateEnv[np.ndarray]):
    """The 3-D mountain car (Taylor, Kuhlmann and Stone, AAMAS 2008; RL-Library ``MountainCar3D``).

    The car drives on the surface ``h = sin(3x) + sin(3y)``; each axis is the 1-D mountain car of Sutton and
    Barto (Gymnasium's ``MountainCar-v0``), and an action thrusts along one axis at most. The goal is the
    corner x >= 0.5 and y >= 0.5, so the car must pump energy into both axes, sharing one engine.

    ## Observation

    | Num | Observation    | Min   | Max  |
    |-----|----------------|-------|------|
    | 0   | x position     | -1.2  | 0.6  |
    | 1   | y position     | -1.2  | 0.6  |
    | 2   | x velocity x'  | -0.07 | 0.07 |
    | 3   | y velocity y'  | -0.07 | 0.07 |

    ## Actions

    ``Discrete(5)``: 0 = coast, 1 = west (thrust -1 on x), 2 = east (+1 on x), 3 = south (-1 on y),
    4 = north (+1 on y); the other axis coasts (thrust 0).

    ## Dynamics

    Per axis p in {x, y} with thrust a in {-1, 0, 1}: ``p_v' = bound[p_v + 0.001 a - 0.0025 cos(3 p)]``,
    ``p' = bound[p + p_v']`` (the new velocity moves the car), p in [-1.2, 0.6], velocities in [-0.07, 0.07].
    Both walls are inelastic: a velocity into the wall the car stands at is zeroed (p' = -1.2 and p_v' < 0, or
    p' = 0.6 and p_v' > 0). Past the crest p = pi/6 the road falls towards the east/north wall, so an axis that
    crossed it stays pinned at 0.6 while the other axis is worked on. ``mountain_car3d_transition`` is the same
    dynamics on arrays.

    ## Reward

    The paper's absorbing-goal reward, as MountainCar-HAPI-v0 (eq. 49): 100 on the step that reaches the goal,
    else -1.

    ## Start

    x and y drawn independently from U[-0.6, -0.4] (Gymnasium's 1-D start, per axis), velocities 0, through
    ``self.np_random``; ``reset(options={"state": [x, y, x', y']})`` starts elsewhere (a wrong shape, a
    non-finite or an out-of-bounds value raises ValueError).

    ## Episode end

    Terminated when the new positions reach the goal, x >= 0.5 and y >= 0.5 (``info["is_success"]``); truncated
    after 2000 steps (registered).

    The fewest steps from the standard start (-0.5, -0.5, 0, 0) lie between 102 and 164. 102 is a proven lower
    bound: it is the optimum of Gymnasium's MountainCar-v0 from (-0.5, 0), and the x axis of a 3-D trajectory is
    a MountainCar-v0 trajectory until x reaches the goal. 164 is the best plan found (:data:`BEST_PLAN`, by a
    beam search, not a proof), 1.6 times the 1-D optimum: one engine pumps two axes. A simple energy-pumping
    controller (thrust the unfinished axis moving fastest, along its motion) takes 236 steps from the standard
    start and 200 to 280 from U[-0.6, -0.4] starts (seeds 0-29). The 2000-step limit is about 12 times the best
    plan, near MountainCar-HAPI-v0's ratio (1000 for 86), leaving room for poor but working policies. It does not make
    random exploration succeed: a uniformly random policy reached the goal from none of 40 seeded starts within
    10,000 steps, so samples with the goal in them need directed exploration or starts spread over the state space
    (``reset(options={"state": ...})``).

    ## Follows the reference / chosen

    Follows the RL-Library ``MountainCar3D`` (Partalas, after Taylor's ``MountainCar3DSym``): the bounds, the
    five actions and their order, the per-axis update (velocity first, then position with the new velocity),
    the inelastic walls at both ends of each axis, the goal x >= 0.5 and y >= 0.5, the observation order.
    Chosen here: the reward (the reference gives -1 every step, goal step included; here 100 on the goal step,
    the paper's absorbing reward); the start (the reference's default is (-pi/6 + o, -pi/6 + o, 0, 0) with one
    offset o ~ U[-0.005, 0.005] drawn once per environment, its random mode x, y ~ U[-1.2, 0.4); here the valley
    bottom's neighbourhood U[-0.6, -0.4] per axis, redrawn every episode); the time limit (the reference ends
    the episode as terminal after a step cap; here truncation, as Gymnasium's time limits, so it bootstraps).

    ## Arguments

    ``start_range``: the (low, high) of the start positions (default (-0.6, -0.4)); ``render_mode``:
    ``"rgb_array"`` gives a (400, 400, 3) uint8 top view (numpy only): the terrain shaded by height, the goal
    corner in green, the car as a red disk with its velocity as a blue line. Registered as
    ``MountainCar3D-HAPI-v0``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}
    screen_size = (400, 400)

    def __init__(self, start_range: tuple[float, float] = (-0.6, -0.4), render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        try:
            low, high = (float(bound) for bound in start_range)
        except (TypeError, ValueError) as error:  # not two numbers
            raise TypeError(f"start_range must be two numbers (low, high), got {start_range!r}; pass e.g. "
                            "start_range=(-0.6, -0.4), the default") from error
        self.params = MountainCar3DParams(start_range=(low, high))
        self.render_mode = render_mode
        self.observation_space = spaces.Box(self.params.low.astype(np.float32), self.params.high.astype(np.float32))
        self.action_space = spaces.Discrete(len(ACTION_THRUSTS))
        self.state = np.array([-0.5, -0.5, 0.0, 0.0])

    def _initial(self) -> np.ndarray:
        low, high = self.params.start_range
        return np.concatenate([self.np_random.uniform(low, high, size=2), np.zeros(2)])

    def _parse_state(self, value: Any) -> np.ndarray:
        expected = f"options['state'] must be (x, y, x', y') within {self.params.low} and {self.params.high}"
        try:
            state = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{expected}, got {value!r}") from error
        if state.shape != (4,):
            raise ValueError(f"{expected}: shape (4,) expected, got shape {state.shape} from {value!r}")
        if not np.all(np.isfinite(state)):
            raise ValueError(f"{expected}: got a non-finite value in {value!r}")
        if np.any(state < self.params.low) or np.any(state > self.params.high):
            raise ValueError(f"{expected}: got {value!r}, out of bounds")
        return state

    def _transition(self, state: np.ndarray, action: int) -> np.ndarray:
        thrust_x, thrust_y = ACTION_THRUSTS[action]
        x, x_velocity = _axis_step(float(state[0]), float(state[2]), float(thrust_x), self.params)
        y, y_velocity = _axis_step(float(state[1]), float(state[3]), float(thrust_y), self.params)
        return np.array([x, y, x_velocity, y_velocity])

    def _reward(self, state: np.ndarray, action: int, next_state: np.ndarray) -> float:
        return self.params.goal_reward if self._terminal(next_state) else self.params.step_reward

    def _terminal(self, next_state: np.ndarray) -> bool:
        return bool(next_state[0] >= self.params.goal_position and next_state[1] >= self.params.goal_position)

    def _observation(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

    def render(self) -> np.ndarray | None:
        """Return the (400, 400, 3) uint8 top view of the car on ``h = sin(3x) + sin(3y)`` (north up)."""
        if self.render_mode is None:
            return None
        width, height = self.screen_size
        return _top_view(self.state, self.params, width, height)

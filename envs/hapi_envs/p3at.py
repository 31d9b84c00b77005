"""Path tracking with a P3-AT wheeled robot switching PD gains (the paper's Section IV-C), on highway-env's road geometry."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

try:
    import highway_env  # noqa: F401
except ImportError as error:  # the only env that needs it: an optional extra
    raise ImportError("the P3-AT tracker (P3ATTracker-HAPI-v0) is built on highway-env, which is not installed: "
                      "pip install 'sb3-hapi[p3at]' (or pip install highway-env)") from error
from highway_env.road.graphics import LaneGraphics, RoadObjectGraphics, WorldSurface
from highway_env.road.lane import AbstractLane, LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.utils import wrap_to_pi
from highway_env.vehicle.objects import RoadObject

from hapi_envs.core import TemplateEnv, check_level

START_MODES = ("random", "evaluation")


@dataclass(frozen=True)
class P3ATParams:
    """Constants of the robot, the PD gain set of eq. (51), the goal set (52) and the start distributions."""

    speed: float = 0.3
    """Constant forward speed v [m/s]."""
    control_period: float = 0.5
    """Time between two actions [s]; the command is held over it."""
    substeps: int = 5
    """Euler steps of the unicycle per control period (0.1 s, the P3-AT's 100 ms ARIA cycle)."""
    gains: tuple[tuple[float, float], ...] = ((1.0, 60.0), (3.0, 50.0), (5.0, 40.0))
    """The (kp, kd) of each action; omega_d in deg/s for e in m and de/dt in m/s."""
    max_turn_rate_deg: float = 40.0
    """Limit on the commanded turn rate [deg/s]."""
    path_y: float = 5.0
    y_bounds: tuple[float, float] = (-15.0, 25.0)
    """The observed workspace [m]; all gain switchings keep y within about [-1, 7.1] from the collection starts."""
    goal_lateral: float = 0.2
    goal_heading: float = 0.1
    command_noise: float = 1.0
    """Scales the execution noise below; 0 gives deterministic dynamics."""
    turn_rate_noise_deg: float = 2.0
    """Standard deviation of the executed turn-rate error [deg/s] at ``command_noise=1``."""
    speed_noise: float = 0.01
    """Standard deviation of the executed speed error [m/s] at ``command_noise=1``."""
    start_low: tuple[float, float, float] = (0.0, -1.0, -np.pi / 18)
    start_high: tuple[float, float, float] = (1.0, 6.0, 10 * np.pi / 18)
    evaluation_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    step_reward: float = -1.0
    goal_reward: float = 100.0


def pd_turn_rate(lateral: float, heading_error: float, action: int, params: P3ATParams) -> float:
    """Return the commanded turn rate [rad/s] of eq. (51), clipped to the rate limit.

    ``omega_d = kp e + kd de/dt`` with ``e = y_d - y = -lateral`` and ``de/dt = -v sin(heading_error)``,
    read in deg/s (the paper gives no units; in rad/s the gains are unstable at a 0.5 s control period).
    """
    kp, kd = params.gains[action]
    error, error_rate = -lateral, -params.speed * np.sin(heading_error)
    limit = np.deg2rad(params.max_turn_rate_deg)
    return float(np.clip(np.deg2rad(kp * error + kd * error_rate), -limit, limit))


def unicycle_step(pose: np.ndarray, speed: float, turn_rate: float, duration: float, substeps: int) -> np.ndarray:
    """Return the pose (x, y, theta) after ``duration`` seconds of constant speed and turn rate.

    Euler steps ``x += v cos(theta) dt, y += v sin(theta) dt, theta += omega dt``; theta wrapped to [-pi, pi).
    """
    x, y, theta = (float(c) for c in pose)
    dt = duration / substeps
    for _ in range(substeps):
        x, y, theta = x + speed * np.cos(theta) * dt, y + speed * np.sin(theta) * dt, theta + turn_rate * dt
    return np.array([x, y, wrap_to_pi(theta)])


def make_path(params: P3ATParams) -> StraightLane:
    """Return the desired path y = path_y as a highway-env lane whose border lines mark the goal band (52)."""
    return StraightLane(
        [-50.0, params.path_y],
        [500.0, params.path_y],
        width=2 * params.goal_lateral,
        line_types=(LineType.CONTINUOUS_LINE, LineType.CONTINUOUS_LINE),
        speed_limit=params.speed,
    )


class _RobotBody(RoadObject):
    """The P3-AT's footprint (0.51 m x 0.50 m), placed on the road for drawing."""

    LENGTH = 0.51
    WIDTH = 0.50

    def __init__(self, road: Road, position: Sequence[float] | np.ndarray, heading: float = 0.0, speed: float = 0.0) -> None:
        super().__init__(road, position, heading, speed)


class _BandGraphics(LaneGraphics):
    """Lane lines thin enough to show the 0.4 m goal band."""

    STRIPE_WIDTH = 0.06


class P3ATTrackerEnv(TemplateEnv[np.ndarray]):
    """Line tracking by a P3-AT robot that switches among three PD gain pairs (Section IV-C, Figs. 9-10).

    The desired path y = 5 m is a highway-env ``StraightLane`` in a ``Road``; errors are its
    ``local_coordinates`` and ``local_angle``, and ``rgb_array`` frames are drawn with highway-env's graphics.

    ## Observation (the paper's state)

    | Num | Observation        | Min  | Max |
    |-----|--------------------|------|-----|
    | 0   | y [m]              | -15  | 25  |
    | 1   | heading theta [rad]| -pi  | pi  |

    ``info["x"]`` holds the longitudinal position, ``info["tracking_error"]`` = |y - 5| after the step
    (so E_total is its sum over an episode).

    ## Actions

    ``Discrete(3)``: the PD gains (kp, kd) = (1, 60), (3, 50), (5, 40).

    ## Dynamics

    Eq. (51): ``omega_d = kp e + kd de/dt``, ``e = 5 - y``, ``de/dt = -v sin(theta)``, in deg/s, clipped
    to +-40 deg/s and held for the 0.5 s control period. Unicycle with v = 0.3 m/s, integrated in five
    0.1 s Euler steps. Execution noise (the paper adds random noise to the executed commands): the executed
    turn rate gets N(0, (2 deg/s * command_noise)^2), the executed speed N(0, (0.01 m/s * command_noise)^2),
    one draw per control period.

    With these units the fixed gains are overdamped, near critical and underdamped (linearised,
    ``e'' + (pi/180) v (kd e' + kp e) = 0``). Without noise from (0, 0, 0) they reach the goal set in
    (steps, E_total): (1, 60): 371, 572.5; (3, 50): 84, 157.6; (5, 40): 85, 122.3 (with ``command_noise=1``,
    mean +- sd over 100 seeds: 372 +- 63, 84 +- 9, 85 +- 5 steps). The best switching
    sequence (a breadth-first search) needs about 46 steps; the paper reports 48-55 for HAPI, 52-79 for API.

    ## Reward (eqs. 52-53)

    100 on entering |y - 5| < 0.2 and |theta| < 0.1 (absorbing), else -1.

    ## Start

    ``start="random"``: (x, y, theta) ~ U([0, 1] x [-1, 6] x [-pi/18, 10 pi/18]), the paper's collection
    distribution (a start may already lie in the goal set; the episode still runs until a step enters it).
    ``start="evaluation"``: (0, 0, 0). ``reset(options={"state": (x, y, theta)})`` starts anywhere.

    ## Episode end

    Terminated on entering the goal set (``info["is_success"]``). Truncated after 10 steps for
    ``P3ATTracker-HAPI-v0`` (collection, as the paper) and 400 for ``P3ATTrackerEval-HAPI-v0``
    (start (0, 0, 0), ``command_noise=0``), enough for the slowest fixed gain.

    ## Arguments

    ``start``: ``"random"`` or ``"evaluation"``; ``command_noise``: noise scale (1 = the levels above,
    0 = deterministic); ``render_mode``: ``"rgb_array"``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 2}
    screen_size = (600, 300)
    pixels_per_metre = 30.0

    def __init__(self, start: str = "random", command_noise: float = 1.0, render_mode: str | None = None) -> None:
        if start not in START_MODES:
            raise ValueError(f"start must be one of {START_MODES}, got {start!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        command_noise = check_level("command_noise", command_noise, hint="pass a scale of the execution noise: 1 for "
                                    "the documented levels, 0 for deterministic dynamics")
        self.params = P3ATParams(command_noise=command_noise)
        self.start = start
        self.render_mode = render_mode
        self.observation_space = spaces.Box(
            np.array([self.params.y_bounds[0], -np.pi], dtype=np.float32),
            np.array([self.params.y_bounds[1], np.pi], dtype=np.float32),
        )
        self.action_space = spaces.Discrete(len(self.params.gains))
        network = RoadNetwork()
        self.path: AbstractLane = make_path(self.params)
        network.add_lane("start", "end", self.path)
        # a fixed RandomState: the road holds no traffic, so it is never drawn from
        self.road = Road(network=network, np_random=np.random.RandomState(0))
        self.state = np.array(self.params.evaluation_start, dtype=np.float64)
        self.trajectory: list[np.ndarray] = []

    def path_errors(self, pose: np.ndarray) -> tuple[float, float]:
        """Return (lateral offset from the path [m], heading relative to the path [rad]) of a pose."""
        longitudinal, lateral = self.path.local_coordinates(pose[:2])
        return lateral, float(self.path.local_angle(float(pose[2]), longitudinal))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        observation, info = super().reset(seed=seed, options=options)
        self.trajectory = [self.state[:2].copy()]
        return observation, info

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        result = super().step(action)
        self.trajectory.append(self.state[:2].copy())
        return result

    def _initial(self) -> np.ndarray:
        if self.start == "evaluation":
            return np.array(self.params.evaluation_start, dtype=np.float64)
        return self.np_random.uniform(self.params.start_low, self.params.start_high)

    def _parse_state(self, value: Any) -> np.ndarray:
        low, high = self.params.y_bounds
        expected = (f"options['state'] must be (x, y, theta), 3 finite numbers with y in [{low}, {high}], got {value!r}; "
                    "pass e.g. reset(options={'state': [0.0, 0.0, 0.0]})")
        try:
            state = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError, OverflowError) as error:  # strings, nested lists, huge integers
            raise ValueError(expected) from error
        if state.shape != (3,) or not np.all(np.isfinite(state)) or not low <= state[1] <= high:
            raise ValueError(expected)
        state[2] = wrap_to_pi(state[2])
        return state

    def _transition(self, state: np.ndarray, action: int) -> np.ndarray:
        lateral, heading_error = self.path_errors(state)
        turn_rate, speed = pd_turn_rate(lateral, heading_error, action, self.params), self.params.speed
        if self.params.command_noise > 0:
            noise = self.params.command_noise * self.np_random.normal(size=2)
            turn_rate += np.deg2rad(self.params.turn_rate_noise_deg) * noise[0]
            speed += self.params.speed_noise * noise[1]
        return unicycle_step(state, speed, turn_rate, self.params.control_period, self.params.substeps)

    def _reward(self, state: np.ndarray, action: int, next_state: np.ndarray) -> float:
        return self.params.goal_reward if self._terminal(next_state) else self.params.step_reward

    def _terminal(self, next_state: np.ndarray) -> bool:
        lateral, heading_error = self.path_errors(next_state)
        return abs(lateral) < self.params.goal_lateral and abs(heading_error) < self.params.goal_heading

    def _observation(self, state: np.ndarray) -> np.ndarray:
        return state[1:].astype(np.float32)

    def _info(self, state: np.ndarray, terminated: bool) -> dict[str, Any]:
        lateral, _ = self.path_errors(state)
        return {**super()._info(state, terminated), "tracking_error": abs(lateral), "x": float(state[0])}

    def render(self) -> np.ndarray | None:
        """Return an (H, W, 3) uint8 frame, y up: the goal band, the trajectory so far and the robot."""
        if self.render_mode is None:
            return None
        import pygame  # highway-env draws with pygame; plain Surfaces need no display

        size = self.screen_size
        surface = WorldSurface(size, 0, pygame.Surface(size))
        surface.scaling = self.pixels_per_metre
        surface.centering_position = [0.3, 0.5]
        surface.move_display_window_to(np.array([self.state[0], self.params.path_y - 2.5]))
        surface.fill(surface.GREY)
        for lane in self.road.network.lanes_list():
            _BandGraphics.display(lane, surface)
        if len(self.trajectory) > 1:
            pygame.draw.lines(surface, surface.GREEN, False, [surface.vec2pix(p) for p in self.trajectory], 2)
        robot = _RobotBody(self.road, self.state[:2], float(self.state[2]))
        RoadObjectGraphics.display(robot, surface, offscreen=True)
        nose = self.state[:2] + 0.4 * np.array([np.cos(self.state[2]), np.sin(self.state[2])])
        pygame.draw.line(surface, surface.BLACK, surface.vec2pix(self.state[:2]), surface.vec2pix(nose), 2)
        # highway-env draws with y pointing down the screen; flip so that y and theta read as in the paper
        frame = np.moveaxis(pygame.surfarray.array3d(surface), 0, 1)
        return np.ascontiguousarray(frame[::-1]).astype(np.uint8)

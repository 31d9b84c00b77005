"""The mountain car of the paper's Section IV-B (eqs. 48-49) with its five dynamics models (Table I footnote)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from hapi_envs.core import TemplateEnv, check_level

POSITION_UPDATES = ("old_velocity", "new_velocity")
#: "inelastic" (default): only a velocity into the wall is stopped, so a car resting against it can drive away
#: (Sutton and Barto's rule, from whom the paper's sentence comes: with their new-velocity position update, "v is reset
#: when p reaches the left bound" stops only a car moving left); "reset": v' = 0 whenever p' lies on the left bound
#: (the sentence read literally: with the printed old-velocity update a car at rest against the wall never leaves it).
LEFT_WALLS = ("inelastic", "reset")

MOUNTAIN_CAR_NOISE: dict[str, tuple[str, str, float]] = {
    # name: (perturbed term, distribution, paper's level: uniform half-width or Gaussian standard deviation)
    "gravity_uniform": ("gravity", "uniform", 0.0005),  # Model 2: g + U[-0.0005, 0.0005]
    "gravity_gaussian": ("gravity", "gaussian", 0.00025),  # Model 3: g + N(0, 0.00025)
    "action_uniform": ("action", "uniform", 0.2),  # Model 4: a + U[-0.2, 0.2]
    "action_gaussian": ("action", "gaussian", 0.1),  # Model 5: a + N(0, 0.1)
}


@dataclass(frozen=True)
class MountainCarParams:
    """Constants of eq. (48)-(49) and the dynamics model; the defaults are the paper's Model 1."""

    force: float = 0.001
    gravity: float = -0.0025
    min_position: float = -1.5
    max_position: float = 0.5
    max_speed: float = 0.07
    goal_position: float = 0.45
    start: tuple[float, float] = (-0.5, 0.0)
    position_update: str = "old_velocity"
    left_wall: str = "inelastic"
    noise: str | None = None
    noise_level: float | None = None
    """Overrides the paper's level of ``noise`` (uniform half-width or Gaussian standard deviation)."""
    step_reward: float = -1.0
    goal_reward: float = 100.0

    def __post_init__(self) -> None:
        if self.position_update not in POSITION_UPDATES:
            raise ValueError(f"position_update must be one of {POSITION_UPDATES}, got {self.position_update!r}")
        if self.left_wall not in LEFT_WALLS:
            raise ValueError(f"left_wall must be one of {LEFT_WALLS}, got {self.left_wall!r}")
        if self.noise is not None and self.noise not in MOUNTAIN_CAR_NOISE:
            raise ValueError(f"noise must be None or one of {sorted(MOUNTAIN_CAR_NOISE)}, got {self.noise!r}")
        if self.noise_level is not None:
            if self.noise is None:
                raise ValueError(f"noise_level={self.noise_level!r} needs a noise model: pass noise= one of "
                                 f"{sorted(MOUNTAIN_CAR_NOISE)} (or a noisy id such as MountainCarActionGaussian-HAPI-v0), "
                                 "or drop noise_level")
            _, distribution, paper_level = MOUNTAIN_CAR_NOISE[self.noise]
            what = "half-width" if distribution == "uniform" else "standard deviation"
            object.__setattr__(self, "noise_level", check_level(
                "noise_level", self.noise_level, hint=f"pass the noise's {what}, e.g. the paper's {paper_level:g}, or "
                "None for it"))

    @property
    def low(self) -> np.ndarray:
        """Return the lower state bound (position, velocity)."""
        return np.array([self.min_position, -self.max_speed])

    @property
    def high(self) -> np.ndarray:
        """Return the upper state bound (position, velocity)."""
        return np.array([self.max_position, self.max_speed])


def mountain_car_transition(
    position: np.ndarray,
    velocity: np.ndarray,
    action: np.ndarray,
    params: MountainCarParams,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the next (position, velocity) of eq. (48), float64 arrays of the broadcast shape.

    ``v' = bound(v + force * a + g * cos(3 p))`` with ``a = -1`` for action 0 and ``+1`` for action 1, then
    ``p' = bound(p + v)`` (the paper as printed, ``position_update="old_velocity"``) or ``p' = bound(p + v')``
    (Sutton and Barto, ``"new_velocity"``); ``v'`` is reset to 0 when ``p'`` hits the left bound (``left_wall``:
    ``"reset"`` always, ``"inelastic"`` only when ``v' < 0``, see :data:`LEFT_WALLS`). A noisy model
    perturbs ``g`` or ``a`` with a fresh draw per transition.

    :param position: positions, any shape
    :param velocity: velocities, same shape
    :param action: 0 or 1, broadcastable
    :param rng: required when ``params.noise`` is set
    """
    position = np.asarray(position, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    thrust = 2.0 * np.asarray(action, dtype=np.float64) - 1.0
    gravity: float | np.ndarray = params.gravity
    if params.noise is not None:
        term, draw = _noise_draw(params, rng, np.broadcast_shapes(position.shape, velocity.shape, thrust.shape))
        if term == "gravity":
            gravity = gravity + draw
        else:
            thrust = thrust + draw
    acceleration = params.force * thrust + gravity * np.cos(3.0 * position)
    next_velocity = np.clip(velocity + acceleration, -params.max_speed, params.max_speed)
    drive = velocity if params.position_update == "old_velocity" else next_velocity
    next_position = np.clip(position + drive, params.min_position, params.max_position)
    at_wall = next_position <= params.min_position
    if params.left_wall == "inelastic":
        at_wall &= next_velocity < 0.0
    next_velocity = np.where(at_wall, 0.0, next_velocity)
    return next_position, next_velocity


def _noise_draw(params: MountainCarParams, rng: np.random.Generator | None, shape: tuple[int, ...]) -> tuple[str, Any]:
    """The perturbed term (``"gravity"`` or ``"action"``) of a noisy model and one fresh draw of the given shape."""
    if rng is None:
        raise ValueError(f"the noisy model {params.noise!r} needs an rng")
    term, distribution, paper_level = MOUNTAIN_CAR_NOISE[str(params.noise)]
    level = paper_level if params.noise_level is None else params.noise_level
    return term, rng.uniform(-level, level, shape) if distribution == "uniform" else rng.normal(0.0, level, shape)


def _scalar_transition(position: float, velocity: float, action: int, params: MountainCarParams,
                       rng: np.random.Generator | None) -> tuple[float, float]:
    """:func:`mountain_car_transition` for one state in Python floats: the env's per-step path (a few
    microseconds instead of twenty numpy scalar operations); the same draws from ``rng``."""
    thrust, gravity = 2.0 * action - 1.0, params.gravity
    if params.noise is not None:
        term, draw = _noise_draw(params, rng, ())
        if term == "gravity":
            gravity += float(draw)
        else:
            thrust += float(draw)
    next_velocity = min(max(velocity + params.force * thrust + gravity * math.cos(3.0 * position), -params.max_speed),
                        params.max_speed)
    drive = velocity if params.position_update == "old_velocity" else next_velocity
    next_position = min(max(position + drive, params.min_position), params.max_position)
    at_wall = next_position <= params.min_position and (params.left_wall == "reset" or next_velocity < 0.0)
    return next_position, 0.0 if at_wall else next_velocity


def mountain_car_terminal(next_position: np.ndarray, params: MountainCarParams) -> np.ndarray:
    """Return True where the car reached the goal ``p' >= 0.45``."""
    return np.asarray(next_position) >= params.goal_position


def mountain_car_reward(next_position: np.ndarray, params: MountainCarParams) -> np.ndarray:
    """Return the rewards of eq. (49): 100 where ``p' >= p*``, else -1 (float64)."""
    return np.where(mountain_car_terminal(next_position, params), params.goal_reward, params.step_reward)


def mountain_car_step(
    position: np.ndarray,
    velocity: np.ndarray,
    action: np.ndarray,
    params: MountainCarParams,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(next_position, next_velocity, reward, terminated)`` for arrays of states and actions.

    Vectorised eqs. (48)-(49), e.g. to draw 10^6 one-step transitions from uniformly sampled states.
    """
    next_position, next_velocity = mountain_car_transition(position, velocity, action, params, rng)
    return (
        next_position,
        next_velocity,
        mountain_car_reward(next_position, params),
        mountain_car_terminal(next_position, params),
    )


def _start_state_problem(value: Any, params: MountainCarParams) -> str:
    """Return what is wrong with ``value`` as a start state ``(p, v)``, or ``""`` if nothing is."""
    if isinstance(value, str | bytes):
        return f"it is a {type(value).__name__}, not 2 numbers"
    given = np.asarray(value, dtype=object).reshape(-1)  # dtype=object: strings are inspected, not converted
    if given.size != 2:
        return f"it holds {given.size} value{'s' if given.size != 1 else ''}, not 2 numbers"
    if not all(isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool | np.bool_) for x in given):
        return f"its values are {[type(x).__name__ for x in given]}, not numbers"
    try:
        state = given.astype(np.float64)
    except OverflowError:  # a Python integer beyond float64
        return "it lies outside the bounds"
    if not np.all(np.isfinite(state)):
        return "it is not finite"
    # The observation space holds the bounds in float32: a state read off an observation may exceed them by that rounding.
    low = np.minimum(params.low, params.low.astype(np.float32).astype(np.float64))
    high = np.maximum(params.high, params.high.astype(np.float32).astype(np.float64))
    if np.any(state < low) or np.any(state > high):
        return "it lies outside the bounds"
    return ""


class MountainCarEnv(TemplateEnv[np.ndarray]):
    """Mountain car of Section IV-B (Fig. 6), the paper's five dynamics models in one class.

    ## Observation

    | Num | Observation  | Min   | Max  |
    |-----|--------------|-------|------|
    | 0   | position p   | -1.5  | 0.5  |
    | 1   | velocity v   | -0.07 | 0.07 |

    ## Actions

    ``Discrete(2)``: 0 = full throttle reverse (a = -1), 1 = full throttle forward (a = +1).

    ## Dynamics (eq. 48)

    ``v' = bound[v + 0.001 a + g cos(3 p)]``, ``p' = bound[p + v]`` with g = -0.0025, p in [-1.5, 0.5],
    v in [-0.07, 0.07]; v' = 0 when p' hits -1.5. The road height is ``h = sin(3 p)``. Eq. (48) uses the
    old velocity in the position update; ``position_update="new_velocity"`` gives Sutton and Barto's
    ``p' = bound[p + v']``. From (-0.5, 0) the fewest steps to the goal are 86 (left 32 to 37 steps, then
    right) as printed and 100 (e.g. right 14, left 38, right 48) with the new velocity.

    Noise models (Table I footnote), one draw per step: Model 2 ``"gravity_uniform"`` g + U[-0.0005, 0.0005];
    Model 3 ``"gravity_gaussian"`` g + N(0, 0.00025); Model 4 ``"action_uniform"`` a + U[-0.2, 0.2];
    Model 5 ``"action_gaussian"`` a + N(0, 0.1).

    ## Reward (eq. 49)

    100 when ``p' >= 0.45``, else -1.

    ## Start

    (-0.5, 0), deterministic as in the paper; ``reset(options={"state": [p, v]})`` starts elsewhere (2 finite
    numbers within the bounds; anything else is a ``ValueError`` saying what was wrong).

    ## Episode end

    Terminated when ``p' >= 0.45`` (``info["is_success"]``); truncated after 1000 steps (registered).

    ## Arguments

    ``noise``: None (Model 1) or a key of ``MOUNTAIN_CAR_NOISE``; ``noise_level`` overrides its level;
    ``position_update``: ``"old_velocity"`` (default) or ``"new_velocity"``; ``left_wall``: ``"inelastic"`` (default:
    only a velocity into the wall is stopped) or ``"reset"`` (the paper's sentence read literally: with the old-velocity
    update a car resting against the left wall stays there for good); ``render_mode``: ``"rgb_array"``.
    Registered as ``MountainCar-HAPI-v0`` and ``MountainCar{GravityUniform,GravityGaussian,ActionUniform,
    ActionGaussian}-HAPI-v0``. ``mountain_car_step`` is the same dynamics on arrays.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}
    screen_size = (600, 400)

    def __init__(
        self,
        noise: str | None = None,
        position_update: str = "old_velocity",
        noise_level: float | None = None,
        render_mode: str | None = None,
        left_wall: str = "inelastic",
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.params = MountainCarParams(noise=noise, position_update=position_update, noise_level=noise_level,
                                        left_wall=left_wall)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(self.params.low.astype(np.float32), self.params.high.astype(np.float32))
        self.action_space = spaces.Discrete(2)
        self.state = np.array(self.params.start, dtype=np.float64)

    def _initial(self) -> np.ndarray:
        return np.array(self.params.start, dtype=np.float64)

    def _parse_state(self, value: Any) -> np.ndarray:
        problem = _start_state_problem(value, self.params)
        if problem:
            low, high = self.params.low.tolist(), self.params.high.tolist()
            raise ValueError(f"options['state'] must be (position, velocity), 2 finite numbers within {low} and {high}, "
                             f"got {value!r}: {problem}; pass e.g. reset(options={{'state': {list(self.params.start)}}})")
        return np.asarray(value, dtype=np.float64).reshape(-1)

    def _transition(self, state: np.ndarray, action: int) -> np.ndarray:
        position, velocity = _scalar_transition(float(state[0]), float(state[1]), action, self.params, self.np_random)
        return np.array([position, velocity])

    def _reward(self, state: np.ndarray, action: int, next_state: np.ndarray) -> float:
        return self.params.goal_reward if self._terminal(next_state) else self.params.step_reward

    def _terminal(self, next_state: np.ndarray) -> bool:
        return bool(next_state[0] >= self.params.goal_position)

    def _observation(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

    def render(self) -> np.ndarray | None:
        """Return an (H, W, 3) uint8 picture of the hill ``h = sin(3p)``, the car and the goal flag."""
        if self.render_mode is None:
            return None
        try:
            import pygame  # only rendering needs it; plain Surfaces work without a display
        except ImportError as error:
            raise ImportError("rendering MountainCar-HAPI-v0 needs pygame: pip install 'sb3-hapi[render]' "
                              "(or pip install pygame)") from error

        width, height = self.screen_size
        p = self.params
        ground, hill_scale = 40.0, 140.0  # pixels below the valley floor, pixels per unit of height

        def to_pixels(position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x = (position - p.min_position) / (p.max_position - p.min_position) * width
            return x, ground + (np.sin(3.0 * position) + 1.0) * hill_scale

        surface = pygame.Surface((width, height))
        surface.fill((255, 255, 255))
        xs, ys = to_pixels(np.linspace(p.min_position, p.max_position, 200))
        hill = list(zip(xs.tolist(), ys.tolist(), strict=True))
        pygame.draw.polygon(surface, (222, 204, 170), [(0.0, 0.0), *hill, (float(width), 0.0)])
        pygame.draw.aalines(surface, (0, 0, 0), False, hill)

        # the goal flag, drawn y-up (the surface is flipped at the end)
        flag_x, flag_y = (float(c) for c in to_pixels(np.array(p.goal_position)))
        pygame.draw.line(surface, (0, 0, 0), (flag_x, flag_y), (flag_x, flag_y + 50.0), 2)
        pennant = [(flag_x, flag_y + 50.0), (flag_x, flag_y + 40.0), (flag_x + 25.0, flag_y + 45.0)]
        pygame.draw.polygon(surface, (204, 204, 0), pennant)

        # the car, tilted with the road slope dh/dp = 3 cos(3p) in pixel units
        car_x, car_y = (float(c) for c in to_pixels(np.array(self.state[0])))
        slope = 3.0 * np.cos(3.0 * self.state[0]) * hill_scale / width * (p.max_position - p.min_position)
        angle = float(np.arctan(slope))
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        clearance = 8.0
        body = np.array([[-20.0, 0.0], [-20.0, 18.0], [20.0, 18.0], [20.0, 0.0]]) + [0.0, clearance]
        corners = body @ rotation.T + [car_x, car_y]
        pygame.draw.polygon(surface, (0, 0, 0), [tuple(c) for c in corners.tolist()])
        for wheel in (np.array([[-10.0, clearance]]), np.array([[10.0, clearance]])):
            centre = (wheel @ rotation.T + [car_x, car_y])[0]
            pygame.draw.circle(surface, (128, 128, 128), (float(centre[0]), float(centre[1])), 7)

        surface = pygame.transform.flip(surface, False, True)
        return np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2)).astype(np.uint8)

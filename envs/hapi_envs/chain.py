"""The 201-state chain MDP of the paper's Section IV-A, deterministic or with slip."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from hapi_envs.core import TemplateEnv, Transitions, check_level

CHAIN_HALF_LENGTH = 100
"""States are the integers -100..100; state 0 is absorbing."""

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class ChainParams:
    """Constants of the chain: slip probability and rewards (Section IV-A)."""

    slip: float = 0.0
    step_reward: float = -1.0
    goal_reward: float = 100.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "slip", check_level("slip", self.slip, 1.0, hint="pass the probability that a move is "
                                                     "reversed, e.g. 0.1 (StochasticChain-HAPI-v0), or 0"))


def chain_states() -> np.ndarray:
    """Return the 200 non-absorbing states -100..-1, 1..100 as an int64 array of shape (200,)."""
    states = np.arange(-CHAIN_HALF_LENGTH, CHAIN_HALF_LENGTH + 1, dtype=np.int64)
    return states[states != 0]


def chain_next_states(
    states: np.ndarray, actions: np.ndarray, params: ChainParams, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Return the next states, same shape as ``states``.

    The move is ``-1`` for action 0 (left) and ``+1`` for action 1 (right); with probability ``params.slip``
    it is reversed. A move beyond -100 or 100 stays in place (the paper: "or go to itself for state -100").

    :param states: integer states, any shape
    :param actions: 0 or 1, broadcastable to ``states``
    :param rng: required when ``params.slip > 0``
    """
    states = np.asarray(states, dtype=np.int64)
    moves = np.where(np.asarray(actions) == RIGHT, 1, -1)
    if params.slip > 0.0:
        if rng is None:
            raise ValueError("the stochastic chain (slip > 0) needs an rng")
        moves = np.where(rng.random(np.broadcast_shapes(states.shape, moves.shape)) < params.slip, -moves, moves)
    return np.clip(states + moves, -CHAIN_HALF_LENGTH, CHAIN_HALF_LENGTH)


def chain_terminal(next_states: np.ndarray) -> np.ndarray:
    """Return True where the next state is the absorbing state 0."""
    return np.asarray(next_states) == 0


def chain_rewards(next_states: np.ndarray, params: ChainParams) -> np.ndarray:
    """Return the rewards, float64 array: ``goal_reward`` on entering 0, else ``step_reward``."""
    return np.where(chain_terminal(next_states), params.goal_reward, params.step_reward)


def chain_optimal_actions(states: np.ndarray | None = None) -> np.ndarray:
    """Return the optimal action for each state: 1 (right) for negative states, 0 (left) for positive ones.

    :param states: any shape, defaults to ``chain_states()``; the result has the same shape (0 for state 0)
    """
    states = chain_states() if states is None else np.asarray(states)
    return np.where(states < 0, RIGHT, LEFT).astype(np.int64)


def _samples(states: np.ndarray, actions: np.ndarray, params: ChainParams, rng: np.random.Generator | None) -> Transitions:
    next_states = chain_next_states(states, actions, params, rng)
    return Transitions(
        obs=states.astype(np.float32)[:, None],
        actions=actions.astype(np.int64),
        rewards=chain_rewards(next_states, params).astype(np.float32),
        next_obs=next_states.astype(np.float32)[:, None],
        terminated=chain_terminal(next_states),
    )


def chain_transitions(slip: float = 0.0, rng: np.random.Generator | None = None) -> Transitions:
    """Return every state-action pair once: 400 samples, as the paper's deterministic chain data.

    Rows are ordered by state (-100..-1, 1..100), then action (0, 1). With ``slip > 0`` each pair's outcome
    is drawn once from ``rng``.
    """
    states = np.repeat(chain_states(), 2)
    actions = np.tile(np.array([LEFT, RIGHT], dtype=np.int64), states.size // 2)
    return _samples(states, actions, ChainParams(slip=slip), rng)


def chain_uniform_samples(n: int, slip: float, rng: np.random.Generator) -> Transitions:
    """Return ``n`` samples with state uniform over the 200 non-absorbing states and action uniform over {0, 1}.

    The paper collects 10,000 such samples on the stochastic chain (``slip=0.1``).
    """
    states = rng.choice(chain_states(), size=n)
    actions = rng.integers(0, 2, size=n)
    return _samples(states, actions, ChainParams(slip=slip), rng)


def _start_state_problem(value: Any) -> str:
    """Return what is wrong with ``value`` as a start state of the chain, or ``""`` if nothing is."""
    if isinstance(value, str | bytes):
        return f"it is a {type(value).__name__}, not an integer"
    given = np.asarray(value, dtype=object)  # dtype=object: a ragged list or a string inside is inspected, not converted
    if given.size != 1:
        return f"it holds {given.size} values, not one"
    item: Any = given.item()
    if isinstance(item, bool | np.bool_) or not isinstance(item, int | float | np.integer | np.floating):
        return f"it is a {type(item).__name__}, not an integer"
    if isinstance(item, float | np.floating) and not np.isfinite(item):
        return "it is not finite"
    if item != int(item):
        return "it is not an integer"
    if item == 0:
        return "0 is the absorbing goal, so the start must be non-zero"
    if abs(int(item)) > CHAIN_HALF_LENGTH:
        return f"it lies outside [-{CHAIN_HALF_LENGTH}, {CHAIN_HALF_LENGTH}]"
    return ""


class ChainEnv(TemplateEnv[int]):
    """Chain MDP of Section IV-A (Fig. 4): 201 states, the middle one absorbing.

    ## Observation

    | Num | Observation      | Min  | Max |
    |-----|------------------|------|-----|
    | 0   | state index x    | -100 | 100 |

    A float32 array of shape (1,) holding the integer state.

    ## Actions

    ``Discrete(2)``: 0 = go left (x - 1), 1 = go right (x + 1).

    ## Dynamics

    The intended move happens with probability ``1 - slip``, the opposite one with probability ``slip``
    (``StochasticChain-HAPI-v0``: 0.9 / 0.1). A move beyond -100 or 100 stays in place.

    ## Reward

    100 on entering state 0, -1 otherwise.

    ## Start

    Uniform over the 200 non-absorbing states; ``reset(options={"state": k})`` starts at integer ``k != 0``
    (a number or a one-element array, such as an observation; anything else is a ``ValueError`` saying what was wrong).

    ## Episode end

    Terminated on entering state 0. Truncated after 200 steps (registered time limit): the farthest
    state is 100 optimal steps away, so 200 leaves room for a detour.

    ## Arguments

    ``slip``: probability of the reversed move (0 for ``Chain-HAPI-v0``, 0.1 for ``StochasticChain-HAPI-v0``).

    The optimal policy is right for x < 0 and left for x > 0 (``chain_optimal_actions``); the paper's sample
    sets are ``chain_transitions()`` (400 samples) and ``chain_uniform_samples(10_000, 0.1, rng)``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}
    screen_size = (2 * CHAIN_HALF_LENGTH + 1, 20)  # (width, height) of render(): one pixel column per state

    def __init__(self, slip: float = 0.0, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.params = ChainParams(slip=slip)
        self.render_mode = render_mode
        bound = float(CHAIN_HALF_LENGTH)
        self.observation_space = spaces.Box(-bound, bound, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        self.state = int(chain_states()[0])

    def _initial(self) -> int:
        return int(self.np_random.choice(chain_states()))

    def render(self) -> np.ndarray | None:
        """Return a (20, 201, 3) uint8 strip of the chain: the goal state 0 green, the current state red."""
        if self.render_mode is None:
            return None
        width, height = self.screen_size
        image = np.full((height, width, 3), 255, dtype=np.uint8)
        image[:, CHAIN_HALF_LENGTH] = (0, 160, 0)
        image[:, self.state + CHAIN_HALF_LENGTH] = (200, 0, 0)
        return image

    def _parse_state(self, value: Any) -> int:
        problem = _start_state_problem(value)
        if problem:
            raise ValueError(f"options['state'] must be a non-zero integer in [-{CHAIN_HALF_LENGTH}, {CHAIN_HALF_LENGTH}] "
                             f"(a number or a one-element array), got {value!r}: {problem}; pass e.g. "
                             "reset(options={'state': -50})")
        return int(np.asarray(value).item())

    def _transition(self, state: int, action: int) -> int:
        return int(chain_next_states(np.array(state), np.array(action), self.params, self.np_random))

    def _reward(self, state: int, action: int, next_state: int) -> float:
        return float(chain_rewards(np.array(next_state), self.params))

    def _terminal(self, next_state: int) -> bool:
        return bool(chain_terminal(np.array(next_state)))

    def _observation(self, state: int) -> np.ndarray:
        return np.array([state], dtype=np.float32)

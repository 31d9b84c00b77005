"""Where the comparison evaluates a policy: the task's start distribution, its known optima, near-optimality."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.experiments.zoo import register

__all__ = ["MOUNTAIN_CAR_GRID", "OPTIMA_COMMAND", "REFERENCE_MEAN_OPTIMUM", "Start", "evaluate_starts", "evaluation_starts",
           "is_near_optimal", "make_eval_env", "near_optimal_reference", "rollout_summary"]

#: Tasks whose evaluation start lives in another registered env.
EVAL_ENVS: dict[str, str] = {"P3ATTracker-HAPI-v0": "P3ATTrackerEval-HAPI-v0"}
#: Keyword arguments that give an evaluation env the task's start distribution (``--starts``).
RANDOM_START_KWARGS: dict[str, dict[str, Any]] = {"P3ATTrackerEval-HAPI-v0": {"start": "random"}}
#: The command whose output, ``docs/results/mountain_car_optima.md``, holds the optima below: a breadth-first search
#: over the environments' own dynamics (``hapi_envs.mountain_car_transition``; Gymnasium's equations for
#: MountainCar-v0), merging the states of one level that share a cell of a 1800 x 1400 grid. Each number is the length
#: of a plan the search found, so an upper bound on the optimum; on a grid twice as fine the search finds the same
#: steps (``docs/results/mountain_car_optima_two_resolutions.md``). ``tests/test_goal_tasks.py`` checks the constants
#: against the file and reruns the search from one start.
OPTIMA_COMMAND = "python -m benchmarks.suite.optima --resolutions 1800x1400 --v0-starts 51"
#: MountainCar-HAPI-v0's 21 grid starts: (p0, fewest steps to the goal from (p0, 0)), by :data:`OPTIMA_COMMAND`.
MOUNTAIN_CAR_GRID: tuple[tuple[float, int], ...] = tuple(zip(
    [round(-0.6 + 0.01 * i, 2) for i in range(21)],
    (98, 98, 97, 97, 97, 96, 96, 95, 92, 88, 86, 84, 82, 81, 80, 79, 78, 77, 77, 76, 75), strict=True))
#: Fewest steps averaged over a task's own start distribution, where only the mean is known: MountainCar-v0's
#: ``p0 ~ U[-0.6, -0.4]``, over 51 evenly spaced starts, by :data:`OPTIMA_COMMAND`.
REFERENCE_MEAN_OPTIMUM: dict[str, float] = {"MountainCar-v0": 97.55}
MOUNTAIN_CAR_ENTRY = "hapi_envs.mountain_car:MountainCarEnv"
START_SEED = 10_000
NEAR_OPTIMAL_FACTOR = 1.1
SUCCESS_TARGET = 0.9


# ------------------------------------------------------------------------------------ start distributions
@dataclass(frozen=True)
class Start:
    """One evaluation start: ``reset(seed=seed, options={"state": state})`` (no options when ``state`` is None)."""

    seed: int
    state: tuple[float, ...] | None = None
    optimum: float | None = None
    """Optimal steps to the goal from this start, where known."""

    @property
    def options(self) -> dict[str, Any] | None:
        return None if self.state is None else {"state": list(self.state)}


def evaluation_starts(env_id: str, n: int, seed: int = START_SEED) -> list[Start]:
    """``n`` starts of ``env_id``'s start distribution (see the module docstring, ``--starts``)."""
    if n < 1:
        raise ValueError(f"the number of starts must be >= 1, got {n}")
    register()
    if gym.spec(env_id).entry_point != MOUNTAIN_CAR_ENTRY:
        return [Start(seed + i) for i in range(n)]  # the env's own reset distribution
    if n == len(MOUNTAIN_CAR_GRID):
        known = env_id == "MountainCar-HAPI-v0"  # the optima are for Model 1's deterministic dynamics
        return [Start(seed + i, (p, 0.0), float(opt) if known else None) for i, (p, opt) in enumerate(MOUNTAIN_CAR_GRID)]
    positions = np.random.default_rng(seed).uniform(-0.6, -0.4, size=n)
    return [Start(seed + i, (float(p), 0.0)) for i, p in enumerate(positions)]


def make_eval_env(env_id: str, config: Mapping[str, Any] | None = None, random_start: bool = False) -> gym.Env:
    """The env policies of ``env_id`` are evaluated on, wrapped with the config's rl-zoo3 ``env_wrapper`` if any.

    :param random_start: draw starts from the task's start distribution (P3-AT: its collection starts).
    """
    from rl_zoo3.utils import get_wrapper_class

    register()
    eval_id = EVAL_ENVS.get(env_id, env_id)
    env = gym.make(eval_id, **(RANDOM_START_KWARGS.get(eval_id, {}) if random_start else {}))
    wrapper = get_wrapper_class(dict(config or {}))
    return wrapper(env) if wrapper is not None else env


def evaluate_starts(model: Any, env: gym.Env, starts: Sequence[Start]) -> list[dict[str, Any]]:
    """One greedy :func:`goal_rollout` of ``model`` per start: ``[{"success", "steps", "optimum", "tracking_error"}]``."""
    rollouts = []
    for start in starts:
        result = goal_rollout(model, env, seed=start.seed, options=start.options)
        rollouts.append({"success": bool(result.success), "steps": int(result.steps), "optimum": start.optimum,
                         "tracking_error": float(result.tracking_error)})
    return rollouts


def rollout_summary(rollouts: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Success rate, mean steps to goal (successes) and mean optimum of those successes' starts (None if unknown)."""
    reached = [r for r in rollouts if r["success"]]
    optima = [float(r["optimum"]) for r in reached if r.get("optimum") is not None]
    return {"success": len(reached) / len(rollouts) if rollouts else math.nan,
            "steps_to_goal": float(np.mean([r["steps"] for r in reached])) if reached else None,
            "optimum": float(np.mean(optima)) if reached and len(optima) == len(reached) else None}


def near_optimal_reference(env_id: str, cells: Sequence[Mapping[str, Any]]) -> tuple[str, float | None]:
    """How the near-optimal measure's reference is set for ``env_id``, and its value where it is one number.

    ``cells`` are :func:`rollout_summary` results of every algorithm and budget. ``("per start", None)``: each
    cell is compared with the mean optimum of its own successful starts; otherwise a mean (MountainCar-v0's known
    average optimum) or the best mean steps to goal of the cells with success >= 0.9 (any success if none).
    """
    if cells and all(c.get("optimum") is not None for c in cells if c.get("steps_to_goal") is not None):
        if any(c.get("steps_to_goal") is not None for c in cells):
            return "per start", None
    if env_id in REFERENCE_MEAN_OPTIMUM:
        return "known mean optimum", REFERENCE_MEAN_OPTIMUM[env_id]
    good = [c["steps_to_goal"] for c in cells if c.get("steps_to_goal") is not None and c["success"] >= SUCCESS_TARGET]
    some = [c["steps_to_goal"] for c in cells if c.get("steps_to_goal") is not None]
    best = min(good or some, default=None)
    return ("best reached (success >= 0.9)" if good else "best reached"), best


def is_near_optimal(cell: Mapping[str, Any], reference: float | None, factor: float = NEAR_OPTIMAL_FACTOR) -> bool:
    """Success >= 0.9 and mean steps to goal within ``factor`` x the reference (the cell's own optimum if None)."""
    steps = cell.get("steps_to_goal")
    target = cell.get("optimum") if reference is None else reference
    return steps is not None and target is not None and cell["success"] >= SUCCESS_TARGET and steps <= factor * target


# ------------------------------------------------------------------------------------ one run

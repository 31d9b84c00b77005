"""The suite's tasks: what a user brings, each with its start distribution, its reference steps and its split.

``split="tune"`` tasks are the ones defaults may be chosen on; ``split="held-out"`` tasks are only measured. Every
task is evaluated from 20 starts of its own start distribution (``reset(seed=10_000 + i)``), except
``MountainCar-HAPI-v0``, evaluated from its 21 grid starts ``(p0, 0)``, ``p0 = -0.60, ..., -0.40``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.suite import references as ref
from benchmarks.suite.envs import AcrobotAngles, register_suite_envs
from sb3_hapi.wrappers import GoalReward

__all__ = ["START_SEED", "TASKS", "Task", "evaluation_starts", "make_env"]

START_SEED = 10_000
#: MountainCar-HAPI-v0's grid starts and their exact optima (the same dynamics searched by :func:`ref.plan_steps`).
GRID = [round(-0.6 + 0.01 * i, 2) for i in range(21)]


@dataclass(frozen=True)
class Task:
    """One suite task: a Gymnasium id (optionally wrapped), its split and how its reference steps are found."""

    key: str
    env_id: str
    split: str
    description: str
    starts: str
    reference: str  # "plan" (search over the dynamics), "controller", or "best fixed action"
    wrapper: Callable[[gym.Env], gym.Env] | None = None
    needs: tuple[str, ...] = ()
    plan: dict[str, Any] = field(default_factory=dict)
    controller: Callable[[gym.Env], Callable[[np.ndarray], int]] | None = None
    #: The task whose reference this one shares (the same dynamics and starts under another reward).
    reference_of: str | None = None


def _obstacle_waypoint(pos: np.ndarray) -> np.ndarray:
    if pos[1] < 0.3 and abs(pos[0]) < 0.8:
        return np.array([0.85 if pos[0] >= 0 else -0.85, 0.15])
    return np.array([0.0, 0.7])


TASKS: dict[str, Task] = {task.key: task for task in [
    Task("point2d", "SuitePoint2D-v0", "tune", "2-D point, 4 moves of 0.05, disc goal r=0.15, -1 per step, 200 steps",
         "uniform on [-1, 1]^2 outside the goal", "plan", plan={"cells": 400}),
    Task("pointmass4d", "SuitePointMass4D-v0", "tune", "4-D point mass (position, velocity), 5 thrusts, friction, 200 steps",
         "uniform position, zero velocity", "plan", plan={"cells": (100, 100, 40, 40)}),
    Task("mountaincar200", "MountainCar-v0", "tune", "Gymnasium MountainCar-v0 as it is: -1 per step, 200 steps",
         "p0 ~ U[-0.6, -0.4], v0 = 0", "plan", plan={"cells": (1800, 1400)}),
    Task("mountaincar200-goal", "MountainCar-v0", "tune", "MountainCar-v0 through GoalReward (+100 at the flag), 200 steps",
         "p0 ~ U[-0.6, -0.4], v0 = 0", "plan", wrapper=GoalReward, reference_of="mountaincar200"),
    Task("mountaincar-hapi", "MountainCar-HAPI-v0", "tune", "the paper's mountain car (goal +100), 1000 steps",
         "21 grid starts (p0, 0), p0 = -0.60..-0.40", "plan", plan={"cells": (1800, 1400)}),
    Task("acrobot", "Acrobot-v1", "tune", "Gymnasium Acrobot-v1 as it is: -1 per step, 6-D observation, 500 steps",
         "Gymnasium's: angles and velocities ~ U[-0.1, 0.1]", "controller",
         controller=lambda env: ref.acrobot_energy_pumping),
    Task("acrobot-angles", "Acrobot-v1", "held-out", "Acrobot-v1 observed as its wrapped link angles and velocities "
         "(4-D), 500 steps", "Gymnasium's: angles and velocities ~ U[-0.1, 0.1]", "controller", wrapper=AcrobotAngles,
         reference_of="acrobot"),
    Task("slippoint2d", "SuiteSlipPoint2D-v0", "held-out", "the 2-D point, each move in a random direction w.p. 0.2",
         "uniform on [-1, 1]^2 outside the goal", "controller",
         controller=lambda env: ref.point_controller(env.unwrapped.goal)),  # type: ignore[attr-defined]
    Task("noisypointmass4d", "SuiteNoisyPointMass4D-v0", "held-out", "the 4-D point mass with Gaussian thrust noise",
         "uniform position, zero velocity", "controller", controller=lambda env: ref.point_mass_controller(env)),
    Task("compass4d", "SuiteCompassPointMass4D-v0", "held-out", "the 4-D point mass with 9 thrusts: none, or one of "
         "the 8 compass directions", "uniform position, zero velocity", "plan", plan={"cells": (100, 100, 40, 40)}),
    Task("obstacle4d", "SuiteObstacle4D-v0", "held-out", "4-D point mass round a wall to a goal above it, 300 steps",
         "positions ~ U[-1, 1] x U[-1, -0.4], zero velocity", "plan", plan={"cells": (100, 100, 40, 40)}),
    Task("unicycle3d", "SuiteUnicycle3D-v0", "held-out", "car-like robot (x, y, heading), constant speed, 3 steering "
         "actions, 200 steps", "uniform position outside the goal, uniform heading", "plan",
         plan={"cells": (400, 400, 144)}),
    Task("pendulum2d", "SuitePendulum2D-v0", "held-out", "pendulum swing-up (angle in [-pi, pi), velocity), 3 "
         "torques too weak to lift it directly, 200 steps", "hanging down: angle pi + U[-0.5, 0.5], velocity "
         "U[-0.5, 0.5]", "plan", plan={"cells": (720, 640)}),
    Task("pointmass6d", "SuitePointMass6D-v0", "tune", "6-D point mass (3-D position, velocity), 7 thrusts, 300 steps",
         "uniform position, zero velocity", "controller", controller=lambda env: ref.point_mass_controller(env)),
    Task("mountaincar3d", "MountainCar3D-HAPI-v0", "held-out", "3-D mountain car (4-D state, 5 actions), 2000 steps",
         "x, y ~ U[-0.6, -0.4], zero velocity", "controller", controller=lambda env: ref.mountain_car3d_pumping),
    Task("p3at", "P3ATTracker-HAPI-v0", "tune", "P3-AT path tracking (3 PD gains), paper's reward",
         "the paper's collection starts (evaluated noise-free, 400 steps)", "best fixed action", needs=("highway_env",)),
]}


def make_env(task: Task, evaluation: bool = False) -> gym.Env:
    """The task's env (for P3-AT's evaluation: the noise-free 400-step tracker from the collection starts)."""
    register_suite_envs()
    import hapi_envs  # noqa: F401  (registers the HAPI ids)

    if evaluation and task.env_id == "P3ATTracker-HAPI-v0":
        env = gym.make("P3ATTrackerEval-HAPI-v0", start="random")
    else:
        env = gym.make(task.env_id)
    return task.wrapper(env) if task.wrapper is not None else env


def evaluation_starts(task: Task, n: int = 20) -> list[tuple[int, dict[str, Any] | None]]:
    """``(seed, options)`` of each evaluation start: seeded resets, or the mountain car's grid."""
    if task.env_id == "MountainCar-HAPI-v0":
        return [(START_SEED + i, {"state": [p, 0.0]}) for i, p in enumerate(GRID)]
    return [(START_SEED + i, None) for i in range(n)]

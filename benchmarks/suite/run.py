"""One run of the suite: a task's reference, or one algorithm and seed on a task, as a JSON-able record."""

from __future__ import annotations

import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.harness import flat_kwargs, learn_hklspi, one_thread, paired_klspi
from benchmarks.suite import references as ref
from benchmarks.suite.tasks import TASKS, Task, evaluation_starts, make_env
from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.experiments.compare import MOUNTAIN_CAR_GRID

__all__ = ["evaluate", "reference_record", "run_record"]


def evaluate(model: Any, task: Task, n_starts: int) -> dict[str, Any]:
    """Greedy rollouts from the task's evaluation starts: success rate, mean steps of the successes, per-start steps."""
    env = make_env(task, evaluation=True)
    rollouts = [goal_rollout(model, env, seed=seed, options=options) for seed, options in evaluation_starts(task, n_starts)]
    env.close()
    reached = [r.steps for r in rollouts if r.success]
    return {"success": len(reached) / len(rollouts), "steps": float(np.mean(reached)) if reached else None,
            "per_start": [r.steps if r.success else None for r in rollouts]}


def _plan_reference(task: Task, n_starts: int) -> list[int | None]:
    if task.env_id == "MountainCar-HAPI-v0":
        return [int(steps) for _, steps in MOUNTAIN_CAR_GRID]
    env = make_env(task)
    base: Any = env.unwrapped
    limit = env.spec.max_episode_steps if env.spec is not None else 1000
    if task.env_id == "MountainCar-v0":
        transition, n_actions = ref.mountain_car_v0_transition, 3
        low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    else:
        transition, n_actions, low, high = base.transition, base.action_space.n, base.low, base.high
    out = []
    for seed, options in evaluation_starts(task, n_starts):
        env.reset(seed=seed, options=options)
        out.append(ref.plan_steps(transition, np.asarray(base.state, dtype=np.float64), int(n_actions), low, high,
                                  task.plan["cells"], int(limit or 1000)))
    return out


def reference_record(task: Task, n_starts: int) -> dict[str, Any]:
    """The task's reference steps from each evaluation start (``None``: not reached) and how they were found."""
    start = time.perf_counter()
    if task.reference == "plan":
        per_start = _plan_reference(task, n_starts)
    else:
        env = make_env(task, evaluation=True)
        if task.reference == "controller":
            assert task.controller is not None
            controllers = [task.controller(env)]
        else:  # the best fixed action
            n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
            controllers = [lambda obs, a=a: a for a in range(n_actions)]  # type: ignore[misc]
        best: list[int | None] | None = None
        for controller in controllers:
            runs = [ref.rollout_controller(env, controller, seed, options)
                    for seed, options in evaluation_starts(task, n_starts)]
            steps = [s if ok else None for ok, s in runs]
            if best is None or _rank(steps) < _rank(best):
                best = steps
        assert best is not None
        per_start = best
    reached = [s for s in per_start if s is not None]
    return {"success": len(reached) / len(per_start), "steps": float(np.mean(reached)) if reached else None,
            "per_start": per_start, "seconds": time.perf_counter() - start}


def _rank(steps: list[int | None]) -> tuple[int, float]:
    reached = [s for s in steps if s is not None]
    return (-len(reached), float(np.mean(reached)) if reached else np.inf)


def _hapi(task: Task, seed: int, budget: int | None, n_starts: int, kwargs: dict[str, Any]) -> dict[str, Any]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model, learn_s = learn_hklspi(lambda: make_env(task), seed, budget, **kwargs)
    buffer = model.replay_buffer
    assert buffer is not None
    goals = buffer.dones[: buffer.pos] * (1 - buffer.timeouts[: buffer.pos])
    record: dict[str, Any] = {"env_steps": int(model.num_timesteps), "learn_s": learn_s, "nodes": len(model.tree or []),
                              "goal_transitions": int(goals.sum()),
                              "warnings": sorted({str(w.message)[:160] for w in caught if "HAPI" in type(w.message).__name__})}
    record.update(choice_record(model, gym.spec(task.env_id).max_episode_steps))
    record.update(evaluate(model, task, n_starts))
    flat, fit_s = paired_klspi(model, lambda: make_env(task), seed, **flat_kwargs(kwargs))
    start = time.perf_counter()
    flat_result = evaluate(flat, task, n_starts)
    record.update({"klspi_fit_s": fit_s + time.perf_counter() - start, "klspi_success": flat_result["success"],
                   "klspi_steps": flat_result["steps"], "klspi_per_start": flat_result["per_start"]})
    return record


def choice_record(model: Any, time_limit: int | None) -> dict[str, Any]:
    """How the final fit got its tree: ``choice`` (``"ranked"`` by the model-based choice, ``"ranked beyond the time
    limit"`` by its longer rollouts, ``"refit at the horizon"``, ``"unranked"``: the first candidate kept, ``"single"``:
    one tree fitted), the fit's discount ``gamma`` (``hapi/gamma``) and the model rollouts' length."""
    report = model.selection_report or []
    kept = next((row for row in report if row["chosen"]), None)
    if kept is None:
        choice = "single"
    elif kept.get("horizon_refit"):
        choice = "refit at the horizon"
    elif not kept["informative_model"]:
        choice = "unranked"
    elif time_limit is not None and kept["model_horizon"] > time_limit:
        choice = "ranked beyond the time limit"
    else:
        choice = "ranked"
    diagnostics = model.last_fit.diagnostics if model.last_fit is not None else {}
    return {"choice": choice, "gamma": diagnostics.get("hapi/gamma"),
            "model_horizon": None if kept is None else kept.get("model_horizon")}


def _deep(algo: str, task: Task, seed: int, budget: int, n_starts: int) -> dict[str, Any]:
    from stable_baselines3 import DQN, PPO

    one_thread()
    cls = {"dqn": DQN, "ppo": PPO}[algo]
    start = time.perf_counter()
    model = cls("MlpPolicy", make_env(task), seed=seed, verbose=0).learn(budget)
    record: dict[str, Any] = {"env_steps": int(model.num_timesteps), "learn_s": time.perf_counter() - start}
    record.update(evaluate(model, task, n_starts))
    return record


def run_record(run: dict[str, Any]) -> dict[str, Any]:
    """The record of one sweep entry: ``{"task", "algo" ("reference", "hklspi", "dqn", "ppo"), "seed", "budget"}``
    and, for HKLSPI, optional constructor ``"kwargs"``."""
    task = TASKS[run["task"]]
    gym.logger.min_level = 40
    if run["algo"] == "reference":
        return reference_record(task, run["starts"])
    if run["algo"] == "hklspi":
        return _hapi(task, run["seed"], run["budget"], run["starts"], run.get("kwargs") or {})
    return _deep(run["algo"], task, run["seed"], run["budget"], run["starts"])

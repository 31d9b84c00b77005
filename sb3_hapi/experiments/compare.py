"""Compare the HAPI algorithms with SB3's DQN and PPO on one task: success and steps to goal against environment steps.

    python -m sb3_hapi.compare --env MountainCar-HAPI-v0 --algos hklspi klspi dqn ppo --seeds 10 \\
        --out docs/results/compare_mountaincar
    python -m sb3_hapi.compare --env MountainCar-HAPI-v0 --algos hklspi dqn --seeds 4 --budget-scale 0.1  # quicker

Every run is an rl-zoo3 run (:class:`~sb3_hapi.zoo.HapiExperimentManager`) with the algorithm's entry in
``zoo_configs/<algo>.yml``, logged in rl-zoo3's layout under ``--log-folder``. The protocol:

- **HAPI algorithms** (lspi, klspi, hlspi, hklspi) run at their configured budget (mountain car: the paper's
  10 collection episodes), times each of ``--hapi-scales`` (``1 2 3``: N = 10, 20, 30 episodes).
- **Baselines** (dqn, ppo, or any rl-zoo3 algorithm) run twice: at their zoo budget (``n_timesteps`` times
  ``--budget-scale``), evaluated every ``budget / --curve-points`` steps along training for a learning
  curve, and at the HAPI budget: the mean number of environment steps ``--matched-to`` (hklspi) used at scale 1
  (or at the first of ``--hapi-scales`` without 1).
- **Evaluation**, the same for all: one greedy rollout (``model.predict(deterministic=True)``) from the task's
  evaluation start (:func:`~sb3_hapi.evaluation.goal_rollout`, seeded with the run's seed; P3ATTracker-HAPI-v0 is
  evaluated on P3ATTrackerEval-HAPI-v0). A run records success, steps to goal, environment steps used and
  training wall time. Tables give 95% intervals: Wilson for success rates, Student t for mean steps to goal.
- **``--starts N``**: evaluate every policy from N starts of the task's start distribution instead of the one
  evaluation start, the same N starts for every algorithm, seed and budget (:func:`evaluation_starts`):
  MountainCar-HAPI-v0 and its noisy models, p0 ~ U[-0.6, -0.4], v0 = 0 (Gymnasium's start distribution), as the
  21 grid starts p0 = -0.60, -0.59, ..., -0.40 when N = 21 (their optimal steps are known for Model 1, REFERENCE.md),
  else N seeded draws; every other task, N seeded resets of its own reset distribution (seeds 10,000 to
  10,000 + N - 1; P3ATTracker-HAPI-v0 from its random collection starts, on the noise-free 400-step evaluation env).
  Rates and steps then pool the runs' rollouts (runs x N). The report adds the **env steps to near-optimal**: the
  first budget (or learning-curve point) at which success >= 0.9 and the mean steps to goal over the successful
  rollouts is within 1.1 x the reference: the starts' mean optimum where known (MountainCar-HAPI-v0's grid;
  MountainCar-v0 through GoalReward: 97.66, the optimum averaged over its start distribution), else the best
  mean steps any algorithm and budget of the comparison reached with success >= 0.9.
- **Steps to 0.9 success**: the first evaluation step at which the success rate across seeds reaches 0.9
  (baselines: along the zoo-budget learning curve, and for the multiples of HAPI's also at the smaller budget's
  runs; HAPI: the first scale that reaches it).

Writes ``<out>/results.md``, ``<out>/success_vs_env_steps.png``, ``<out>/steps_to_goal_vs_env_steps.png`` and
``<out>/records.jsonl`` (one line per run, :func:`sb3_hapi.sweep.run_sweep`: an interrupted comparison resumes
where it stopped when rerun with the same arguments). :func:`run_one` is the per-run work, a pure function of
its arguments.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import math
import shlex
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from threadpoolctl import threadpool_limits

from sb3_hapi.evaluation import GoalRollout, goal_rollout
from sb3_hapi.experiments.configs import config_dir
from sb3_hapi.experiments.sweep import format_interval, markdown_table, run_sweep, summarise, t_interval, wilson_interval
from sb3_hapi.experiments.zoo import HAPI_ALGOS, HapiExperimentManager, register

__all__ = ["EVAL_ENVS", "MOUNTAIN_CAR_GRID", "REFERENCE_MEAN_OPTIMUM", "GoalCurveCallback", "Start", "evaluate_starts",
           "evaluation_starts", "main", "make_eval_env", "near_optimal_reference", "run_one", "run_task", "scale_budget"]

#: Tasks whose evaluation start lives in another registered env.
EVAL_ENVS: dict[str, str] = {"P3ATTracker-HAPI-v0": "P3ATTrackerEval-HAPI-v0"}
#: Keyword arguments that give an evaluation env the task's start distribution (``--starts``).
RANDOM_START_KWARGS: dict[str, dict[str, Any]] = {"P3ATTrackerEval-HAPI-v0": {"start": "random"}}
#: MountainCar-HAPI-v0's 21 grid starts (p0, optimal steps to the goal from (p0, 0)), REFERENCE.md.
MOUNTAIN_CAR_GRID: tuple[tuple[float, int], ...] = tuple(zip(
    [round(-0.6 + 0.01 * i, 2) for i in range(21)],
    (98, 98, 97, 97, 97, 96, 96, 95, 92, 88, 86, 84, 82, 81, 80, 79, 78, 77, 77, 76, 75), strict=True))
#: Optimal steps averaged over a task's own start distribution, where only the mean is known (REFERENCE.md).
REFERENCE_MEAN_OPTIMUM: dict[str, float] = {"MountainCar-v0": 97.66}
MOUNTAIN_CAR_ENTRY = "hapi_envs.mountain_car:MountainCarEnv"
START_SEED = 10_000
NEAR_OPTIMAL_FACTOR = 1.1
EPISODE_CALLBACK = "stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes"
SUCCESS_TARGET = 0.9

Rows = list[dict[str, Any]]
METRICS = ("success", "steps_to_goal", "env_steps", "train_s", "tracking_error")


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
class _GreedyPolicy:
    """``predict`` of a model on raw observations: applies the model's VecNormalize statistics if it has any."""

    def __init__(self, model: BaseAlgorithm):
        self.model = model

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        normalizer = self.model.get_vec_normalize_env()
        if normalizer is not None:
            obs = normalizer.normalize_obs(obs)  # type: ignore[assignment]
        return self.model.predict(obs, deterministic=True)


def _point(env_steps: int, result: GoalRollout) -> dict[str, Any]:
    steps = result.steps if result.success else None
    return {"env_steps": int(env_steps), "success": bool(result.success), "steps_to_goal": steps}


class GoalCurveCallback(BaseCallback):
    """Every ``every`` environment steps, one greedy :func:`goal_rollout` of the current model (a learning curve).

    Points are recorded at the nominal steps ``every, 2 every, ...`` (a vectorised env passes them in strides
    of ``n_envs``), so that the curves of different seeds share their x values. With ``starts`` (and the
    ``eval_env`` to roll out on), each point evaluates every start (``rollouts``) and records ``train_s``, the
    training wall time so far without the evaluations.
    """

    def __init__(self, eval_env_id: str, seed: int, every: int, verbose: int = 0, *,
                 starts: Sequence[Start] | None = None, eval_env: gym.Env | None = None):
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be a positive number of steps, got {every}")
        self.eval_env_id, self.seed, self.every = eval_env_id, seed, int(every)
        self.starts, self.eval_env = starts, eval_env
        self.next_eval = self.every
        self.points: list[dict[str, Any]] = []
        self._started = time.perf_counter()
        self._eval_s = 0.0

    def _on_training_start(self) -> None:
        self._started, self._eval_s = time.perf_counter(), 0.0

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            if self.starts is None:
                result = goal_rollout(_GreedyPolicy(self.model), self.eval_env_id, seed=self.seed)
                self.points.append(_point(self.next_eval, result))
            else:
                begin = time.perf_counter()
                train_s = begin - self._started - self._eval_s
                env = self.eval_env if self.eval_env is not None else make_eval_env(self.eval_env_id, random_start=True)
                rollouts = evaluate_starts(_GreedyPolicy(self.model), env, self.starts)
                self.points.append({"env_steps": self.next_eval, **rollout_summary(rollouts), "train_s": train_s,
                                    "rollouts": rollouts})
                self._eval_s += time.perf_counter() - begin
            while self.next_eval <= self.num_timesteps:
                self.next_eval += self.every
        return True


def run_one(algo: str, env_id: str, seed: int, budget: int | None, config: Mapping[str, Any], *,
            eval_every: int | None = None, log_folder: str | None = None, starts: int | None = None) -> dict[str, Any]:
    """Train ``algo`` on ``env_id`` with the rl-zoo3 hyperparameters ``config`` and evaluate it; return the record.

    :param budget: environment steps (rl-zoo3's ``n_timesteps``); ``None``: the config's own ``n_timesteps``
        (a config may also stop earlier, by episodes, with SB3's StopTrainingOnMaxEpisodes).
    :param config: one env's entry of a ``zoo_configs/<algo>.yml`` file.
    :param eval_every: also evaluate every ``eval_every`` steps during training (``curve``); not for HAPI
        algorithms, whose policy is fitted at the end of ``learn()``.
    :param log_folder: rl-zoo3's log folder (``<log_folder>/<algo>/<env>_<n>/``); ``None``: a temporary one.
    :param starts: evaluate (at the end and along the curve) from this many starts of the task's start
        distribution (:func:`evaluation_starts`), adding ``rollouts`` (one ``{"success", "steps", "optimum",
        "tracking_error"}`` per start) to the record and its curve points; ``success`` and ``steps_to_goal``
        are then their rate and mean. ``None``: one rollout from the evaluation start.
    :return: ``{"eval_env_id", "env_steps", "train_s", "success", "steps_to_goal" (None on failure),
        "tracking_error", "curve": [{"env_steps", "success", "steps_to_goal"}, ...], "run_dir"}`` plus
        ``tree_nodes``, ``collection_s`` and ``fit_s`` for the HAPI algorithms.
    """
    torch.set_num_threads(1)  # rl-zoo's --num-threads 1: small networks on a shared CPU
    register()
    eval_env_id = EVAL_ENVS.get(env_id, env_id)
    with contextlib.ExitStack() as stack:
        folder = Path(log_folder) if log_folder is not None else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        folder.mkdir(parents=True, exist_ok=True)
        conf_file = folder / f"{algo}.yml"
        conf_file.write_text(yaml.safe_dump({env_id: copy.deepcopy(dict(config))}))
        args = argparse.Namespace(algo=algo, env=env_id, seed=seed, n_timesteps=budget or -1, conf_file=str(conf_file),
                                  log_folder=str(folder), env_kwargs=None, eval_freq=-1, num_threads=1)
        manager = HapiExperimentManager(args, algo, env_id, str(folder), n_timesteps=budget or 0, eval_freq=-1, seed=seed,
                                        verbose=0, config=str(conf_file))
        with open(folder / "train.log", "a") as log, contextlib.redirect_stdout(log):
            setup = manager.setup_experiment()
            assert setup is not None
            model = setup[0]
            curve = None
            callbacks: list[BaseCallback] = list(manager.callbacks)
            start_list = None if starts is None else evaluation_starts(env_id, starts)
            eval_env = None if starts is None else stack.enter_context(
                contextlib.closing(make_eval_env(env_id, config, random_start=True)))
            if eval_every is not None and algo not in HAPI_ALGOS:
                curve = GoalCurveCallback(eval_env_id, seed, eval_every, starts=start_list, eval_env=eval_env)
                callbacks.append(curve)
            start = time.perf_counter()
            with threadpool_limits(limits=1, user_api="blas"):
                model.learn(manager.n_timesteps, callback=callbacks)
            train_s = time.perf_counter() - start
            manager.save_trained_model(model)
        assert model.env is not None
        model.env.close()
        result = goal_rollout(_GreedyPolicy(model), eval_env_id, seed=seed)
        rollouts = None
        if start_list is not None and eval_env is not None:
            rollouts = evaluate_starts(_GreedyPolicy(model), eval_env, start_list)
        points = list(curve.points) if curve is not None else []
        if curve is not None and (not points or points[-1]["env_steps"] < manager.n_timesteps):
            final = _point(manager.n_timesteps, result) if rollouts is None else {
                "env_steps": manager.n_timesteps, **rollout_summary(rollouts), "train_s": train_s, "rollouts": rollouts}
            points.append(final)
        record: dict[str, Any] = {
            "eval_env_id": eval_env_id,
            "env_steps": int(model.num_timesteps),
            "train_s": train_s,
            "success": bool(result.success),
            "steps_to_goal": result.steps if result.success else None,
            "tracking_error": result.tracking_error,
            "curve": points,
            "run_dir": manager.save_path if log_folder is not None else None,
        }
        if rollouts is not None:
            summary = rollout_summary(rollouts)
            record.update(success=summary["success"], steps_to_goal=summary["steps_to_goal"], rollouts=rollouts,
                          tracking_error=float(np.mean([r["tracking_error"] for r in rollouts])))
        tree = getattr(model, "tree", None)
        if tree is not None:
            record.update(tree_nodes=len(tree), collection_s=model.collection_time, fit_s=model.fit_time)  # type: ignore[attr-defined]
    return record


def run_task(task: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`run_one` on a sweep task ``{"algo", "env_id", "seed", "budget", "config", "eval_every", "log_folder", ...}``."""
    return run_one(task["algo"], task["env_id"], task["seed"], task["budget"], task["config"],
                   eval_every=task.get("eval_every"), log_folder=task.get("log_folder"), starts=task.get("starts"))


# ------------------------------------------------------------------------------------ configs and budgets
def default_out(env_id: str, log_folder: Path) -> Path:
    """A fresh results folder beside the logs, named by task and time (so no committed result is touched)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return log_folder.parent / f"compare_{env_id.split('-')[0].lower()}_{stamp}"


def parse_algo(spec: str) -> tuple[str, str]:
    """The (algorithm, config stem) of an ``--algos`` entry: ``"hklspi:hklspi_paper"`` -> ``("hklspi", "hklspi_paper")``."""
    algo, _, conf = spec.partition(":")
    return algo, conf or algo


def load_config(conf_dir: Path, conf: str, env_id: str) -> dict[str, Any]:
    """The entry for ``env_id`` (or ``default``) of ``<conf_dir>/<conf>.yml``, as a fresh dict."""
    path = conf_dir / f"{conf}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"no rl-zoo3 config {conf!r}: {path} does not exist")
    entries = yaml.safe_load(path.read_text()) or {}
    entry = entries.get(env_id, entries.get("default"))
    if entry is None:
        raise KeyError(f"{path} has no entry for {env_id} (and no 'default')")
    return copy.deepcopy(entry)


def _episode_callbacks(config: Mapping[str, Any]) -> list[dict[str, Any]]:
    callbacks = config.get("callback") or []
    callbacks = callbacks if isinstance(callbacks, list) else [callbacks]
    return [entry for entry in callbacks if isinstance(entry, dict) and EPISODE_CALLBACK in entry]


def scale_budget(config: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """A copy of ``config`` with its budget times ``scale``: ``n_timesteps``, and the episode count if it stops by episodes."""
    scaled = copy.deepcopy(dict(config))
    scaled["n_timesteps"] = max(1, round(float(config["n_timesteps"]) * scale))
    for entry in _episode_callbacks(scaled):
        kwargs = entry[EPISODE_CALLBACK]
        kwargs["max_episodes"] = max(1, round(kwargs["max_episodes"] * scale))
        scaled["collection_episodes"] = kwargs["max_episodes"]
    return scaled


def _budget_label(config: Mapping[str, Any]) -> str:
    episodes = [entry[EPISODE_CALLBACK]["max_episodes"] for entry in _episode_callbacks(config)]
    return f"{episodes[0]} episodes" if episodes else f"{int(config['n_timesteps'])} steps"


# ------------------------------------------------------------------------------------ summaries
def _ok(records: Sequence[Mapping[str, Any]], **match: Any) -> list[Mapping[str, Any]]:
    return [r for r in records if r.get("status", "ok") == "ok" and all(r.get(k) == v for k, v in match.items())]


def _name(record: Mapping[str, Any]) -> str:
    """The ``--algos`` entry a record belongs to (``algo`` or ``algo:conf``)."""
    return f"{record['algo']}:{record['conf']}" if record.get("conf") else str(record["algo"])


def _display(name: str) -> str:
    algo, conf = parse_algo(name)
    return algo.upper() if conf == algo else f"{algo.upper()} [{conf}]"


def _per_rollout(items: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Records (or curve points) evaluated from several starts (``--starts``), as one entry per rollout."""
    expanded: list[Mapping[str, Any]] = []
    for item in items:
        rollouts = item.get("rollouts")
        if not rollouts:
            expanded.append(item)
            continue
        expanded += [{**item, "success": r["success"], "steps_to_goal": r["steps"] if r["success"] else None,
                      "tracking_error": r["tracking_error"]} for r in rollouts]
    return expanded


def _rollouts(items: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [rollout for item in items for rollout in item.get("rollouts") or []]


def _curve(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Success rate and steps to goal across seeds (and starts) at each evaluation step of the runs' learning curves."""
    by_step: dict[int, list[Mapping[str, Any]]] = {}
    for record in records:
        for point in record.get("curve") or []:
            by_step.setdefault(int(point["env_steps"]), []).append(point)
    rows = []
    for step in sorted(by_step):
        points = by_step[step]
        row = _rate_row(float(step), [p["success"] for p in _per_rollout(points)],
                        [p["steps_to_goal"] for p in _per_rollout(points)])
        if _rollouts(points):
            row["quality"] = rollout_summary(_rollouts(points))
        rows.append(row)
    return rows


def _rate_row(env_steps: float, successes: Sequence[bool], steps: Sequence[int | None]) -> dict[str, Any]:
    n, k = len(successes), int(sum(bool(s) for s in successes))
    lo, hi = wilson_interval(k, n)
    reached = [float(s) for s in steps if s is not None]
    steps_lo, steps_hi = (None if math.isnan(bound) else bound for bound in t_interval(reached))
    return {"env_steps": env_steps, "n": n, "rate": k / n if n else math.nan, "rate_lo": lo, "rate_hi": hi,
            "steps": float(np.mean(reached)) if reached else None, "steps_lo": steps_lo, "steps_hi": steps_hi}


def _reaching(rows: Sequence[Mapping[str, Any]]) -> tuple[float | None, float | None]:
    """The first env steps where the success rate reaches the target, and the first from which it stays there."""
    reached = [row["rate"] >= SUCCESS_TARGET for row in rows]
    first = next((row["env_steps"] for row, ok in zip(rows, reached, strict=True) if ok), None)
    held = next((rows[i]["env_steps"] for i in range(len(rows)) if all(reached[i:])), None)
    return first, held


def _fmt_steps(value: float | None) -> str:
    return "-" if value is None else f"{value:,.0f}"


# ------------------------------------------------------------------------------------ report
def _plot(series: list[dict[str, Any]], out: Path, env_id: str, max_steps: float) -> list[Path]:
    """Success rate and steps to goal against env steps; intervals are clipped to what can occur (0..1, 0..max_steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for kind, ylabel, name in (("rate", "success rate (greedy rollout)", "success_vs_env_steps.png"),
                               ("steps", "steps to goal (successful runs)", "steps_to_goal_vs_env_steps.png")):
        fig, ax = plt.subplots(figsize=(11, 4.8), layout="constrained")
        colours: dict[str, str] = {}
        for item in series:
            colour = colours.setdefault(item["name"], f"C{len(colours)}")
            rows = item["rows"]
            if kind == "rate":
                xs = [r["env_steps"] for r in rows]
                ys, lo, hi = ([r[key] for r in rows] for key in ("rate", "rate_lo", "rate_hi"))
            else:
                rows = [r for r in rows if r["steps"] is not None]
                xs = [r["env_steps"] for r in rows]
                ys = [r["steps"] for r in rows]
                lo = [r["steps"] if r["steps_lo"] is None else max(r["steps_lo"], 0.0) for r in rows]
                hi = [r["steps"] if r["steps_hi"] is None else min(r["steps_hi"], max_steps) for r in rows]
            if not xs:
                continue
            if item["curve"]:
                ax.plot(xs, ys, "-", color=colour, marker=".", label=item["label"])
                ax.fill_between(xs, lo, hi, color=colour, alpha=0.15, linewidth=0)
            else:
                # clipped: a Wilson bound at 0/n or n/n can miss the rate by a rounding error
                yerr = np.maximum([np.subtract(ys, lo), np.subtract(hi, ys)], 0.0)
                ax.errorbar(xs, ys, yerr=yerr, fmt=item.get("marker", "o") + ("-" if len(xs) > 1 else ""), color=colour,
                            capsize=3, label=item["label"])
        if kind == "rate":
            ax.axhline(SUCCESS_TARGET, color="grey", linestyle="--", linewidth=0.8)
            ax.set_ylim(-0.03, 1.03)
        ax.set_xscale("log")
        ax.set_xlabel("environment steps used for training")
        ax.set_ylabel(ylabel)
        ax.set_title(env_id)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
        path = out / name
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def _summaries(records: Sequence[Mapping[str, Any]], algos: Sequence[str]) -> tuple[Rows, Rows]:
    """Table rows (one per algorithm and budget) and plot series (a curve or points per algorithm and budget)."""
    table_rows: list[dict[str, Any]] = []
    series: list[dict[str, Any]] = []
    for name in algos:
        algo, display = parse_algo(name)[0], _display(name)
        variants = list(dict.fromkeys(r["variant"] for r in records if _name(r) == name))
        hapi_points, hapi_rows = [], []
        evidence: list[dict[str, Any]] = []  # a baseline's curve points and its smaller budgets' final points
        zoo_row: dict[str, Any] | None = None
        for variant in variants:
            every_run = [r for r in records if _name(r) == name and r.get("variant") == variant]
            # a failed run (an exception, listed in the report) produced no policy: it counts as unsuccessful
            scored = [r if r.get("status", "ok") == "ok" else {**r, "status": "ok", "success": False} for r in every_run]
            scored = _per_rollout(scored)  # --starts: rates and steps pool the runs' rollouts
            row = summarise(scored, by=["label"], metrics=METRICS)[0]
            row["name"], row["failed"] = display, len(every_run) - len(_ok(every_run))
            row["runs"], row["rollouts_n"] = len(every_run), len(scored)
            row["hapi"] = algo in HAPI_ALGOS
            table_rows.append(row)
            ok = _ok(every_run)
            row["to_target"] = (None, None)
            if not ok:
                continue
            final = _rate_row(float(np.mean([r["env_steps"] for r in ok])), [r["success"] for r in scored],
                              [r.get("steps_to_goal") for r in scored])
            if _rollouts(ok):
                final["quality"] = rollout_summary(_rollouts(ok))
            row["quality_points"] = [final] if algo in HAPI_ALGOS or variant != "zoo" else []
            if algo in HAPI_ALGOS:
                hapi_points.append(final)
                hapi_rows.append(row)
            elif variant == "zoo":
                curve = _curve(ok)
                row["to_target"] = _reaching(curve)
                row["quality_points"] = curve
                evidence += curve
                zoo_row = row
                series.append({"name": name, "label": f"{display} ({row['label']}, learning curve)", "rows": curve,
                               "curve": True})
            else:
                row["to_target"] = _reaching([final])
                evidence.append(final)
                series.append({"name": name, "label": f"{display} ({row['label']})", "rows": [final], "curve": False,
                               "marker": "s"})
        if zoo_row is not None:  # a separately trained smaller budget may reach the target before the curve shows it
            zoo_row["to_target_any"] = _reaching(sorted(evidence, key=lambda point: point["env_steps"]))
        if hapi_points:
            for row in hapi_rows:
                row["to_target"] = _reaching(hapi_points)
                row["quality_points"] = hapi_points
            labels = ", ".join(row["label"] for row in hapi_rows)
            series.append({"name": name, "label": f"{display} ({labels})", "rows": hapi_points, "curve": False,
                           "marker": "o"})
    return table_rows, series


def _steps_cell(row: Mapping[str, Any]) -> str:
    return f"{format_interval(row, 'steps_to_goal', '.0f')} ({row['steps_to_goal_n']})" if row["steps_to_goal_n"] else "-"


def _target_cell(row: Mapping[str, Any]) -> str:
    first, held = row["to_target"]
    return f"{_fmt_steps(first)} ({_fmt_steps(held)})"


def _near_optimal_column(table_rows: Rows, env_id: str) -> tuple[str, Any] | None:
    """The ``--starts`` quality column: env steps to near-optimal per row, and how its reference was set."""
    points = [p for row in table_rows for p in row.get("quality_points", []) if "quality" in p]
    if not points:
        return None
    kind, reference = near_optimal_reference(env_id, [p["quality"] for p in points])
    if reference is not None:
        what = f"{kind}: {reference:.1f}"
    else:
        what = "the per-start optima" if kind == "per start" else "no reference: no success"
    title = f"env steps to near-optimal (success >= {SUCCESS_TARGET}, steps <= {NEAR_OPTIMAL_FACTOR} x {what})"

    def cell(row: Mapping[str, Any]) -> str:
        mine = sorted((p for p in row.get("quality_points", []) if "quality" in p), key=lambda p: p["env_steps"])
        first = next((p for p in mine if is_near_optimal(p["quality"], reference)), None)
        return "-" if first is None else _fmt_steps(first["env_steps"])

    return title, cell


def _efficiency_lines(table_rows: Rows, reference: str) -> list[str]:
    """Each baseline's env steps to the success target as a multiple of the reference (HAPI) algorithm's.

    A baseline's steps count its zoo-budget learning curve and its runs at smaller budgets (``to_target_any``):
    the curve is evaluated every ``budget / --curve-points`` steps, so a smaller budget can show the target earlier.
    """
    ref = next((r["to_target"] for r in table_rows if r["name"] == reference and r["to_target"][0] is not None), None)
    if ref is None:
        return []
    lines = []
    for row in table_rows:
        first, held = row.get("to_target_any") or row["to_target"]
        if row["name"] == reference or first is None or not str(row["label"]).startswith("zoo budget"):
            continue
        ratios = [f"{first / ref[0]:.1f} times {reference}'s by the first crossing"]
        if held is not None and ref[1] is not None:
            ratios.append(f"{held / ref[1]:.1f} times by the crossing it holds")
        curve_first = row["to_target"][0]
        source = ("" if first == curve_first else
                  f", at a smaller budget's runs (its learning curve: {_fmt_steps(curve_first)})")
        lines.append(f"- {row['name']} ({row['label']}): {_fmt_steps(first)} env steps to success >= {SUCCESS_TARGET}"
                     f"{source} ({_fmt_steps(held)} held), {' and '.join(ratios)} ({_fmt_steps(ref[0])} / "
                     f"{_fmt_steps(ref[1])}).")
    return [f"Environment steps to a success rate of {SUCCESS_TARGET}, against {reference}:", "", *lines, ""] if lines else []


def write_report(records: Sequence[Mapping[str, Any]], env_id: str, algos: Sequence[str], out: Path, command: str,
                 elapsed_s: float, workers: int, matched: tuple[str, int] | None, starts: int | None = None) -> None:
    """Write ``results.md`` and the two PNG plots from the comparison's records (``starts``: ``--starts``)."""
    table_rows, series = _summaries(records, algos)
    out.mkdir(parents=True, exist_ok=True)
    eval_env = EVAL_ENVS.get(env_id, env_id)
    plots = _plot(series, out, env_id, float(gym.spec(eval_env).max_episode_steps or 10_000))
    columns: dict[str, Any] = {
        "algorithm": "name",
        "budget": "label",
        "runs": lambda r: f"{r['runs']}" + (f" ({r['failed']} failed)" if r["failed"] else ""),
        "env steps, mean": lambda r: _fmt_steps(r["env_steps_mean"]),
        "success rate [95% CI]": lambda r: format_interval(r, "success", ".2f"),
        "steps to goal [95% CI] (successes)": _steps_cell,
        "training wall time s, mean": lambda r: f"{r['train_s_mean']:.1f}",
        f"env steps to success >= {SUCCESS_TARGET}: first (held from)": _target_cell,
    }
    if starts is not None:
        def runs_x_starts(row: Mapping[str, Any]) -> str:
            failed = f" ({row['failed']} failed)" if row["failed"] else ""
            return f"{row['runs']} x {row['rollouts_n'] // max(row['runs'], 1)}{failed}"

        columns = {("runs x starts" if key == "runs" else key): (runs_x_starts if key == "runs" else value)
                   for key, value in columns.items()}
        near_optimal = _near_optimal_column(table_rows, env_id)
        if near_optimal is not None:
            columns[near_optimal[0]] = near_optimal[1]
    if any(r.get("tracking_error") for r in records):  # the P3-AT tracker: Table III's summed |y - 5| per rollout
        columns["summed tracking error [95% CI]"] = lambda r: format_interval(r, "tracking_error", ".1f")
    table = markdown_table(table_rows, columns)
    run_s = sum(float(r.get("wall_s") or 0.0) for r in records)
    failures = [r for r in records if r.get("status") == "failed"]
    evaluation = (f"one greedy rollout (`predict(deterministic=True)`) from the evaluation start of `{eval_env}`, "
                  "seeded with the run's seed, gives *success* and *steps to goal*")
    if starts is not None:
        evaluation = (f"{_starts_description(env_id, starts)} (one greedy rollout each, the same starts for every "
                      "run) give *success* and *steps to goal*, pooled over runs x starts")
    lines = [
        f"# {', '.join(_display(name) for name in algos)} on {env_id}",
        "",
        f"Generated by `{command}` (do not edit by hand): {len(records)} runs (seeds 0 to N - 1), "
        f"{run_s / 60:.0f} min of run time on {workers} worker process(es) (this invocation: {elapsed_s / 60:.1f} min; "
        "a rerun resumes from `records.jsonl`).",
        "",
        "Protocol (`python -m sb3_hapi.compare --help`): each run trains with the algorithm's rl-zoo3 entry in "
        f"`zoo_configs/<algo>.yml` for its env (`ALGO [conf]`: `zoo_configs/<conf>.yml`), then {evaluation}. "
        "*env steps* are the environment steps used for training; the wall "
        "time covers training only, on one thread per run. A failed run (an exception, listed at the end) counts "
        "as unsuccessful. Success rates: Wilson 95% intervals; steps to goal: mean over the successful runs with "
        f"a Student-t 95% interval. *Env steps to success >= {SUCCESS_TARGET}*: baselines, the first evaluation "
        "along the zoo-budget learning curve where the success rate across seeds reaches it, and in brackets the "
        "first from which it stays there to the end of the budget; HAPI algorithms, the same over their budgets "
        "(`--hapi-scales`, at each budget's mean env steps); `-` where it is not reached. The multiples below also "
        "count each baseline's runs at the smaller budget as a point of its curve.",
        "",
    ]
    if matched is not None:
        lines += [f"The baselines' second budget, {matched[1]:,} steps, is the mean number of environment steps "
                  f"{matched[0].upper()} used at its own budget, so the sample-efficiency gap is read at equal data.", ""]
    lines += [table, ""]
    if matched is not None:  # against the matched algorithm first, then against each other HAPI entry
        for reference in dict.fromkeys([_display(matched[0]), *(r["name"] for r in table_rows if r["hapi"])]):
            lines += _efficiency_lines(table_rows, reference)
    lines += [*[f"![{path.stem}]({path.name})" for path in plots], ""]
    if failures:
        lines += ["## Failed runs", ""]
        lines += [f"- {_display(_name(r))} {r['label']} seed {r['seed']}: {r.get('error', '')[:200]}" for r in failures]
        lines.append("")
    (out / "results.md").write_text("\n".join(lines))


def _starts_description(env_id: str, n: int) -> str:
    """Which starts ``--starts n`` used, in words, for the report."""
    starts = evaluation_starts(env_id, n)
    if starts[0].state is not None and n == len(MOUNTAIN_CAR_GRID):
        known = " (optimal steps known per start, REFERENCE.md)" if starts[0].optimum is not None else ""
        return f"the {n} grid starts p0 = -0.60, -0.59, ..., -0.40, v0 = 0{known}"
    if starts[0].state is not None:
        return f"{n} starts p0 ~ U[-0.6, -0.4], v0 = 0 (drawn with seed {START_SEED})"
    eval_id = EVAL_ENVS.get(env_id, env_id)
    kwargs = RANDOM_START_KWARGS.get(eval_id)
    where = f"`{eval_id}`" + (f" with {kwargs}" if kwargs else "")
    return f"{n} seeded resets (seeds {START_SEED:,} to {START_SEED + n - 1:,}) of {where}'s start distribution"


# ------------------------------------------------------------------------------------ command line
def parse_baseline_seeds(entries: Sequence[str] | None, default: int) -> dict[str, int]:
    """``--baseline-seeds`` as ``{algo: seeds}``, with ``""`` for every baseline not named (``default`` if unset)."""
    seeds = {"": default}
    for entry in entries or []:
        name, _, count = entry.rpartition("=")
        try:
            seeds[name] = int(count)
        except ValueError:
            raise SystemExit(f"--baseline-seeds takes N or ALGO=N entries, got {entry!r}") from None
    return seeds


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_hapi.compare", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MountainCar-HAPI-v0", help="task id (default MountainCar-HAPI-v0)")
    parser.add_argument("--algos", nargs="+", default=["hklspi", "klspi", "dqn", "ppo"],
                        help="rl-zoo3 algorithm names, each optionally with a config file stem: hklspi:hklspi_paper "
                             "uses zoo_configs/hklspi_paper.yml (default: hklspi klspi dqn ppo)")
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 per algorithm and budget (default 10)")
    parser.add_argument("--baseline-seeds", nargs="+", default=None, metavar="N|ALGO=N",
                        help="seeds of the baselines, if fewer (a DQN/PPO run costs minutes, a HAPI run seconds); "
                             "ALGO=N sets one baseline's, e.g. --baseline-seeds 10 dqn=20")
    parser.add_argument("--out", type=Path, default=None,
                        help="results folder (default: a new compare_<env>_<time> folder under --log-folder's parent, "
                             "never docs/); an existing folder resumes from its records.jsonl")
    parser.add_argument("--conf-dir", type=Path, default=None,
                        help="folder of the <algo>.yml rl-zoo3 configs (default: the packaged zoo_configs)")
    parser.add_argument("--log-folder", type=Path, default=Path("logs/compare"),
                        help="rl-zoo3 log folder of the runs (default logs/compare)")
    parser.add_argument("--budget-scale", type=float, default=1.0,
                        help="multiplies the baselines' zoo budgets (n_timesteps); < 1 for a quicker comparison")
    parser.add_argument("--hapi-scales", type=float, nargs="+", default=[1.0],
                        help="HAPI budgets as multiples of the configured one (1 2 3: N = 10, 20, 30 episodes)")
    parser.add_argument("--matched-to", default="hklspi",
                        help="the --algos entry whose mean env steps (scale 1) set the baselines' second budget; 'none': skip")
    parser.add_argument("--curve-points", type=int, default=20, help="evaluations along each zoo-budget baseline run")
    parser.add_argument("--starts", type=int, default=None, metavar="N",
                        help="evaluate every policy from N starts of the task's start distribution (21 on "
                             "MountainCar-HAPI-v0: its grid, with known optima); default: one rollout from the "
                             "evaluation start")
    parser.add_argument("--workers", type=int, default=2, help="parallel runs (processes; 1 runs inline)")
    return parser


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    command = "python -m sb3_hapi.compare " + shlex.join(sys.argv[1:] if argv is None else argv)
    baselines = [a for a in args.algos if parse_algo(a)[0] not in HAPI_ALGOS]
    baseline_seeds = parse_baseline_seeds(args.baseline_seeds, args.seeds)
    unknown = sorted(set(baseline_seeds) - {""} - set(baselines))
    if unknown:
        raise SystemExit(f"--baseline-seeds names {', '.join(unknown)}, which is not a baseline in --algos")
    counts = (args.seeds, *baseline_seeds.values(), args.curve_points)
    if args.starts is not None and args.starts < 1:
        raise SystemExit(f"--starts must be >= 1, got {args.starts}")
    if min(counts) < 1 or args.budget_scale <= 0 or min(args.hapi_scales) <= 0:
        raise SystemExit("--seeds, --baseline-seeds and --curve-points must be >= 1, --budget-scale and --hapi-scales > 0")
    out: Path = args.out or default_out(args.env, args.log_folder)
    records_path = out / "records.jsonl"
    if records_path.exists():
        with records_path.open() as handle:
            count = sum(1 for line in handle if line.strip())
        print(f"resuming from {records_path}: {count} finished run(s) are reused, not rerun")
    conf_dir = args.conf_dir or config_dir()
    configs = {name: load_config(conf_dir, parse_algo(name)[1], args.env) for name in args.algos}
    start = time.perf_counter()

    def task(name: str, seed: int, variant: str, label: str, budget: int | None, eval_every: int | None = None,
             config: Mapping[str, Any] | None = None) -> dict[str, Any]:
        algo, conf = parse_algo(name)
        named = {} if conf == algo else {"conf": conf}  # only for a non-default config: default tasks keep their keys
        log_folder = args.log_folder / args.env / "-".join([variant, *named.values()]) / f"seed{seed}"
        return {"algo": algo, **named, "env_id": args.env, "seed": seed, "variant": variant, "label": label,
                "budget": budget, "config": configs[name] if config is None else config, "eval_every": eval_every,
                "log_folder": str(log_folder), **({} if args.starts is None else {"starts": args.starts})}

    seeds = range(args.seeds)
    hapi_tasks = []
    for name in (a for a in args.algos if a not in baselines):
        for scale in args.hapi_scales:
            config = scale_budget(configs[name], scale)
            hapi_tasks += [task(name, seed, f"x{scale:g}", _budget_label(config), None, config=config) for seed in seeds]
    records = run_sweep(hapi_tasks, run_task, records_path, workers=args.workers) if hapi_tasks else []

    matched = None
    own_scale = 1.0 if 1.0 in args.hapi_scales else args.hapi_scales[0]
    reference = [r for r in _ok(records, variant=f"x{own_scale:g}") if _name(r) == args.matched_to]
    if args.matched_to != "none" and reference:
        matched = math.ceil(float(np.mean([r["env_steps"] for r in reference])))
    baseline_tasks = []
    for name in baselines:
        budget = max(1, round(float(configs[name]["n_timesteps"]) * args.budget_scale))
        every = max(1, budget // args.curve_points)
        seeds_of = range(baseline_seeds.get(name, baseline_seeds[""]))
        baseline_tasks += [task(name, seed, "zoo", f"zoo budget, {budget:,} steps", budget, every) for seed in seeds_of]
        if matched is not None:
            label = f"{_display(args.matched_to)} budget, {matched:,} steps"
            baseline_tasks += [task(name, seed, "matched", label, matched) for seed in seeds_of]
    if baseline_tasks:
        records = [*records, *run_sweep(baseline_tasks, run_task, records_path, workers=args.workers)]
    write_report(records, args.env, args.algos, out, command, time.perf_counter() - start, args.workers,
                 None if matched is None else (args.matched_to, matched), args.starts)
    print(f"wrote {out / 'results.md'} and its plots ({len(records)} runs, {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()

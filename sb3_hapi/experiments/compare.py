"""Compare the HAPI algorithms with SB3's DQN and PPO on one task: success and steps to goal against environment steps.

    python -m sb3_hapi.experiments.compare --env MountainCar-HAPI-v0 --algos hklspi klspi dqn ppo --seeds 10 \\
        --out docs/results/compare_mountaincar
    python -m sb3_hapi.experiments.compare --env MountainCar-HAPI-v0 --algos hklspi dqn --seeds 4 --budget-scale 0.1  # quicker

Every run is an rl-zoo3 run (:class:`~sb3_hapi.experiments.zoo.HapiExperimentManager`) with the algorithm's entry in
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
  21 grid starts p0 = -0.60, -0.59, ..., -0.40 when N = 21 (their optimal steps are known for Model 1:
  ``docs/results/mountain_car_optima.md``, by ``python -m benchmarks.suite.optima``),
  else N seeded draws; every other task, N seeded resets of its own reset distribution (seeds 10,000 to
  10,000 + N - 1; P3ATTracker-HAPI-v0 from its random collection starts, on the noise-free 400-step evaluation env).
  Rates and steps then pool the runs' rollouts (runs x N). The report adds the **env steps to near-optimal**: the
  first budget (or learning-curve point) at which success >= 0.9 and the mean steps to goal over the successful
  rollouts is within 1.1 x the reference: the starts' mean optimum where known (MountainCar-HAPI-v0's grid;
  MountainCar-v0 through GoalReward: 97.55, the optimum averaged over its start distribution), else the best
  mean steps any algorithm and budget of the comparison reached with success >= 0.9.
- **Steps to 0.9 success**: the first evaluation step at which the success rate across seeds reaches 0.9
  (baselines: along the zoo-budget learning curve, and for the multiples of HAPI's also at the smaller budget's
  runs; HAPI: the first scale that reaches it).

Writes ``<out>/results.md``, ``<out>/success_vs_env_steps.png``, ``<out>/steps_to_goal_vs_env_steps.png`` and
``<out>/records.jsonl`` (one line per run, :func:`sb3_hapi.experiments.sweep.run_sweep`: an interrupted comparison resumes
where it stopped when rerun with the same arguments). :func:`run_one` is the per-run work, a pure function of
its arguments.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import difflib
import math
import shlex
import sys
import tempfile
import time
import warnings
from collections.abc import Mapping, Sequence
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
from sb3_hapi.experiments.report import _display, _name, _ok, parse_algo, write_report
from sb3_hapi.experiments.starts import (
    EVAL_ENVS,
    MOUNTAIN_CAR_GRID,
    NEAR_OPTIMAL_FACTOR,
    REFERENCE_MEAN_OPTIMUM,
    SUCCESS_TARGET,
    Start,
    evaluate_starts,
    evaluation_starts,
    is_near_optimal,
    make_eval_env,
    near_optimal_reference,
    rollout_summary,
)
from sb3_hapi.experiments.sweep import load_records, run_sweep, task_key
from sb3_hapi.experiments.zoo import HAPI_ALGOS, HapiExperimentManager, register

__all__ = ["EVAL_ENVS", "MOUNTAIN_CAR_GRID", "NEAR_OPTIMAL_FACTOR", "REFERENCE_MEAN_OPTIMUM", "SUCCESS_TARGET",
           "GoalCurveCallback", "Start", "evaluate_starts", "evaluation_starts", "is_near_optimal", "load_config", "main",
           "make_eval_env", "near_optimal_reference", "parse_algo", "rollout_summary", "run_one", "run_task",
           "scale_budget", "write_report"]

#: The callbacks of a config entry that end a run after a number of episodes, each with its episode-count arguments
#: (the first one the budget's label and ``collection_episodes``).
EPISODE_CALLBACKS: dict[str, tuple[str, ...]] = {
    "stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": ("max_episodes",),
    "sb3_hapi.callbacks.GoalEpisodeBudget": ("episodes", "goal_episodes"),
}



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


def _episode_callbacks(config: Mapping[str, Any]) -> list[tuple[dict[str, Any], tuple[str, ...]]]:
    """The episode-budget callbacks of ``config``: each one's keyword arguments and its episode-count names."""
    callbacks = config.get("callback") or []
    callbacks = callbacks if isinstance(callbacks, list) else [callbacks]
    return [(entry[name], counts) for entry in callbacks if isinstance(entry, dict)
            for name, counts in EPISODE_CALLBACKS.items() if name in entry]


def scale_budget(config: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """A copy of ``config`` with its budget times ``scale``: ``n_timesteps``, and the episode count if it stops by episodes."""
    scaled = copy.deepcopy(dict(config))
    scaled["n_timesteps"] = max(1, round(float(config["n_timesteps"]) * scale))
    for kwargs, counts in _episode_callbacks(scaled):
        for count in counts:
            kwargs[count] = max(1, round(kwargs[count] * scale))
        scaled["collection_episodes"] = kwargs[counts[0]]
    return scaled


def _budget_label(config: Mapping[str, Any]) -> str:
    episodes = [kwargs[counts[0]] for kwargs, counts in _episode_callbacks(config)]
    return f"{episodes[0]} episodes" if episodes else f"{int(config['n_timesteps'])} steps"


# ------------------------------------------------------------------------------------ summaries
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
    parser = argparse.ArgumentParser(prog="python -m sb3_hapi.experiments.compare", description=__doc__,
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
    parser.add_argument("--matched-to", default=None,
                        help="the HAPI entry of --algos whose mean env steps (scale 1) set the baselines' second budget "
                             "(default: hklspi when --algos has it, else none); 'none': no second budget")
    parser.add_argument("--curve-points", type=int, default=20, help="evaluations along each zoo-budget baseline run")
    parser.add_argument("--starts", type=int, default=None, metavar="N",
                        help="evaluate every policy from N starts of the task's start distribution (21 on "
                             "MountainCar-HAPI-v0: its grid, with known optima); default: one rollout from the "
                             "evaluation start")
    parser.add_argument("--workers", type=int, default=2, help="parallel runs (processes; 1 runs inline)")
    return parser


def matched_entry(matched_to: str | None, algos: Sequence[str]) -> str | None:
    """The ``--algos`` entry ``--matched-to`` names (``None``: no matched budget), or SystemExit when it names none.

    Unset, it is ``hklspi`` when the comparison has it, else none (said in a line when there are baselines to match).
    """
    hapi = [name for name in algos if parse_algo(name)[0] in HAPI_ALGOS]
    if matched_to is None:
        if "hklspi" in hapi:
            return "hklspi"
        if len(hapi) < len(algos):  # baselines that get no second budget
            print(f"no matched-budget baseline runs: --algos has no hklspi; pass --matched-to one of {', '.join(hapi)} "
                  "for them" if hapi else "no matched-budget baseline runs: --algos has no HAPI algorithm to match")
        return None
    if matched_to == "none":
        return None
    if matched_to not in hapi:
        close = difflib.get_close_matches(matched_to, hapi, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        listed = ", ".join(hapi) if hapi else "none: --algos has no HAPI algorithm"
        raise SystemExit(f"--matched-to {matched_to!r} is not a HAPI entry of --algos{hint}: pass one of {listed}, or "
                         "'none' for no matched-budget baseline runs")
    return matched_to


def recorded(records_path: Path, tasks: Sequence[Mapping[str, Any]]) -> tuple[list[dict[str, Any]], int]:
    """The complete records of ``tasks`` in ``records_path`` (same settings, seeds and log folder: the same
    :func:`~sb3_hapi.experiments.sweep.task_key`), and the number of other records there."""
    if not records_path.exists():
        return [], 0
    with warnings.catch_warnings():  # a cut-off last line (a run killed while recorded) is no record
        warnings.simplefilter("ignore")
        records = load_records(records_path)
    keys = {task_key(task) for task in tasks}
    mine = [record for record in records if record["key"] in keys]
    return mine, len(records) - len(mine)


def reuse_line(records_path: Path, tasks: Sequence[Mapping[str, Any]], what: str) -> str | None:
    """The line saying how many of ``tasks`` a rerun reuses from ``records_path`` (``None``: no records file)."""
    if not records_path.exists():
        return None
    mine, _ = recorded(records_path, tasks)
    failed = sum(record.get("status") == "failed" for record in mine)
    return (f"resuming from {records_path}: {len(mine)} of the {len({task_key(task) for task in tasks})} {what} run(s) "
            "are recorded and reused, not rerun" + (f" ({failed} of them failed, and stay so)" if failed else ""))


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    command = "python -m sb3_hapi.experiments.compare " + shlex.join(sys.argv[1:] if argv is None else argv)
    baselines = [a for a in args.algos if parse_algo(a)[0] not in HAPI_ALGOS]
    args.matched_to = matched_entry(args.matched_to, args.algos)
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
    if hapi_tasks and (line := reuse_line(records_path, hapi_tasks, "HAPI")):
        print(line)
    records = run_sweep(hapi_tasks, run_task, records_path, workers=args.workers) if hapi_tasks else []

    matched = None
    own_scale = 1.0 if 1.0 in args.hapi_scales else args.hapi_scales[0]
    reference = [r for r in _ok(records, variant=f"x{own_scale:g}") if _name(r) == args.matched_to]
    if args.matched_to is not None and reference:
        matched = math.ceil(float(np.mean([r["env_steps"] for r in reference])))
    elif args.matched_to is not None and baselines:
        print(f"no matched-budget baseline runs: every {args.matched_to} run at scale {own_scale:g} failed")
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
        if line := reuse_line(records_path, baseline_tasks, "baseline"):
            print(line)
        records = [*records, *run_sweep(baseline_tasks, run_task, records_path, workers=args.workers)]
    _, others = recorded(records_path, [*hapi_tasks, *baseline_tasks])
    if others:
        print(f"{records_path} also holds {others} record(s) of other settings (another --log-folder, seeds, budgets or "
              "configs), which this comparison does not use")
    write_report(records, args.env, args.algos, out, command, time.perf_counter() - start, args.workers,
                 None if matched is None else (args.matched_to, matched), args.starts)
    print(f"wrote {out / 'results.md'} and its plots ({len(records)} runs, {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()

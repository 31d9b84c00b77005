"""rl-baselines3-zoo (rl-zoo3) with LSPI, KLSPI, HLSPI and HKLSPI registered, so the zoo trains, tunes and replays them.

    python -m sb3_hapi.experiments.zoo train --algo hklspi --env MountainCar-HAPI-v0 --conf-file zoo_configs/hklspi.yml -f logs
    python -m sb3_hapi.experiments.zoo train --algo hklspi --env MountainCar-HAPI-v0 --conf-file zoo_configs/hklspi.yml \\
        -f logs -optimize --n-trials 50 --pruner none
    python -m sb3_hapi.experiments.zoo enjoy --algo hklspi --env MountainCar-HAPI-v0 -f logs --no-render --deterministic \\
        -n 1000

Every rl-zoo3 flag passes through; ``--num-threads`` defaults to 1 (on a small CPU machine torch's default
threading slows the small DQN/PPO networks down many times). Runs land in rl-zoo3's
layout, ``logs/<algo>/<env>_<n>/<env>.zip`` beside ``<env>/config.yml``. What this module adds to rl-zoo3:

- the four algorithms in ``rl_zoo3.utils.ALGOS`` and Optuna samplers for them in
  ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` (:func:`sample_hapi_params`);
- a trial whose solve is singular (:class:`~sb3_hapi.core.lstdq.NumericalError`) or whose sampled
  hyperparameters are rejected (``ValueError``) is pruned instead of ending the study (:func:`pruning_objective`);
  the configured hyperparameters that ``-optimize`` does not sample are checked once before the first trial, so an
  error of the YAML itself (``gamma: 1.0``) stops at once with its message instead of pruning every trial;
- numbers that PyYAML reads as strings are numbers again: YAML 1.1, which PyYAML follows, makes ``1e-3`` and ``1e6``
  strings (a float needs a dot, ``1.0e-3``), so a numeric hyperparameter of a HAPI algorithm (and ``n_timesteps``)
  written as a numeric string is converted with ``float``/``int`` (:func:`hapi_numbers`); any other string is
  passed on as written, for the algorithm's own check to reject;
- evaluation callbacks that score a HAPI model at collection milestones (when 1, 2, 4, 8, ... episodes have
  finished, the tree refitted on the samples so far) and on its final policy at the end of ``learn()``, so that
  rl-zoo3's plots get a learning curve at the cost of a few refits;
- ``plot_train`` with an episode window that fits the runs it plots (see :func:`episode_window`).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import inspect
import re
import sys
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import optuna
import rl_zoo3.exp_manager
import rl_zoo3.train
import yaml
from rl_zoo3.callbacks import TrialEvalCallback
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.monitor import LoadMonitorResultsError, load_results

import sb3_hapi  # noqa: F401  (registers the HAPI environments with gymnasium)
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI
from sb3_hapi.base import PolicyIterationAlgorithm
from sb3_hapi.experiments.configs import config_dir, config_file

__all__ = [
    "HAPI_ALGOS",
    "HapiEvalCallback",
    "HapiExperimentManager",
    "HapiTrialEvalCallback",
    "convert_hapi_params",
    "episode_window",
    "hapi_numbers",
    "main",
    "milestone_reached",
    "pruning_objective",
    "numeric_parameters",
    "register",
    "sample_hapi_params",
    "sampled_names",
]

HAPI_ALGOS: dict[str, type[PolicyIterationAlgorithm]] = {"lspi": LSPI, "klspi": KLSPI, "hlspi": HLSPI, "hklspi": HKLSPI}

# Errors that mean "these hyperparameters do not work here", not "the code is broken":
# ``NumericalError`` (a singular LSTDQ system) is an ArithmeticError, ``LinAlgError`` a ValueError.
PRUNED_ERRORS: tuple[type[Exception], ...] = (ArithmeticError, ValueError)

#: Numeric keys of a config entry that rl-zoo3 reads itself, beside the algorithm's keyword arguments.
ZOO_NUMBERS: dict[str, type[int] | type[float]] = {"n_timesteps": int, "n_envs": int}
_INTEGER = re.compile(r"[+-]?\d+")
_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")  # not "nan" or "inf": those stay strings


# ------------------------------------------------------------------ YAML numbers
def numeric_parameters(cls: type) -> dict[str, type[int] | type[float]]:
    """Return the constructor keyword arguments of ``cls`` (over its MRO) that take a number, each ``int`` or ``float``.

    Read from the annotations: one naming ``float`` (``float | Sequence[float] | None``) is a float, else one naming
    ``int`` (``int | None``) an int; a subclass's annotation wins over its parents'.
    """
    kinds: dict[str, type[int] | type[float]] = {}
    for klass in reversed(cls.__mro__):
        init = vars(klass).get("__init__")
        if init is None or klass is object:
            continue
        for parameter in inspect.signature(init).parameters.values():
            annotation = parameter.annotation
            text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
            if re.search(r"\bfloat\b", text):
                kinds[parameter.name] = float
            elif re.search(r"\bint\b", text):
                kinds[parameter.name] = int
    return kinds


def _number(value: Any, kind: type[int] | type[float]) -> Any:
    """``value`` as a number if it is a numeric string (or a list of them), else unchanged."""
    if isinstance(value, list):
        return [_number(item, kind) for item in value]
    if not isinstance(value, str):
        return value
    text = value.strip()
    if _INTEGER.fullmatch(text):
        return int(text) if kind is int else float(text)
    if _DECIMAL.fullmatch(text):
        number = float(text)
        # an integer parameter given as 1e6 is the int 1000000; 2.5 stays a float for the model's own check
        return int(number) if kind is int and number.is_integer() else number
    return value


def hapi_numbers(hyperparams: dict[str, Any], algo: str) -> dict[str, Any]:
    """Return a config entry of ``algo`` with its numeric strings as numbers: ``{"ridge": "1e-3"}`` -> ``{"ridge": 0.001}``.

    PyYAML implements YAML 1.1, where a float needs a dot: ``1e-3`` and ``1e6`` load as strings. A string that is a
    decimal number (``_DECIMAL``: not ``nan``/``inf``) becomes a float, or an int for an integer parameter when it is
    whole (``n_timesteps: 1e6`` -> 1000000); any other value, or a key that takes no number, is kept as written.
    """
    kinds = {**ZOO_NUMBERS, **numeric_parameters(HAPI_ALGOS[algo])}
    return {key: _number(value, kinds[key]) if key in kinds else value for key, value in hyperparams.items()}


# ------------------------------------------------------------------ Optuna samplers
def convert_hapi_params(params: dict[str, Any], *, algo: str = "hklspi",
                        defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Constructor keyword arguments from sampled Optuna parameters (``trial.params``).

    ``kernel_width_scale`` multiplies the configured ``kernel_widths`` (from ``defaults``, the YAML entry);
    every other parameter is already a constructor keyword argument.
    """
    hyperparams = dict(params)
    scale = hyperparams.pop("kernel_width_scale", None)
    base = (defaults or {}).get("kernel_widths")
    if scale is not None and base is not None:
        hyperparams["kernel_widths"] = [float(width) * float(scale) for width in base]
    return hyperparams


def sample_hapi_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any], *,
                       algo: str = "hklspi", defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """Sample the hyperparameters of ``algo`` for one Optuna trial (rl-zoo3's sampler signature).

    Ranges follow what the paper and the ablations (``docs/results/ablation_mountaincar.md``) found sensitive: the ridge,
    exploration (eta, sticky steps), the online re-solve interval and growth, the features (kernel width scale and
    ALD threshold, or polynomial degree) and, for the hierarchy, ``beta``, ``n_min`` and the collection policy.

    :param defaults: the configured hyperparameters (the widths to scale); ``None`` keeps the default widths.
    """
    cls = HAPI_ALGOS[algo]
    params: dict[str, Any] = {
        "ridge": trial.suggest_float("ridge", 1e-6, 1e-1, log=True),
        "exploration_rate": trial.suggest_float("exploration_rate", 0.0, 0.3),
        "sticky_steps": trial.suggest_categorical("sticky_steps", [1, 5, 10, 20]),
        "train_freq": trial.suggest_categorical("train_freq", [25, 50, 100, 250]),
        "resolve_growth": trial.suggest_categorical("resolve_growth", [0.0, 0.1, 0.2, 0.5]),
    }
    if issubclass(cls, KLSPI):
        if (defaults or {}).get("kernel_widths") is not None:
            params["kernel_width_scale"] = trial.suggest_float("kernel_width_scale", 0.25, 4.0, log=True)
        params["ald_threshold"] = trial.suggest_float("ald_threshold", 1e-3, 0.3, log=True)
    else:
        params["degree"] = trial.suggest_int("degree", 2, 6)
    if cls.hierarchical:
        params["beta"] = trial.suggest_float("beta", 0.1, 0.6)
        params["n_min"] = trial.suggest_int("n_min", 10, 400, log=True)
        params["collection_policy"] = trial.suggest_categorical("collection_policy", ["online", "tree"])
    return convert_hapi_params(params, algo=algo, defaults=defaults)


# ------------------------------------------------------------ pruning and evaluation
def pruning_objective(objective: Callable[[optuna.Trial], float]) -> Callable[[optuna.Trial], float]:
    """Wrap an Optuna objective so a trial raising NumericalError (any ArithmeticError) or ValueError is pruned.

    rl-zoo3 prunes ``ValueError``/``AssertionError`` raised inside ``learn()`` only; a rejected
    hyperparameter raises in the constructor and a singular solve raises ``NumericalError``, either of
    which would otherwise end the whole study. An error of the configured (not sampled) hyperparameters
    never gets here: :class:`HapiExperimentManager` checks them before the first trial.
    """

    @functools.wraps(objective)
    def wrapped(trial: optuna.Trial) -> float:
        try:
            return objective(trial)
        except PRUNED_ERRORS as error:
            reason = f"{type(error).__name__}: {error}"
            print(f"Trial {trial.number} pruned ({reason})")
            trial.set_user_attr("pruned_reason", reason)
            raise optuna.TrialPruned(reason) from error

    return wrapped


class _FinalPolicyEvaluation(EvalCallback):
    """For a HAPI model: evaluations at collection milestones and one of the final policy at the end of ``learn()``.

    A HAPI model is evaluated when the collection episodes finished so far (over all envs) reach 1, 2, 4, 8, ...
    (:func:`milestone_reached`), on the tree refitted on the samples so far, and once more on the final policy
    (unless the last milestone already evaluated those samples). So ``evaluations.npz`` holds a short learning curve,
    which rl-zoo3's ``all_plots`` and ``plot_from_file`` draw (they skip runs with a single evaluation), and a few
    refits cost what a log-spaced curve needs. ``eval_freq`` keeps rl-zoo3's meaning for other models; for a HAPI
    model only ``eval_freq <= 0`` matters (no evaluation). Other models are evaluated as rl-zoo3 does.
    """

    #: Whether a HAPI model is evaluated at the collection milestones (else only its final policy).
    milestones: bool = True
    _evaluated_at: int | None = None
    _episodes: int = 0

    def _on_step(self) -> bool:
        if not isinstance(self.model, PolicyIterationAlgorithm):
            return super()._on_step()
        finished = int(np.sum(self.locals.get("dones", 0)))
        reached = milestone_reached(self._episodes, self._episodes + finished)
        self._episodes += finished
        if self.milestones and reached and self.eval_freq > 0:
            return self._evaluate_now()
        return True

    def _evaluate_now(self) -> bool:
        """EvalCallback's evaluation (log, ``evaluations.npz``, best model) at this step, whatever ``eval_freq``."""
        self._evaluated_at = self.num_timesteps
        if isinstance(self.model, PolicyIterationAlgorithm):
            self.model.refresh_tree()  # the tree on the samples so far (a no-op after the final fit)
        eval_freq, self.eval_freq = self.eval_freq, 1  # EvalCallback evaluates when n_calls % eval_freq == 0
        try:
            return EvalCallback._on_step(self)
        finally:
            self.eval_freq = eval_freq

    def _on_training_end(self) -> None:
        # rl-zoo3 calls on_training_end of its first callback a second time: evaluate once per model state.
        model = self.model
        if isinstance(model, PolicyIterationAlgorithm) and self.eval_freq > 0 and self._evaluated_at != self.num_timesteps:
            self._evaluate_now()
            self._on_final_evaluation()
        super()._on_training_end()

    def _on_final_evaluation(self) -> None:
        """Called after the final policy's evaluation (``last_mean_reward`` holds its mean reward)."""


def milestone_reached(before: int, after: int) -> bool:
    """Whether the episode count passed a power of two (1, 2, 4, ...) going from ``before`` to ``after``."""
    return after > 0 and 1 << (after.bit_length() - 1) > before


class HapiEvalCallback(_FinalPolicyEvaluation):
    """rl-zoo3's evaluation callback (``--eval-freq``); a HAPI model is evaluated at the collection milestones (1, 2,
    4, ... episodes) and on its final policy."""


class HapiTrialEvalCallback(_FinalPolicyEvaluation, TrialEvalCallback):
    """rl-zoo3's Optuna trial callback; a HAPI model reports one value to the trial, its final policy's mean reward."""

    milestones = False

    def _on_final_evaluation(self) -> None:
        self.eval_idx += 1
        self.trial.report(self.last_mean_reward, self.eval_idx)


def sampled_names(sampler: Callable[..., dict[str, Any]], n_actions: int) -> set[str]:
    """Return the names of the Optuna parameters that ``sampler`` suggests (one throwaway in-memory trial)."""
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # no "A new study created in memory" before the real one
    try:
        trial = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0)).ask()
    finally:
        optuna.logging.set_verbosity(verbosity)
    sampler(trial, n_actions, 1, {})
    return set(trial.params)


class HapiExperimentManager(ExperimentManager):
    """rl-zoo3's ExperimentManager with pruning on numerical failures, HAPI-aware samplers and YAML numbers."""

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        hyperparams, saved_hyperparams = super().read_hyperparameters()
        if self.algo in HAPI_ALGOS:
            # PyYAML reads 1e-3 and 1e6 as strings (YAML 1.1): give the algorithm and rl-zoo3's n_timesteps numbers
            hyperparams = hapi_numbers(hyperparams, self.algo)
            saved_hyperparams = OrderedDict((key, hyperparams[key]) for key in saved_hyperparams)
        return hyperparams, saved_hyperparams

    def objective(self, trial: optuna.Trial) -> float:
        return pruning_objective(super().objective)(trial)

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
        # The HAPI envs set info["is_success"]: the monitor files record it, so rl-zoo3's plot_train draws success.
        if not self.monitor_kwargs and records_success(self.env_name.gym_id):
            self.monitor_kwargs = {"info_keywords": ("is_success",)}
        return super().create_envs(n_envs, eval_env, no_log)

    def hyperparameters_optimization(self) -> None:
        if self.algo in HAPI_ALGOS:
            # The sampler scales the configured kernel widths, so it needs this experiment's hyperparameters.
            HYPERPARAMS_SAMPLER[self.algo] = functools.partial(sample_hapi_params, algo=self.algo,
                                                               defaults=dict(self._hyperparams))
            self._check_fixed_hyperparameters()
        super().hyperparameters_optimization()

    def _check_fixed_hyperparameters(self) -> None:
        """Build the model once (no ``learn()``) with the configured hyperparameters that the sampler does not tune.

        Invalid on their own, they would make every trial raise the same error and be pruned, and the study end
        with Optuna's unrelated "No trials are completed yet"; so that ``ValueError``/``TypeError`` is raised now,
        naming the config file.
        """
        tuned = sampled_names(HYPERPARAMS_SAMPLER[self.algo], self.n_actions)
        fixed = {key: value for key, value in self._hyperparams.items() if key not in tuned}
        env = self.create_envs(1, no_log=True)
        try:
            ALGOS[self.algo](env=env, seed=None, verbose=0, device=self.device, **fixed)
        except (ValueError, TypeError) as error:
            kind = TypeError if isinstance(error, TypeError) else ValueError
            raise kind(
                f"{self.config}: the {self.env_name.gym_id} hyperparameters that -optimize does not sample are invalid "
                f"on their own, so every trial would fail; fix them in the config file (or override with -params): {error}"
            ) from error
        finally:
            env.close()

    def load_trial(self, storage: str, study_name: str, trial_id: int | None = None, convert: bool = True) -> dict[str, Any]:
        if self.algo not in HAPI_ALGOS or not convert:
            return super().load_trial(storage, study_name, trial_id, convert)
        params = super().load_trial(storage, study_name, trial_id, convert=False)
        return convert_hapi_params(params, algo=self.algo, defaults=self._config_entry())

    def _config_entry(self) -> dict[str, Any] | None:
        """This env's entry of the YAML config (``None`` for a Python config)."""
        if not self.config.endswith((".yml", ".yaml")):
            return None
        entries = yaml.safe_load(Path(self.config).read_text())
        entry = entries.get(self.env_name.gym_id, entries.get("default"))
        return None if entry is None else hapi_numbers(entry, self.algo)


def records_success(env_id: str) -> bool:
    """Whether the env sets ``info["is_success"]`` at every episode's end (the HAPI envs do)."""
    spec = gym.envs.registry.get(env_id)
    entry = spec.entry_point if spec is not None else None
    return isinstance(entry, str) and entry.startswith("hapi_envs.")


# ------------------------------------------------------------------ registration
def register() -> None:
    """Make rl-zoo3 know the HAPI algorithms, their samplers and callbacks (idempotent)."""
    ALGOS.update(HAPI_ALGOS)
    for name in HAPI_ALGOS:
        HYPERPARAMS_SAMPLER.setdefault(name, functools.partial(sample_hapi_params, algo=name))
        HYPERPARAMS_CONVERTER.setdefault(name, functools.partial(convert_hapi_params, algo=name))
    # rl-zoo3 builds these by their module-level names inside ExperimentManager and train().
    setattr(rl_zoo3.exp_manager, "EvalCallback", HapiEvalCallback)  # noqa: B010
    setattr(rl_zoo3.exp_manager, "TrialEvalCallback", HapiTrialEvalCallback)  # noqa: B010
    setattr(rl_zoo3.train, "ExperimentManager", HapiExperimentManager)  # noqa: B010


# rl-zoo3's scripts (as its own ``rl_zoo3.cli``), imported on use: the plot scripts need seaborn and pandas.
SCRIPTS: dict[str, tuple[str, str]] = {
    "train": ("rl_zoo3.train", "train"),
    "enjoy": ("rl_zoo3.enjoy", "enjoy"),
    "plot_train": ("rl_zoo3.plots", "plot_train"),
    "plot_from_file": ("rl_zoo3.plots", "plot_from_file"),
    "all_plots": ("rl_zoo3.plots", "all_plots"),
}


def _with_config(args: list[str]) -> list[str]:
    """``train`` flags with the packaged ``zoo_configs/<algo>.yml`` as ``--conf-file`` unless one is given.

    A ``--conf-file`` that names no existing path but a packaged file (``hklspi_paper`` or ``hklspi_paper.yml``)
    resolves to that file, so the shipped configs work from any folder after ``pip install``.
    """
    args = list(args)
    for flag in ("--conf-file", "-conf", "--conf"):
        if flag in args and args.index(flag) + 1 < len(args):
            i = args.index(flag) + 1
            args[i] = str(config_file(args[i]))
            return args
    algo = next((args[i + 1] for i, a in enumerate(args[:-1]) if a == "--algo"), None)
    if algo is not None and (config_dir() / f"{algo}.yml").is_file():
        args += ["--conf-file", str(config_dir() / f"{algo}.yml")]
    return args


#: rl-zoo3's plot_train window (episodes), kept where every plotted run has at least twice as many episodes.
PLOT_TRAIN_WINDOW = 100


def episode_window(args: list[str]) -> int:
    """``plot_train``'s rolling window for the runs that ``args`` select: rl-zoo3's 100 episodes, or half the episodes
    of the shortest run where that is fewer (plot_train draws nothing for a run shorter than its window, and a HAPI
    run collects tens of episodes), at least 1."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("-a", "--algo", default="")
    parser.add_argument("-e", "--env", nargs="+", default=[])
    parser.add_argument("-f", "--exp-folder", default="")
    known, _ = parser.parse_known_args(args)
    log_path = Path(known.exp_folder) / known.algo
    runs = [run for run in log_path.iterdir() if run.is_dir() and any(env in run.name for env in known.env)] \
        if log_path.is_dir() else []
    counts = []
    for run in runs:
        try:
            counts.append(len(load_results(str(run))))
        except LoadMonitorResultsError:
            continue
    return max(1, min([PLOT_TRAIN_WINDOW, *(count // 2 for count in counts)]))


def main(argv: list[str] | None = None) -> None:
    """``python -m sb3_hapi.experiments.zoo SCRIPT [rl-zoo3 flags]``: register, then run rl-zoo3's own SCRIPT."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SCRIPTS:
        raise SystemExit(f"usage: python -m sb3_hapi.experiments.zoo {{{','.join(SCRIPTS)}}} [rl-zoo3 flags]\n\n{__doc__}")
    script, rest = argv[0], argv[1:]
    if script == "train":
        rest = _with_config(rest)
    if script == "plot_train" and not {"-w", "--episode-window"} & set(rest):
        rest = [*rest, "--episode-window", str(episode_window(rest))]
    if script in ("train", "enjoy") and "--num-threads" not in rest:
        rest = ["--num-threads", "1", *rest]
    register()
    saved_argv = sys.argv
    sys.argv = [f"python -m sb3_hapi.experiments.zoo {script}", *rest]
    module, function = SCRIPTS[script]
    try:
        getattr(importlib.import_module(module), function)()
    finally:
        sys.argv = saved_argv


if __name__ == "__main__":
    main()

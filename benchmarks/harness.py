"""What the benchmarks share: the goal tasks, paired runs, the candidates a fit compared, records and report pieces.

Every benchmark runs from the repository root as ``python -m benchmarks.<name>`` and imports the library's public API
alone (the names of ``__all__`` of the modules the API reference documents); ``tests/test_benchmarks.py`` checks it.

- **Tasks**: the four goal tasks of ``benchmarks.generality`` (also measured by ``benchmarks.selection_oracle`` and
  ``benchmarks.split_changes``), their training and evaluation envs and ``zoo_configs/<algo>.yml``'s settings.
- **Paired runs**: :func:`learn_hklspi` collects and fits HKLSPI, :func:`paired_klspi` fits KLSPI on its replay buffer
  (the same samples), so that the two differ in the hierarchy alone.
- **Candidates**: :func:`compared_candidates`, every tree the model-based choice compared
  (``model.last_fit.comparison``), and :class:`TreePolicy` to roll one out.
- **Records and reports**: resumable JSON lines through :func:`sb3_hapi.experiments.sweep.run_sweep`; the command
  line a report names, seeds, paths, intervals, and the atomic write of a report.
"""

from __future__ import annotations

import math
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

import gymnasium as gym
import numpy as np

from hapi_envs import register_envs
from sb3_hapi import HKLSPI, KLSPI, GoalReward, HierarchyConfig, batch_from_buffer
from sb3_hapi.core.config import config_fields
from sb3_hapi.core.stages import Comparison
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.experiments.compare import load_config, make_eval_env
from sb3_hapi.experiments.configs import config_dir
from sb3_hapi.experiments.sweep import t_interval, wilson_interval
from sb3_hapi.save_util import write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "records"
RESULTS = ROOT / "docs" / "results"
#: An env, its id, or a function that makes one (called inside the timed part of a run, as a user's script would).
EnvSource: TypeAlias = gym.Env | str | Callable[[], gym.Env | str]


# ------------------------------------------------------------------------------------ tasks
@dataclass(frozen=True)
class Task:
    """A goal task: its rl-zoo3 id, HAPI budgets (episodes), baseline budgets (steps) and evaluation starts."""

    env_id: str
    label: str
    episodes: tuple[int, ...]
    budgets: Mapping[str, int]
    starts: int = 20
    hapi_seeds: int | None = None
    """At most this many HKLSPI/KLSPI seeds (None: ``--seeds``)."""
    slow_from: int | None = None
    """HAPI budgets of at least this many episodes run after the baselines (minutes each on a shared CPU)."""


TASKS: dict[str, Task] = {
    "MountainCar-HAPI-v0": Task("MountainCar-HAPI-v0", "MountainCar-HAPI-v0 (2-D, paper)", (3, 10, 30),
                                {"dqn": 120_000, "ppo": 200_000}, starts=21),
    # 100 episodes: about 20,000 steps (the 200-step time limit), the budget of issue 14's target
    "MountainCar-v0": Task("MountainCar-v0", "MountainCar-v0 + GoalReward", (5, 10, 30, 100),
                           {"dqn": 120_000, "ppo": 200_000}),
    # Collection explores with held random actions until the first goal; the fits cost one to a few minutes here
    "MountainCar3D-HAPI-v0": Task("MountainCar3D-HAPI-v0", "MountainCar3D-HAPI-v0 (4-D)", (3, 10, 20),
                                  {"dqn": 100_000, "ppo": 200_000}, slow_from=10),
    "P3ATTracker-HAPI-v0": Task("P3ATTracker-HAPI-v0", "P3-AT tracker", (100, 300, 1000),
                                {"dqn": 30_000, "ppo": 100_000}),
}
QUICK_EPISODES = {"MountainCar-HAPI-v0": 3, "MountainCar-v0": 10, "MountainCar3D-HAPI-v0": 3, "P3ATTracker-HAPI-v0": 100}
QUICK_STARTS = 5
#: Keys of a zoo_configs entry that are rl-zoo3's, not constructor keyword arguments.
ZOO_KEYS = {"n_timesteps", "policy", "callback", "collection_episodes", "env_wrapper", "normalize", "n_envs"}


def constructor_kwargs(env_id: str, algo: str) -> dict[str, Any]:
    """The keyword arguments ``zoo_configs/<algo>.yml`` fixes for ``env_id`` ({} without an entry)."""
    try:
        entry = load_config(config_dir(), algo, env_id)
    except KeyError:
        return {}
    return {key: value for key, value in entry.items() if key not in ZOO_KEYS}


def make_train_env(env_id: str) -> gym.Env:
    """The training (collection) env: MountainCar-v0 through GoalReward, the others as registered."""
    register_envs()
    env = gym.make(env_id)
    return env if env_id != "MountainCar-v0" else GoalReward(env)


def make_task_eval_env(env_id: str) -> gym.Env:
    """The env a task's policies are evaluated on, drawing from its start distribution (MountainCar-v0: GoalReward)."""
    config = {"env_wrapper": "sb3_hapi.wrappers.GoalReward"} if env_id == "MountainCar-v0" else None
    return make_eval_env(env_id, config, random_start=True)


# ------------------------------------------------------------------------------------ paired runs
def one_thread() -> None:
    """One torch thread in this process: runs go side by side in worker processes on a shared machine."""
    import torch

    torch.set_num_threads(1)


def _env(env: EnvSource) -> gym.Env | str:
    return env() if callable(env) else env


def learn_hklspi(env: EnvSource, seed: int, total_timesteps: int | None = None,
                 **kwargs: Any) -> tuple[HKLSPI, float]:
    """``HKLSPI(env, seed=seed, **kwargs).learn(total_timesteps)`` and its wall time in seconds (the env made inside)."""
    start = time.perf_counter()
    model = HKLSPI(_env(env), seed=seed, **kwargs).learn(total_timesteps)
    return model, time.perf_counter() - start


def flat_kwargs(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """HKLSPI's keyword arguments without the hierarchy's: the ones KLSPI takes."""
    hierarchy = set(config_fields(HierarchyConfig))
    return {name: value for name, value in kwargs.items() if name not in hierarchy}


def paired_klspi(model: HKLSPI, env: EnvSource, seed: int, **kwargs: Any) -> tuple[KLSPI, float]:
    """``KLSPI(env, seed=seed, **kwargs)`` fitted on ``model``'s replay buffer (paired: the same samples), and its time."""
    assert model.replay_buffer is not None
    start = time.perf_counter()
    flat = KLSPI(_env(env), seed=seed, **kwargs).fit(model.replay_buffer)
    return flat, time.perf_counter() - start


# The paper's mountain-car settings (section IV-B), `benchmarks.mountain_car_tables --config paper` (the configs named
# here are its others) and the base of `benchmarks.ablation --base paper`: widths (0.5, 0.05), gamma 0.9, beta 0.3,
# N_min 100, eta 0.1, plain epsilon-greedy, a KLSPI (own ALD dictionary, random initial policy) per sub-MDP, an (almost)
# unregularised LSTDQ: the paper has no ridge. 1e-8 came out best of the unstated choices in the paper ablation
# (Model 1, N = 10, seeds 0-49: 0.84 success against 0.66 at 1e-6) and then raised the success rate in 13 of the 15
# cells at 100 runs each, both on the literal left wall; `paper_ridge_1e-6` keeps the earlier choice for comparison.
# The ALD threshold 0.01 is the paper's one stated value (section IV-C, the robot; IV-B gives none); the library's
# 0.05, used before, is `paper_ald_0.05`. The online re-solve every 50 steps stands for the paper's "every time step"
# at a fraction of its cost. One tree, as the paper (selection=None: no model-based choice among candidate trees).
MOUNTAIN_CAR_PAPER: dict[str, Any] = dict(
    kernel_widths=(0.5, 0.05), gamma=0.9, beta=0.3, n_min=100, exploration_rate=0.1, sticky_steps=1, goal_episodes=0,
    bound_values=False, train_freq=50, resolve_growth=0.0, shared_features=False, node_init="random", ridge=1e-8,
    ald_threshold=0.01, selection=None, split_tolerance=0.0)
FEW_GOALS = 2  # a collection that reached the goal at most this often


def goals_collected(model: HKLSPI) -> int:
    """How often the model's collection reached the goal: the terminated (not timed-out) transitions of its buffer."""
    assert model.replay_buffer is not None
    return int(batch_from_buffer(model.replay_buffer).terminated.sum())


# ------------------------------------------------------------------------------------ candidates
def compared_candidates(model: HKLSPI, seed: int) -> Comparison:
    """The trees (candidates, then the flat fit) and samples the model-based choice of ``model``'s last fit compared."""
    comparison = None if model.last_fit is None else model.last_fit.comparison
    if comparison is None:
        raise RuntimeError(f"no model-based choice ran for seed {seed}: too few goals or episode starts were collected, "
                           "so one tree was fitted")
    return comparison


class TreePolicy:
    """``predict`` of one candidate tree on a raw observation, on float64 rows as :class:`~sb3_hapi.HAPIPolicy` acts."""

    def __init__(self, tree: DecompositionTree):
        self.tree = tree

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[int, None]:
        return int(self.tree.predict(np.asarray(obs, dtype=np.float64).reshape(1, -1))[0]), None


# ------------------------------------------------------------------------------------ records and reports
def command_line(name: str, argv: Sequence[str] | None = None) -> str:
    """``python -m benchmarks.<name> ARGS``, the command a report names (``argv`` None: this process's arguments)."""
    args = shlex.join(sys.argv[1:] if argv is None else argv)
    return f"python -m benchmarks.{name}" + (f" {args}" if args else "")


def parse_seeds(text: str) -> list[int]:
    """``"100"``: seeds 0 to 99; ``"20-39"``: seeds 20 to 39."""
    if "-" in text:
        first, last = (int(part) for part in text.split("-", 1))
        return list(range(first, last + 1))
    return list(range(int(text)))


def git_commit() -> str:
    """``git describe --always --dirty`` of the checkout ("unknown" outside git)."""
    result = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True,
                            check=False)
    return result.stdout.strip() or "unknown"


def relative(path: Path) -> str:
    """``path`` relative to the repository root where it lies inside it."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def mean_interval(values: Sequence[float], floor: float | None = None) -> tuple[float | None, float, float]:
    """``(mean, lo, hi)`` with a Student t 95% interval, ``lo`` clipped at ``floor``; ``(None, nan, nan)`` for none."""
    if not values:
        return None, math.nan, math.nan
    lo, hi = t_interval(values)
    return float(np.mean(values)), lo if floor is None else max(lo, floor), hi


def interval_text(mean: float | None, lo: float, hi: float, spec: str) -> str:
    """``mean [lo, hi]``; the mean alone without an interval (one value); ``-`` without a mean."""
    if mean is None:
        return "-"
    return f"{mean:{spec}}" if math.isnan(lo) else f"{mean:{spec}} [{lo:{spec}}, {hi:{spec}}]"


def rate_text(successes: int, n: int) -> str:
    """``rate [lo, hi]`` with a Wilson 95% interval."""
    lo, hi = wilson_interval(successes, n)
    return f"{successes / n:.2f} [{lo:.2f}, {hi:.2f}]"


def write_report(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (its folder made first); returns ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text)
    return path

"""The SB3 / rl-zoo3 workflow of issue 28: configs for every task, the progress bar, warnings at the user's line,
the examples and the small fixes."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
import yaml

from hapi_envs import ENV_IDS
from sb3_hapi import HKLSPI
from sb3_hapi.experiments.compare import load_config, scale_budget

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "zoo_configs"
#: The evaluation-only P3-AT variant (400-step noise-free rollouts from a fixed start) is not trained on.
TRAINING_ENV_IDS = [env_id for env_id in ENV_IDS if env_id != "P3ATTrackerEval-HAPI-v0"]
GOAL_TASKS = ["MountainCar-v0", "Acrobot-v1"]
ALGOS = ["hklspi", "hlspi", "klspi", "lspi", "dqn", "ppo"]


# ------------------------------------------------------------------------------------ zoo configs
@pytest.mark.parametrize("algo", ALGOS)
def test_every_registered_training_env_and_goal_task_has_an_entry(algo: str) -> None:
    entries = yaml.safe_load((CONFIGS / f"{algo}.yml").read_text())
    missing = [env_id for env_id in [*TRAINING_ENV_IDS, *GOAL_TASKS] if env_id not in entries]
    assert not missing, f"zoo_configs/{algo}.yml has no entry for {missing}"
    for env_id in GOAL_TASKS:  # Gymnasium's tasks as they are, given the goal reward by rl-zoo3's env_wrapper
        assert entries[env_id]["env_wrapper"] == "sb3_hapi.wrappers.GoalReward"
    assert "P3ATTrackerEval-HAPI-v0" not in entries


def test_the_baselines_use_rl_zoos_published_hyperparameters_for_gymnasiums_tasks() -> None:
    rl_zoo3 = pytest.importorskip("rl_zoo3")
    published = Path(rl_zoo3.__file__).parent / "hyperparams"
    for algo in ("dqn", "ppo"):
        theirs = yaml.safe_load((published / f"{algo}.yml").read_text())
        ours = yaml.safe_load((CONFIGS / f"{algo}.yml").read_text())
        for env_id in GOAL_TASKS:
            assert {k: v for k, v in ours[env_id].items() if k != "env_wrapper"} == theirs[env_id], (algo, env_id)


def test_a_goal_episode_budget_scales_with_the_comparisons_budget() -> None:
    config = load_config(CONFIGS, "hklspi", "MountainCar-v0")
    doubled = scale_budget(config, 2)
    budget = doubled["callback"][0]["sb3_hapi.callbacks.GoalEpisodeBudget"]
    assert budget == {"episodes": 60, "goal_episodes": 60} and doubled["collection_episodes"] == 60


@pytest.mark.parametrize("env_id", ["MountainCar3D-HAPI-v0", "Acrobot-v1"])
def test_zoo_train_finds_the_hyperparameters_of_the_new_entries(env_id: str, tmp_path: Path) -> None:
    """``python -m sb3_hapi.experiments.zoo train --algo hklspi --env ...`` with the packaged config (tiny budget: -n)."""
    pytest.importorskip("rl_zoo3")
    from sb3_hapi.experiments.zoo import main

    logs = tmp_path / "logs"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 300 steps reach no goal: the fit says so
        main(["train", "--algo", "hklspi", "--env", env_id, "-f", str(logs), "-n", "300", "--seed", "0", "--eval-freq",
              "-1"])
    run = logs / "hklspi" / f"{env_id}_1"
    saved = dict(yaml.load((run / env_id / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert saved["collection_episodes"] in (10, 20) and "sb3_hapi.callbacks.GoalEpisodeBudget" in str(saved["callback"])
    model = HKLSPI.load(run / f"{env_id}.zip")
    assert model.num_timesteps == 300 and model.tree is not None


# ------------------------------------------------------------------------------------ warnings
def test_a_warning_of_the_fit_during_learn_points_at_the_users_call() -> None:
    """CartPole's terminations are failures: the final fit (inside SB3's callbacks) warns, at this file's line."""
    model = HKLSPI("CartPole-v1", seed=0, collection_episodes=3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(total_timesteps=300)
    hapi = [w for w in caught if w.category.__name__ == "HAPIWarning"]
    assert hapi and all(w.filename == __file__ for w in hapi), [(w.filename, w.lineno) for w in hapi]


def test_a_warning_of_fit_points_at_the_users_call() -> None:
    import gymnasium as gym

    from hapi_envs.chain import chain_transitions
    from sb3_hapi import HLSPI, replay_buffer_from_arrays

    env = gym.make("Chain-HAPI-v0")
    data = chain_transitions()
    buffer = replay_buffer_from_arrays(data.obs, data.actions, data.rewards, data.next_obs, data.terminated,
                                       env.observation_space, env.action_space)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        HLSPI(env, seed=0, n_min=20, feature_scale=10 / 201).fit(buffer)  # the quartic basis's max V <= 0: no split, a warning
    hapi = [w for w in caught if w.category.__name__ == "HAPIWarning"]
    assert hapi and all(w.filename == __file__ for w in hapi), [(w.filename, w.lineno) for w in hapi]


# ------------------------------------------------------------------------------------ small fixes
def test_plot_local_policies_1d_takes_a_model() -> None:
    pytest.importorskip("matplotlib")
    import gymnasium as gym
    import matplotlib.pyplot as plt
    import numpy as np

    from hapi_envs.chain import chain_states, chain_transitions
    from sb3_hapi import replay_buffer_from_arrays
    from sb3_hapi.experiments.plotting import plot_local_policies_1d

    env = gym.make("Chain-HAPI-v0")
    data = chain_transitions()
    buffer = replay_buffer_from_arrays(data.obs, data.actions, data.rewards, data.next_obs, data.terminated,
                                       env.observation_space, env.action_space)
    model = HKLSPI(env, n_min=20, seed=0, kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0).fit(buffer)
    ax = plot_local_policies_1d(model, chain_states())
    assert model.tree is not None and len(ax.lines) >= len(model.tree) + 1
    plt.close("all")


def test_main_names_the_flat_candidate_after_the_linear_or_kernel_algorithm(capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_hapi.__main__ import main

    main(["--algo", "hlspi", "--episodes", "3"])
    out = capsys.readouterr().out
    assert "flat (LSPI on the same samples)" in out and "KLSPI on the same samples" not in out


def test_report_plots_without_a_success_draw_no_empty_legend(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from sb3_hapi.experiments.report import _plot

    rows = [{"env_steps": 100, "rate": 0.0, "rate_lo": 0.0, "rate_hi": 0.5, "steps": None, "steps_lo": None,
             "steps_hi": None}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "No artists with labels found to put in legend"
        paths = _plot([{"name": "hklspi", "label": "HKLSPI", "rows": rows, "curve": False}], tmp_path, "Chain-HAPI-v0",
                      200)
    assert [p.name for p in paths] == ["success_vs_env_steps.png", "steps_to_goal_vs_env_steps.png"]


def test_chain_fig5_writes_outside_docs_results_unless_told(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import subprocess
    import sys

    from benchmarks import chain_fig5

    ignored = subprocess.run(["git", "check-ignore", "-q", str(chain_fig5.SCRATCH / "chain_fig5.md")], cwd=ROOT)
    assert ignored.returncode == 0, "the default output folder must not be committed"
    monkeypatch.setattr(chain_fig5, "SCRATCH", tmp_path / "scratch")
    monkeypatch.setattr(chain_fig5, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(sys, "argv", ["chain_fig5.py", "--seeds", "1"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chain_fig5.main()
    assert (tmp_path / "scratch" / "chain_fig5.md").is_file() and not (tmp_path / "results").exists()
    monkeypatch.setattr(sys, "argv", ["chain_fig5.py", "--update", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        chain_fig5.main()


# ------------------------------------------------------------------------------------ progress
def test_the_progress_bar_ends_full_and_shows_the_fits_stages(monkeypatch: pytest.MonkeyPatch,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """An episode budget stops collection before its step bound: the bar still ends at 100% and names the fit's stages."""
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    import sb3_hapi.base
    from sb3_hapi.callbacks import FitProgressBar

    bars: list[FitProgressBar] = []

    class Recorded(FitProgressBar):
        def __init__(self) -> None:
            super().__init__()
            bars.append(self)

    monkeypatch.setattr(sb3_hapi.base, "FitProgressBar", Recorded)
    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=3, verbose=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(progress_bar=True)
    (bar,) = bars
    assert bar.pbar.n == bar.pbar.total == model.num_timesteps < model.max_collection_steps
    stages = bar.stages
    assert stages[0] == "collecting" and stages[-1].startswith(f"fitted: {len(model.tree)} nodes")
    assert any(s.startswith("fit: candidate ") and ": node " in s for s in stages)  # each node as it is grown
    assert any(s.startswith("fit: choosing among") for s in stages) and any(s.startswith("fit: kept ") for s in stages)
    captured = capsys.readouterr()
    shown = captured.out + captured.err
    assert "100%" in shown and "fitted: " in shown and "[hapi fit]" not in shown  # the stages are on the bar only
    plain = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=3, verbose=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain.learn()
    assert str(plain.tree) == str(model.tree)  # the bar changes no result


@pytest.mark.parametrize("verbose", [0, 1])
def test_verbose_0_says_nothing_of_the_fit_and_verbose_1_its_stages(verbose: int,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=3, verbose=verbose)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn()
    captured = capsys.readouterr()
    shown = captured.out + captured.err
    if verbose == 0:
        assert shown == ""
    else:
        lines = [line for line in shown.splitlines() if line.startswith("[hapi fit] ")]
        assert any("candidate 1/" in line for line in lines) and any(" kept " in line for line in lines)
        assert not any(": node " in line for line in lines)  # the nodes one by one only on a progress bar


def test_the_logger_records_every_stage_of_the_fit(tmp_path: Path) -> None:
    import csv

    from stable_baselines3.common.logger import configure

    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=3)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn()
    model.logger.close()
    with open(tmp_path / "progress.csv") as file:
        last = list(csv.DictReader(file))[-1]
    assert model.last_fit is not None
    for stage in model.last_fit.timings:
        key = "time/fit_s" if stage == "total_s" else f"time/fit_{stage}"
        assert last[key] != "", key
    assert {"time/fit_candidates_s", "time/fit_selection_s", "time/collection_s", "time/online_s"} <= set(last)


# ------------------------------------------------------------------------------------ docs and examples
def _example(name: str) -> object:
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(("name", "args"), [
    ("train_and_inspect", ["--episodes", "2"]),
    ("own_env", ["--steps", "1500"]),
    ("plotting", ["--episodes", "2"]),
    ("zoo_and_compare", ["--quick"]),
])
def test_every_example_runs_on_a_tiny_budget(name: str, args: list[str], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    if name == "plotting":
        pytest.importorskip("matplotlib")
    if name == "zoo_and_compare":
        pytest.importorskip("rl_zoo3")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tiny budgets: the fits warn that the samples hold few goals
        _example(name).main([*args, "--out", str(tmp_path)])  # type: ignore[attr-defined]
    out = capsys.readouterr().out
    expected = {"train_and_inspect": "saved and reloaded", "own_env": "KLSPI: ", "plotting": "wrote 5 figures",
                "zoo_and_compare": "| HKLSPI |"}[name]
    assert expected in out
    assert sorted(p.name for p in (ROOT / "examples").glob("*.py")) == sorted(
        f"{n}.py" for n in ("train_and_inspect", "own_env", "plotting", "zoo_and_compare"))  # each one tested here


def test_the_results_page_links_every_result_file_and_shows_every_figure() -> None:
    import re

    page = (ROOT / "docs" / "guide" / "results.rst").read_text()
    linked = set(re.findall(r"<\.\./results/([^>]+)>", page))
    shown = set(re.findall(r"\.\. figure:: \.\./results/(\S+)", page))
    results = ROOT / "docs" / "results"
    files = {str(p.relative_to(results)) for p in results.rglob("*") if p.is_file()}
    assert files - linked == set(), "result files the results page does not link"
    assert {f for f in files if f.endswith(".png")} - shown == set(), "figures the results page does not show"
    assert linked <= files, "links to result files that do not exist"


def test_the_guide_explains_every_stop_reason() -> None:
    """Every stop reason the code can write (tree growth and policy iteration) has an entry in the guide."""
    import re

    tree_source = (ROOT / "sb3_hapi" / "core" / "tree.py").read_text()
    stops = re.search(r"stops = \{(.*?)\}\n", tree_source, re.S)
    assert stops is not None
    tree_reasons = set(re.findall(r'"(\w+)":', stops.group(1))) | set(re.findall(r'stop_reason = "(\w+)"', tree_source))
    iteration_source = (ROOT / "sb3_hapi" / "core" / "policy_iteration.py").read_text()
    iteration_reasons = set(re.findall(r'reason(?:, change)? = "(\w+)"', iteration_source))
    assert {"n_min", "empty_split"} <= tree_reasons and {"converged", "cycled"} <= iteration_reasons
    guide = (ROOT / "docs" / "guide" / "algorithms.rst").read_text()
    section = guide[guide.index(".. _stop-reasons:"):guide.index(".. _plotting:")]
    missing = [reason for reason in sorted(tree_reasons | iteration_reasons) if f"``{reason}``\n" not in section]
    assert not missing, f"stop reasons the guide does not explain: {missing}"


def test_the_guide_says_collection_episodes_counts_per_env() -> None:
    guide = (ROOT / "docs" / "guide" / "algorithms.rst").read_text()
    assert "count episodes *per environment*" in guide and "12 episodes, not 3" in guide
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("Chain-HAPI-v0", n_envs=2, seed=0)
    model = HKLSPI(env, seed=0, collection_episodes=2, goal_episodes=0, learning_starts=10**6).learn()
    assert model._episode_num >= 4  # 2 envs x 2 episodes each, counted over both

"""rl-zoo3 integration (sb3_hapi.experiments.zoo) and the DQN/PPO comparison (sb3_hapi.experiments.compare), on small
budgets."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")

from rl_zoo3.exp_manager import ExperimentManager  # noqa: E402

from sb3_hapi import HKLSPI  # noqa: E402
from sb3_hapi.core.lstdq import NumericalError  # noqa: E402
from sb3_hapi.experiments.compare import load_config, scale_budget  # noqa: E402
from sb3_hapi.experiments.report import _efficiency_lines, _reaching  # noqa: E402
from sb3_hapi.experiments.zoo import HapiExperimentManager, main, pruning_objective, sample_hapi_params  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "zoo_configs"
ENV = "MountainCar-HAPI-v0"
CHAIN = "Chain-HAPI-v0"


def _python(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    result = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One ``python -m sb3_hapi.experiments.zoo train`` run of HKLSPI with the paper's settings (10 collection episodes)."""
    logs = tmp_path_factory.mktemp("zoo") / "logs"
    _python("-m", "sb3_hapi.experiments.zoo", "train", "--algo", "hklspi", "--env", ENV, "--conf-file",
            str(CONFIGS / "hklspi_paper.yml"), "-f", str(logs), "--seed", "0", cwd=ROOT)
    return logs


def test_zoo_train_writes_the_rl_zoo_layout_and_its_model_loads(zoo_run: Path) -> None:
    run = zoo_run / "hklspi" / f"{ENV}_1"
    for name in (f"{ENV}.zip", f"{ENV}/config.yml", f"{ENV}/args.yml", f"{ENV}/command.txt", "0.monitor.csv"):
        assert (run / name).is_file(), f"missing {name}"
    config = yaml.load((run / ENV / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert config["kernel_widths"] == [0.5, 0.05] and config["policy"] == "HAPIPolicy"
    model = HKLSPI.load(run / f"{ENV}.zip", env=gym.make(ENV))
    assert model.tree is not None and len(model.tree) >= 1
    action, _ = model.predict(np.array([-0.5, 0.0], dtype=np.float32), deterministic=True)
    assert int(action) in (0, 1)
    # n_timesteps + StopTrainingOnMaxEpisodes: the zoo run collects exactly what learn() collects by default
    episodes = (run / "0.monitor.csv").read_text().strip().splitlines()[2:]
    assert len(episodes) == 10
    kwargs = {k: v for k, v in yaml.safe_load((CONFIGS / "hklspi_paper.yml").read_text())[ENV].items()
              if k not in ("n_timesteps", "policy", "callback")}
    reference = HKLSPI("HAPIPolicy", ENV, seed=0, **kwargs).learn()
    assert model.num_timesteps == reference.num_timesteps


def test_zoo_monitor_files_record_success_for_plot_train(zoo_run: Path, tmp_path: Path) -> None:
    """rl-zoo3's plot_train reads is_success from the monitor files (seaborn comes with the zoo extra)."""
    monitor = (zoo_run / "hklspi" / f"{ENV}_1" / "0.monitor.csv").read_text().splitlines()
    assert "is_success" in monitor[1].split(",")
    pytest.importorskip("seaborn")
    result = subprocess.run([sys.executable, "-m", "sb3_hapi.experiments.zoo", "plot_train", "--algo", "hklspi", "--env",
                             ENV, "-f", str(zoo_run), "-y", "success", "-w", "1"], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert result.returncode == 0, result.stderr[-3000:]


def _curve_points() -> list[int]:
    """The number of points of every line in the open matplotlib figures."""
    import matplotlib.pyplot as plt

    return [len(line.get_xdata()) for number in plt.get_fignums() for axes in plt.figure(number).axes
            for line in axes.get_lines()]


def test_rl_zoo_plots_draw_a_hapi_runs_learning_curve(zoo_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """The zoo run is evaluated after 1, 2, 4 and 8 collection episodes and on its final policy, and rl-zoo3's own
    plot_train, all_plots and plot_from_file draw curves of it (they draw nothing for a single evaluation, and
    plot_from_file nothing for a single run: a second seed is trained beside it)."""
    pytest.importorskip("seaborn")
    pytest.importorskip("pytablewriter")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "show", lambda *args, **kwargs: None)
    run = zoo_run / "hklspi" / f"{ENV}_1"
    lengths = [int(row.split(",")[1]) for row in (run / "0.monitor.csv").read_text().strip().splitlines()[2:]]
    evaluations = np.load(run / "evaluations.npz")
    assert list(evaluations["timesteps"]) == list(np.cumsum(lengths)[[0, 1, 3, 7, 9]])
    assert evaluations["results"].shape == (5, 5)  # 5 evaluations of rl-zoo3's 5 episodes
    logs = tmp_path / "logs"
    shutil.copytree(zoo_run, logs)
    _python("-m", "sb3_hapi.experiments.zoo", "train", "--algo", "hklspi", "--env", ENV, "--conf-file",
            str(CONFIGS / "hklspi_paper.yml"), "-f", str(logs), "--seed", "1", cwd=ROOT)
    plt.close("all")
    main(["plot_train", "--algo", "hklspi", "--env", ENV, "-f", str(logs)])  # no -w: a window that fits 10 episodes
    assert max(_curve_points(), default=0) >= 2
    plt.close("all")
    main(["all_plots", "-a", "hklspi", "-e", ENV, "-f", str(logs), "--no-display", "-o", str(tmp_path / "results")])
    assert max(_curve_points(), default=0) == 5
    assert "0.0 +/- 0.0" not in capsys.readouterr().out
    plt.close("all")
    main(["plot_from_file", "-i", str(tmp_path / "results.pkl"), "-o", str(tmp_path / "scores"), "--format", "png"])
    assert max(_curve_points(), default=0) == 5 and (tmp_path / "scores").is_file()
    plt.close("all")


def test_the_plot_train_window_fits_the_shortest_run(tmp_path: Path) -> None:
    from sb3_hapi.experiments.zoo import episode_window, milestone_reached

    for name, episodes in (("MountainCar-HAPI-v0_1", 10), ("MountainCar-HAPI-v0_2", 25), ("Other-v0_1", 2)):
        folder = tmp_path / "hklspi" / name
        folder.mkdir(parents=True)
        rows = "".join(f"-1.0,1,{i}.0\n" for i in range(episodes))
        (folder / "0.monitor.csv").write_text('#{"t_start": 0.0, "env_id": "x"}\nr,l,t\n' + rows)
    assert episode_window(["--algo", "hklspi", "--env", ENV, "-f", str(tmp_path)]) == 5
    assert episode_window(["--algo", "dqn", "--env", ENV, "-f", str(tmp_path)]) == 100  # no runs: rl-zoo3's window
    assert [n for n in range(1, 20) if milestone_reached(n - 1, n)] == [1, 2, 4, 8, 16]
    assert milestone_reached(2, 5) and not milestone_reached(4, 7)  # two envs finishing at once


def test_zoo_enjoy_replays_the_trained_model(zoo_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # rl-zoo3's enjoy loads the model without an env, in this process
    main(["enjoy", "--algo", "hklspi", "--env", ENV, "-f", str(zoo_run), "--no-render", "--deterministic", "-n", "1000"])
    assert "Episode Length" in capsys.readouterr().out


def test_zoo_optimize_samples_our_hyperparameters(tmp_path: Path) -> None:
    _python("-m", "sb3_hapi.experiments.zoo", "train", "--algo", "hklspi", "--env", "Chain-HAPI-v0", "--conf-file",
            str(CONFIGS / "hklspi.yml"), "-f", str(tmp_path), "-n", "500", "--seed", "0", "-optimize", "--n-trials", "2",
            "--pruner", "none", "--no-optim-plots", cwd=ROOT)
    (report,) = (tmp_path / "hklspi").glob("report_*.csv")
    text = report.read_text()
    assert "params_kernel_width_scale" in text and "params_n_min" in text and "COMPLETE" in text


def test_sampler_scales_the_configured_kernel_widths() -> None:
    trial = optuna.trial.FixedTrial({"ridge": 1e-3, "exploration_rate": 0.1, "sticky_steps": 10, "train_freq": 50,
                                     "resolve_growth": 0.2, "kernel_width_scale": 2.0, "ald_threshold": 0.05, "beta": 0.3,
                                     "n_min": 100, "collection_policy": "tree"})
    params = sample_hapi_params(trial, 2, 1, {}, algo="hklspi", defaults={"kernel_widths": [0.5, 0.05]})
    assert params["kernel_widths"] == [1.0, 0.1] and "kernel_width_scale" not in params
    HKLSPI("HAPIPolicy", ENV, **params)  # every sampled key is a constructor keyword argument


@pytest.mark.parametrize("error", [NumericalError("singular LSTDQ system"), ValueError("beta must be in (0, 1)")])
def test_a_failing_trial_is_pruned_and_the_study_goes_on(error: Exception) -> None:
    calls: list[int] = []

    def objective(trial: optuna.Trial) -> float:
        calls.append(trial.number)
        if trial.number == 0:
            raise error
        return 1.0

    study = optuna.create_study(direction="maximize")
    study.optimize(pruning_objective(objective), n_trials=2)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.COMPLETE]
    assert type(error).__name__ in study.trials[0].user_attrs["pruned_reason"]
    with pytest.raises(type(error)):  # without the wrapper the study itself stops
        optuna.create_study().optimize(objective, n_trials=1)


def test_the_zoo_objective_prunes_numerical_errors_but_not_bugs(monkeypatch: pytest.MonkeyPatch) -> None:
    manager = object.__new__(HapiExperimentManager)  # objective() needs no set-up once the parent is replaced
    trial = optuna.create_study().ask()

    def singular(self: ExperimentManager, trial: optuna.Trial) -> float:
        raise NumericalError("the LSTDQ system is singular")

    monkeypatch.setattr(ExperimentManager, "objective", singular)
    with pytest.raises(optuna.TrialPruned):
        manager.objective(trial)

    def bug(self: ExperimentManager, trial: optuna.Trial) -> float:
        raise KeyError("a bug must not be hidden as a pruned trial")

    monkeypatch.setattr(ExperimentManager, "objective", bug)
    with pytest.raises(KeyError):
        manager.objective(trial)


def test_comparison_writes_a_table_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _python("-m", "sb3_hapi.experiments.compare", "--env", "Chain-HAPI-v0", "--algos", "hklspi", "dqn", "--seeds", "2",
            "--budget-scale", "0.02", "--hapi-scales", "0.1", "--curve-points", "4", "--out", str(out),
            "--log-folder", str(tmp_path / "logs"), "--workers", "1", cwd=ROOT)  # inline: no process start-up cost
    for name in ("results.md", "success_vs_env_steps.png", "steps_to_goal_vs_env_steps.png", "records.jsonl"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, f"missing {name}"
    table = (out / "results.md").read_text()
    assert "| HKLSPI | 1000 steps | 2 |" in table
    assert "| DQN | zoo budget, 1,000 steps | 2 |" in table and "| DQN | HKLSPI budget, 1,000 steps | 2 |" in table
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert len(records) == 6 and all(r["status"] == "ok" for r in records)
    curves = [r["curve"] for r in records if r["algo"] == "dqn" and r["variant"] == "zoo"]
    assert [p["env_steps"] for p in curves[0]] == [250, 500, 750, 1000]
    assert (tmp_path / "logs" / "Chain-HAPI-v0" / "zoo" / "seed0" / "dqn" / "Chain-HAPI-v0_1" / "Chain-HAPI-v0.zip").is_file()


def test_scale_budget_scales_steps_and_episodes_together() -> None:
    config = load_config(CONFIGS, "hklspi", ENV)
    doubled = scale_budget(config, 2)
    assert doubled["n_timesteps"] == 20_000 and doubled["collection_episodes"] == 20
    assert doubled["callback"][0]["stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes"]["max_episodes"] == 20
    assert config["n_timesteps"] == 10_000  # the original is not edited


def test_steps_to_target_reports_the_first_crossing_and_where_it_holds() -> None:
    rates = [0.5, 0.9, 0.8, 0.95, 1.0]
    rows = [{"env_steps": float(step), "rate": rate} for step, rate in enumerate(rates, start=1)]
    assert _reaching(rows) == (2.0, 4.0)
    assert _reaching(rows[:1]) == (None, None)


def test_efficiency_lines_give_each_baselines_steps_to_target_as_a_multiple_of_hapis() -> None:
    rows = [{"name": "HKLSPI", "label": "5 episodes", "to_target": (3000.0, 3000.0)},
            {"name": "HKLSPI", "label": "10 episodes", "to_target": (3000.0, 3000.0)},
            {"name": "DQN", "label": "zoo budget, 120,000 steps", "to_target": (24000.0, 120000.0)},
            {"name": "DQN", "label": "HKLSPI budget, 5,720 steps", "to_target": (None, None)},
            {"name": "PPO", "label": "zoo budget, 1,000,000 steps", "to_target": (None, None)}]
    lines = _efficiency_lines(rows, "HKLSPI")
    body = [line for line in lines if line.startswith("- ")]
    assert len(body) == 1 and "8.0 times HKLSPI's by the first crossing" in body[0] and "40.0 times" in body[0]
    assert _efficiency_lines([{**rows[0], "to_target": (None, None)}, rows[2]], "HKLSPI") == []
    # a smaller budget's runs that reach the target before the curve's first evaluation count
    earlier = {**rows[2], "to_target_any": (6000.0, 6000.0)}
    line = next(x for x in _efficiency_lines([rows[0], earlier], "HKLSPI") if x.startswith("- "))
    assert "6,000 env steps" in line and "its learning curve: 24,000" in line and "2.0 times HKLSPI's" in line


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*lspi*.yml")), ids=lambda p: p.stem)
def test_every_hapi_zoo_config_builds_its_algorithm(path: Path) -> None:
    """Each entry's keys (but rl-zoo3's own) are keyword arguments of the file's algorithm, and valid."""
    from sb3_hapi.experiments.zoo import HAPI_ALGOS

    algo = HAPI_ALGOS[path.stem.split("_")[0]]
    for env_id, entry in yaml.safe_load(path.read_text()).items():
        kwargs = {k: v for k, v in entry.items() if k not in ("n_timesteps", "callback", "policy", "env_wrapper")}
        model = algo(entry["policy"], env_id, **kwargs)
        assert model.collection_episodes == entry.get("collection_episodes", model.collection_episodes)


def test_baseline_seeds_take_a_count_per_baseline() -> None:
    from sb3_hapi.experiments.compare import parse_baseline_seeds

    assert parse_baseline_seeds(None, 30) == {"": 30}
    assert parse_baseline_seeds(["10", "dqn=20"], 30) == {"": 10, "dqn": 20}
    assert parse_baseline_seeds(["dqn:dqn_tuned=5"], 30) == {"": 30, "dqn:dqn_tuned": 5}
    with pytest.raises(SystemExit, match="N or ALGO=N"):
        parse_baseline_seeds(["dqn=many"], 30)


def test_baseline_seeds_must_name_a_baseline_of_the_comparison() -> None:
    from sb3_hapi.experiments.compare import main as compare_main

    with pytest.raises(SystemExit, match="ppo, which is not a baseline"):
        compare_main(["--env", "Chain-HAPI-v0", "--algos", "hklspi", "dqn", "--baseline-seeds", "ppo=3"])


def test_the_zoo_paper_config_is_the_tables_paper_config() -> None:
    """zoo_configs/hklspi_paper.yml and `python -m benchmarks.mountain_car_tables --config paper` run the same settings."""
    from benchmarks.mountain_car_tables import CONFIGS as TABLE_CONFIGS

    entry = yaml.safe_load((CONFIGS / "hklspi_paper.yml").read_text())[ENV]
    # Besides the budget keys, the zoo file states two library defaults: r_T = 100 (the largest reward seen at the
    # goal, the tables' "auto") and collection_policy 'online'.
    assert entry.pop("terminal_reward") == 100.0 and entry.pop("collection_policy") == "online"
    zoo = {k: v for k, v in entry.items() if k not in ("n_timesteps", "policy", "callback", "collection_episodes")}
    tables = {k: list(v) if isinstance(v, tuple) else v for k, v in TABLE_CONFIGS["paper"].items()}
    assert zoo == tables


def _zoo_config(path: Path, entry: dict[str, Any], raw: str = "") -> Path:
    """Write a one-entry rl-zoo3 YAML for the chain (``raw``: extra lines, verbatim, so that PyYAML reads them)."""
    path.write_text(yaml.safe_dump({CHAIN: {"policy": "HAPIPolicy", **entry}}) + raw)
    return path


def test_optimize_fails_at_once_on_a_fixed_configuration_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``gamma: 1.0`` in the YAML stops ``-optimize`` before any trial, with the YAML and gamma's message."""
    pytest.importorskip("rl_zoo3")
    from sb3_hapi.experiments.zoo import main

    config = _zoo_config(tmp_path / "bad_gamma.yml", {"n_timesteps": 200, "gamma": 1.0, "learning_starts": 200})
    with pytest.raises(ValueError, match="gamma") as raised:
        main(["train", "--algo", "hklspi", "--env", CHAIN, "--conf-file", str(config), "-f", str(tmp_path / "logs"),
              "--seed", "0", "-optimize", "--n-trials", "3", "--pruner", "none", "--no-optim-plots"])
    message = str(raised.value)
    assert "bad_gamma.yml" in message and "No trials are completed" not in message, message
    assert "pruned" not in capsys.readouterr().out  # no trial ran: the configuration, not a sample, is wrong


def test_yaml_numbers_written_as_strings_become_numbers(tmp_path: Path) -> None:
    """PyYAML reads ``1e-3`` and ``2e2`` as strings; the zoo passes them on as a float and an int."""
    pytest.importorskip("rl_zoo3")
    from sb3_hapi.experiments.zoo import hapi_numbers, main

    entry = yaml.safe_load("ridge: 1e-3\nn_timesteps: 1e6\nkernel_widths: [1e1]\nn_min: 1e2\nbeta: 3e-1\n"
                           "terminal_reward: auto\npolicy: HAPIPolicy\ngamma: abc\nmax_depth: 2.5\n")
    assert entry["ridge"] == "1e-3" and entry["n_timesteps"] == "1e6"  # PyYAML's YAML 1.1 float rule
    converted = hapi_numbers(entry, "hklspi")
    assert converted["ridge"] == 1e-3 and isinstance(converted["ridge"], float)
    assert converted["n_timesteps"] == 1_000_000 and isinstance(converted["n_timesteps"], int)
    assert converted["n_min"] == 100 and isinstance(converted["n_min"], int)
    assert converted["kernel_widths"] == [10.0] and converted["beta"] == 0.3
    # not numbers (or not whole numbers for an integer) stay as written, for the model's own check to reject
    assert converted["terminal_reward"] == "auto" and converted["policy"] == "HAPIPolicy"
    assert converted["gamma"] == "abc" and converted["max_depth"] == 2.5

    config = _zoo_config(tmp_path / "strings.yml", {"learning_starts": 100, "kernel_widths": [10.0]},
                         raw="  n_timesteps: 1e2\n  ridge: 1e-3\n")
    logs = tmp_path / "logs"
    main(["train", "--algo", "klspi", "--env", CHAIN, "--conf-file", str(config), "-f", str(logs), "--seed", "0",
          "--eval-freq", "-1"])
    saved = yaml.load((logs / "klspi" / f"{CHAIN}_1" / CHAIN / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(saved)["ridge"] == 1e-3 and dict(saved)["n_timesteps"] == 100

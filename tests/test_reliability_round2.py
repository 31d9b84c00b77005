"""Issue 17, "Reliability, second round": one seeded test per case, each failing before its fix.

Sweeps see a deep copy of their task, a sweep's pool workers end with their parent, the envs validate
``options['state']``, ``-optimize`` stops at once on a fixed configuration error, and YAML numbers that
PyYAML reads as strings (``1e-3``) reach the HAPI algorithms as numbers, and the speed benchmark records
each part as soon as it is measured.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml
from reliability_helpers import popping_run

from sb3_hapi.experiments.sweep import run_sweep

HELPER_SCRIPT = Path(__file__).with_name("reliability_helpers.py")
ROOT = Path(__file__).resolve().parents[1]
CHAIN = "Chain-HAPI-v0"
MC = "MountainCar-HAPI-v0"


# ----------------------------------------------------------------------------------- case 2: sweeps


def test_inline_sweep_passes_a_deep_copy_of_the_task(tmp_path: Path) -> None:
    """A run function that edits its task's nested settings changes neither the stored record nor the caller's task."""
    task = {"seed": 0, "config": {"n": 0, "lr": 0.1}}
    inline = run_sweep([task], lambda t: {"value": t["config"].pop("n")}, tmp_path / "inline.jsonl", workers=1,
                       progress=False)
    pooled = run_sweep([task], popping_run, tmp_path / "pooled.jsonl", workers=2, progress=False)
    assert inline[0]["status"] == pooled[0]["status"] == "ok"
    assert inline[0]["config"] == pooled[0]["config"] == {"n": 0, "lr": 0.1}
    assert task == {"seed": 0, "config": {"n": 0, "lr": 0.1}}


# ----------------------------------------------------------------------------------- case 5: orphaned workers


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # pragma: no cover  (no /proc)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.skipif(sys.platform == "win32", reason="kill -9 and process groups are POSIX")
def test_kill_9_of_the_sweep_parent_ends_its_pool_workers(tmp_path: Path) -> None:
    """SIGKILL only the sweep's parent while its two workers sleep in a task: the workers exit within seconds."""
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    stderr = tmp_path / "stderr.txt"
    with open(stderr, "wb") as err:
        sweep = subprocess.Popen([sys.executable, str(HELPER_SCRIPT), str(tmp_path / "r.jsonl"), str(pid_dir)],
                                 stderr=err, start_new_session=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120  # interpreter and worker start-up dominate (torch import)
        while len(list(pid_dir.glob("*.pid"))) < 2:
            assert sweep.poll() is None, f"the sweep exited early: {stderr.read_text()}"
            assert time.monotonic() < deadline, "the workers never started their tasks"
            time.sleep(0.05)
        workers = [int(path.read_text()) for path in pid_dir.glob("*.pid")]
        assert sweep.pid not in workers and all(_alive(pid) for pid in workers)
        os.kill(sweep.pid, signal.SIGKILL)  # the parent only: the workers are orphaned mid-task
        sweep.wait()
        deadline = time.monotonic() + 5
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [pid for pid in workers if _alive(pid)], "pool workers outlived their killed parent"
    finally:
        try:
            os.killpg(sweep.pid, signal.SIGKILL)  # this test's own process group: leave no sleeper behind
        except ProcessLookupError:
            pass
        sweep.wait()


# ----------------------------------------------------------------------------------- case 6: start states


@pytest.mark.parametrize(("env_id", "state", "problem"), [
    (MC, [math.nan, 0.0], "finite"),
    (MC, [0.0, math.inf], "finite"),
    (MC, "abc", "numbers"),
    (MC, ["a", 0.0], "numbers"),
    (MC, [-0.5], "2 numbers"),
    (MC, [1.0, 0.0], "within"),
    (CHAIN, math.nan, "finite"),
    (CHAIN, math.inf, "finite"),
    (CHAIN, "abc", "integer"),
    (CHAIN, 2.5, "integer"),
    (CHAIN, 0, "non-zero"),
    (CHAIN, 101, "[-100, 100]"),
    (CHAIN, [1, 2], "one"),
])
def test_reset_validates_options_state(env_id: str, state: Any, problem: str) -> None:
    """A NaN, infinite, non-numeric, misshapen or out-of-range start state is a ValueError naming options['state']."""
    env = gym.make(env_id)
    with pytest.raises(ValueError, match=r"options\['state'\]") as raised:
        env.reset(seed=0, options={"state": state})
    message = str(raised.value)
    assert problem in message and "pass" in message and repr(state) in message, message


@pytest.mark.parametrize(("env_id", "state", "expected"), [
    (MC, [-0.5, 0.0], [-0.5, 0.0]),
    (MC, np.array([0.1, -0.01], dtype=np.float32), [0.1, -0.01]),
    (CHAIN, -50, [-50.0]),
    (CHAIN, 7.0, [7.0]),
    (CHAIN, np.array([3.0], dtype=np.float32), [3.0]),  # an observation passed back
])
def test_reset_still_accepts_a_valid_start_state(env_id: str, state: Any, expected: list[float]) -> None:
    obs, _ = gym.make(env_id).reset(seed=0, options={"state": state})
    np.testing.assert_allclose(obs, expected, rtol=1e-6)


# ----------------------------------------------------------------------------------- cases 8 and 9: the zoo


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


# ----------------------------------------------------------------------------------- case 1: the speed benchmark


def test_speed_keeps_each_measured_part_when_the_report_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A report step that raises loses no measurement, and ``--report-only`` renders the records alone."""
    spec = importlib.util.spec_from_file_location("speed_benchmark", ROOT / "benchmarks" / "speed.py")
    assert spec is not None and spec.loader is not None
    speed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(speed)
    measured: list[bool] = []

    def fake_part(quick: bool) -> dict[str, Any]:  # a measured part in microseconds instead of minutes
        measured.append(quick)
        return {"rows": [{"m": 10, "k": 2, "ratio": 0.75}], "repeats": 1}

    def failing_plots(results: dict[str, Any], out_dir: Path) -> list[str]:
        raise RuntimeError("the plotting step failed")

    monkeypatch.setattr(speed, "ROOT", tmp_path)  # the records and the report go under tmp_path, not the repository
    monkeypatch.setattr(speed, "part_lstdq", fake_part)
    monkeypatch.setattr(speed, "plot_all", failing_plots)
    monkeypatch.setattr(sys, "argv", ["speed.py", "--quick", "--parts", "1"])
    with pytest.raises(RuntimeError, match="plotting step failed"):
        speed.main()
    records_dir = tmp_path / "benchmarks" / "records"
    records = json.loads((records_dir / "speed_quick.json").read_text())
    assert measured == [True] and records["results"]["1"]["rows"][0]["ratio"] == 0.75
    assert [path.name for path in records_dir.iterdir() if path.is_file()] == ["speed_quick.json"]  # no temp file left

    rendered: list[dict[str, Any]] = []
    monkeypatch.setattr(speed, "plot_all", lambda results, out_dir: rendered.append(results) or [])
    monkeypatch.setattr(speed, "write_markdown", lambda results, meta, plots, path: path.write_text(str(sorted(results))))
    monkeypatch.setattr(sys, "argv", ["speed.py", "--quick", "--report-only"])
    speed.main()
    assert measured == [True] and rendered == [records["results"]]  # rendered from the records, nothing measured again
    assert (records_dir / "speed_quick" / "speed.md").read_text() == "['1']"

"""Issue 27, the third reliability round: one test per case of the probe (1-22) and the temporary files that a
``kill -9`` during a save leaves. Each failed on the code before the fix: a silent wrong result, a lost report, or an
error that named nothing.
"""

from __future__ import annotations

import json
import os
import stat
import sys
import time
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers import CHAIN, CHAIN_KERNEL, MC, OneStepEnv, chain_buffer
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_hapi
from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, KLSPI, HAPIWarning, replay_buffer_from_arrays
from sb3_hapi.evaluation import goal_rollout

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


class RewardsEnv(gym.Env):
    """A 1-D env that pays ``rewards[t]`` at step t and terminates after the last one (no ``is_success`` in info)."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, rewards: list[float]):
        self.rewards, self.t = rewards, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(1, np.float32), self.rewards[self.t - 1], self.t == len(self.rewards), False, {}


class Constant:
    """A policy that always takes ``action``."""

    def __init__(self, action: int = 0):
        self.action = action

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[int, None]:
        return self.action, None


@pytest.fixture(scope="module")
def chain_model() -> KLSPI:
    """KLSPI fitted on the chain's 400 transitions (milliseconds)."""
    env, buffer = chain_buffer()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        return KLSPI("HAPIPolicy", env, seed=0, **CHAIN_KERNEL).fit(buffer)


def rewrite_zip(source: Path, target: Path, change: Callable[[str, bytes], bytes | None]) -> Path:
    """A copy of the zip ``source`` at ``target`` with each entry replaced by ``change(name, content)`` (None: dropped)."""
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w") as copy:
        for name in archive.namelist():
            content = change(name, archive.read(name))
            if content is not None:
                copy.writestr(name, content)
    return target


def edit_data(edit: Callable[[dict[str, Any]], None]) -> Callable[[str, bytes], bytes]:
    """A :func:`rewrite_zip` change that applies ``edit`` to the model's ``data`` JSON."""
    def change(name: str, content: bytes) -> bytes:
        if name != "data":
            return content
        data = json.loads(content)
        edit(data)
        return json.dumps(data).encode()
    return change


# ---------------------------------------------------------------------------------------- silent wrong results
def test_case01_an_action_space_that_does_not_start_at_0_is_refused() -> None:
    """Discrete(3, start=1) was accepted: collection sent 0 (invalid) and never 3, and predict returned 0-2."""
    env = OneStepEnv(spaces.Box(-1.0, 1.0, (2,), np.float32), spaces.Discrete(3, start=1))
    with pytest.raises(ValueError, match=r"Discrete\(3, start=1\), whose actions start at 1.*indices 0\.\.2.*"
                                         r"ActionWrapper whose action\(a\) returns a \+ 1"):
        HKLSPI(env)


def test_case02_a_failure_termination_is_no_success(capsys: pytest.CaptureFixture[str]) -> None:
    """CartPole's pole fell and the summary line said success=True: termination counted as the goal."""
    assert not goal_rollout(Constant(0), "CartPole-v1").success  # pushed one way, the pole falls
    assert goal_rollout(Constant(0), "CartPole-v1").terminated
    assert goal_rollout(Constant(0), RewardsEnv([-1.0, -1.0, -1.0])).success  # cost form, MountainCar-v0's rewards
    assert goal_rollout(Constant(0), RewardsEnv([-1.0, -1.0, 0.0])).success  # Acrobot-v1's
    assert not goal_rollout(Constant(0), RewardsEnv([-1.0, -1.0, -50.0])).success  # a terminal penalty
    from sb3_hapi.__main__ import main

    main(["--env", "CartPole-v1", "--episodes", "5"])
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    assert "success=False (terminated after" in summary and "not at a goal" in summary, summary
    assert "steps_to_goal=n/a" in summary


def fake_run_task(task: dict[str, Any]) -> dict[str, Any]:
    """A comparison run in no time: a record as :func:`sb3_hapi.experiments.compare.run_one` returns it."""
    return {"eval_env_id": task["env_id"], "env_steps": 100, "train_s": 0.01, "success": True, "steps_to_goal": 10,
            "tracking_error": 0.0, "curve": [], "run_dir": None}


def compare(out: Path, logs: Path, *extra: str) -> None:
    from sb3_hapi.experiments.compare import main

    main(["--env", CHAIN, "--algos", "hklspi", "--seeds", "2", "--out", str(out), "--log-folder", str(logs),
          "--workers", "1", *extra])


def test_case03_compare_counts_only_the_complete_records_of_this_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """Another --log-folder reran all runs after saying '2 finished run(s) are reused'; a cut-off line counted too."""
    monkeypatch.setattr("sb3_hapi.experiments.compare.run_task", fake_run_task)
    out = tmp_path / "out"
    compare(out, tmp_path / "logs_a")
    capsys.readouterr()
    compare(out, tmp_path / "logs_b")  # another log folder: other runs
    printed = capsys.readouterr().out
    assert "0 of the 2 HAPI run(s) are recorded and reused" in printed, printed
    assert "also holds 2 record(s) of other settings (another --log-folder" in printed, printed
    records = out / "records.jsonl"
    assert len(records.read_text().splitlines()) == 4
    with records.open("a") as handle:  # a record cut off by a kill
        handle.write('{"key": "abc", "status": "ok", "alg')
    compare(out, tmp_path / "logs_b")
    printed = capsys.readouterr().out
    assert "2 of the 2 HAPI run(s) are recorded and reused" in printed, printed
    assert "also holds 2 record(s) of other settings" in printed, printed


def test_case04_a_misspelt_matched_to_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--matched-to hklpsi silently skipped the matched-budget baseline runs."""
    from sb3_hapi.experiments.compare import main

    monkeypatch.setattr("sb3_hapi.experiments.compare.run_task", fake_run_task)  # no run, should the check miss
    with pytest.raises(SystemExit, match=r"--matched-to 'hklpsi' is not a HAPI entry of --algos \(did you mean "
                                         r"'hklspi'\?\): pass one of hklspi, or 'none'"):
        main(["--env", CHAIN, "--algos", "hklspi", "dqn", "--matched-to", "hklpsi", "--out", str(tmp_path / "out"),
              "--log-folder", str(tmp_path / "logs")])


def test_case05_save_keeps_the_mode_and_writes_through_a_symlink(chain_model: KLSPI, tmp_path: Path) -> None:
    """Saving over a 0600 file left it 0644; saving to a symlink replaced the link."""
    private = tmp_path / "private.zip"
    chain_model.save(private)
    private.chmod(0o600)
    chain_model.save(private)
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    target = tmp_path / "models" / "real.zip"
    target.parent.mkdir()
    link = tmp_path / "link.zip"
    link.symlink_to(target)  # dangling: the save creates the target
    chain_model.save(link)
    chain_model.save(link)  # and overwrites it
    assert link.is_symlink() and link.resolve() == target and target.is_file()
    assert sorted(p.name for p in target.parent.iterdir()) == ["real.zip"]
    KLSPI.load(link)


def test_case06_the_zip_records_the_version_and_every_hyperparameter(chain_model: KLSPI, tmp_path: Path) -> None:
    """The saved zip recorded no sb3-hapi version and no full hyperparameter set."""
    path = tmp_path / "model.zip"
    chain_model.save(path)
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    saved_by = data["saved_by"]
    assert saved_by["sb3_hapi"] == sb3_hapi.__version__
    record = saved_by["hyperparameters"]
    assert record["ald_threshold"] == 0.05 and record["kernel_widths"] == [10.0] and record["train_freq"] == [100, "step"]
    assert {"gamma", "ridge", "tol", "bound_values", "exploration_rate", "collection_episodes", "buffer_size",
            "kernel_widths", "dictionary", "ald_threshold", "max_dictionary_size"} <= set(record)
    from sb3_hapi.arguments import hyperparameter_names

    assert set(record) == set(hyperparameter_names(KLSPI))
    assert KLSPI.load(path).saved_by == saved_by


def test_case06_a_garbage_sb3_version_is_refused(chain_model: KLSPI, tmp_path: Path) -> None:
    """SB3's version field was never checked: garbage was accepted."""
    path = tmp_path / "model.zip"
    chain_model.save(path)
    garbage = rewrite_zip(path, tmp_path / "garbage.zip",
                          lambda name, content: b"not a version" if name == "_stable_baselines3_version" else content)
    with pytest.raises(ValueError, match=r"its _stable_baselines3_version entry is 'not a version', not the version "
                                         r"number SB3's save\(\) writes"):
        KLSPI.load(garbage)


def test_case06_load_warns_for_another_version_naming_what_takes_a_default(tmp_path: Path) -> None:
    """A model saved before split_tolerance existed silently took today's default on load."""
    env, buffer = chain_buffer()
    model = HKLSPI("HAPIPolicy", env, seed=0, n_min=20, selection=None, **CHAIN_KERNEL).fit(buffer)
    object.__delattr__(model.hierarchy, "split_tolerance")  # as pickled by a version without it
    path = tmp_path / "old.zip"
    model.save(path)

    def older(data: dict[str, Any]) -> None:
        data["saved_by"] = {"sb3_hapi": "0.0.9", "hyperparameters": {"gamma": 0.9, "old_knob": 3}}

    old = rewrite_zip(path, tmp_path / "older.zip", edit_data(older))
    with pytest.warns(HAPIWarning, match=r"saved by sb3-hapi 0\.0\.9; this is sb3-hapi .*it saved no value for 1 "
                                         r"hyperparameter\(s\), which take today's defaults: split_tolerance=0\.01.*"
                                         r"old_knob, which this version no longer has"):
        loaded = HKLSPI.load(old)
    assert loaded.hierarchy.split_tolerance == 0.01
    with pytest.warns(HAPIWarning, match=r"saved by sb3-hapi 0\.0\.9.*every hyperparameter it uses was saved"):
        given = HKLSPI.load(old, split_tolerance=0.0)  # given to load(): nothing takes a default
    assert given.hierarchy.split_tolerance == 0.0


def test_case07_an_edited_hyperparameter_in_a_zip_is_refused(chain_model: KLSPI, tmp_path: Path) -> None:
    """A zip edited to collection_episodes=0 loaded, and learn() then collected nothing without a word."""
    path = tmp_path / "model.zip"
    chain_model.save(path)
    edited = rewrite_zip(path, tmp_path / "edited.zip", edit_data(lambda data: data.update(collection_episodes=0)))
    with pytest.raises(ValueError, match=r"holds collection_episodes=0, which fails its check: collection_episodes must "
                                         r"be a positive integer.*KLSPI.load\(path, collection_episodes=\.\.\.\)"):
        KLSPI.load(edited)
    assert KLSPI.load(edited, collection_episodes=3).collection_episodes == 3  # the fix the message names


@pytest.mark.parametrize(("env_id", "kwargs"), [
    ("P3ATTracker-HAPI-v0", {"command_noise": float("inf")}),  # NaN observations
    ("P3ATTracker-HAPI-v0", {"command_noise": float("nan")}),  # silently no noise
    ("MountainCarGravityGaussian-HAPI-v0", {"noise_level": float("nan")}),  # NaN observations
    ("MountainCarActionGaussian-HAPI-v0", {"noise_level": float("nan")}),
])
def test_case08_non_finite_noise_scales_are_refused_at_construction(env_id: str, kwargs: dict[str, float]) -> None:
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=rf"{name} must be a finite number in \[0, inf\], got nan|{name} must be a "
                                         r"finite number in \[0, inf\], got inf"):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize(("change", "match"), [
    ({"terminated": np.nan}, r"terminated must hold one boolean per transition .* got nan at sample 0"),
    ({"terminated": 0.7}, r"terminated must hold one boolean per transition .* got 0\.7 at sample 0"),
    ({"actions": 0.5}, r"actions must hold one integer per transition in 0\.\.1 .* got 0\.5 at sample 0"),
    ({"actions": 2}, r"actions must hold one integer per transition in 0\.\.1 .* got 2\.0 at sample 0"),
])
def test_case09_replay_buffer_from_arrays_refuses_flags_and_actions_it_would_cast(change: dict[str, float],
                                                                                  match: str) -> None:
    """terminated NaN or 0.7 became terminal; action 0.5 became action 0."""
    env = gym.make(CHAIN)
    obs, actions, rewards, next_obs, terminated = chain_transitions()
    arrays = {"actions": actions.astype(np.float64), "terminated": terminated.astype(np.float64)}
    for name, value in change.items():
        arrays[name][0] = value
    with pytest.raises(ValueError, match=match):
        replay_buffer_from_arrays(obs, arrays["actions"], rewards, next_obs, arrays["terminated"], env.observation_space,
                                  env.action_space)
    replay_buffer_from_arrays(obs, actions, rewards, next_obs, terminated.astype(np.float64), env.observation_space,
                              env.action_space)  # 0/1 flags are fine


# --------------------------------------------------------------------------------------------------- data losses
def test_case10_a_failed_report_write_keeps_the_previous_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Under ``ulimit -f 1`` the previous good plot became a 1 KB truncated file: the files were written in place."""
    import matplotlib.figure

    from sb3_hapi.experiments.report import write_report

    records = [{"key": str(seed), "status": "ok", "algo": "hklspi", "variant": "x1", "label": "10 episodes",
                "seed": seed, **fake_run_task({"env_id": CHAIN})} for seed in range(2)]
    out = tmp_path / "out"
    write_report(records, CHAIN, ["hklspi"], out, "compare", 1.0, 1, None)
    before = {path.name: path.read_bytes() for path in out.iterdir()}
    assert set(before) == {"results.md", "success_vs_env_steps.png", "steps_to_goal_vs_env_steps.png"}

    def file_too_large(self, fname, *args, **kwargs):  # a write cut short, as the file size limit does
        handle = open(fname, "wb") if isinstance(fname, str | os.PathLike) else fname  # noqa: SIM115
        handle.write(b"\x89PNG truncated")
        handle.flush()
        raise OSError(27, "File too large")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", file_too_large)
    with pytest.raises(OSError, match="File too large"):
        write_report(records, CHAIN, ["hklspi"], out, "compare", 1.0, 1, None)
    assert {path.name: path.read_bytes() for path in out.iterdir()} == before  # whole, and no temporary file


def test_case11_speed_parts_without_update_refuse_to_drop_the_other_parts(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """--parts 3 without --update rewrote the records with part 3 only."""
    from benchmarks import speed

    records = tmp_path / "speed.json"
    kept = {"meta": {"date": "2026-01-01 00:00"}, "results": {"1": {"lstdq": 1}, "4": {"runs": []}}}
    records.write_text(json.dumps(kept))
    monkeypatch.setattr(speed, "part_collection", lambda quick: {"fake": True})
    monkeypatch.setattr(speed, "render_report", lambda records_path, out_dir: [])
    argv = ["--parts", "3", "--records", str(records), "--out", str(tmp_path / "report")]
    with pytest.raises(SystemExit, match=r"holds the finished measurements of part\(s\) 1, 4, which --parts 3 without "
                                         r"--update would drop.*pass --update"):
        speed.main(argv)
    assert json.loads(records.read_text()) == kept
    speed.main([*argv, "--update"])
    assert sorted(json.loads(records.read_text())["results"]) == ["1", "3", "4"]


# ------------------------------------------------------------------------------------------------ unclear errors
@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"seed": "x"}, TypeError, r"seed must be a non-negative integer, got str 'x'; pass an integer seed such as seed=0"),
    ({"seed": 2**40}, ValueError, r"seed must be at most 2\*\*32 - 1"),
], ids=["case12-seed", "case12-seed-range"])
def test_case12_a_bad_seed_names_the_argument(kwargs: dict[str, Any], error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        HKLSPI(CHAIN, **kwargs)


def test_case13_a_bad_verbose_names_the_argument() -> None:
    with pytest.raises(TypeError, match=r"verbose must be a non-negative integer, got str 'loud'; pass verbose=0"):
        HKLSPI(CHAIN, verbose="loud")


def test_case14_a_bad_tensorboard_log_fails_at_construction() -> None:
    """tensorboard_log=123 was accepted and failed only in learn()."""
    with pytest.raises(TypeError, match=r"tensorboard_log must be a folder path \(str or pathlib.Path\) or None, got int "
                                        r"123"):
        HKLSPI(CHAIN, tensorboard_log=123)


def test_case15_kernel_widths_that_are_not_numbers_name_the_argument() -> None:
    """kernel_widths=['a', 'b'] said only 'could not convert string to float'."""
    with pytest.raises(TypeError, match=r"kernel_widths must hold numbers, got \['a', 'b'\]; give one Gaussian width per "
                                        r"observation dimension, e.g. kernel_widths=\(0.5, 0.05\)"):
        HKLSPI(MC, kernel_widths=["a", "b"])
    with pytest.raises(TypeError, match=r"feature_scale must hold numbers"):
        sb3_hapi.HLSPI(MC, feature_scale=["x"])


def test_case16_a_zip_without_the_policy_state_says_so(chain_model: KLSPI, tmp_path: Path) -> None:
    """A zip missing policy.pth gave KeyError: 'policy.optimizer'."""
    path = tmp_path / "model.zip"
    chain_model.save(path)
    broken = rewrite_zip(path, tmp_path / "broken.zip", lambda name, content: None if name == "policy.pth" else content)
    with pytest.raises(ValueError, match=r"is not a valid saved KLSPI model: it lacks policy.pth"):
        KLSPI.load(broken)


def test_case17_a_buffer_beyond_the_memory_is_refused_with_its_size() -> None:
    """buffer_size=10**12 gave a bare MemoryError."""
    try:
        os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        pytest.skip("the machine's memory cannot be read here")
    # the chain: a float32 observation twice, an int64 action, three float32 flags: 28 bytes per sample
    with pytest.raises(ValueError, match=r"buffer_size=1,000,000,000,000 needs a replay buffer of 28,000,000,000,000 "
                                         r"bytes \(26,077\.0 GiB, 28 bytes per sample\), more than this machine's memory"):
        HKLSPI(CHAIN, buffer_size=10**12)


def test_case18_observations_without_a_dimension_are_refused() -> None:
    """A Box of shape (0,) failed inside numpy's lexsort."""
    with pytest.raises(ValueError, match=r"observations of shape \(0,\), with no dimension"):
        HKLSPI(OneStepEnv(spaces.Box(-1.0, 1.0, (0,), np.float32), spaces.Discrete(2)))


def test_case19_the_wrap_warning_names_the_users_buffer_size() -> None:
    """With 2 envs and buffer_size=120 the warning said buffer_size=60 (SB3's positions per env)."""
    env = DummyVecEnv([lambda: gym.make(CHAIN), lambda: gym.make(CHAIN)])
    model = KLSPI("HAPIPolicy", env, seed=0, buffer_size=120, **CHAIN_KERNEL)
    with pytest.warns(HAPIWarning, match=r"the replay buffer \(buffer_size=120, 60 steps of each of the 2 envs\) is full"
                                         r".*only the last 120 transitions"):
        model.learn(total_timesteps=400)


def test_case20_a_finite_reward_beyond_float32_is_named_as_it_was() -> None:
    """A reward of 1e300 was reported as the env having returned inf (SB3's float32 cast overflowed)."""
    with pytest.raises(ValueError, match=r"the environment returned the reward 1e\+300 at step 3 \(episode 1\), beyond "
                                         r"float32's range.*where it became inf. Scale the rewards down"):
        KLSPI(RewardsEnv([-1.0, -1.0, 1e300] + [-1.0] * 17), seed=0).learn(total_timesteps=50)


def test_case21_a_bad_save_path_fails_before_training(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """python -m sb3_hapi --save <bad path> failed only after training, losing the model."""
    import sb3_hapi.__main__ as cli

    class NoTraining:
        def __init__(self, *args: Any, **kwargs: Any):
            raise AssertionError("trained before checking --save")

    monkeypatch.setitem(cli.ALGOS, "hklspi", NoTraining)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(SystemExit):
        cli.main(["--save", str(blocker / "models" / "m.zip")])
    assert f"--save {blocker / 'models' / 'm.zip'}: cannot write" in capsys.readouterr().err
    (tmp_path / "folder.zip").mkdir()
    with pytest.raises(SystemExit):
        cli.main(["--save", str(tmp_path / "folder.zip")])
    assert "is a folder: pass a file path" in capsys.readouterr().err


@pytest.mark.parametrize(("env_id", "level"), [
    ("MountainCarActionGaussian-HAPI-v0", -0.1),  # numpy's "scale < 0" at the first step
    ("MountainCarGravityGaussian-HAPI-v0", -1e-4),
    ("MountainCarActionUniform-HAPI-v0", -0.2),  # silently the same as +0.2
    ("MountainCarActionGaussian-HAPI-v0", float("nan")),
])
def test_case22_a_bad_noise_level_fails_at_make(env_id: str, level: float) -> None:
    with pytest.raises(ValueError, match=r"noise_level must be a finite number in \[0, inf\], got .*; pass the noise's "
                                         r"(standard deviation|half-width), e.g. the paper's"):
        gym.make(env_id, noise_level=level)
    with pytest.raises(ValueError, match=r"noise_level=0.1 needs a noise model"):
        gym.make(MC, noise_level=0.1)  # silently Model 1 before


# ------------------------------------------------------------------------------------ leftovers of killed saves
def test_killed_saves_leave_no_temporary_files_behind(chain_model: KLSPI, tmp_path: Path) -> None:
    """Each kill -9 during a save could leave a hidden .<name>.<hex>.tmp that no later save removed (15 kills left 11)."""
    import fcntl

    path = tmp_path / "model.zip"
    old = time.time() - 3600
    leftovers = [tmp_path / f".model.zip.{hex_digits}.tmp" for hex_digits in ("0123456789ab", "ba9876543210")]
    others = [tmp_path / ".model.zip.notes.tmp", tmp_path / ".other.zip.0123456789ab.tmp", tmp_path / "model.zip.tmp"]
    for leftover in [*leftovers, *others]:
        leftover.write_bytes(b"PK half a model")
        os.utime(leftover, (old, old))
    in_flight = tmp_path / ".model.zip.00000000beef.tmp"  # another process's save, still writing (it holds the lock)
    in_flight.write_bytes(b"PK")
    os.utime(in_flight, (old, old))
    with open(in_flight, "rb") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        chain_model.save(path)
        assert in_flight.exists()
    recent = tmp_path / ".model.zip.0000000cafe0.tmp"  # created a moment ago: its writer may not hold its lock yet
    recent.write_bytes(b"PK")
    chain_model.save(path)  # the lock is gone: the writer died
    assert not any(leftover.exists() for leftover in [*leftovers, in_flight])
    assert all(other.exists() for other in [*others, recent])
    KLSPI.load(path)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_a_save_killed_midway_leaves_a_file_the_next_save_removes(chain_model: KLSPI, tmp_path: Path) -> None:
    """A real kill -9 in the middle of a save: the previous model stays whole, and the next save tidies up."""
    import signal
    import subprocess

    path = tmp_path / "model.zip"
    chain_model.save(path)
    before = path.read_bytes()
    script = (f"import os, signal, zipfile\n"
              f"from sb3_hapi import KLSPI\n"
              f"model = KLSPI.load({str(path)!r})\n"
              f"def die(self, *args, **kwargs):\n"
              f"    os.kill(os.getpid(), signal.SIGKILL)\n"
              f"zipfile.ZipFile.writestr = die\n"
              f"model.save({str(path)!r})\n")
    import hapi_envs

    here = [str(Path(module.__file__).parents[1]) for module in (sb3_hapi, hapi_envs)]  # this checkout's packages
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*here, os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == -signal.SIGKILL, run.stderr
    left = [p for p in tmp_path.iterdir() if p.name.startswith(".model.zip.")]
    assert len(left) == 1 and path.read_bytes() == before
    os.utime(left[0], (time.time() - 3600,) * 2)
    chain_model.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]

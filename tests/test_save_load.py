"""save() and load(): exact round trips, an interrupted save keeps the previous file, and a file that is not a
model this algorithm can load is refused with the reason.
"""

from __future__ import annotations

import base64
import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import CHAIN, CHAIN_KERNEL, MC, START, assert_same_tree, chain_buffer, random_states

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, replay_buffer_from_arrays
from sb3_hapi.evaluation import goal_rollout

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


# --------------------------------------------------------------------------------------------------- round trips
def test_save_load_round_trip_is_exact(mountain_car_models, tmp_path: Path) -> None:
    model = mountain_car_models[0]
    model.save(tmp_path / "hklspi")  # SB3 adds .zip
    assert (tmp_path / "hklspi.zip").is_file()
    states = random_states(model.observation_space)
    expected = model.predict(states, deterministic=True)[0]
    with_env = HKLSPI.load(tmp_path / "hklspi.zip", env=gym.make(MC))
    without_env = HKLSPI.load(tmp_path / "hklspi")
    assert without_env.env is None
    for loaded in (with_env, without_env):
        assert_same_tree(loaded.tree, model.tree)
        assert loaded.policy.tree is loaded.tree and str(loaded.tree) == str(model.tree)
        np.testing.assert_array_equal(loaded.predict(states, deterministic=True)[0], expected)
        assert (loaded.gamma, loaded.kernel_widths, loaded.hierarchy) == (model.gamma, model.kernel_widths, model.hierarchy)
    assert goal_rollout(without_env, MC, options=START).success == goal_rollout(model, MC, options=START).success
    with_env.learn(total_timesteps=100)  # a loaded model keeps learning


@pytest.mark.parametrize("algo", [LSPI, HLSPI])
def test_polynomial_models_round_trip(algo, tmp_path: Path) -> None:
    env = gym.make("Chain-HAPI-v0")
    buffer = replay_buffer_from_arrays(*chain_transitions(), env.observation_space, env.action_space)
    model = algo("HAPIPolicy", env, seed=0, feature_scale=10 / 201, **(dict(n_min=20) if algo is HLSPI else {})).fit(buffer)
    model.save(tmp_path / "model.zip")
    loaded = algo.load(tmp_path / "model.zip")
    assert_same_tree(loaded.tree, model.tree)
    states = np.arange(-100, 101, dtype=np.float32).reshape(-1, 1)
    np.testing.assert_array_equal(loaded.predict(states)[0], model.predict(states)[0])


# ------------------------------------------------------------------------------------------------- invalid files
@pytest.fixture(scope="module")
def saved_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env, buffer = chain_buffer()
    path = tmp_path_factory.mktemp("saved") / "hklspi.zip"
    HKLSPI("HAPIPolicy", env, seed=0, n_min=20, **CHAIN_KERNEL).fit(buffer).save(path)
    return path


def test_loading_something_that_is_not_a_model(saved_model: Path, tmp_path: Path) -> None:
    raw = saved_model.read_bytes()
    text = tmp_path / "notes.zip"
    text.write_text("not a model")
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(raw[: len(raw) // 2])
    corrupted = tmp_path / "corrupted.zip"
    flipped = bytearray(raw)
    for i in range(200, len(flipped) - 200, 101):
        flipped[i] ^= 0xFF
    corrupted.write_bytes(bytes(flipped))
    unsupported = tmp_path / "unsupported.zip"  # a corrupted compression-method field in the central directory
    directory = raw.index(b"PK\x01\x02")
    unsupported.write_bytes(raw[: directory + 10] + (99).to_bytes(2, "little") + raw[directory + 12 :])
    other_zip = tmp_path / "other.zip"
    with zipfile.ZipFile(other_zip, "w") as archive:
        archive.writestr("readme.txt", "hello")
    unreadable = r"it is not a readable zip archive"
    for path, reason in [(text, unreadable), (truncated, unreadable), (corrupted, unreadable), (unsupported, unreadable),
                         (other_zip, r"it holds no 'data' entry")]:
        with pytest.raises(ValueError, match=rf"is not a valid saved HKLSPI model: {reason}.*HKLSPI.save\(\)"):
            HKLSPI.load(path)
    renamed = tmp_path / "renamed.zip"  # its tree pickles a class that no longer exists (an incompatible version)
    with zipfile.ZipFile(saved_model) as source, zipfile.ZipFile(renamed, "w") as target:
        for name in source.namelist():
            content = source.read(name)
            if name == "data":
                data = json.loads(content)
                data["tree"][":serialized:"] = base64.b64encode(b"\x80\x04csb3_hapi.core.tree\nRenamedTree\n.").decode()
                content = json.dumps(data).encode()
            target.writestr(name, content)
    with pytest.raises(ValueError, match=r"its 'tree' cannot be unpickled \(.*RenamedTree.*incompatible version"):
        HKLSPI.load(renamed)
    with pytest.raises(ValueError, match=r"holds a hierarchical model, not a flat one"):
        KLSPI.load(saved_model)
    with pytest.raises(ValueError, match=r"it lacks \['degree', 'feature_scale'\]"):
        HLSPI.load(saved_model)
    with pytest.raises(FileNotFoundError, match=r"no saved model at"):
        HKLSPI.load(tmp_path / "missing.zip")


def test_loading_a_model_of_another_algorithm(tmp_path: Path) -> None:
    from stable_baselines3 import DQN

    DQN("MlpPolicy", gym.make(CHAIN), learning_starts=0).save(tmp_path / "dqn.zip")
    with pytest.raises(ValueError, match=r"it holds a DQNPolicy policy, so it was saved by another algorithm"):
        HKLSPI.load(tmp_path / "dqn.zip")


def test_loading_into_an_env_with_different_spaces(saved_model: Path) -> None:
    with pytest.raises(ValueError, match=r"env has observation space Box.*trained with Box.*same observation and action"):
        HKLSPI.load(saved_model, env=gym.make(MC))
    HKLSPI.load(saved_model, env=gym.make(CHAIN))  # the right env loads


# -------------------------------------------------------------------------------------------------- atomic saves
@pytest.mark.parametrize("failure", [OSError("disk full"), KeyboardInterrupt()])
def test_an_interrupted_save_keeps_the_previous_file(failure, saved_model: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    model = HKLSPI.load(saved_model)
    target = tmp_path / "model.zip"
    model.save(target)
    before = target.read_bytes()
    writestr = zipfile.ZipFile.writestr
    calls = []

    def fail_midway(self, *args, **kwargs):
        calls.append(args[0])
        if len(calls) == 2:  # "data" is written, the archive is half done
            raise failure
        return writestr(self, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", fail_midway)
    with pytest.raises(type(failure)):
        model.save(target)
    monkeypatch.undo()
    assert len(calls) == 2
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temporary file left behind
    HKLSPI.load(target)

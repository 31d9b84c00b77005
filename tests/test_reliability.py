"""Issue 6: bad input gets a clear error, numerics never fail silently, nothing is lost, runs reproduce.

Every error must be a ValueError or TypeError that names the argument and the fix, raised at
construction or at the first bad sample; data HAPI cannot decompose is handled with a warning.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import warnings
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, HAPIWarning, replay_buffer_from_arrays
from sb3_hapi.core.lstdq import NumericalError, PolicyIterationInfo
from sb3_hapi.core.solver import ApiSolver, QFunction
from sb3_hapi.core.tree import DecompositionTree, TreeNode

MC = "MountainCar-HAPI-v0"
CHAIN = "Chain-HAPI-v0"
CHAIN_KERNEL = dict(kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0)
ROOT = Path(__file__).resolve().parents[1]


def chain_buffer(transitions=None):
    env = gym.make(CHAIN)
    data = chain_transitions() if transitions is None else transitions
    return env, replay_buffer_from_arrays(*data, env.observation_space, env.action_space)


class Walk(gym.Env):
    """A 1-D random walk without a goal: reward -1, truncated after 20 steps, never terminated.

    ``bad_step`` (counted over the env's whole life) returns a NaN ``bad`` ("observation" or "reward").
    """

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self, bad_step: int | None = None, bad: str = "observation"):
        self.bad_step, self.bad, self.total_steps = bad_step, bad, 0
        self.position, self.t = 0.0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position, self.t = 0.0, 0
        return np.array([self.position], np.float32), {}

    def step(self, action):
        self.t += 1
        self.total_steps += 1
        self.position = float(np.clip(self.position + (0.1 if action == 1 else -0.1), -1.0, 1.0))
        obs, reward = np.array([self.position], np.float32), -1.0
        if self.total_steps == self.bad_step:
            if self.bad == "observation":
                obs[0] = np.nan
            else:
                reward = np.inf
        return obs, reward, False, self.t >= 20, {}


# ------------------------------------------------------------------------------------- bad hyperparameters
BAD_ARGUMENTS = [
    # (algorithm, keyword arguments, exception, message pattern: the argument and the fix)
    (HKLSPI, dict(gamma=1.0), ValueError, r"gamma must be a finite number in \(0, 1\), got 1.0; pass .*gamma=0.9"),
    (HKLSPI, dict(gamma=0.0), ValueError, r"gamma must be .*\(0, 1\)"),
    (LSPI, dict(gamma=float("nan")), ValueError, r"gamma must be a finite number"),
    (KLSPI, dict(gamma="high"), TypeError, r"gamma must be a real number, got str"),
    (HKLSPI, dict(beta=1.0), ValueError, r"beta must be a finite number in \(0, 1\).*beta=0.3"),
    (HLSPI, dict(beta=-0.1), ValueError, r"beta must be"),
    (HKLSPI, dict(kernel_widths=(0.5, 0.0)), ValueError, r"kernel_widths must be positive and finite.*one Gaussian width"),
    (KLSPI, dict(kernel_widths=-1.0), ValueError, r"kernel_widths must be positive"),
    (HKLSPI, dict(kernel_widths=(0.5, 0.05, 1.0)), ValueError, r"kernel_widths has 3 entries but observations have 2"),
    (KLSPI, dict(kernel_widths=(0.5,)), ValueError, r"kernel_widths has 1 entries but observations have 2"),
    (HKLSPI, dict(ald_threshold=0.0), ValueError, r"ald_threshold must be a finite number in \(0, 1\).*ald_threshold=0.05"),
    (KLSPI, dict(ald_threshold=1.5), ValueError, r"ald_threshold must be"),
    (HKLSPI, dict(n_min=0), ValueError, r"n_min must be a positive integer, got 0; pass N_min"),
    (HLSPI, dict(n_min=2.5), ValueError, r"n_min must be a positive integer, got 2.5"),
    (HKLSPI, dict(collection_episodes=-1), ValueError, r"collection_episodes must be a positive integer, got -1"),
    (KLSPI, dict(collection_episodes=2.5), ValueError, r"collection_episodes must be a positive integer"),
    (LSPI, dict(buffer_size=0), ValueError, r"buffer_size must be a positive integer"),
    (LSPI, dict(learning_starts=-5), ValueError, r"learning_starts must be a non-negative integer"),
    (KLSPI, dict(train_freq=0), ValueError, r"train_freq must be a positive integer"),
    (KLSPI, dict(train_freq=(10, "epoch")), ValueError, r"train_freq must be an int or a tuple"),
    (KLSPI, dict(max_iterations=0), ValueError, r"max_iterations must be a positive integer"),
    (KLSPI, dict(ridge=-1.0), ValueError, r"ridge must be a finite number in \[0, inf\).*ridge=1e-3"),
    (KLSPI, dict(tol=-1.0), ValueError, r"tol must be"),
    (KLSPI, dict(exploration_rate=1.0), ValueError, r"exploration_rate must be a finite number in \[0, 1\)"),
    (KLSPI, dict(max_dictionary_size=0), ValueError, r"max_dictionary_size must be a positive integer"),
    (KLSPI, dict(dictionary=np.zeros((3, 5))), ValueError, r"dictionary has states of dimension 5, observations have 2"),
    (LSPI, dict(degree=0), ValueError, r"degree must be a positive integer.*degree=4"),
    (LSPI, dict(feature_scale=0.0), ValueError, r"feature_scale must be a positive finite number"),
    (LSPI, dict(feature_scale=(1.0, 2.0, 3.0)), ValueError, r"feature_scale has 3 entries but observations have 2"),
    (HKLSPI, dict(terminal_reward="goal"), ValueError, r"terminal_reward must be a float or 'auto'"),
    (HKLSPI, dict(max_depth=0), ValueError, r"max_depth must be a positive integer"),
    (KLSPI, dict(collection_policy="greedy"), ValueError, r"collection_policy must be 'online' or 'tree'"),
    (KLSPI, dict(beta=0.3), TypeError, r"KLSPI got beta=, a hierarchy argument.*use HKLSPI"),
    (HKLSPI, dict(kernel_width=(0.5, 0.05)), TypeError,
     r"unknown keyword argument 'kernel_width' \(did you mean 'kernel_widths'"),
]


@pytest.mark.parametrize(("algo", "kwargs", "error", "match"), BAD_ARGUMENTS,
                         ids=[f"{a.__name__}-{next(iter(k))}" for a, k, _, _ in BAD_ARGUMENTS])
def test_bad_hyperparameters_fail_at_construction(algo, kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        algo("HAPIPolicy", gym.make(MC), **kwargs)


@pytest.mark.parametrize(("budget", "error"), [(-5, ValueError), (0, ValueError), (2.5, ValueError), ("10", TypeError)])
def test_bad_learn_budget(budget, error) -> None:
    with pytest.raises(error, match=r"total_timesteps must be a positive integer.*None \(the default\)"):
        KLSPI(MC).learn(total_timesteps=budget)


def test_unknown_policy_and_env_ids_list_the_valid_ones_and_close_matches() -> None:
    with pytest.raises(ValueError, match=r"unknown policy 'HAPIPolicyy' \(did you mean 'HAPIPolicy'\?\); policy must be"):
        HKLSPI("HAPIPolicyy", MC)
    with pytest.raises(ValueError, match=r"unknown policy 'CnnPolicy'.*\['HAPIPolicy', 'MlpPolicy'\]"):
        HKLSPI("CnnPolicy", MC)
    with pytest.raises(ValueError, match=r"'MountainCar-HAPI-v9' is neither a policy .* nor a registered environment id "
                                         r"\(did you mean 'MountainCar-HAPI-v0'"):
        HKLSPI("MountainCar-HAPI-v9")
    with pytest.raises(ValueError, match=r"unknown environment id 'MountainCarHAPI-v0' \(did you mean 'MountainCar-HAPI-v0'"):
        HKLSPI(env="MountainCarHAPI-v0", policy="HAPIPolicy")
    with pytest.raises(TypeError, match=r"policy must be one of .* or a HAPIPolicy subclass"):
        HKLSPI(dict, MC)
    with pytest.raises(ValueError, match=r"HKLSPI needs an environment: pass env="):
        HKLSPI()


@pytest.mark.parametrize(("observation_space", "action_space", "match"), [
    (spaces.Box(-1.0, 1.0, (1,), np.float32), spaces.Box(-1.0, 1.0, (1,), np.float32), r"only Discrete action.*ActionWrapper"),
    (spaces.Dict({"x": spaces.Box(-1.0, 1.0, (1,))}), spaces.Discrete(2), r"Dict observation space.*FlattenObservation"),
])
def test_unsupported_spaces(observation_space, action_space, match) -> None:
    env = Walk()
    env.observation_space, env.action_space = observation_space, action_space
    with pytest.raises(ValueError, match=match):
        HKLSPI("HAPIPolicy", env)


# ------------------------------------------------------------------------------------- bad samples
@pytest.mark.parametrize("bad", ["observation", "reward"])
def test_non_finite_env_output_names_the_step(bad: str) -> None:
    model = KLSPI("HAPIPolicy", Walk(bad_step=27, bad=bad), seed=0)
    with pytest.raises(ValueError, match=rf"non-finite {bad} \[?(nan|inf)\]? at step 27 \(episode 2\): fix the environment"):
        model.learn(total_timesteps=100)
    assert model.replay_buffer.size() == 26  # the bad transition never reached the buffer


def test_non_finite_samples_in_fit_name_the_sample() -> None:
    obs, actions, rewards, next_obs, terminated = chain_transitions()
    rewards = rewards.copy()
    rewards[17] = np.nan
    with pytest.raises(ValueError, match=r"non-finite rewards in the samples \(first at sample 17\)"):
        chain_buffer((obs, actions, rewards, next_obs, terminated))


def test_predict_rejects_non_finite_observations() -> None:
    env, buffer = chain_buffer()
    model = KLSPI("HAPIPolicy", env, seed=0, **CHAIN_KERNEL).fit(buffer)
    with pytest.raises(ValueError, match=r"non-finite observation \(row 1\)"):
        model.predict(np.array([[3.0], [np.nan]], dtype=np.float32))


# ------------------------------------------------------------------------------------- data HAPI cannot decompose
def test_no_terminal_transition_learn_falls_back_to_a_flat_node_fit_raises(tmp_path: Path) -> None:
    model = HKLSPI("HAPIPolicy", Walk(), seed=0, collection_episodes=3)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    with pytest.warns(HAPIWarning, match=r"none of the 60 collected transitions is terminal.*flat node.*terminal_reward="):
        model.learn()
    assert model._episode_num == 3 and len(model.tree) == 1
    assert np.all(np.isfinite(model.tree.nodes[0].q_function.weights))
    assert model.predict(np.zeros((4, 1), np.float32))[0].shape == (4,)
    assert (tmp_path / "progress.csv").read_text().splitlines()[0].count("hapi/flat_fallback") == 1
    with pytest.raises(ValueError, match=r"none of the 60 samples is terminal, so HAPI cannot decompose them.*"
                                         r"pass terminal_reward= explicitly, or use the flat algorithm \(LSPI/KLSPI\)"):
        model.fit(model.replay_buffer)


def test_non_positive_value_is_a_single_node_with_a_warning() -> None:
    obs, actions, rewards, next_obs, terminated = chain_transitions()
    env, buffer = chain_buffer((obs, actions, np.full_like(rewards, -1.0), next_obs, terminated))
    with pytest.warns(HAPIWarning, match=r"maximum over the samples is .* <= 0.*positive terminal_reward="):
        model = HKLSPI("HAPIPolicy", env, seed=0, n_min=20, **CHAIN_KERNEL).fit(buffer)
    assert len(model.tree) == 1 and np.all(np.isfinite(model.tree.nodes[0].q_function.weights))
    with pytest.warns(HAPIWarning, match=r"<= 0.*None of the samples is terminal.*raise collection_episodes"):
        HKLSPI("HAPIPolicy", Walk(), seed=0, terminal_reward=100.0).learn(total_timesteps=60)


@pytest.mark.parametrize("algo", [KLSPI, HKLSPI])
def test_an_action_missing_from_a_node_is_warned_and_weights_stay_finite(algo) -> None:
    data = chain_transitions()
    left = data[1] == 0
    env, buffer = chain_buffer(tuple(column[left] for column in data))
    kwargs = dict(n_min=20) if algo is HKLSPI else {}
    with pytest.warns(HAPIWarning, match=r"some actions never occur in a node's samples \(node 0: action\(s\) \[1\]"):
        model = algo("HAPIPolicy", env, seed=0, **CHAIN_KERNEL, **kwargs).fit(buffer)
    for node in model.tree.nodes:
        assert np.all(np.isfinite(node.q_function.weights))


def test_near_singular_kernel_matrix_is_regularised_and_reported() -> None:
    env, buffer = chain_buffer()
    with pytest.warns(HAPIWarning, match=r"kernel matrix is near-singular \(condition number .*\); the relative ridge"):
        model = KLSPI("HAPIPolicy", env, seed=0, kernel_widths=(10.0,), ald_threshold=1e-12).fit(buffer)
    assert np.all(np.isfinite(model.tree.nodes[0].q_function.weights))


def test_cycling_policy_iteration_is_reported_in_the_logger(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    solve = ApiSolver.solve

    def cycling_solve(self, *args, **kwargs):
        q_function, info = solve(self, *args, **kwargs)
        return q_function, dataclasses.replace(info, stop_reason="cycled")

    monkeypatch.setattr(ApiSolver, "solve", cycling_solve)
    env, buffer = chain_buffer()
    model = KLSPI("HAPIPolicy", env, seed=0, **CHAIN_KERNEL)
    model.set_logger(configure(str(tmp_path), ["csv", "log"]))
    model.fit(buffer)
    header, row = (tmp_path / "progress.csv").read_text().splitlines()[:2]
    values = dict(zip(header.split(","), row.split(","), strict=True))
    assert values["hapi/cycled_nodes"] == "1" and "cycled=1" in values["hapi/stop_reasons"]
    assert "policy iteration cycled (a greedy policy came back) in node(s) [0]" in (tmp_path / "log.txt").read_text()


def test_non_finite_weights_are_never_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    env, buffer = chain_buffer()
    model = KLSPI("HAPIPolicy", env, seed=0, **CHAIN_KERNEL).fit(buffer)
    good = model.tree
    solve = ApiSolver.solve

    def nan_solve(self, *args, **kwargs):
        q_function, info = solve(self, *args, **kwargs)
        return QFunction(q_function.features, np.full_like(q_function.weights, np.nan)), info

    monkeypatch.setattr(ApiSolver, "solve", nan_solve)
    with pytest.raises(NumericalError, match=r"non-finite weights.*raise ridge"):
        model.fit(buffer)
    assert model.tree is good and model.policy.tree is good


# ------------------------------------------------------------------------------------- loading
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
    other_zip = tmp_path / "other.zip"
    with zipfile.ZipFile(other_zip, "w") as archive:
        archive.writestr("readme.txt", "hello")
    for path, reason in [(text, r"it is not a readable zip archive"), (truncated, r"it is not a readable zip archive"),
                         (corrupted, r"it is not a readable zip archive"), (other_zip, r"it holds no 'data' entry")]:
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


# ------------------------------------------------------------------------------------- nothing is lost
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


class InterruptAt(BaseCallback):
    def __init__(self, step: int):
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        if self.n_calls >= self.step:
            raise KeyboardInterrupt
        return True


@pytest.mark.filterwarnings("ignore::sb3_hapi.HAPIWarning")  # 100 steps reach no goal: a flat fit, as tested above
def test_keyboard_interrupt_during_learn_leaves_a_usable_model(tmp_path: Path) -> None:
    model = HKLSPI(MC, seed=0)
    with pytest.raises(KeyboardInterrupt):
        model.learn(callback=InterruptAt(250))
    assert model.num_timesteps == 250 and model.replay_buffer.size() == 250
    assert model.tree is not None  # the last online fit (re-solved every train_freq steps)
    states = np.random.default_rng(0).uniform([-1.5, -0.07], [0.5, 0.07], (50, 2)).astype(np.float32)
    actions = model.predict(states)[0]
    assert set(actions) <= {0, 1}
    model.save(tmp_path / "interrupted.zip")
    np.testing.assert_array_equal(HKLSPI.load(tmp_path / "interrupted.zip").predict(states)[0], actions)
    model.learn(total_timesteps=100)  # and it can go on learning
    assert model.num_timesteps == 100


# ------------------------------------------------------------------------------------- reproducibility
DIGESTS = textwrap.dedent("""
    import hashlib, json, warnings
    import numpy as np
    from sb3_hapi import HKLSPI

    def digests():
        states = np.random.default_rng(7).uniform([-1.5, -0.07], [0.5, 0.07], (500, 2)).astype(np.float32)
        found = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for seed in (0, 1):
                model = HKLSPI("MountainCar-HAPI-v0", seed=seed, collection_episodes=2).learn()
                tree = hashlib.sha256(model.tree.thresholds.tobytes())
                for node in model.tree.nodes:
                    tree.update(node.q_function.weights.tobytes())
                    tree.update(node.q_function.features.centres.tobytes())
                actions = hashlib.sha256(model.predict(states)[0].tobytes())
                found[str(seed)] = [len(model.tree), tree.hexdigest(), actions.hexdigest()]
        return found
""")


def test_same_seed_reproduces_across_processes_and_seeds_differ() -> None:
    child = subprocess.Popen([sys.executable, "-c", DIGESTS + "print(json.dumps(digests()))"], cwd=ROOT,
                             stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONHASHSEED": "12345"})
    namespace: dict = {}
    exec(DIGESTS, namespace)  # this process, while the child runs
    here = namespace["digests"]()
    there = json.loads(child.communicate(timeout=300)[0].strip().splitlines()[-1])
    assert child.returncode == 0
    assert here == there
    assert here["0"][1] != here["1"][1] and here["0"][2] != here["1"][2]


# ------------------------------------------------------------------------------------- properties
class Identity:
    """State features equal to the state: Q_i(x) = W_i x."""

    def __init__(self, n_features: int):
        self.n_features = n_features

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states, dtype=np.float64).reshape(len(states), -1)


@st.composite
def trees_and_states(draw):
    n_nodes, n_actions, dim, m = (draw(st.integers(1, 5)), draw(st.integers(1, 3)), draw(st.integers(1, 3)),
                                  draw(st.integers(1, 12)))
    values = st.floats(-5, 5, allow_nan=False, width=32)
    states = draw(hnp.arrays(np.float64, (m, dim), elements=values))
    weights = [draw(hnp.arrays(np.float64, (n_actions, dim), elements=values)) for _ in range(n_nodes)]
    thresholds = []
    for w in weights[:-1]:
        if draw(st.booleans()):  # a threshold exactly at one state's value: reaching means >=
            thresholds.append(float((states[draw(st.integers(0, m - 1))] @ w.T).max()))
        else:
            thresholds.append(draw(st.floats(-20, 20, allow_nan=False)))
    info = PolicyIterationInfo(iterations=1, stop_reason="converged", weight_change=0.0)
    nodes = [TreeNode(i, i, mu, 1, 0, 0.0, QFunction(Identity(dim), w), info)
             for i, (mu, w) in enumerate(zip([*thresholds, -np.inf], weights, strict=True))]
    return DecompositionTree(nodes), states


@settings(max_examples=60, deadline=None)
@given(trees_and_states())
def test_algorithm2_picks_the_first_node_whose_value_reaches_its_threshold(case) -> None:
    tree, states = case
    region, actions = tree.region(states), tree.predict(states)
    for x, r, a in zip(states, region, actions, strict=True):
        values = [float((node.q_function.weights @ x).max()) for node in tree.nodes]
        expected = next((i for i, node in enumerate(tree.nodes[:-1]) if values[i] >= node.threshold), len(tree) - 1)
        assert r == expected
        assert a == int(np.argmax(tree.nodes[expected].q_function.weights @ x))


@pytest.fixture(scope="module")
def fitted_models() -> list:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        env, buffer = chain_buffer()
        return [HKLSPI(MC, seed=0, collection_episodes=2).learn(), LSPI(MC, seed=0).learn(total_timesteps=300),
                HLSPI("HAPIPolicy", env, seed=0, n_min=20, feature_scale=10 / 201).fit(buffer),
                HKLSPI("HAPIPolicy", env, seed=0, n_min=20, **CHAIN_KERNEL).fit(buffer)]


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_predict_returns_a_valid_action_for_any_observation_in_the_space(fitted_models, data) -> None:
    model = data.draw(st.sampled_from(fitted_models))
    space = model.observation_space
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    m = data.draw(st.integers(1, 8))
    columns = [data.draw(hnp.arrays(np.float32, (m,), elements=st.floats(lo, hi, width=32)))
               for lo, hi in zip(low, high, strict=True)]
    states = np.stack(columns, axis=1)
    actions = model.predict(states, deterministic=True)[0]
    assert actions.shape == (m,) and np.all((actions >= 0) & (actions < model.action_space.n))


def test_predict_at_the_corners_of_the_space(fitted_models) -> None:
    for model in fitted_models:
        space = model.observation_space
        corners = np.array(np.meshgrid(*zip(space.low, space.high, strict=True))).reshape(len(space.low), -1).T
        for state in [*corners.astype(np.float32), space.low, space.high]:
            action = model.predict(state, deterministic=True)[0]
            assert 0 <= int(action) < model.action_space.n

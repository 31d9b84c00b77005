"""SB3 integration of LSPI, KLSPI, HLSPI and HKLSPI: constructors, learn budgets, save/load, callbacks, logging.

The mountain-car models are learned once per module (5 seeds, the default budget of 10 collection
episodes, about 3 s each); the other tests use 2-episode runs or the chain's fixed samples.
"""

from __future__ import annotations

import csv
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, HAPIPolicy, HAPIWarning, TreeRecorder, replay_buffer_from_arrays
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.evaluation import goal_rollout

MC = "MountainCar-HAPI-v0"
START = {"state": [-0.5, 0.0]}
SEEDS = (0, 1, 2, 3, 4)
ALGORITHMS = (LSPI, KLSPI, HLSPI, HKLSPI)


@pytest.fixture(autouse=True)
def _quiet_hapi_warnings():
    # Short runs legitimately trigger HAPIWarning (a node without some action); tests/test_reliability.py checks them.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        yield


@pytest.fixture(scope="module")
def mountain_car_models() -> dict[int, HKLSPI]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        return {seed: HKLSPI(MC, seed=seed).learn() for seed in SEEDS}


def tree_arrays(tree: DecompositionTree) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Per node: threshold, weights and (for kernel features) the dictionary."""
    return [(node.threshold, node.q_function.weights, getattr(node.q_function.features, "centres", np.zeros(0)))
            for node in tree.nodes]


def assert_same_tree(a: DecompositionTree, b: DecompositionTree) -> None:
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.thresholds, b.thresholds)
    for (mu_a, w_a, c_a), (mu_b, w_b, c_b) in zip(tree_arrays(a), tree_arrays(b), strict=True):
        assert mu_a == mu_b or (np.isneginf(mu_a) and np.isneginf(mu_b))
        np.testing.assert_array_equal(w_a, w_b)
        np.testing.assert_array_equal(c_a, c_b)


def random_states(space: spaces.Box, n: int = 1000, seed: int = 0) -> np.ndarray:
    space = spaces.Box(space.low, space.high, dtype=np.float32, seed=seed)
    return np.stack([space.sample() for _ in range(n)])


# ---------------------------------------------------------------------------------------------- construction
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_constructor_forms(algo) -> None:
    hierarchy = dict(beta=0.3, n_min=50) if algo in (HLSPI, HKLSPI) else {}
    by_id = algo(MC)
    positional = algo("HAPIPolicy", gym.make(MC))
    keywords = algo(env=gym.make(MC), policy="HAPIPolicy", gamma=0.9, seed=1, **hierarchy)  # rl-zoo3's call
    env_only = algo(gym.make(MC))
    alias = algo("MlpPolicy", MC)
    for model in (by_id, positional, keywords, env_only, alias):
        assert isinstance(model.policy, HAPIPolicy)
        assert model.env is not None and model.observation_space.shape == (2,) and model.action_space.n == 2
        assert model.tree is None
    if hierarchy:
        assert keywords.hierarchy is not None and keywords.hierarchy.beta == 0.3 and keywords.hierarchy.n_min == 50


class TinyEnv(gym.Env):
    """A one-step env with the given spaces (only construction is tested)."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


BOX = spaces.Box(-1.0, 1.0, (2,), np.float32)


@pytest.mark.parametrize(("observation_space", "action_space", "match"), [
    (BOX, spaces.Box(-1.0, 1.0, (1,), np.float32), r"action space Box.*only Discrete.*discretise"),
    (spaces.Dict({"x": BOX}), spaces.Discrete(2), r"Dict observation space.*FlattenObservation"),
    (BOX, spaces.MultiDiscrete([2, 3]), r"MultiDiscrete.*only Discrete.*Discrete\(n\)"),
    (spaces.Box(0, 255, (4, 4, 3), np.uint8), spaces.Discrete(2), r"shape \(4, 4, 3\).*FlattenObservation"),
])
@pytest.mark.parametrize("algo", [KLSPI, HLSPI])
def test_unsupported_spaces_fail_at_construction(algo, observation_space, action_space, match) -> None:
    with pytest.raises(ValueError, match=match):
        algo("HAPIPolicy", TinyEnv(observation_space, action_space))


# ---------------------------------------------------------------------------------------------- learning
def test_hklspi_reaches_the_goal_for_most_seeds(mountain_car_models) -> None:
    rollouts = {seed: goal_rollout(model, MC, options=START) for seed, model in mountain_car_models.items()}
    print("mountain car, default HKLSPI: " + ", ".join(
        f"seed {s}: {'goal in ' + str(r.steps) if r.success else 'failed'}" for s, r in rollouts.items()))
    assert sum(r.success for r in rollouts.values()) >= 4


def test_default_budget_is_collection_episodes(mountain_car_models) -> None:
    model = mountain_car_models[0]
    assert model.collection_episodes == 10 and model._episode_num == 10
    lengths = [info["l"] for info in model.ep_info_buffer]
    buffer = model.replay_buffer
    assert len(lengths) == 10 and buffer.size() == sum(lengths) == model.num_timesteps
    assert buffer.dones[: buffer.size(), 0].sum() == 10
    assert buffer.dones[buffer.size() - 1, 0] == 1.0  # the last transition of the last episode is in
    assert model.tree is not None and len(model.tree) > 1


@pytest.mark.parametrize("growth", [0.0, 0.2])
def test_online_resolve_schedule(growth: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """resolve_growth=0 re-solves every train_freq steps; 0.2 only once the buffer grew by a fifth (geometric)."""
    from sb3_hapi.core.online import OnlineApi

    sizes: list[tuple[int, int]] = []
    solve = OnlineApi.solve

    def recording(self: OnlineApi):  # type: ignore[no-untyped-def]
        sizes.append((self.n_solved, self.n_pending))
        return solve(self)

    monkeypatch.setattr(OnlineApi, "solve", recording)
    model = KLSPI(MC, seed=0, train_freq=100, resolve_growth=growth).learn(total_timesteps=3000)
    assert model.num_timesteps == 3000
    # The first solve waits for informative samples (here the first goal: every other reward is -1), then the schedule.
    first_solved, first = sizes[0]
    assert first_solved == 0 and first % 100 == 0
    if growth == 0.0:
        assert [pending for _, pending in sizes[1:]] == [100] * (len(sizes) - 1)
    else:
        assert all(pending >= growth * solved for solved, pending in sizes[1:])
        assert all(pending < growth * solved + 100 for solved, pending in sizes[1:])
        expected, solved = [first], first  # the schedule: the first multiple of train_freq at or above 1.2x the last solve
        while solved + 100 * int(np.ceil(growth * solved / 100)) <= 3000:
            solved += 100 * int(np.ceil(growth * solved / 100))
            expected.append(solved)
        assert [solved + pending for solved, pending in sizes] == expected and len(expected) < 15


def test_lean_dummy_vec_env_steps_as_sb3s() -> None:
    """The algorithms' own VecEnv returns what SB3's DummyVecEnv returns, step for step, across episode ends."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_hapi.vec_env import LeanDummyVecEnv

    def make() -> gym.Env:
        return Monitor(gym.make("Chain-HAPI-v0", max_episode_steps=7))

    lean, sb3 = LeanDummyVecEnv([make, make]), DummyVecEnv([make, make])
    lean.seed(3), sb3.seed(3)
    np.testing.assert_array_equal(lean.reset(), sb3.reset())
    actions = np.random.default_rng(0).integers(0, 2, (40, 2))
    for step_actions in actions:
        (o1, r1, d1, i1), (o2, r2, d2, i2) = lean.step(step_actions), sb3.step(step_actions)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        assert [sorted(i) for i in i1] == [sorted(i) for i in i2]
        for a, b in zip(i1, i2, strict=True):
            a, b = dict(a), dict(b)
            if "episode" in a:  # Monitor's episode summary: same return and length (its wall-clock 't' differs)
                ep_a, ep_b = a.pop("episode"), b.pop("episode")
                assert (ep_a["r"], ep_a["l"]) == (ep_b["r"], ep_b["l"])
            np.testing.assert_equal(a, b)
    assert isinstance(HKLSPI(MC, seed=0).env, LeanDummyVecEnv)


def test_learn_total_timesteps_works_as_in_sb3() -> None:
    model = KLSPI(MC, seed=0).learn(total_timesteps=300)
    assert model.num_timesteps == 300 and model.replay_buffer.size() == 300 and model.tree is not None
    model.learn(total_timesteps=200, reset_num_timesteps=False)
    assert model.num_timesteps == 500 and model.replay_buffer.size() == 500


def test_same_seed_same_model_different_seeds_differ(mountain_car_models) -> None:
    first, again = (HKLSPI(MC, seed=0, collection_episodes=2).learn() for _ in range(2))
    assert_same_tree(again.tree, first.tree)
    states = random_states(again.observation_space)
    np.testing.assert_array_equal(again.predict(states)[0], first.predict(states)[0])
    first = mountain_car_models[0].tree.nodes[0].q_function.weights
    for seed in SEEDS[1:]:
        other = mountain_car_models[seed].tree.nodes[0].q_function.weights
        assert other.shape != first.shape or not np.array_equal(other, first)


def test_evaluate_policy(mountain_car_models) -> None:
    model = mountain_car_models[0]
    rewards, lengths = evaluate_policy(model, Monitor(gym.make(MC)), n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2 and all(np.isfinite(rewards)) and max(lengths) < 1000  # deterministic start: it succeeds


# ---------------------------------------------------------------------------------------------- save/load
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


# ---------------------------------------------------------------------------------------------- callbacks
def test_hapi_callbacks_see_every_split_also_when_nested(tmp_path: Path) -> None:
    top, in_list, on_new_best, after_eval = TreeRecorder(), TreeRecorder(), TreeRecorder(), TreeRecorder()
    evaluation = EvalCallback(gym.make(MC), eval_freq=300, n_eval_episodes=1, verbose=0, warn=False,
                              callback_on_new_best=on_new_best, callback_after_eval=after_eval)
    checkpoints = CheckpointCallback(save_freq=300, save_path=str(tmp_path), name_prefix="hk")
    model = HKLSPI(MC, seed=0, collection_episodes=2)
    model.learn(callback=[top, CallbackList([in_list, checkpoints]), evaluation])
    assert len(model.tree) > 1
    for recorder in (top, in_list, on_new_best, after_eval):
        assert [node.index for node in recorder.nodes] == list(range(len(model.tree)))
        assert all(a is b for a, b in zip(recorder.nodes, model.tree.nodes, strict=True))
        assert len(recorder.trees) == 1 and recorder.trees[0] is model.tree
    assert np.isfinite(evaluation.last_mean_reward), "EvalCallback never evaluated"
    saved = sorted(tmp_path.glob("hk_*_steps.zip"))
    assert saved, "CheckpointCallback saved nothing"
    HKLSPI.load(saved[-1]).predict(np.zeros((3, 2), dtype=np.float32))


def test_tree_recorder_on_fit() -> None:
    env = gym.make("Chain-HAPI-v0")
    buffer = replay_buffer_from_arrays(*chain_transitions(), env.observation_space, env.action_space)
    recorder = TreeRecorder()
    model = HKLSPI("HAPIPolicy", env, n_min=20, seed=0, kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0)
    model.fit(buffer, callback=CallbackList([recorder]))
    assert [n.index for n in recorder.nodes] == list(range(len(model.tree))) and recorder.trees == [model.tree]


# ---------------------------------------------------------------------------------------------- logging
def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


HAPI_KEYS = ("hapi/tree_nodes", "hapi/first_threshold", "hapi/last_threshold", "hapi/samples", "hapi/iterations",
             "hapi/cycled_nodes", "hapi/stop_reasons")


def test_logger_csv_and_tensorboard_contain_the_hapi_keys(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = HKLSPI(MC, seed=0, collection_episodes=2)
    model.set_logger(configure(str(tmp_path / "custom"), ["csv", "tensorboard"]))
    model.learn()
    last = read_csv(tmp_path / "custom" / "progress.csv")[-1]
    assert all(last[key] != "" for key in HAPI_KEYS)
    assert int(last["hapi/tree_nodes"]) == len(model.tree) and int(last["hapi/samples"]) == model.replay_buffer.size()
    assert float(last["hapi/first_threshold"]) == model.tree.thresholds[0]

    model = HKLSPI(MC, seed=0, collection_episodes=2, tensorboard_log=str(tmp_path / "tb"))
    model.learn(tb_log_name="hk", progress_bar=True)
    (run,) = (tmp_path / "tb").glob("hk_*")
    events = EventAccumulator(str(run))
    events.Reload()
    scalars = set(events.Tags()["scalars"])
    assert {"hapi/tree_nodes", "hapi/first_threshold", "hapi/samples", "hapi/iterations"} <= scalars


def test_progress_bar_rich_and_tqdm() -> None:
    pytest.importorskip("tqdm")
    pytest.importorskip("rich")
    model = KLSPI(MC, seed=0).learn(total_timesteps=200, progress_bar=True)
    assert model.num_timesteps == 200


# ---------------------------------------------------------------------------------------------- the tree
def test_tree_region_and_predict_are_vectorised(mountain_car_models) -> None:
    model = mountain_car_models[0]
    tree = model.tree
    states = random_states(model.observation_space, n=200, seed=1)
    region = tree.region(states)
    assert region.shape == (200,) and set(region) <= set(range(len(tree)))
    np.testing.assert_array_equal(region[:5], [tree.region(s[None])[0] for s in states[:5]])
    actions = model.predict(states)[0]
    assert actions.shape == (200,)
    np.testing.assert_array_equal(actions[:5], [model.predict(s)[0] for s in states[:5]])
    np.testing.assert_array_equal(actions, tree.predict(states))
    text = str(tree)
    assert text.startswith(f"DecompositionTree with {len(tree)} nodes") and "mu=" in text

"""Callbacks and logging: HAPI's TreeRecorder, SB3's own EvalCallback and CheckpointCallback (they see the fitted
HAPI tree), the logger's hapi/ keys in CSV and TensorBoard, and the progress bars.
"""

from __future__ import annotations

import csv
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import MC
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, KLSPI, TreeRecorder, replay_buffer_from_arrays
from sb3_hapi.evaluation import goal_rollout

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


# ----------------------------------------------------------------------------------------------------- callbacks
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


def test_plain_eval_and_checkpoint_callbacks_see_the_hapi_tree(tmp_path: Path) -> None:
    """best_model.zip and every checkpoint are HAPI trees fitted on the buffer at that point, not the online estimate."""
    eval_env = Monitor(gym.make(MC))
    evaluation = EvalCallback(eval_env, eval_freq=700, n_eval_episodes=1, deterministic=True,
                              best_model_save_path=str(tmp_path / "best"), verbose=0)
    checkpoints = CheckpointCallback(save_freq=700, save_path=str(tmp_path / "ckpt"), name_prefix="hklspi")
    model = HKLSPI(MC, seed=0).learn(callback=[evaluation, checkpoints])
    assert goal_rollout(model, MC).success
    best = HKLSPI.load(tmp_path / "best" / "best_model.zip")
    reward, _ = evaluate_policy(best, Monitor(gym.make(MC)), n_eval_episodes=1, deterministic=True)
    assert evaluation.best_mean_reward > -1000 and reward > -1000  # the best model reaches the goal
    saved = sorted((tmp_path / "ckpt").glob("hklspi_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    assert len(saved) >= 2
    for path in saved:
        steps = int(path.stem.split("_")[1])
        checkpoint = HKLSPI.load(path)
        assert checkpoint.tree is not None and checkpoint.tree.nodes[0].n_samples == steps  # fitted on the buffer so far
    # The last checkpoint of a run whose collection reached the goal is a decomposition, as learn() returns.
    assert len(HKLSPI.load(saved[-1]).tree) > 1


def test_evaluations_do_not_change_the_final_tree() -> None:
    """An evaluation's refit draws from its own generator: the returned tree is the one a run without callbacks gives."""
    plain = HKLSPI(MC, seed=1, collection_episodes=3).learn()
    watched = HKLSPI(MC, seed=1, collection_episodes=3)
    watched.learn(callback=EvalCallback(Monitor(gym.make(MC)), eval_freq=400, n_eval_episodes=1, verbose=0))
    assert len(plain.tree) == len(watched.tree)
    for a, b in zip(plain.tree.nodes, watched.tree.nodes, strict=True):
        np.testing.assert_array_equal(a.q_function.weights, b.q_function.weights)


class _Watcher(TreeRecorder):
    """Predicts at step 500 of ``learn()`` and records the tree the model holds then and at ``on_training_end``."""

    def __init__(self) -> None:
        super().__init__()
        self.at_500: tuple[object, int | None] | None = None
        self.at_end: object = None

    def _on_step(self) -> bool:
        if self.num_timesteps == 500:
            self.model.predict(np.zeros(2, dtype=np.float32))
            self.at_500 = (self.model.tree, self.model._fitted_at)
        return True

    def _on_training_end(self) -> None:
        self.at_end = self.model.tree


def test_predict_during_learn_changes_nothing_and_training_ends_after_the_final_fit() -> None:
    """predict acts with the tree it has (none before the first fit: no refit inside predict); the final fit comes
    after collection, reported to on_tree, and before the callbacks' on_training_end; refresh_tree() is the refit."""
    watcher = _Watcher()
    model = HKLSPI(MC, seed=0, collection_episodes=3).learn(callback=watcher)
    assert watcher.at_500 == (None, 0)
    assert watcher.trees == [model.tree] and watcher.at_end is model.tree
    before = model.tree
    model.refresh_tree()  # no new sample since the final fit: nothing to do
    assert model.tree is before


def test_refresh_runs_only_before_sb3_tools_act(tmp_path: Path) -> None:
    """The refits come just before EvalCallback evaluates and CheckpointCallback saves (the same steps: one refit)."""
    from sb3_hapi.callbacks import sb3_tool_acts

    evaluation = EvalCallback(Monitor(gym.make(MC)), eval_freq=300, n_eval_episodes=1, verbose=0)
    checkpoints = CheckpointCallback(save_freq=300, save_path=str(tmp_path))
    fitted: list[int] = []
    model = HKLSPI(MC, seed=0, collection_episodes=2, goal_episodes=0)
    fit = model._fit

    def counting(*args: object, **kwargs: object) -> object:
        fitted.append(model.num_timesteps)
        return fit(*args, **kwargs)

    model._fit = counting  # type: ignore[method-assign]
    model.learn(callback=CallbackList([evaluation, checkpoints]))
    assert fitted[:-1] == list(range(300, model.num_timesteps + 1, 300)) and fitted[-1] == model.num_timesteps
    assert sb3_tool_acts(evaluation) == ((evaluation.n_calls + 1) % 300 == 0)


# ------------------------------------------------------------------------------------------------------- logging
def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        return list(csv.DictReader(handle))


HAPI_KEYS = ("hapi/tree_nodes", "hapi/first_threshold", "hapi/last_threshold", "hapi/samples", "hapi/iterations",
             "hapi/cycled_nodes", "hapi/stop_reasons", "hapi/tree_stop")


def test_logger_csv_and_tensorboard_contain_the_hapi_keys(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = HKLSPI(MC, seed=0, collection_episodes=2)
    model.set_logger(configure(str(tmp_path / "custom"), ["csv", "tensorboard"]))
    model.learn()
    last = read_csv(tmp_path / "custom" / "progress.csv")[-1]
    assert all(last[key] != "" for key in HAPI_KEYS)
    assert int(last["hapi/tree_nodes"]) == len(model.tree) and int(last["hapi/samples"]) == model.replay_buffer.size()
    assert float(last["hapi/first_threshold"]) == model.tree.thresholds[0]
    model.logger.close()  # else progress.csv stays open until a garbage collection, maybe in a test that errors on warnings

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

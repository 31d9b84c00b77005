"""SB3 tools see the model learn() would return: plain EvalCallback / CheckpointCallback, VecNormalize, help()."""

from __future__ import annotations

import inspect
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, HAPIWarning
from sb3_hapi.evaluation import goal_rollout

MC = "MountainCar-HAPI-v0"


@pytest.fixture(autouse=True)
def _quiet_hapi_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        yield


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


def test_vec_normalize_of_observations_is_refused_with_the_fix() -> None:
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(MC)]), norm_obs=True)
    with pytest.raises(ValueError, match=r"VecNormalize\(norm_obs=True\).*norm_obs=False"):
        HKLSPI(venv)
    rewards_only = VecNormalize(DummyVecEnv([lambda: gym.make(MC)]), norm_obs=False, norm_reward=True)
    assert HKLSPI(rewards_only, seed=0).env is rewards_only


@pytest.mark.parametrize("algo", [LSPI, KLSPI, HLSPI, HKLSPI])
def test_help_lists_every_hyperparameter_with_its_default(algo) -> None:
    parameters = inspect.signature(algo).parameters
    assert parameters["gamma"].default == 0.9 and parameters["exploration_rate"].default == 0.1
    assert ("beta" in parameters) == algo.hierarchical
    assert ("kernel_widths" in parameters) == (algo in (KLSPI, HKLSPI))
    assert "kwargs" not in parameters


def test_policy_kwargs_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match=r"policy_kwargs .*net_arch.* not taken"):
        HKLSPI(MC, policy_kwargs={"net_arch": [64, 64]})


def test_goal_rollout_repr_is_short() -> None:
    result = goal_rollout(HKLSPI(MC, seed=0), MC, max_steps=5)
    assert len(repr(result)) < 100 and "trajectory" not in repr(result)


def test_main_help_lists_the_env_ids() -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "sb3_hapi", "--help"], capture_output=True, text=True, check=True).stdout
    assert "MountainCar-HAPI-v0" in out and "Chain-HAPI-v0" in out and "P3ATTracker-HAPI-v0" in out


def test_tree_printout_keeps_indenting_past_depth_ten() -> None:
    import dataclasses

    from hapi_envs.chain import chain_transitions
    from sb3_hapi import DecompositionTree, replay_buffer_from_arrays

    env = gym.make("Chain-HAPI-v0")
    data = chain_transitions()
    buffer = replay_buffer_from_arrays(data.obs, data.actions, data.rewards, data.next_obs, data.terminated,
                                       env.observation_space, env.action_space)
    model = KLSPI("HAPIPolicy", env, seed=0, kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0)
    node = model.fit(buffer).tree.nodes[0]
    deep = DecompositionTree([dataclasses.replace(node, index=i, depth=i, threshold=1.0) for i in range(13)])
    lines = str(deep).splitlines()[1:]
    indents = [len(line) - len(line.lstrip()) for line in lines]
    assert indents == [2 + 2 * depth for depth in range(13)]

"""learn(): its budgets (collection episodes or total_timesteps), the online estimate's re-solve schedule, the
algorithms' own VecEnv, a wrapping buffer, interrupts, and seeded runs that reproduce within and across processes.

The learned mountain-car models are conftest.py's session fixture ``mountain_car_models``; the other tests use
2-episode runs or a few hundred steps.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import MC, ROOT, SEEDS, START, assert_same_tree, random_states
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

from sb3_hapi import HKLSPI, KLSPI, HAPIWarning
from sb3_hapi.evaluation import goal_rollout

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


# ------------------------------------------------------------------------------------------------------- budgets
def test_hklspi_reaches_the_goal_for_most_seeds(mountain_car_models) -> None:
    rollouts = {seed: goal_rollout(model, MC, options=START) for seed, model in mountain_car_models.items()}
    print("mountain car, default HKLSPI: " + ", ".join(
        f"seed {s}: {'goal in ' + str(r.steps) if r.success else 'failed'}" for s, r in rollouts.items()))
    assert sum(r.success for r in rollouts.values()) >= 4


def test_default_budget_is_collection_episodes_then_greedy_probes(mountain_car_models) -> None:
    model = mountain_car_models[0]
    assert model.collection_episodes == 25 and model.success_streak == 10 and model._episode_num > 25
    buffer = model.replay_buffer
    assert buffer.size() == model.num_timesteps <= 2 * 30_000
    ends = np.flatnonzero(buffer.dones[: buffer.size(), 0])
    assert len(ends) == model._episode_num and buffer.size() - 1 in ends  # whole episodes, the last one's end kept
    goals = ends[buffer.timeouts[ends, 0] == 0]
    assert len(goals) >= 25 + 10 or buffer.size() >= 2 * (ends[24] + 1)  # the streak, or the probes' step cap
    assert model.tree is not None and len(model.tree) > 1


def test_learn_total_timesteps_works_as_in_sb3() -> None:
    model = KLSPI(MC, seed=0).learn(total_timesteps=300)
    assert model.num_timesteps == 300 and model.replay_buffer.size() == 300 and model.tree is not None
    model.learn(total_timesteps=200, reset_num_timesteps=False)
    assert model.num_timesteps == 500 and model.replay_buffer.size() == 500


@pytest.mark.parametrize(("budget", "error"), [(-5, ValueError), (0, ValueError), (2.5, ValueError), ("10", TypeError)])
def test_bad_learn_budget(budget, error) -> None:
    with pytest.raises(error, match=r"total_timesteps must be a positive integer.*None \(the default\)"):
        KLSPI(MC).learn(total_timesteps=budget)


# ---------------------------------------------------------------------------------------------------- collection
@pytest.mark.parametrize("growth", [0.0, 0.2])
def test_online_resolve_schedule(growth: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """resolve_growth=0 re-solves every train_freq steps; 0.2 only once the buffer grew by a fifth (geometric)."""
    from sb3_hapi.core.online import OnlinePolicyIteration

    sizes: list[tuple[int, int]] = []
    solve = OnlinePolicyIteration.solve

    def recording(self: OnlinePolicyIteration):  # type: ignore[no-untyped-def]
        sizes.append((self.n_solved, self.n_pending))
        return solve(self)

    monkeypatch.setattr(OnlinePolicyIteration, "solve", recording)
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


def test_a_wrapping_buffer_feeds_no_duplicates_and_warns() -> None:
    """A buffer of 400 wrapped over 3,000 steps used to grow an online batch of 8,800 samples, silently."""
    model = KLSPI(MC, seed=0, buffer_size=400)
    with pytest.warns(HAPIWarning, match=r"buffer_size=400.*final fit will see only the last"):
        model.learn(total_timesteps=3000)
    assert model._collector is not None and model._collector.online.batch is not None
    assert len(model._collector.online.batch) <= 3000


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


# ---------------------------------------------------------------------------------------------------- interrupts
class InterruptAt(BaseCallback):
    def __init__(self, step: int):
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        if self.n_calls >= self.step:
            raise KeyboardInterrupt
        return True


@pytest.mark.filterwarnings("ignore::sb3_hapi.HAPIWarning")  # 100 steps reach no goal: a flat fit (test_numerics.py)
def test_keyboard_interrupt_during_learn_leaves_a_usable_model(tmp_path: Path) -> None:
    model = HKLSPI(MC, seed=0)
    with pytest.raises(KeyboardInterrupt):
        model.learn(callback=InterruptAt(1000))
    assert model.num_timesteps == 1000 and model.replay_buffer.size() == 1000
    assert model.tree is not None  # the last online fit (re-solved every train_freq steps)
    states = np.random.default_rng(0).uniform([-1.5, -0.07], [0.5, 0.07], (50, 2)).astype(np.float32)
    actions = model.predict(states)[0]
    assert set(actions) <= {0, 1}
    model.save(tmp_path / "interrupted.zip")
    np.testing.assert_array_equal(HKLSPI.load(tmp_path / "interrupted.zip").predict(states)[0], actions)
    model.learn(total_timesteps=100)  # and it can go on learning
    assert model.num_timesteps == 100


# ----------------------------------------------------------------------------------------------- reproducibility
def test_same_seed_same_model_different_seeds_differ(mountain_car_models) -> None:
    first, again = (HKLSPI(MC, seed=0, collection_episodes=2).learn() for _ in range(2))
    assert_same_tree(again.tree, first.tree)
    states = random_states(again.observation_space)
    np.testing.assert_array_equal(again.predict(states)[0], first.predict(states)[0])
    first = mountain_car_models[0].tree.nodes[0].q_function.weights
    for seed in SEEDS[1:]:
        other = mountain_car_models[seed].tree.nodes[0].q_function.weights
        assert other.shape != first.shape or not np.array_equal(other, first)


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


def test_an_episode_end_drops_only_its_own_envs_held_action() -> None:
    """With ``n_envs=2``, env 0 ending an episode at every step does not cut env 1's held exploratory actions."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import DummyVecEnv

    from tests.helpers import OneStepEnv, Walk

    env = DummyVecEnv([lambda: OneStepEnv(spaces.Box(-1.0, 1.0, (1,), np.float32), spaces.Discrete(2)), Walk])
    model = HKLSPI(env, seed=0, sticky_steps=50, learning_starts=10**6).learn(total_timesteps=80)
    actions = model.replay_buffer.actions[: model.replay_buffer.pos, :, 0]
    changes = (np.diff(actions, axis=0) != 0).sum(axis=0)
    # env 1 holds for ~50 steps at a time, cut by its own 20-step episodes; resampled at every step of env 0, its
    # actions would change about every other step, as env 0's do
    assert changes[1] <= 5 and changes[0] >= 20, changes

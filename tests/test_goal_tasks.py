"""Goal tasks as users write them: cost-form rewards, collection until the goal is reached, the suite's tasks."""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from benchmarks.suite import references as ref
from benchmarks.suite.envs import SUITE_ENVS, register_suite_envs
from sb3_hapi import HKLSPI, KLSPI, HAPIWarning
from sb3_hapi.callbacks import GoalEpisodeBudget
from sb3_hapi.core.bounds import value_bounds, values_within_bounds
from sb3_hapi.core.goal import cost_form_goal_reward
from sb3_hapi.evaluation import goal_rollout

register_suite_envs()


def test_cost_form_rewards_get_a_goal_reward_and_other_forms_keep_theirs() -> None:
    terminated = np.array([False, False, False, True])
    assert cost_form_goal_reward(np.array([-1.0, -1, -1, -1]), terminated) == 100.0  # MountainCar-v0: -1 at the goal too
    assert cost_form_goal_reward(np.array([-1.0, -1, -1, 0]), terminated) == 100.0  # Acrobot-v1: 0 at the goal
    assert cost_form_goal_reward(np.array([-2.0, -2, -2, -2]), terminated) == 200.0  # 100 x the step cost
    assert cost_form_goal_reward(np.array([-1.0, -1, -1, 100]), terminated) is None  # already a goal reward
    assert cost_form_goal_reward(np.array([1.0, 1, 1, 1]), terminated) is None  # CartPole: failure terminations
    assert cost_form_goal_reward(np.array([-1.0, -1, -1, -50]), terminated) is None  # a terminal penalty
    assert cost_form_goal_reward(np.array([-1.0, -1]), np.array([False, False])) is None  # no goal reached


def test_value_bounds_follow_the_rewards_and_flag_a_diverged_fit() -> None:
    rewards, terminated = np.array([-1.0, -1, 100]), np.array([False, False, True])
    assert value_bounds(rewards, terminated, 0.9) == pytest.approx((-10.0, 100.0))
    assert values_within_bounds(np.array([-9.0, 95.0]), (-10.0, 100.0))
    assert not values_within_bounds(np.array([-9.0, 16_764.0]), (-10.0, 100.0))


def test_a_cost_form_2d_point_is_learned_without_a_goal_reward() -> None:
    """-1 per step, terminated in the goal disc, no bonus: the fit rewards the goal itself and HAPI splits."""
    env = gym.make("SuitePoint2D-v0")
    model = HKLSPI(env, seed=0).learn(total_timesteps=3_000)
    assert model.last_fit is not None and model.last_fit.diagnostics.get("hapi/goal_reward") == 100.0
    assert len(model.tree) > 1
    wins = [goal_rollout(model, env, seed=10_000 + i) for i in range(10)]
    assert sum(r.success for r in wins) >= 9


def test_diverged_nodes_are_resolved_with_a_larger_ridge_and_stay_within_the_rewards_range() -> None:
    """On sparse samples LSTDQ diverges (values far above the goal reward); bound_values re-solves those nodes."""
    env = gym.make("SuitePoint2D-v0")
    model = HKLSPI(env, seed=0, selection=None).learn(total_timesteps=3_000)
    low, high = value_bounds(np.array([-1.0, 100.0]), np.array([False, True]), 0.9)
    assert (low, high) == pytest.approx((-10.0, 100.0))
    assert model.last_fit is not None and model.last_fit.diagnostics["hapi/raised_ridge_nodes"] >= 1
    assert all(node.max_value <= high + 0.25 * (high - low) for node in model.tree.nodes)
    assert any(node.info.ridge_factor > 1 for node in model.tree.nodes) and "ridge x" in str(model.tree)
    plain = HKLSPI(env, seed=0, selection=None, bound_values=False).fit(model.replay_buffer)
    assert max(node.max_value for node in plain.tree.nodes) > 2 * high  # what the bounds catch


def test_learn_collects_until_enough_episodes_reached_the_goal() -> None:
    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=2, goal_episodes=3, success_streak=0,
                   selection=None)
    model.learn()
    buffer = model.replay_buffer
    assert buffer is not None
    goals = buffer.dones[: buffer.pos] * (1 - buffer.timeouts[: buffer.pos])
    assert goals.sum() == 3 and goals[buffer.pos - 1] == 1  # stopped at the third goal, its transition kept


class _ProbeLog(BaseCallback):
    """Records, at each step, whether the env's episode is a greedy probe and whether a random action is held."""

    def __init__(self) -> None:
        super().__init__()
        self.steps: list[tuple[bool, int]] = []

    def _on_step(self) -> bool:
        explore: Any = self.model.exploration  # type: ignore[attr-defined]
        self.steps.append((bool(explore.greedy_only[0]), int(explore.left[0])))
        return True


def test_success_streak_collects_until_greedy_probes_reach_the_goal_in_a_row() -> None:
    """After collection_episodes and goal_episodes, every other episode is a greedy probe; learn() stops at the
    success_streak-th probe in a row that reached the goal (here before the probes doubled the steps)."""
    plain = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=4, goal_episodes=4, success_streak=0,
                   selection=None).learn()
    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=4, goal_episodes=4, success_streak=3,
                   selection=None)
    log = _ProbeLog()
    model.learn(callback=log)
    buffer = model.replay_buffer
    assert buffer is not None and model.num_timesteps > plain.num_timesteps
    done = buffer.dones[: buffer.pos, 0].astype(bool)
    goal = done & ~buffer.timeouts[: buffer.pos, 0].astype(bool)
    ends = np.flatnonzero(done)
    starts = np.r_[0, ends[:-1] + 1]
    probe = np.array([log.steps[first][0] for first in starts])  # the flag set when the episode began
    first_probe = int(np.argmax(probe))
    assert first_probe >= 4 and goal[ends[:first_probe]].sum() >= 4  # probes begin once 4 episodes reached the goal
    assert probe[first_probe::2].all() and not probe[first_probe + 1 :: 2].any()  # ... and alternate from there
    assert goal[ends[probe]][-3:].all() and ends[-1] == buffer.pos - 1 and probe[-1]  # stopped at the third probe
    for first, last, is_probe in zip(starts, ends, probe, strict=True):
        if is_probe:  # a probe never holds (nor takes) an exploratory action
            assert all(left == 0 for _, left in log.steps[first : last + 1])


def test_probes_that_never_reach_the_goal_end_once_they_doubled_the_steps() -> None:
    """A task whose goal the time limit rarely allows never makes the streak: the probes stop at twice the steps."""
    model: Any = SimpleNamespace(num_timesteps=0, logger=SimpleNamespace(record=lambda *args: None),
                                 exploration=SimpleNamespace(greedy_only=np.zeros(1, dtype=bool)))
    model.get_env = lambda: SimpleNamespace(num_envs=1)
    budget = GoalEpisodeBudget(episodes=2, goal_episodes=1, streak=5)
    model.exploration.greedy_only[0] = True  # left by an earlier learn() that ended in a probe
    budget.init_callback(model)
    assert not model.exploration.greedy_only[0] and budget.recent.maxlen == 2
    going, probes = [], []
    for episode in range(12):
        model.num_timesteps += 10
        budget.update_locals({"dones": [True], "infos": [{"TimeLimit.truncated": episode != 1}]})
        probes.append(bool(model.exploration.greedy_only[0]))
        going.append(budget.on_step())
        if not going[-1]:
            break
    # two episodes (the second reached the goal) by step 20, then probes alternate, and it stops at step 40
    assert model.num_timesteps == 40 and going == [True, True, True, False] and probes == [False, False, True, False]
    assert budget.n_probes == 1 and budget.run == 0


class _Unreachable(gym.Env):
    """-1 per step, a goal that is never reached (50-step episodes)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):  # type: ignore[no-untyped-def]
        self.t += 1
        return np.zeros(2, np.float32), -1.0, False, self.t >= 50, {}


def test_a_budget_without_goals_warns_once_and_returns_a_usable_model() -> None:
    model = KLSPI(_Unreachable(), seed=0, max_collection_steps=500)
    with pytest.warns(HAPIWarning, match="reached the goal in 0 of 10 episodes") as caught:
        model.learn()
    assert model.num_timesteps == 500
    assert sum("collection used its budget" in str(w.message) for w in caught) == 1
    action, _ = model.predict(np.zeros(2, np.float32), deterministic=True)
    assert int(action) in (0, 1)


def test_the_plan_search_is_exact_on_the_point_lattice() -> None:
    env = gym.make("SuitePoint2D-v0")
    base = env.unwrapped
    for seed in range(5):
        env.reset(seed=seed)
        start = base.state.copy()
        steps = ref.plan_steps(base.transition, start, 4, base.low, base.high, 400, 200)
        ok, controller_steps = ref.rollout_controller(env, ref.point_controller(base.goal), seed)
        # the axis-greedy rule is optimal on an obstacle-free lattice, so both give the same steps
        assert ok and steps == controller_steps


@pytest.mark.parametrize("env_id", sorted(SUITE_ENVS))
def test_the_suite_envs_pass_gymnasiums_checker(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the checker's notes on float32 bounds and render modes
        check_env(gym.make(env_id).unwrapped, skip_render_check=True)


def test_the_unicycle_plan_is_the_same_at_a_finer_grid() -> None:
    """The reference search merges states by grid cell; halving the cells changes none of these starts' steps."""
    env = gym.make("SuiteUnicycle3D-v0")
    base = env.unwrapped
    for seed in range(4):
        env.reset(seed=seed)
        coarse, fine = (ref.plan_steps(base.transition, base.state.copy(), 3, base.low, base.high, cells, 200)
                        for cells in ((200, 200, 72), (400, 400, 144)))
        assert coarse is not None and coarse == fine
        heading = base.state[2]
        nxt, _ = base.transition(base.state[None], np.array([2]))
        assert np.isclose(nxt[0, 2], (heading + 0.25 + np.pi) % (2 * np.pi) - np.pi)  # action 2 turns left


def test_the_pendulum_is_gymnasiums_with_three_torques_and_its_plan_holds_at_a_finer_grid() -> None:
    env, theirs = gym.make("SuitePendulum2D-v0"), gym.make("Pendulum-v1").unwrapped
    base = env.unwrapped
    rng = np.random.default_rng(0)
    for _ in range(20):
        state, action = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-8, 8)]), int(rng.integers(3))
        theirs.reset(seed=0)
        theirs.state = state.copy()
        theirs.step(np.array([2.0 * (action - 1)], dtype=np.float32))
        mine, _ = base.transition(state[None], np.array([action]))
        np.testing.assert_allclose(mine[0, 1], theirs.state[1], atol=1e-5)  # float32 torque there
        assert np.isclose(mine[0, 0], (theirs.state[0] + np.pi) % (2 * np.pi) - np.pi, atol=1e-6)
    env.reset(seed=10_000)
    start = base.state.copy()
    assert abs(start[0]) > np.pi - 0.5  # hanging down
    coarse, fine = (ref.plan_steps(base.transition, start, 3, base.low, base.high, cells, 200)
                    for cells in ((720, 640), (1440, 1280)))
    assert coarse is not None and coarse == fine


def test_the_mountain_car_dynamics_of_the_search_are_gymnasiums() -> None:
    env = gym.make("MountainCar-v0")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    state = np.array(env.unwrapped.state, dtype=np.float64)
    for _ in range(100):
        action = int(rng.integers(3))
        expected, _ = ref.mountain_car_v0_transition(state[None], np.array([action]))
        env.step(action)
        state = np.array(env.unwrapped.state, dtype=np.float64)
        np.testing.assert_allclose(state, expected[0], atol=1e-7)


def test_the_suite_runs_in_quick_mode(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from benchmarks.suite.__main__ import main

    records, out = tmp_path / "suite.jsonl", tmp_path / "suite.md"
    main(["--quick", "--tasks", "point2d", "--starts", "3", "--records", str(records), "--out", str(out), "--workers", "1"])
    text = out.read_text()
    assert "| point2d | tune |" in text and "KLSPI (same samples)" in text
    import json

    hapi = [json.loads(line) for line in records.read_text().splitlines() if '"hklspi"' in line]
    assert hapi and all(r["choice"] in ("ranked", "ranked beyond the time limit", "refit at the horizon", "unranked",
                                        "single") for r in hapi)
    assert all(r["gamma"] >= 0.9 for r in hapi if r["choice"] != "single")
    assert "HKLSPI's final tree, per seed: " in text


def test_the_suite_runs_what_ifs_beside_the_defaults(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import json

    from benchmarks.suite.__main__ import main

    records, out = tmp_path / "g.jsonl", tmp_path / "g.md"
    main(["--quick", "--tasks", "point2d", "--starts", "2", "--records", str(records), "--out", str(out), "--workers", "1",
          "--hklspi-kwargs", '{"gamma": 0.97, "selection": null}'])
    rows = [json.loads(line) for line in records.read_text().splitlines()]
    assert [r["kwargs"] for r in rows if r["algo"] == "hklspi"] == [{"gamma": 0.97, "selection": None}]
    assert 'HKLSPI(env, seed=s, **{"gamma": 0.97, "selection": null}).learn()' in out.read_text()


def test_the_suite_tables_quality_against_budgets(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from benchmarks.suite import budgets
    from benchmarks.suite.__main__ import main

    files = []
    for budget in (1500, 3000):
        files.append(tmp_path / f"b{budget}.jsonl")
        main(["--quick", "--tasks", "point2d", "--starts", "2", "--budget", str(budget), "--records", str(files[-1]),
              "--out", str(tmp_path / f"b{budget}.md"), "--workers", "1"])
    out = tmp_path / "budgets.md"
    budgets.main([*map(str, files), "--out", str(out)])
    rows = [line for line in out.read_text().splitlines() if line.startswith("| point2d |")]
    assert [row.split(" | ")[2:4] for row in rows] == [["1,500", "1,500"], ["3,000", "3,000"]]
    assert "| split | 1,500 | 3,000 |" in out.read_text()


def test_two_suite_sweeps_are_compared_run_by_run() -> None:
    from benchmarks.suite import versus

    def run(seed: int, per_start: list[int | None], learn_s: float) -> dict[str, object]:
        wins = [s for s in per_start if s is not None]
        return {"task": "point2d", "algo": "hklspi", "seed": seed, "budget": None, "starts": 3, "per_start": per_start,
                "success": len(wins) / 3, "steps": float(np.mean(wins)), "env_steps": 1000, "learn_s": learn_s}

    reference = {"task": "point2d", "algo": "reference", "seed": 0, "budget": None, "starts": 3, "per_start": [10, 10, 20]}
    before = [reference, run(0, [10, 12, None], 4.0), run(1, [10, 10, 20], 6.0)]
    after = [reference, run(0, [10, 11, 30], 2.0), run(1, [10, 10, 20], 3.0), run(2, [10, 10, 20], 3.0)]
    rows = [line.split(" | ") for line in versus.report(before, after, "cmd").splitlines()
            if line.startswith("| point2d |")]
    assert len(rows) == 1 and rows[0][2] == "2"  # seed 2 has no run before: not paired
    assert rows[0][3].startswith("0.83") and rows[0][4].startswith("1.00")
    assert rows[0][5:7] == [f"{62 / 60:.2f}", f"{91 / 80:.2f}"]  # successful steps over the reference's, summed
    assert rows[0][8:] == ["5.0 -> 2.5", "0.50", "4 / 6 |"]


def test_the_mountain_car_grid_optima_are_the_searched_ones() -> None:
    """sb3_hapi's known per-start optima come from benchmarks/suite/optima.py (one start checked here)."""
    from benchmarks.suite.optima import RESOLUTIONS, mountain_car_optima
    from sb3_hapi.experiments.starts import MOUNTAIN_CAR_GRID

    p0, optimum = MOUNTAIN_CAR_GRID[-1]
    assert mountain_car_optima("MountainCar-HAPI-v0", np.array([p0]), RESOLUTIONS[0]) == [optimum]


def test_the_mountain_car_optima_are_those_of_the_committed_search_results() -> None:
    """starts.py's constants equal docs/results/mountain_car_optima.md, which names OPTIMA_COMMAND as its command."""
    from sb3_hapi.experiments.starts import MOUNTAIN_CAR_GRID, OPTIMA_COMMAND, REFERENCE_MEAN_OPTIMUM

    results = (Path(__file__).resolve().parents[1] / "docs" / "results" / "mountain_car_optima.md").read_text()
    assert f"Command: `{OPTIMA_COMMAND}`" in results
    grid = [(float(p0), int(steps)) for p0, steps in re.findall(r"^\| (-0\.\d\d) \| (\d+) \|$", results, flags=re.M)]
    assert grid == list(MOUNTAIN_CAR_GRID)
    v0_mean = re.search(r"^\| 1800 x 1400 \| ([\d.]+) \|", results, flags=re.M)
    assert v0_mean is not None and float(v0_mean.group(1)) == REFERENCE_MEAN_OPTIMUM["MountainCar-v0"]


@pytest.mark.slow
def test_gymnasium_mountain_car_at_its_200_step_limit_is_learned_as_it_is() -> None:
    """MountainCar-v0 unwrapped (-1 at the goal too, 200 steps): learn() collects until 10 episodes reached the goal."""
    model = HKLSPI(gym.make("MountainCar-v0"), seed=0).learn()
    assert model.last_fit is not None and model.last_fit.diagnostics.get("hapi/goal_reward") == 100.0
    assert model.num_timesteps <= 30_000 and len(model.tree) > 1
    env = gym.make("MountainCar-v0")
    rollouts = [goal_rollout(model, env, seed=10_000 + i) for i in range(10)]
    assert sum(r.success for r in rollouts) >= 9
    assert np.mean([r.steps for r in rollouts if r.success]) < 120  # the searched optimum averages about 98

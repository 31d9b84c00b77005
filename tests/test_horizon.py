"""The discount from the collected episodes' steps to the goal (sb3_hapi.core.horizon): ``gamma="horizon"``, and
``gamma="auto"`` (the default), which refits at it only where the model-based choice cannot rank its candidates."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sb3_hapi import HKLSPI, KLSPI, HAPIWarning
from sb3_hapi.core import choice, pipeline, selection
from sb3_hapi.core.horizon import GOAL_SHARE, MAX_AUTO_GAMMA, MIN_AUTO_GAMMA, goal_episode_lengths, horizon_gamma
from sb3_hapi.core.solver import SampleBatch


def episode(start: float, steps: int, goal: bool) -> list[tuple[float, float, bool]]:
    """``(x, x', terminated)`` rows of a 1-D walk of ``steps`` steps of 0.01 from ``start``."""
    xs = start + 0.01 * np.arange(steps + 1)
    return [(xs[i], xs[i + 1], goal and i == steps - 1) for i in range(steps)]


def batch_of(rows: list[tuple[float, float, bool]]) -> SampleBatch:
    x, x2, done = (np.asarray(c) for c in zip(*rows, strict=True))
    return SampleBatch.from_arrays(x[:, None], np.zeros(len(x), dtype=np.int64), -np.ones(len(x)), x2[:, None], done)


def test_goal_episode_lengths_follow_each_episode_to_its_goal_also_when_envs_interleave() -> None:
    first, second, cut = episode(0.0, 3, True), episode(1.0, 5, True), episode(2.0, 4, False)  # cut: truncated
    assert list(goal_episode_lengths(batch_of(first + cut + second))) == [3, 5]
    interleaved = [row for pair in zip(second, first + cut[:2], strict=True) for row in pair]
    assert sorted(goal_episode_lengths(batch_of(interleaved))) == [3, 5]
    # two episodes from the same start state, one sample after the other (a fixed start, as MountainCar-HAPI's)
    assert list(goal_episode_lengths(batch_of(episode(0.0, 4, True) + [(0.0, 0.5, False), (0.5, 0.6, True)]))) == [4, 2]


def test_without_episodes_or_goals_there_is_no_horizon_and_the_paper_discount() -> None:
    states = np.array([0.0, 1.0, 2.0, 1.0, 0.0, 2.0])  # one-step samples of a cycle: every state is a successor
    chain = SampleBatch.from_arrays(states[:, None], np.zeros(6, dtype=np.int64), np.zeros(6), np.roll(states, -1)[:, None],
                                    np.array([False] * 5 + [True]))
    assert len(goal_episode_lengths(chain)) == 0 and horizon_gamma(chain) == MIN_AUTO_GAMMA
    assert len(goal_episode_lengths(batch_of(episode(0.0, 30, False)))) == 0


@pytest.mark.parametrize("steps, expected", [(10, MIN_AUTO_GAMMA), (100, GOAL_SHARE ** (1 / 100)), (1000, MAX_AUTO_GAMMA)])
def test_horizon_gamma_keeps_one_percent_of_the_goal_at_the_median_steps(steps: int, expected: float) -> None:
    rows = episode(0.0, steps, True) + episode(100.0, steps // 2, True) + episode(200.0, 2 * steps, True)
    assert horizon_gamma(batch_of(rows)) == pytest.approx(expected)
    assert MIN_AUTO_GAMMA <= expected <= MAX_AUTO_GAMMA


def test_horizon_gamma_fits_with_the_horizon_and_an_explicit_gamma_is_kept() -> None:
    rows = [row for k in range(12) for row in episode(10.0 * k, 150, True)]
    batch = batch_of(rows)
    expected = horizon_gamma(batch)
    assert expected == pytest.approx(GOAL_SHARE ** (1 / 150))
    import gymnasium as gym

    env = gym.make("MountainCar-HAPI-v0")
    obs = np.c_[batch.obs * 0.01 - 1.0, np.zeros(len(batch))]
    nxt = np.c_[batch.next_obs * 0.01 - 1.0, np.zeros(len(batch))]
    data = SampleBatch.from_arrays(obs, np.arange(len(batch)) % 2, np.where(batch.terminated, 1.0, 0.0), nxt,
                                   batch.terminated)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        horizon = KLSPI(env, seed=0, gamma="horizon")
        horizon.fit_batch(data)
        fixed = KLSPI(env, seed=0, gamma=0.9)
        fixed.fit_batch(data)
        default = KLSPI(env, seed=0)  # "auto": a flat fit has no model-based choice, so the paper's 0.9
        default.fit_batch(data)
    assert horizon.gamma == "horizon" and horizon.last_fit is not None and fixed.last_fit is not None
    assert horizon.last_fit.diagnostics["hapi/gamma"] == pytest.approx(expected)
    assert fixed.last_fit.diagnostics["hapi/gamma"] == 0.9
    assert default.gamma == "auto" and default.last_fit is not None and default.last_fit.diagnostics["hapi/gamma"] == 0.9


@pytest.fixture(scope="module")
def car_runs() -> dict[str, HKLSPI]:
    """``learn(total_timesteps=3000)`` on MountainCar-HAPI-v0 with ``gamma`` "horizon", 0.9 and the default."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        return {str(g): HKLSPI("MountainCar-HAPI-v0", seed=0, **({} if g is None else {"gamma": g})).learn(3000)
                for g in ("horizon", 0.9, None)}


def test_horizon_gamma_collects_the_same_samples_and_keeps_the_paper_discount_as_a_candidate(
        car_runs: dict[str, HKLSPI]) -> None:
    horizon, paper = car_runs["horizon"], car_runs["0.9"]
    rows = horizon.replay_buffer.pos
    assert rows == paper.replay_buffer.pos == 3000
    np.testing.assert_array_equal(horizon.replay_buffer.observations[:rows], paper.replay_buffer.observations[:rows])
    assert horizon.last_fit is not None and horizon.selection_report is not None and paper.selection_report is not None
    gamma = horizon.last_fit.diagnostics["hapi/gamma"]
    assert gamma > MIN_AUTO_GAMMA  # the car's goal episodes are long
    # the model's candidates at the horizon's discount, then the paper's, then the flat fit
    assert [row["gamma"] for row in horizon.selection_report] == [None] * (len(paper.selection_report) - 1) + [0.9, None]


def test_auto_gamma_is_the_paper_discount_where_the_model_ranks_the_candidates(car_runs: dict[str, HKLSPI]) -> None:
    auto, paper = car_runs["None"], car_runs["0.9"]
    assert auto.gamma == "auto" and auto.last_fit is not None and paper.last_fit is not None
    assert auto.selection_report == paper.selection_report and auto.selection_report is not None
    assert auto.selection_report[0]["informative_model"] and auto.last_fit.diagnostics["hapi/gamma"] == 0.9
    obs = auto.replay_buffer.observations[:3000, 0]
    np.testing.assert_array_equal(auto.tree.predict(obs), paper.tree.predict(obs))


def test_auto_gamma_refits_the_first_candidate_at_the_horizon_where_the_model_cannot_rank(
        car_runs: dict[str, HKLSPI], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(selection, "UNINFORMATIVE_FAILURES", -1.0)  # no model ranks: every candidate "fails"
    starts: list[np.ndarray | None] = []
    fit_root = choice.fit_root

    def recording(*args, initial_weights=None, **kwargs):  # type: ignore[no-untyped-def]
        starts.append(None if initial_weights is None else initial_weights.copy())
        return fit_root(*args, initial_weights=initial_weights, **kwargs)

    monkeypatch.setattr(choice, "fit_root", recording)
    buffer = car_runs["0.9"].replay_buffer
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        auto, horizon = HKLSPI("MountainCar-HAPI-v0", seed=0), HKLSPI("MountainCar-HAPI-v0", seed=0, gamma="horizon")
        auto.fit(buffer)
        horizon.fit(buffer)
    assert auto.last_fit is not None and auto.selection_report is not None and horizon.last_fit is not None
    kept = [row for row in auto.selection_report if row["chosen"]]
    assert len(kept) == 1 and kept[0] is auto.selection_report[-1] and kept[0]["horizon_refit"]
    gamma = auto.last_fit.diagnostics["hapi/gamma"]
    assert gamma == horizon.last_fit.diagnostics["hapi/gamma"] > MIN_AUTO_GAMMA and kept[0]["gamma"] == gamma
    assert any("refitted at the horizon's" in note for note in auto.last_fit.notes)
    # the tree "horizon" keeps when its model cannot rank either: its first candidate, at the same discount
    assert horizon.selection_report is not None and horizon.selection_report[0]["chosen"]
    obs = buffer.observations[:3000, 0]
    np.testing.assert_array_equal(auto.tree.predict(obs), horizon.tree.predict(obs))
    # the refit's root starts from the compared first candidate's root weights
    warm = [weights for weights in starts if weights is not None]
    assert auto.last_fit.comparison is not None and len(warm) == 1
    np.testing.assert_array_equal(warm[0], auto.last_fit.comparison.trees[0].nodes[0].q_function.weights)


def test_auto_gamma_fits_only_the_first_candidate_where_it_and_the_flat_fit_cannot_be_ranked(
        car_runs: dict[str, HKLSPI], monkeypatch: pytest.MonkeyPatch) -> None:
    """The refit at the horizon needs none of the other candidates: where the first and the flat fit fail in the model,
    they are not fitted, and the final tree is the one fitting every candidate gives."""
    monkeypatch.setattr(selection, "UNINFORMATIVE_FAILURES", -1.0)
    buffer = car_runs["0.9"].replay_buffer
    every = pipeline.fit_and_choose
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        probed, full = HKLSPI("MountainCar-HAPI-v0", seed=0), HKLSPI("MountainCar-HAPI-v0", seed=0)
        probed.fit(buffer)
        monkeypatch.setattr(pipeline, "fit_and_choose", lambda *args, **kwargs: every(*args, **{**kwargs,
                                                                                          "first_alone": False}))
        full.fit(buffer)
    assert probed.selection_report is not None and full.selection_report is not None and probed.last_fit is not None
    assert [(row["beta"], row["flat"]) for row in probed.selection_report] == [(0.3, False), (None, True), (0.3, False)]
    assert len(full.selection_report) == len(full.hierarchy.candidates) + 2  # every candidate, the flat fit, the refit
    # the same fits (a model rollout's steps are a lower bound once another fit has done better: they may differ)
    fit = ("beta", "width_scale", "gamma", "flat", "nodes")
    assert [{key: row[key] for key in fit} for row in probed.selection_report[:2]] == \
        [{key: row[key] for key in fit} for row in (full.selection_report[0], full.selection_report[-2])]
    assert probed.selection_report[-1] == full.selection_report[-1] and probed.selection_report[-1]["horizon_refit"]
    assert any("were not fitted" in note for note in probed.last_fit.notes)
    assert "fit_candidate_1_s" not in probed.timings and "fit_candidate_1_s" in full.timings
    for mine, theirs in zip(probed.tree.nodes, full.tree.nodes, strict=True):
        np.testing.assert_array_equal(mine.q_function.weights, theirs.q_function.weights)


def test_gamma_accepts_a_rule_or_a_discount_and_names_them() -> None:
    with pytest.raises(TypeError, match=r"gamma must be a real number, got str.*'auto'.*'horizon'"):
        HKLSPI("MountainCar-HAPI-v0", gamma="long")
    assert HKLSPI("MountainCar-HAPI-v0", gamma="horizon").gamma == "horizon"
    assert HKLSPI("MountainCar-HAPI-v0").gamma == "auto" and HKLSPI("MountainCar-HAPI-v0", gamma=0.9).gamma == 0.9

"""The model-based choice of the final tree (sb3_hapi.core.selection): the model, the rollouts, the choice, the wiring.

One default 10-episode mountain-car collection (seed 0, about 2 s) is learned once per module; the
candidate fits then reuse its replay buffer.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import CallbackList

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, HLSPI, HAPIWarning, TreeRecorder, batch_from_buffer
from sb3_hapi.core.selection import (
    TransitionModel,
    choose,
    episode_starts,
    informative,
    jittered,
    local_linear_predict,
    periodic_dimensions,
    predicted_steps,
)
from sb3_hapi.core.solver import FixedFeatureSpec, SampleBatch
from sb3_hapi.core.tree import decompose
from sb3_hapi.evaluation import goal_rollout

MC = "MountainCar-HAPI-v0"


@pytest.fixture(scope="module")
def collected() -> HKLSPI:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        return HKLSPI(MC, seed=0).learn()


def weights_of(model: HKLSPI) -> list[np.ndarray]:
    assert model.tree is not None
    return [node.q_function.weights for node in model.tree.nodes]


def line_batch() -> SampleBatch:
    """A 1-D deterministic walk sampled on 0, 0.5, .., 10: action 1 steps +1, action 0 steps -1; x' >= 5 is terminal."""
    x = np.arange(0.0, 10.5, 0.5)
    obs = np.concatenate([x, x])[:, None]
    actions = np.repeat([0, 1], len(x))
    nxt = obs + np.where(actions == 1, 1.0, -1.0)[:, None]
    return SampleBatch(obs, actions, -np.ones(len(obs)), nxt, (nxt[:, 0] >= 5.0))


def test_local_linear_fit_is_exact_on_affine_data() -> None:
    rng = np.random.default_rng(0)
    query = rng.standard_normal((5, 2))
    inputs = query[:, None, :] + 0.1 * rng.standard_normal((5, 8, 2))
    coef, offset = np.array([[1.0, -2.0], [0.5, 3.0]]), np.array([0.25, -1.0])
    targets = inputs @ coef + offset
    np.testing.assert_allclose(local_linear_predict(query, inputs, targets, ridge=0.0), query @ coef + offset, atol=1e-10)


def test_model_predicts_mountain_car_steps(collected: HKLSPI) -> None:
    """Near states the collection visited, one model step is about exact (in units of the observed range)."""
    batch = batch_from_buffer(collected.replay_buffer)
    span = batch.obs.max(axis=0) - batch.obs.min(axis=0)
    model = TransitionModel.fit(batch, 2, 1.0 / span)
    # Away from the left wall, where eq. (48) pins a car at p = -1.5 (v reset to 0), a kink no smooth model fits.
    inside = np.flatnonzero(batch.obs[:, 0] > -1.45)
    idx = np.random.default_rng(1).choice(inside, 200, replace=False)
    env = gym.make(MC).unwrapped
    jitter = 1e-3 * span * np.random.default_rng(2).standard_normal((200, 2))  # not the samples themselves
    states = np.clip(batch.obs[idx] + jitter, env.observation_space.low, env.observation_space.high)
    actions = batch.actions[idx]
    truth = []
    for s, a in zip(states, actions, strict=True):
        env.reset(options={"state": s})
        truth.append(env.step(int(a))[0])
    predicted, _, known = model.step(states, actions)
    assert known.all()
    error = np.abs(predicted - np.asarray(truth)) / span
    assert np.median(error) < 1e-4 and np.quantile(error, 0.95) < 1e-3


def turning_batch(n: int = 4000, seed: int = 0) -> SampleBatch:
    """A heading kept in [-pi, pi) that turns by -0.2, 0 or +0.2 per step (actions 0-2) beside a position that moves
    by the heading's cosine and stops at the walls of [-1, 1]; a heading near 0 at x >= 0.9 is terminal."""
    rng = np.random.default_rng(seed)
    obs = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-np.pi, np.pi, n)])
    actions = rng.integers(0, 3, n)
    heading = (obs[:, 1] + 0.2 * (actions - 1) + np.pi) % (2 * np.pi) - np.pi
    nxt = np.column_stack([np.clip(obs[:, 0] + 0.05 * np.cos(heading), -1, 1), heading])
    return SampleBatch(obs, actions, -np.ones(n), nxt, (nxt[:, 0] >= 0.9) & (np.abs(heading) < 0.5))


def test_periodic_dimensions() -> None:
    batch = turning_batch()
    period, low = periodic_dimensions(batch.obs, batch.next_obs)
    assert period[0] == 0.0 and period[1] == pytest.approx(2 * np.pi, rel=1e-2) and low[1] == pytest.approx(-np.pi, abs=1e-2)
    # Not periodic: mountain car's velocity (reset to 0 at the wall), a cosine that moves by half its range per step
    # (Acrobot's), a velocity reflected at the walls.
    x = np.linspace(-1.0, 1.0, 401)
    assert not periodic_dimensions(np.cos(x)[:, None], np.cos(x + 2.0)[:, None])[0].any()
    velocity = np.linspace(-0.07, 0.07, 101)[:, None]
    assert not periodic_dimensions(velocity, np.where(np.abs(velocity) > 0.06, 0.0, velocity + 0.001))[0].any()
    assert not periodic_dimensions(velocity, np.where(np.abs(velocity) > 0.05, -0.5 * velocity, velocity))[0].any()


def test_model_steps_across_a_wrapped_heading() -> None:
    """Near the wrap at +-pi the model turns the heading on through it, as the env does (one step is about exact)."""
    batch = turning_batch()
    model = TransitionModel.fit(batch, 3, 1.0 / (batch.obs.max(axis=0) - batch.obs.min(axis=0)))
    states = np.column_stack([np.linspace(-0.5, 0.5, 20), np.r_[np.full(10, np.pi - 0.05), np.full(10, -np.pi + 0.05)]])
    actions = np.r_[np.full(10, 2), np.full(10, 0)]  # turning across the wrap, one way and the other
    predicted, _, known = model.step(states, actions)
    truth = (states[:, 1] + 0.2 * (actions - 1) + np.pi) % (2 * np.pi) - np.pi
    assert known.all()
    np.testing.assert_allclose(predicted[:, 1], truth, atol=0.02)
    np.testing.assert_allclose(model.wrap(np.array([[0.0, np.pi + 0.1]]))[0], [0.0, -np.pi + 0.1], atol=0.01)


def test_episode_starts() -> None:
    mountain_car = HKLSPI(MC, seed=3, selection=None).learn(total_timesteps=600)
    starts = episode_starts(batch_from_buffer(mountain_car.replay_buffer))
    np.testing.assert_array_equal(starts, [[-0.5, 0.0]])  # every collection episode starts at the task's start
    obs, actions, rewards, nxt, terminated = chain_transitions()
    chain = SampleBatch(np.asarray(obs, float).reshape(-1, 1), np.asarray(actions), np.asarray(rewards, float),
                        np.asarray(nxt, float).reshape(-1, 1), np.asarray(terminated, bool))
    assert len(episode_starts(chain)) == 0  # every state is some sample's successor


def test_jittered_starts() -> None:
    out = jittered(np.array([[1.0, 2.0]]), np.array([100.0, 10.0]), 0.01)
    np.testing.assert_allclose(out, [[1.0, 2.0], [2.0, 2.0], [0.0, 2.0], [1.0, 2.1], [1.0, 1.9]])


def test_predicted_steps_and_choice() -> None:
    model = TransitionModel.fit(line_batch(), 2, np.array([1.0]), neighbours=2)
    right, left = (lambda s: np.ones(len(s), dtype=int)), (lambda s: np.zeros(len(s), dtype=int))
    stall = lambda s: np.where(s[:, 0] < 2.5, 1, 0)  # noqa: E731  (oscillates between 2 and 3)
    steps, exact = predicted_steps(model, [left, right, stall], np.array([[0.0], [1.0]]), horizon=20)
    # 5 and 4 true steps; on this coarse grid the fitted terminal flag first exceeds TERMINAL_LEVEL = 0.7 one grid
    # point inside the goal (x' = 6), so the goal is credited one step late, for every policy alike.
    assert steps[1].tolist() == [6, 5]
    assert exact.all(axis=1).tolist() == [False, True, False]  # the others stop once they cannot beat 11 steps in all
    assert choose(steps, 20) == 1
    assert choose(np.array([[5, 21], [7, 7], [7, 7]]), 20) == 1  # fewer failures first, then total, then order


def test_a_model_in_which_every_candidate_mostly_fails_keeps_the_first() -> None:
    mostly_failing = np.array([[21, 21, 9], [21, 3, 21]])  # each fails from 2 of 3 starts: the model cannot rank them
    assert not informative(mostly_failing, 20) and choose(mostly_failing, 20) == 0
    one_reaches = np.array([[21, 21, 9], [21, 3, 4]])  # the second reaches the goal from 2 of 3 starts
    assert informative(one_reaches, 20) and choose(one_reaches, 20) == 1


def test_selection_keeps_the_fewest_predicted_steps(collected: HKLSPI) -> None:
    report = collected.selection_report
    assert report is not None and len(report) == 5 and sum(c["chosen"] for c in report) == 1
    assert all(c["gamma"] is None for c in report)  # every default candidate keeps the model's discount
    flat = report[-1]  # the flat fit (KLSPI on the same samples) is the last candidate
    assert flat["flat"] and flat["nodes"] == 1 and not any(c["flat"] for c in report[:-1])
    chosen = next(c for c in report if c["chosen"])
    assert chosen["predicted_failures"] <= flat["predicted_failures"]  # never predicted worse than the flat fit
    assert chosen["exact"] and chosen["predicted_failures"] == 0
    exact = [c["predicted_steps"] for c in report if c["exact"]]
    assert chosen["predicted_steps"] == min(exact)
    assert all(c["predicted_steps"] >= chosen["predicted_steps"] for c in report if not c["exact"])
    rollout = goal_rollout(collected, MC, seed=0)
    assert rollout.success and abs(rollout.steps - chosen["first_start_steps"]) <= 5  # the model about right on the winner


def test_first_candidate_is_the_single_fit(collected: HKLSPI) -> None:
    """selection=None fits exactly the first candidate; a one-candidate list is the same single fit."""
    single = HKLSPI(MC, seed=0, selection=None).fit(collected.replay_buffer)
    only_first = HKLSPI(MC, seed=0, candidates=[{}]).fit(collected.replay_buffer)
    assert single.selection_report is None and only_first.selection_report is None
    for a, b in zip(weights_of(single), weights_of(only_first), strict=True):
        np.testing.assert_array_equal(a, b)
    first = HKLSPI(MC, seed=0, candidates=[{}, {"beta": 0.9}]).fit(collected.replay_buffer)
    assert first.selection_report is not None
    if first.selection_report[0]["chosen"]:
        for a, b in zip(weights_of(single), weights_of(first), strict=True):
            np.testing.assert_array_equal(a, b)


def test_one_goal_sample_fits_the_first_candidate_alone(collected: HKLSPI) -> None:
    """With a single terminal sample the model cannot predict a goal (every candidate would tie): one tree, no rollouts."""
    from sb3_hapi.core import pipeline

    batch = batch_from_buffer(collected.replay_buffer)
    keep = np.flatnonzero(batch.terminated)[1:]
    one_goal = batch.subset(~np.isin(np.arange(len(batch)), keep))
    assert int(one_goal.terminated.sum()) == pipeline.MIN_MODEL_GOALS - 1
    result = pipeline.fit_tree(one_goal, collected.solver, collected.hierarchy, np.random.default_rng(0), seed=0)
    alone = pipeline.fit_tree(one_goal, collected.solver, collected.hierarchy.replace(selection=None),
                              np.random.default_rng(0), seed=0)
    assert result.selection_report is None and "rollouts_s" not in result.timings
    for a, b in zip(weights_of(result), weights_of(alone), strict=True):
        np.testing.assert_array_equal(a, b)


def test_selection_is_deterministic_across_threads(collected: HKLSPI) -> None:
    one = HKLSPI(MC, seed=0, selection_threads=1).fit(collected.replay_buffer)
    two = HKLSPI(MC, seed=0, selection_threads=2).fit(collected.replay_buffer)
    assert one.selection_report == two.selection_report
    for a, b in zip(weights_of(one), weights_of(two), strict=True):
        np.testing.assert_array_equal(a, b)


def test_callbacks_see_the_chosen_tree(collected: HKLSPI) -> None:
    model = HKLSPI(MC, seed=0)
    recorder = TreeRecorder()
    model.fit(collected.replay_buffer, callback=CallbackList([recorder]))
    assert model.tree is not None and recorder.trees == [model.tree]
    assert recorder.nodes == model.tree.nodes  # one event per node of the kept tree, none for the others


def test_a_time_limit_shorter_than_the_way_to_the_goal_ranks_by_longer_model_rollouts(collected: HKLSPI) -> None:
    """Within a 30-step limit no candidate reaches the car's goal (75-100 steps) in the model: with a fixed
    discount the candidates are ranked by rollouts of up to SELECTION_HORIZON steps, as an env without the short
    limit ranks them; with gamma="auto" the first candidate is refitted at the horizon's discount instead."""
    from sb3_hapi.core.pipeline import SELECTION_HORIZON

    def fitted(env: gym.Env, **kwargs: object) -> HKLSPI:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HAPIWarning)
            return HKLSPI(env, seed=0, **kwargs).fit(collected.replay_buffer)

    short = fitted(gym.make(MC, max_episode_steps=30), gamma=0.9)
    unlimited = fitted(gym.make(MC, max_episode_steps=SELECTION_HORIZON), gamma=0.9)
    assert short.selection_report is not None and short.last_fit is not None
    assert {row["model_horizon"] for row in short.selection_report} == {SELECTION_HORIZON}
    assert any("within 30 steps (the env's time limit)" in note for note in short.last_fit.notes)
    assert short.selection_report == unlimited.selection_report
    for a, b in zip(weights_of(short), weights_of(unlimited), strict=True):
        np.testing.assert_array_equal(a, b)
    auto = fitted(gym.make(MC, max_episode_steps=30))
    assert auto.selection_report is not None
    assert auto.selection_report[0]["model_horizon"] == 30 and auto.selection_report[-1]["horizon_refit"]


def test_save_load_keeps_the_choice(collected: HKLSPI, tmp_path: Path) -> None:
    collected.save(tmp_path / "model.zip")
    loaded = HKLSPI.load(tmp_path / "model.zip")
    assert loaded.selection_report == collected.selection_report
    obs = batch_from_buffer(collected.replay_buffer).obs[:500]
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], collected.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(("algo", "kwargs", "match"), [
    (HKLSPI, {"selection": "rollouts"}, "selection must be 'model' or None"),
    (HKLSPI, {"candidates": [{"alpha": 0.99}]}, "keys from"),
    (HKLSPI, {"candidates": [{"gamma": 1.5}]}, "candidate gamma"),
    (HKLSPI, {"candidates": {"beta": 0.4}}, "non-empty list of dicts"),
    (HKLSPI, {"candidates": [{"beta": 1.5}]}, "candidate beta"),
    (HKLSPI, {"candidates": [{"width_scale": 0.0}]}, "candidate width_scale"),
    (HLSPI, {"candidates": [{"width_scale": 2.0}]}, "width_scale needs kernel features"),
    (HKLSPI, {"model_neighbours": 1}, "model_neighbours"),
    (HKLSPI, {"selection_threads": 0}, "selection_threads"),
])
def test_bad_selection_arguments(algo, kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        algo(MC, **kwargs)


def test_row_ids_are_numpy_unique_inverse() -> None:
    """row_ids: equal ids for equal rows (-0.0 == 0.0), the ranks np.unique(axis=0) gives."""
    from sb3_hapi.core.selection import row_ids

    rng = np.random.default_rng(2)
    rows = np.concatenate([rng.integers(0, 4, (500, 3)).astype(float), [[0.0, 1.0, 2.0], [-0.0, 1.0, 2.0]]])
    np.testing.assert_array_equal(row_ids(rows), np.unique(rows, axis=0, return_inverse=True)[1].reshape(-1))
    assert row_ids(rows)[-1] == row_ids(rows)[-2]
    assert len(row_ids(rows[:0])) == 0


def test_large_batches_compare_candidates_on_a_subsample(monkeypatch: pytest.MonkeyPatch) -> None:
    """Above SELECTION_MAX_SAMPLES the candidates are compared on a subsample and the chosen one refitted on all."""
    import sb3_hapi.core.pipeline as pipeline
    from sb3_hapi.core import choice

    model = HKLSPI(MC, seed=1, collection_episodes=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn()
    batch = batch_from_buffer(model.replay_buffer)
    monkeypatch.setattr(choice, "SELECTION_MAX_SAMPLES", len(batch) // 2)
    result = pipeline.fit_tree(batch, model.solver, model.hierarchy, np.random.default_rng(0), width_solver=model._solver,
                               seed=1, horizon=1000)
    assert result.selection_report is not None and "refit_s" in result.timings
    chosen = next(i for i, row in enumerate(result.selection_report) if row["chosen"])
    if result.selection_report[chosen]["flat"]:  # the flat fit, refitted on the whole batch
        assert len(result.tree) == 1 and result.tree.nodes[0].n_samples == len(batch)
        return
    beta, scale, gamma = model.hierarchy.candidates[chosen]
    solver = choice.candidate_solver(model.solver, scale, gamma, model._solver)
    # the refit keeps the compared fit's dictionary (an ALD pass over a random half of the batch), not its own
    dictionary = result.tree.nodes[0].q_function.features
    rows = np.sort(np.random.default_rng([1, 6]).choice(len(batch), len(batch) // 2, replace=False))  # the compared ones
    compared = {tuple(state) for state in batch.obs[rows]}
    assert all(tuple(centre) in compared for centre in dictionary.centres)
    rng = np.random.default_rng(0) if chosen == 0 else np.random.default_rng([1, 4, chosen])
    alone = decompose(batch, dataclasses.replace(solver, feature_spec=FixedFeatureSpec(dictionary)), rng,
                      model.hierarchy, beta)
    assert result.tree.nodes[0].n_samples == len(batch) and len(result.tree) == len(alone)
    for a, b in zip(result.tree.nodes, alone.nodes, strict=True):
        np.testing.assert_array_equal(a.q_function.weights, b.q_function.weights)
    assert any("subsample" in note for note in result.notes)


def test_a_gamma_candidate_is_fitted_with_its_own_discount(collected: HKLSPI) -> None:
    from sb3_hapi.core import choice

    buffer = collected.replay_buffer
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        model = HKLSPI(MC, seed=0, candidates=[{}, {"gamma": 0.97}, {"gamma": 0.97, "width_scale": 1.25}]).fit(buffer)
    assert model.hierarchy.candidates == ((0.3, 1.0, None), (0.3, 1.0, 0.97), (0.3, 1.25, 0.97))
    report = model.selection_report
    assert report is not None and [c["gamma"] for c in report] == [None, 0.97, 0.97, None]
    solver = choice.candidate_solver(model.solver, 1.25, 0.97, model._solver)
    assert solver.gamma == 0.97 and model.solver.gamma == 0.9
    assert np.allclose(solver.feature_spec.widths, 1.25 * np.asarray(model.solver.feature_spec.widths))  # type: ignore[attr-defined]
    assert choice.candidate_solver(model.solver, 1.0, None, model._solver) is model.solver
    # same features, another discount: the roots' values differ (a goal's worth decays more slowly at 0.97)
    batch = batch_from_buffer(buffer)
    solvers = {key[1:]: choice.candidate_solver(model.solver, key[1], key[2], model._solver)
               for key in model.hierarchy.candidates}
    trees = choice.fit_candidates(batch, solvers, model.hierarchy, [np.random.default_rng(i) for i in range(3)]).trees
    values = [tree.nodes[0].q_function.value(batch.obs) for tree in trees]
    assert values[1].mean() > values[0].mean() + 1.0  # gamma 0.97 values the far-off goal more than 0.9 does

"""Data HAPI cannot decompose and numerical trouble never fail silently: a warning with the fix, a flat fallback
or a clear error, never non-finite weights; policy iteration's stop reasons reach the logger.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from helpers import CHAIN_KERNEL, Walk, chain_buffer
from stable_baselines3.common.logger import configure

from hapi_envs.chain import chain_transitions
from sb3_hapi import HKLSPI, KLSPI, HAPIWarning
from sb3_hapi.core.lstdq import NumericalError
from sb3_hapi.core.solver import PolicyIterationSolver, QFunction


def test_no_terminal_transition_learn_falls_back_to_a_flat_node_fit_raises(tmp_path: Path) -> None:
    model = HKLSPI("HAPIPolicy", Walk(), seed=0, collection_episodes=3, goal_episodes=0)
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
    # a terminal penalty (not a goal in cost form, which the fit would reward itself): no positive value to split at
    env, buffer = chain_buffer((obs, actions, np.where(terminated, -50.0, -1.0), next_obs, terminated))
    with pytest.warns(HAPIWarning, match=r"terminal samples do not carry the best reward: their mean reward is -50"):
        model = HKLSPI("HAPIPolicy", env, seed=0, n_min=20, **CHAIN_KERNEL).fit(buffer)
    assert all(np.all(np.isfinite(node.q_function.weights)) for node in model.tree.nodes)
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
    solve = PolicyIterationSolver.solve

    def cycling_solve(self, *args, **kwargs):
        q_function, info = solve(self, *args, **kwargs)
        return q_function, dataclasses.replace(info, stop_reason="cycled")

    monkeypatch.setattr(PolicyIterationSolver, "solve", cycling_solve)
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
    solve = PolicyIterationSolver.solve

    def nan_solve(self, *args, **kwargs):
        q_function, info = solve(self, *args, **kwargs)
        return QFunction(q_function.features, np.full_like(q_function.weights, np.nan)), info

    monkeypatch.setattr(PolicyIterationSolver, "solve", nan_solve)
    with pytest.raises(NumericalError, match=r"non-finite weights.*raise ridge"):
        model.fit(buffer)
    assert model.tree is good and model.policy.tree is good

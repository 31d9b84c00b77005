"""The decomposition tree: Algorithm 2 (the first node whose value reaches its threshold acts) on random trees,
its vectorised region and predict on a learned model, and its printout.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from helpers import random_states
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sb3_hapi import KLSPI
from sb3_hapi.core.policy_iteration import PolicyIterationInfo
from sb3_hapi.core.solver import QFunction
from sb3_hapi.core.tree import DecompositionTree, TreeNode

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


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

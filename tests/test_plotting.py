"""Smoke tests of sb3_hapi.experiments.plotting on small fitted trees (the chain, and a 2-D mountain car fit), Agg backend."""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from hapi_envs.chain import chain_optimal_actions, chain_states, chain_transitions  # noqa: E402
from hapi_envs.mountain_car import MountainCarParams, mountain_car_step  # noqa: E402
from sb3_hapi import HKLSPI, DecompositionTree, replay_buffer_from_arrays  # noqa: E402
from sb3_hapi.experiments.plotting import (  # noqa: E402
    plot_local_policies_1d,
    plot_node_values_1d,
    plot_policy,
    plot_regions,
    plot_trajectory,
)

CHAIN_STATES = chain_states().astype(np.float64)
MC = MountainCarParams()
LOW, HIGH = MC.low, MC.high


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def chain_tree() -> DecompositionTree:
    env = gym.make("Chain-HAPI-v0")
    data = chain_transitions()
    buffer = replay_buffer_from_arrays(data.obs, data.actions, data.rewards, data.next_obs, data.terminated,
                                       env.observation_space, env.action_space)
    model = HKLSPI("HAPIPolicy", env, n_min=20, seed=0, kernel_widths=(10.0,), dictionary=np.arange(-9, 10) * 10.0)
    tree = model.fit(buffer).tree
    assert tree is not None and len(tree) > 2
    return tree


@pytest.fixture(scope="module")
def car_tree() -> DecompositionTree:
    """HKLSPI fitted on 5,000 one-step transitions from uniform states and actions (a few goal hits)."""
    rng = np.random.default_rng(0)
    n = 5_000
    position, velocity = rng.uniform(LOW[0], HIGH[0], n), rng.uniform(LOW[1], HIGH[1], n)
    actions = rng.integers(0, 2, n)
    next_position, next_velocity, rewards, terminated = mountain_car_step(position, velocity, actions, MC)
    env = gym.make("MountainCar-HAPI-v0")
    buffer = replay_buffer_from_arrays(np.column_stack([position, velocity]), actions, rewards,
                                       np.column_stack([next_position, next_velocity]), terminated,
                                       env.observation_space, env.action_space)
    tree = HKLSPI("HAPIPolicy", env, seed=0, kernel_widths=(0.5, 0.05)).fit(buffer).tree
    assert tree is not None and len(tree) > 2
    return tree


def cell_centres(resolution: int) -> tuple[np.ndarray, np.ndarray]:
    xs = LOW[0] + (np.arange(resolution) + 0.5) * (HIGH[0] - LOW[0]) / resolution
    ys = LOW[1] + (np.arange(resolution) + 0.5) * (HIGH[1] - LOW[1]) / resolution
    return xs, ys


def test_local_policies_have_a_row_per_node_and_one_combined(chain_tree: DecompositionTree) -> None:
    ax = plot_local_policies_1d(chain_tree, CHAIN_STATES, optimal_actions=chain_optimal_actions(CHAIN_STATES))
    n_rows = len(chain_tree) + 1
    assert isinstance(ax.figure, matplotlib.figure.Figure)
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert len(labels) == n_rows
    assert labels[0] == r"$\pi_c$" and labels[-1] == r"$\pi_{1}$"  # pi_1 on top, pi_c at the bottom
    assert len(ax.lines) == n_rows + 2  # a step line per row, the separator, then the markers of non-optimal states
    np.testing.assert_array_equal(ax.lines[-1].get_xdata(), [])  # HKLSPI is optimal on every state here
    # the combined row's step line is up (right) exactly where tree.predict says right
    combined_level = np.asarray(ax.lines[n_rows - 1].get_ydata())
    np.testing.assert_array_equal(combined_level > 0, chain_tree.predict(CHAIN_STATES) == 1)


def test_local_policies_of_a_flat_model_is_one_row(chain_tree: DecompositionTree) -> None:
    shuffled = np.random.default_rng(1).permutation(CHAIN_STATES)
    ax = plot_local_policies_1d(chain_tree, shuffled, show_local=False, combined_label="KLSPI")
    assert [t.get_text() for t in ax.get_yticklabels()] == ["KLSPI"]
    assert len(ax.lines) == 1
    np.testing.assert_array_equal(ax.lines[0].get_xdata(), np.sort(shuffled))


def test_node_values_draw_two_curves_per_node_and_the_thresholds(chain_tree: DecompositionTree) -> None:
    n = len(chain_tree)
    assert len(plot_node_values_1d(chain_tree, CHAIN_STATES).lines) == 2 * n + (n - 1)
    assert len(plot_node_values_1d(chain_tree, CHAIN_STATES, outside_alpha=0.0, show_thresholds=False).lines) == n


def test_regions_image_matches_tree_region(car_tree: DecompositionTree) -> None:
    resolution = 24
    fig, ax = plt.subplots(figsize=(6.0, 5.0), dpi=100)
    plot_regions(car_tree, LOW, HIGH, resolution=resolution, ax=ax)
    xs, ys = cell_centres(resolution)
    grid_x, grid_y = np.meshgrid(xs, ys)
    expected = car_tree.region(np.column_stack([grid_x.ravel(), grid_y.ravel()])).reshape(resolution, resolution)
    (image,) = ax.images
    np.testing.assert_array_equal(np.asarray(image.get_array()), expected)
    assert len(np.unique(expected)) > 1
    # the rendered pixel at each cell centre has that cell's node colour
    fig.canvas.draw()
    pixels = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
    display = ax.transData.transform(np.column_stack([grid_x.ravel(), grid_y.ravel()]))
    columns = np.floor(display[:, 0]).astype(int)
    rows = pixels.shape[0] - 1 - np.floor(display[:, 1]).astype(int)
    rendered = pixels[rows, columns, :3].astype(float) / 255.0
    colours = np.asarray(image.cmap(image.norm(expected.ravel())))[:, :3]
    np.testing.assert_allclose(rendered, colours, atol=2.5 / 255)
    assert len(fig.axes) == 2  # the colour bar
    assert len(fig.axes[1].get_yticklabels()) == len(car_tree)


def test_policy_image_matches_tree_predict(car_tree: DecompositionTree) -> None:
    resolution = 30
    ax = plot_policy(car_tree, LOW, HIGH, resolution=resolution, action_names=("-1", "+1"))
    xs, ys = cell_centres(resolution)
    grid_x, grid_y = np.meshgrid(xs, ys)
    expected = car_tree.predict(np.column_stack([grid_x.ravel(), grid_y.ravel()])).reshape(resolution, resolution)
    np.testing.assert_array_equal(np.asarray(ax.images[0].get_array()), expected)
    legend = ax.get_legend()
    assert legend is not None and [t.get_text() for t in legend.get_texts()] == ["-1", "+1"]
    assert len(ax.collections) >= 1  # the region boundaries (a contour set)
    with pytest.raises(ValueError, match="names"):
        plot_policy(car_tree, LOW, HIGH, resolution=4, action_names=("only one",))


def test_trajectory_over_regions(car_tree: DecompositionTree) -> None:
    position, velocity = np.array([-0.5]), np.array([0.0])
    path = [(position[0], velocity[0])]
    for _ in range(150):
        action = car_tree.predict(np.array([[position[0], velocity[0]]]))
        position, velocity, _, _ = mountain_car_step(position, velocity, action, MC)
        path.append((position[0], velocity[0]))
    trajectory = np.array(path)
    ax = plot_trajectory(trajectory, car_tree, LOW, HIGH, resolution=20, label="HKLSPI", events=[10, 20])
    assert len(ax.images) == 1
    assert len(ax.lines) == 4  # path, start, end, events
    np.testing.assert_allclose(np.asarray(ax.lines[0].get_xydata()), trajectory)
    ax = plot_trajectory(trajectory[::-1], ax=ax, label="reversed")  # a second path over the same background
    assert len(ax.images) == 1 and len(ax.lines) == 7
    legend = ax.get_legend()
    assert legend is not None and [t.get_text() for t in legend.get_texts()] == ["HKLSPI", "reversed"]
    with pytest.raises(ValueError, match="low and high"):
        plot_trajectory(trajectory, car_tree)


def test_bad_boxes_are_refused(car_tree: DecompositionTree) -> None:
    with pytest.raises(ValueError, match="2 values"):
        plot_regions(car_tree, [0.0], [1.0])
    with pytest.raises(ValueError, match="exceed"):
        plot_regions(car_tree, HIGH, LOW)
    with pytest.raises(ValueError, match="base_state"):
        plot_regions(car_tree, LOW, HIGH, dims=(1, 0))
    ax = plot_regions(car_tree, LOW[::-1], HIGH[::-1], resolution=5, dims=(1, 0), base_state=[0.0, 0.0], colorbar=False)
    assert len(ax.figure.axes) == 1


def test_missing_matplotlib_names_the_plot_extra(chain_tree: DecompositionTree, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)  # an import of it now raises ImportError
    with pytest.raises(ImportError, match=r"sb3-hapi\[plot\]"):
        plot_local_policies_1d(chain_tree, CHAIN_STATES)


def test_plots_take_a_model_and_default_to_its_observation_space(car_tree: DecompositionTree) -> None:
    env = gym.make("MountainCar-HAPI-v0")
    model = HKLSPI("HAPIPolicy", env, seed=0)
    model.tree = model.policy.tree = car_tree
    ax = plot_regions(model, resolution=20)
    left, right, bottom, top = ax.images[0].get_extent()
    np.testing.assert_allclose([left, right, bottom, top], [env.observation_space.low[0], env.observation_space.high[0],
                                                            env.observation_space.low[1], env.observation_space.high[1]])
    np.testing.assert_array_equal(ax.images[0].get_array(), plot_regions(car_tree, LOW, HIGH, 20).images[0].get_array())
    plot_policy(model, resolution=20)
    with pytest.raises(ValueError, match="give low and high"):
        plot_regions(car_tree)

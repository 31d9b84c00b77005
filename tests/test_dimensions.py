"""Beyond the paper's 2-D tasks: default widths by dimension, collection before the first goal, the 3-D car."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_hapi import HKLSPI, KLSPI
from sb3_hapi.collection import StickyEpsilonGreedy
from sb3_hapi.core.config import default_width_fraction
from sb3_hapi.evaluation import goal_rollout

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")
CAR3D = "MountainCar3D-HAPI-v0"


def test_default_widths_keep_the_kernel_grid_as_fine_as_in_2d() -> None:
    assert default_width_fraction(1) == default_width_fraction(2) == 0.1
    assert default_width_fraction(4) == pytest.approx(100 ** -0.25)
    assert default_width_fraction(6) == pytest.approx(100 ** (-1 / 6))
    model = KLSPI(CAR3D, seed=0)
    space = model.observation_space
    widths = model._feature_spec().widths  # type: ignore[attr-defined]
    np.testing.assert_allclose(widths, default_width_fraction(4) * (space.high - space.low), rtol=1e-6)


def test_unbounded_dimensions_take_their_widths_from_the_data() -> None:
    """An infinite bound has no range to take a tenth of: such a dimension's width is that fraction of the observed
    (1%-99% quantile) range of the batch each dictionary is built from; bounded ones keep theirs."""
    from sb3_hapi.core.solver import SampleBatch, data_widths

    space = spaces.Box(np.array([-1.5, -np.inf]), np.array([0.5, np.inf]), dtype=np.float64)
    env = gym.make("MountainCar-HAPI-v0")
    env.observation_space = space
    spec = KLSPI(env, seed=0)._feature_spec(1.25)
    assert spec.data_fractions == (None, 0.125)  # type: ignore[attr-defined]
    obs = np.column_stack([np.linspace(-1.5, 0, 201), np.linspace(-30.0, 70.0, 201)])  # the first fills its range
    batch = SampleBatch(obs, np.zeros(201, dtype=np.int64), -np.ones(201), obs, np.zeros(201, dtype=bool))
    widths = spec.build(batch).widths  # type: ignore[attr-defined]
    np.testing.assert_allclose(widths, [0.25, 0.125 * 98.0])  # 0.1 x 1.25 of the bound range, of the q1-q99 range
    np.testing.assert_array_equal(data_widths(np.array([2.0, 3.0]), (None, 0.1), obs[:, :1].repeat(2, 1) * 0),
                                  [2.0, 3.0])  # no spread: the width stays
    assert KLSPI(env, seed=0, kernel_widths=0.3)._feature_spec().data_fractions is None  # type: ignore[attr-defined]


def test_loose_bounds_narrow_the_final_fits_widths_to_the_samples_span() -> None:
    """A bounded dimension whose samples span less than half its range (Acrobot's velocities: about a fifth) gets the
    default fraction of that span in the final fit's dictionary; one the samples fill keeps the bound range's width,
    and the online estimate (``resolved_widths`` of a first batch) keeps it everywhere."""
    from sb3_hapi.core.solver import LOOSE_BOUND_SPAN, SampleBatch, loose_bound_widths

    space = spaces.Box(np.array([-1.0, -10.0, -10.0]), np.array([1.0, 10.0, 10.0]), dtype=np.float64)
    env = gym.make("MountainCar-HAPI-v0")
    env.observation_space = space
    spec = KLSPI(env, seed=0)._feature_spec()
    fraction = default_width_fraction(3)
    assert spec.bound_ranges == (2.0, 20.0, 20.0)  # type: ignore[attr-defined]
    rng = np.random.default_rng(0)
    obs = np.column_stack([rng.uniform(-1, 1, 2000), rng.uniform(-2, 2, 2000), rng.uniform(-6, 6, 2000)])
    batch = SampleBatch(obs, np.zeros(2000, dtype=np.int64), -np.ones(2000), obs, np.zeros(2000, dtype=bool))
    spans = np.quantile(obs, 0.99, axis=0) - np.quantile(obs, 0.01, axis=0)
    widths = spec.build(batch).widths  # type: ignore[attr-defined]
    # dimension 1 spans a fifth of its range: loose; dimension 2 spans 0.59 of it (above LOOSE_BOUND_SPAN): kept
    assert spans[1] < LOOSE_BOUND_SPAN * 20.0 < spans[2]
    np.testing.assert_allclose(widths, [fraction * 2.0, fraction * spans[1], fraction * 20.0])
    np.testing.assert_allclose(spec.resolved_widths(obs), fraction * np.array([2.0, 20.0, 20.0]))  # type: ignore[attr-defined]
    # a candidate's width_scale scales the narrowed width too; given widths are never narrowed
    np.testing.assert_allclose(KLSPI(env, seed=0)._feature_spec(1.25).build(batch).widths, 1.25 * widths)  # type: ignore[attr-defined]
    assert KLSPI(env, seed=0, kernel_widths=0.3)._feature_spec().bound_ranges is None  # type: ignore[attr-defined]
    np.testing.assert_array_equal(loose_bound_widths(np.array([1.0, 2.0]), (None, 5.0), obs[:, :2] * 0), [1.0, 2.0])


def test_a_task_whose_box_is_declared_far_wider_than_it_goes_is_learned() -> None:
    """Mountain car with its velocity bound declared 10 x wider than the dynamics go (as a user may write a Box): the
    final fit takes that dimension's width from the samples, and the policy is within 1.1 x the searched optimum
    from five grid starts (with the bound range's width: 939 steps against the optimum's 434)."""
    from gymnasium.wrappers import TransformObservation

    from sb3_hapi.experiments.starts import MOUNTAIN_CAR_GRID

    def make() -> gym.Env:
        env = gym.make("MountainCar-HAPI-v0")
        space = env.observation_space
        assert isinstance(space, spaces.Box)
        loose = spaces.Box(space.low * np.array([1.0, 10.0]), space.high * np.array([1.0, 10.0]), dtype=space.dtype)
        return TransformObservation(env, lambda o: o, loose)

    model = HKLSPI(make(), seed=0).learn()
    optima = dict(MOUNTAIN_CAR_GRID)
    starts = [-0.6, -0.55, -0.5, -0.45, -0.4]
    rollouts = [goal_rollout(model, make(), options={"state": (p, 0.0)}) for p in starts]
    assert all(r.success for r in rollouts)
    assert sum(r.steps for r in rollouts) <= 1.1 * sum(optima[p] for p in starts)


def test_a_task_with_unbounded_observations_in_its_own_units_is_learned() -> None:
    """Mountain car observed in centimetres and thousandths (x100, x1000) through a Box(-inf, inf) space: with the
    widths from the data HKLSPI reaches the goal from every start (placeholder bounds [-1, 1] gave 0 of 5)."""
    from gymnasium.wrappers import TransformObservation

    scale = np.array([100.0, 1000.0])

    def make() -> gym.Env:
        return TransformObservation(gym.make("MountainCar-HAPI-v0"), lambda o: (o * scale).astype(np.float32),
                                    spaces.Box(-np.inf, np.inf, (2,), np.float32))

    model = HKLSPI(make(), seed=0).learn()
    rollouts = [goal_rollout(model, make(), options={"state": (p, 0.0)}) for p in np.linspace(-0.6, -0.4, 5)]
    assert all(r.success for r in rollouts)


def test_exploratory_holds_are_geometric_before_a_policy_acts_and_sticky_steps_after() -> None:
    assert KLSPI(CAR3D, seed=0).exploration.sticky_steps == KLSPI("MountainCar-HAPI-v0", seed=0).exploration.sticky_steps == 10
    explore = StickyEpsilonGreedy(1, 4, 1.0, 10, np.random.default_rng(0))
    actions = np.array([explore(np.zeros((1, 2)), None)[0] for _ in range(20_000)])
    changes = np.flatnonzero(np.diff(actions)) + 1
    runs = np.diff(np.concatenate([[0], changes]))  # a new hold may draw the same action: runs >= holds
    assert 12.0 < len(actions) / len(runs) < 15.0  # 3 of 4 new holds change the action: runs of 10 / 0.75
    assert runs.min() == 1 and runs.max() > 40  # not a fixed hold
    # once a greedy policy acts, an exploratory action is held exactly sticky_steps steps
    acting = StickyEpsilonGreedy(1, 4, 1.0, 10, np.random.default_rng(0))
    held = np.array([acting(np.zeros((1, 2)), lambda o: np.full(len(o), -1))[0] for _ in range(20_000)])
    assert np.all(held >= 0)  # every action is an exploratory one at rate 1
    assert np.all((np.flatnonzero(np.diff(held)) + 1) % 10 == 0)  # it changes only when a 10-step hold ends
    plain = StickyEpsilonGreedy(1, 4, 1.0, 1, np.random.default_rng(0))
    assert plain.sticky_steps == 1 and np.all(plain.rng.geometric(1.0, 100) == 1)  # the paper's plain epsilon-greedy


class Flat(gym.Env):
    """-1 per step and never a terminal: no sample can rank one policy above another."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(2, np.sin(self.t), np.float32), -1.0, False, self.t >= 50, {}


def test_collection_explores_with_held_actions_until_the_samples_can_rank_policies() -> None:
    model = KLSPI("HAPIPolicy", Flat(), seed=0, sticky_steps=5, train_freq=20)
    model.learn(total_timesteps=400)
    assert model._collector is not None and model._collector.estimate is None  # never solved: nothing to rank by
    actions = model.replay_buffer.actions[:400, 0, 0].astype(int)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[-1, actions, -1]) != 0))
    assert np.median(runs) >= 5  # held random actions (uniform ones would change every other step)


@pytest.mark.slow
def test_the_3d_car_is_learned_from_five_goal_episodes() -> None:
    """Held random exploration reaches the 4-D goal; HKLSPI's tree then succeeds where flat KLSPI on the same samples fails."""
    # seed 0 at the defaults but for five episodes (each reaching the goal): 15,213 samples, a 13-node tree
    model = HKLSPI(CAR3D, seed=0, collection_episodes=5, selection=None).learn()
    assert model.replay_buffer.dones[: model.replay_buffer.pos].sum() >= 5 and len(model.tree) > 1
    flat = KLSPI(CAR3D, seed=0).fit(model.replay_buffer)
    hapi_wins = sum(goal_rollout(model, CAR3D, seed=s).success for s in range(10))
    flat_wins = sum(goal_rollout(flat, CAR3D, seed=s).success for s in range(10))
    assert hapi_wins >= 2 and flat_wins < hapi_wins

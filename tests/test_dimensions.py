"""Beyond the paper's 2-D tasks: default widths by dimension, angles, collection before the first goal, the 3-D car."""

from __future__ import annotations

from pathlib import Path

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


def _heading_walk(n: int, seed: int, turning: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """States ``(x, heading)`` of a walk whose heading turns by 0.3 rad a step, kept in ``[-pi, pi)``, and their
    successors; ``x`` moves by 0.05 and is clipped at its bounds ``[-1, 1]``."""
    rng = np.random.default_rng(seed)
    x, heading = np.zeros(n + 1), np.zeros(n + 1)
    for t in range(n):
        x[t + 1] = np.clip(x[t] + rng.choice([-0.05, 0.05]), -1.0, 1.0)
        turn = 0.3 * rng.choice([-1.0, 1.0]) if turning else 0.0
        heading[t + 1] = (heading[t] + turn + np.pi) % (2 * np.pi) - np.pi
    states = np.column_stack([x, heading])
    return states[:-1], states[1:]


def test_a_periodic_kernel_is_the_gaussian_of_the_chord_and_continuous_across_the_wrap() -> None:
    """Along a dimension with period P the kernel takes the chord ``(P / pi) sin(pi |x - y| / P)`` of the circle of
    circumference P instead of ``|x - y|``: two headings either side of pi are as close as on the circle, close ones
    about as the plain Gaussian has them; without periods it is eq. 50."""
    from sb3_hapi.core.features import KernelFeatures, gaussian_kernel

    rng = np.random.default_rng(0)
    x, y = rng.uniform(-np.pi, np.pi, (9, 3)), rng.uniform(-np.pi, np.pi, (6, 3))
    widths, periods = np.array([0.5, 0.7, 0.9]), np.array([0.0, 2 * np.pi, 0.0])
    d = x[:, None, :] - y[None]
    chord = 2.0 * np.sin(np.abs(d[..., 1]) / 2.0)
    expected = np.exp(-((d[..., 0] / 0.5) ** 2 + (chord / 0.7) ** 2 + (d[..., 2] / 0.9) ** 2))
    np.testing.assert_allclose(gaussian_kernel(x, y, widths, periods=periods), expected, atol=1e-14)
    features = KernelFeatures(y, widths, periods)
    np.testing.assert_allclose(features(x[:2]), expected[:2], atol=1e-14)  # the per-step path
    np.testing.assert_allclose(features(x), expected, atol=1e-14)
    seam = np.array([[0.0, np.pi - 0.01, 0.0], [0.0, -np.pi + 0.01, 0.0]])
    assert gaussian_kernel(seam[:1], seam[1:], widths, periods=periods)[0, 0] > 0.99
    assert gaussian_kernel(seam[:1], seam[1:], widths)[0, 0] < 1e-10
    close = np.array([[0.0, 0.3, 0.0], [0.0, 0.4, 0.0]])
    assert gaussian_kernel(close[:1], close[1:], widths, periods=periods)[0, 0] == pytest.approx(
        gaussian_kernel(close[:1], close[1:], widths)[0, 0], rel=1e-4)
    np.testing.assert_array_equal(gaussian_kernel(x, y, widths, periods=np.zeros(3)), gaussian_kernel(x, y, widths))


def test_wrapped_periods_finds_the_dimensions_that_wrap_around_their_bounds() -> None:
    """A heading kept in ``[-pi, pi)`` that turns past pi wraps; a position clipped at its bounds does not, nor does a
    value re-drawn at random (it jumps everywhere, not only from one bound to the other); no wrap gives ``None``."""
    from sb3_hapi.core.solver import wrapped_periods

    bounds = ((-1.0, 1.0), (-np.pi, np.pi))
    obs, nxt = _heading_walk(3000, 0)
    np.testing.assert_allclose(wrapped_periods(obs, nxt, bounds), [0.0, 2 * np.pi])  # type: ignore[arg-type]
    assert wrapped_periods(obs, nxt, (bounds[0], None)) is None  # an unbounded dimension is never checked
    assert wrapped_periods(*_heading_walk(3000, 0, turning=False), bounds) is None
    rng = np.random.default_rng(1)
    drawn = rng.uniform(-np.pi, np.pi, (3001, 1))
    assert wrapped_periods(drawn[:-1], drawn[1:], bounds[1:]) is None


def test_the_final_fit_takes_a_periodic_kernel_where_the_samples_wrap() -> None:
    """The final fit's dictionary is periodic along a heading that wraps and plain along a position clipped at its
    bounds; the online estimate keeps the plain kernel (its samples, and so what is collected, are as before)."""
    from sb3_hapi.core.online import OnlinePolicyIteration
    from sb3_hapi.core.solver import SampleBatch

    space = spaces.Box(np.array([-1.0, -np.pi]), np.array([1.0, np.pi]), dtype=np.float64)
    env = gym.make("MountainCar-HAPI-v0")
    env.observation_space = space
    model = KLSPI(env, seed=0)
    obs, nxt = _heading_walk(2000, 0)
    terminated = np.zeros(2000, dtype=bool)
    terminated[::97] = True
    batch = SampleBatch(obs, np.arange(2000) % 2, np.where(terminated, 0.0, -1.0), nxt, terminated)
    fitted = model._feature_spec().build(batch)
    np.testing.assert_allclose(fitted.periods, [0.0, 2 * np.pi])  # type: ignore[attr-defined]
    still, still_next = _heading_walk(2000, 0, turning=False)
    straight = SampleBatch(still, batch.actions, batch.rewards, still_next, batch.terminated)
    assert model._feature_spec().build(straight).periods is None  # type: ignore[attr-defined]
    online = OnlinePolicyIteration(model._solver(), np.random.default_rng(0))
    online.add(batch)
    online.solve()
    assert online.dictionary is not None and online.dictionary.periods is None


def test_a_pendulum_observed_as_its_wrapped_angle_is_learned_across_the_wrap(tmp_path: Path) -> None:
    """The suite's pendulum swing-up keeps its angle in ``[-pi, pi)`` and starts hanging down, across the wrap. With
    the final fit's periodic kernel, seed 2 reaches the goal from the suite's 20 starts within 1.3 x the searched
    reference's steps (74.3 steps against the reference's 42.3 with the plain kernel, 50.2 with the periodic one);
    the saved model keeps the periodic kernel."""
    import json

    from benchmarks.suite.run import evaluate
    from benchmarks.suite.tasks import TASKS, make_env

    task = TASKS["pendulum2d"]
    records = Path(__file__).resolve().parents[1] / "benchmarks" / "records" / "suite.jsonl"
    reference = next(r for r in map(json.loads, records.read_text().splitlines())
                     if r["task"] == "pendulum2d" and r["algo"] == "reference")
    model = HKLSPI(make_env(task), seed=2).learn()
    assert model.tree is not None and "periodic=[0]" in str(model.tree)  # the printout names the wrapping angle
    result = evaluate(model, task, 20)
    assert all(s is not None for s in result["per_start"])
    assert sum(result["per_start"]) <= 1.3 * sum(reference["per_start"])
    model.save(tmp_path / "pendulum.zip")
    loaded = HKLSPI.load(tmp_path / "pendulum.zip")
    obs = np.random.default_rng(0).uniform([-np.pi, -8.0], [np.pi, 8.0], (500, 2))
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert "periodic=[0]" in str(loaded.tree)


def test_a_cosine_and_sine_pair_counts_as_one_angle_in_the_default_widths() -> None:
    """Acrobot observes each link angle as its cosine and sine: the final fit counts each such pair as one dimension
    for the default width fraction (``100 ** (-1/4)`` of each range in Acrobot's 6-D observation, not
    ``100 ** (-1/6)``), and gives the pair that fraction of the angle's period ``2 pi``, the kernel of the angle
    observed directly; given widths are never changed."""
    from sb3_hapi.core.solver import SampleBatch, circle_pairs

    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, (2000, 2))
    speeds = rng.uniform(-1.0, 1.0, (2000, 2)) * np.array([4 * np.pi, 9 * np.pi])  # the whole velocity range
    obs = np.column_stack([np.cos(angles[:, 0]), np.sin(angles[:, 0]), np.cos(angles[:, 1]), np.sin(angles[:, 1]),
                           speeds])
    assert circle_pairs(obs) == [(0, 1), (2, 3)]
    assert circle_pairs(rng.uniform(-1, 1, (100, 3))) == []
    batch = SampleBatch(obs, np.zeros(2000, dtype=np.int64), -np.ones(2000), obs, np.zeros(2000, dtype=bool))
    model = KLSPI("Acrobot-v1", seed=0)
    fraction = default_width_fraction(4)
    ranges = np.array([2.0, 2.0, 2.0, 2.0, 8 * np.pi, 18 * np.pi])
    np.testing.assert_allclose(model._feature_spec().widths, default_width_fraction(6) * ranges, rtol=1e-6)  # type: ignore[attr-defined]
    expected = fraction * np.array([2 * np.pi] * 4 + [8 * np.pi, 18 * np.pi])
    np.testing.assert_allclose(model._feature_spec().build(batch).widths, expected, rtol=1e-6)  # type: ignore[attr-defined]
    np.testing.assert_allclose(model._feature_spec(1.25).build(batch).widths, 1.25 * expected, rtol=1e-6)  # type: ignore[attr-defined]
    given = KLSPI("Acrobot-v1", seed=0, kernel_widths=0.3)._feature_spec()
    np.testing.assert_allclose(given.build(batch).widths, 0.3)  # type: ignore[attr-defined]

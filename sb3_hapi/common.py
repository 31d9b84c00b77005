"""The shared Stable-Baselines3 plumbing of LSPI, KLSPI, HLSPI and HKLSPI.

An algorithm here is composed of a base API solver (:class:`~sb3_hapi.api.ApiSolver`, with the
features each subclass chooses) and, for the hierarchical algorithms, the HAPI decomposition
(:func:`~sb3_hapi.tree.decompose`). SB3 supplies the environment handling, the replay buffer,
callbacks, logging, ``save``/``load`` and ``predict``.
"""

from __future__ import annotations

import difflib
import io
import os
import pathlib
import tempfile
import time
from collections.abc import Iterable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, TrainFreq
from stable_baselines3.common.utils import should_collect_more_steps
from stable_baselines3.common.vec_env import VecEnv
from threadpoolctl import threadpool_limits

import hapi_envs  # noqa: F401  (registers the paper's environments)
from sb3_hapi.api import ApiSolver, FeatureSpec, SampleBatch
from sb3_hapi.callbacks import dispatch_tree_event
from sb3_hapi.online import OnlineApi
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.tree import DecompositionTree, TreeNode, decompose

__all__ = ["ApiAlgorithm", "HierarchyConfig", "batch_from_buffer", "replay_buffer_from_arrays"]

SelfApiAlgorithm = TypeVar("SelfApiAlgorithm", bound="ApiAlgorithm")

DEFAULT_EPISODE_STEPS = 10_000  # step bound per collection episode when the env has no time limit


@dataclass(frozen=True)
class HierarchyConfig:
    """Hyperparameters of Algorithm 1 (see :func:`sb3_hapi.tree.decompose`)."""

    beta: float = 0.3
    n_min: int = 100
    max_depth: int = 50
    terminal_reward: float | str = "auto"
    shared_features: bool = True


def batch_from_buffer(replay_buffer: ReplayBuffer) -> SampleBatch:
    """All transitions of an SB3 replay buffer as a :class:`SampleBatch` (copies; the buffer is not edited).

    ``terminated = done and not timeout``: time-limit truncations bootstrap.
    """
    if replay_buffer.optimize_memory_usage:
        raise ValueError("replay buffers with optimize_memory_usage=True are not supported; create it with the default False")
    size = replay_buffer.buffer_size if replay_buffer.full else replay_buffer.pos
    n_envs = replay_buffer.n_envs

    def flat(arr: np.ndarray) -> np.ndarray:
        return arr[:size].reshape(size * n_envs, *arr.shape[2:])

    dones = flat(replay_buffer.dones).astype(bool)
    timeouts = flat(replay_buffer.timeouts).astype(bool)
    return SampleBatch.from_arrays(
        flat(replay_buffer.observations),
        flat(replay_buffer.actions).reshape(-1),
        flat(replay_buffer.rewards),
        flat(replay_buffer.next_observations),
        dones & ~timeouts,
    )


def replay_buffer_from_arrays(
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    next_obs: np.ndarray,
    terminated: np.ndarray,
    observation_space: spaces.Space,
    action_space: spaces.Space,
) -> ReplayBuffer:
    """An SB3 :class:`ReplayBuffer` holding the given transitions (for :meth:`ApiAlgorithm.fit`)."""
    m = len(obs)
    buffer = ReplayBuffer(max(m, 1), observation_space, action_space, device="cpu", handle_timeout_termination=True)
    obs_shape = buffer.observations.shape[2:]
    buffer.observations[:m, 0] = np.asarray(obs).reshape(m, *obs_shape)
    buffer.next_observations[:m, 0] = np.asarray(next_obs).reshape(m, *obs_shape)
    buffer.actions[:m, 0] = np.asarray(actions).reshape(m, -1)
    buffer.rewards[:m, 0] = np.asarray(rewards).reshape(m)
    buffer.dones[:m, 0] = np.asarray(terminated, dtype=np.float32).reshape(m)
    buffer.timeouts[:m, 0] = 0.0
    buffer.pos = m % buffer.buffer_size
    buffer.full = m == buffer.buffer_size
    return buffer


def _check_range(name: str, value: float, low: float, high: float, *, closed_low: bool = False) -> None:
    ok = (low <= value if closed_low else low < value) and value < high
    if not ok or not np.isfinite(value):
        bracket = "[" if closed_low else "("
        raise ValueError(f"{name} must be in {bracket}{low}, {high}), got {value!r}")


class ApiAlgorithm(OffPolicyAlgorithm):
    """Approximate policy iteration (flat or hierarchical) as an SB3 off-policy algorithm.

    Subclasses choose the features (:meth:`_feature_spec`) and whether the final fit decomposes
    (``hierarchical``). Collection follows section III-B-1: epsilon-greedy (``exploration_rate``,
    the paper's eta) on the online API estimate, re-solved on the whole buffer every
    ``train_freq`` steps, warm-started. The final policy is fitted on the whole buffer at the end
    of :meth:`learn` (or by :meth:`fit`).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"HAPIPolicy": HAPIPolicy, "MlpPolicy": HAPIPolicy}
    hierarchical: ClassVar[bool] = False
    policy: HAPIPolicy

    def __init__(
        self,
        policy: str | type[HAPIPolicy] = "HAPIPolicy",
        env: GymEnv | str | None = None,
        *,
        gamma: float = 0.9,
        ridge: float = 1e-3,
        max_iterations: int = 30,
        tol: float = 1e-6,
        exploration_rate: float = 0.1,
        sticky_steps: int = 10,
        collection_episodes: int = 10,
        collection_policy: str = "online",
        tree_refit_freq: int = 250,
        train_freq: int | tuple[int, str] = 50,
        learning_starts: int = 0,
        buffer_size: int = 1_000_000,
        blas_threads: int | None = 1,
        hierarchy: HierarchyConfig | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "auto",
        _init_setup_model: bool = True,
    ):
        if isinstance(policy, str) and policy not in self.policy_aliases:
            if env is not None:
                raise ValueError(f"unknown policy {policy!r}; use one of {sorted(self.policy_aliases)}")
            policy, env = "HAPIPolicy", policy  # HKLSPI("MountainCar-HAPI-v0")
        if isinstance(env, str):
            env = _make_env(env)
        _check_range("gamma", gamma, 0.0, 1.0)
        _check_range("exploration_rate", exploration_rate, 0.0, 1.0, closed_low=True)
        for name, value in (("max_iterations", max_iterations), ("sticky_steps", sticky_steps),
                            ("collection_episodes", collection_episodes), ("tree_refit_freq", tree_refit_freq)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not (ridge >= 0 and np.isfinite(ridge)):
            raise ValueError(f"ridge must be a non-negative float, got {ridge!r}")
        if collection_policy not in ("online", "tree"):
            raise ValueError(f"collection_policy must be 'online' or 'tree', got {collection_policy!r}")
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=0.0,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=1,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=1,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            sde_support=False,
            supported_action_spaces=None,
        )
        self.ridge = ridge
        self.max_iterations = int(max_iterations)
        self.tol = tol
        self.exploration_rate = exploration_rate
        self.sticky_steps = int(sticky_steps)
        self.collection_episodes = int(collection_episodes)
        self.collection_policy = collection_policy
        self.tree_refit_freq = int(tree_refit_freq)
        self.hierarchy = hierarchy
        if blas_threads is not None and (int(blas_threads) != blas_threads or blas_threads < 1):
            raise ValueError(f"blas_threads must be a positive integer or None, got {blas_threads!r}")
        self.blas_threads = blas_threads
        self.tree: DecompositionTree | None = None
        self.fit_time = 0.0
        self.collection_time = 0.0
        if self.observation_space is not None:
            self._check_spaces(self.observation_space, self.action_space)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(
                f"only Discrete action spaces are supported, got {action_space}; discretise the actions "
                "(for example with a gymnasium.ActionWrapper) or use SB3's SAC/TD3 for continuous control"
            )
        if isinstance(observation_space, spaces.Box):
            if len(observation_space.shape) != 1:
                raise ValueError(
                    f"only flat Box observations are supported, got shape {observation_space.shape}; "
                    "wrap the env with gymnasium.wrappers.FlattenObservation"
                )
        elif not isinstance(observation_space, spaces.Discrete):
            raise ValueError(
                f"only Box or Discrete observation spaces are supported, got {type(observation_space).__name__}; "
                "flatten Dict/Tuple observations with gymnasium.wrappers.FlattenObservation"
            )

    @property
    def obs_dim(self) -> int:
        space = self.observation_space
        return 1 if isinstance(space, spaces.Discrete) else int(np.prod(space.shape or (1,)))

    def _obs_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite lower/upper bounds of the observation space (used for default feature scales)."""
        space = self.observation_space
        if isinstance(space, spaces.Discrete):
            return np.array([float(space.start)]), np.array([float(space.start + space.n - 1)])
        assert isinstance(space, spaces.Box)
        low = np.where(np.isfinite(space.low), space.low, -1.0).astype(np.float64).reshape(-1)
        high = np.where(np.isfinite(space.high), space.high, 1.0).astype(np.float64).reshape(-1)
        return low, high

    def _feature_spec(self) -> FeatureSpec:
        raise NotImplementedError

    def _setup_model(self) -> None:
        super()._setup_model()
        self._check_spaces(self.observation_space, self.action_space)
        assert isinstance(self.action_space, spaces.Discrete)
        self.solver = ApiSolver(self._feature_spec(), int(self.action_space.n), self.gamma, self.ridge,
                                self.max_iterations, self.tol)
        seed = 0 if self.seed is None else int(self.seed)
        self._fit_rng = np.random.default_rng([seed, 1])
        self._explore_rng = np.random.default_rng([seed, 2])
        self._online: OnlineApi | None = None
        self._collect_tree: DecompositionTree | None = None
        self._sticky_left = np.zeros(self.n_envs, dtype=np.int64)
        self._sticky_action = np.zeros(self.n_envs, dtype=np.int64)
        self._buffer_seen = 0
        self._last_tree_refit = 0
        self._episode_budget: int | None = None
        self.policy.tree = getattr(self, "tree", None)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_online", "_collect_tree", "solver"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy"], []

    def _blas_limit(self) -> AbstractContextManager[Any]:
        """Cap BLAS threads while fitting: the systems are small and extra threads only contend for cores."""
        if getattr(self, "blas_threads", None) is None:
            return nullcontext()
        return threadpool_limits(limits=self.blas_threads, user_api="blas")

    def _set_tree(self, tree: DecompositionTree) -> None:
        self.tree = tree
        self.policy.tree = tree

    # ------------------------------------------------------------ collection
    def _greedy(self, obs: np.ndarray) -> np.ndarray | None:
        tree = self._collect_tree if self._collect_tree is not None else self.tree
        if tree is None or len(tree) == 0:
            return None
        if len(tree) == 1:  # the online flat estimate: skip Algorithm 2's bookkeeping on this per-step path
            return tree.nodes[0].q_function.greedy(obs)
        return tree.predict(obs)

    def _exploration_actions(self, obs: np.ndarray) -> np.ndarray:
        """Epsilon-greedy actions (eta = ``exploration_rate``); a random action is held ``sticky_steps`` steps."""
        n_envs = len(obs)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        greedy = self._greedy(np.asarray(obs, dtype=np.float64).reshape(n_envs, -1))
        explore = self._explore_rng.random(n_envs) < self.exploration_rate
        random_actions = self._explore_rng.integers(0, n_actions, n_envs)
        new_sticky = explore & (self._sticky_left == 0)
        self._sticky_action[new_sticky] = random_actions[new_sticky]
        self._sticky_left[new_sticky] = self.sticky_steps
        holding = self._sticky_left > 0
        if greedy is None:
            actions = random_actions
        else:
            actions = np.where(holding, self._sticky_action, greedy)
        self._sticky_left[holding] -= 1
        return actions.astype(np.int64)

    def _check_finite_step(self, new_obs: np.ndarray, rewards: np.ndarray) -> None:
        if not (np.all(np.isfinite(new_obs)) and np.all(np.isfinite(rewards))):
            raise ValueError(
                f"the environment returned a non-finite observation or reward at step {self.num_timesteps}: "
                "fix the environment (or clip/transform it with a gymnasium wrapper)"
            )

    def collect_rollouts(  # type: ignore[override]
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: Any = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """SB3's collection loop with the paper's exploration; stops after ``collection_episodes`` when asked."""
        start = time.perf_counter()
        n_steps = n_episodes = 0
        callback.on_rollout_start()
        try:
            while should_collect_more_steps(train_freq, n_steps, n_episodes):
                assert self._last_obs is not None
                actions = self._exploration_actions(self._last_obs)  # type: ignore[arg-type]
                new_obs, rewards, dones, infos = env.step(actions)
                self._check_finite_step(new_obs, rewards)  # type: ignore[arg-type]
                self.num_timesteps += env.num_envs
                n_steps += 1
                self._update_info_buffer(infos, dones)
                # Stored before the callbacks run, so a callback that stops training loses no sample.
                self._store_transition(replay_buffer, actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]
                self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
                callback.update_locals(locals())
                if not callback.on_step():
                    return RolloutReturn(n_steps * env.num_envs, n_episodes, continue_training=False)
                for done in dones:
                    if done:
                        n_episodes += 1
                        self._episode_num += 1
                        self._sticky_left[:] = 0
                        if log_interval is not None and self._episode_num % log_interval == 0:
                            self.dump_logs()
                if self._episode_budget is not None and self._episode_num >= self._episode_budget:
                    return RolloutReturn(n_steps * env.num_envs, n_episodes, continue_training=False)
        finally:
            self.collection_time += time.perf_counter() - start
        callback.on_rollout_end()
        return RolloutReturn(n_steps * env.num_envs, n_episodes, continue_training=True)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """Re-solve the online API estimate on the buffer (warm-started); it drives the next collection steps."""
        assert self.replay_buffer is not None
        if self._online is None:
            self._online = OnlineApi(self.solver, np.random.default_rng([0 if self.seed is None else self.seed, 3]))
            self._buffer_seen = 0
        start = time.perf_counter()
        new = self._new_samples()
        if new is not None:
            self._online.add(new)
        q_function = self._online.solve()
        if q_function is not None:
            info = self._online.info
            assert info is not None
            node = TreeNode(0, 0, -np.inf, len(self._online.batch or []), 0, float("nan"), q_function, info)
            self._set_tree(DecompositionTree([node]))
            self.logger.record("train/online_iterations", info.iterations)
            self.logger.record("train/online_samples", node.n_samples)
            self.logger.record("train/online_features", q_function.features.n_features)
        if self.collection_policy == "tree" and self.hierarchical:
            self._maybe_refit_collection_tree()
        self.fit_time += time.perf_counter() - start

    def _maybe_refit_collection_tree(self) -> None:
        """Collect with the combined policy once a goal was reached, refitted every ``tree_refit_freq`` steps."""
        assert self._online is not None and self._online.batch is not None
        batch = self._online.batch
        if not batch.terminated.any() or self.num_timesteps - self._last_tree_refit < self.tree_refit_freq:
            return
        self._last_tree_refit = self.num_timesteps
        self._collect_tree = self._decompose(batch, callback=None)

    def _new_samples(self) -> SampleBatch | None:
        """Transitions added to the replay buffer since the last call (a wrapped buffer restarts the count)."""
        assert self.replay_buffer is not None
        buf = self.replay_buffer
        pos = buf.pos if not buf.full else buf.buffer_size
        if pos <= self._buffer_seen:
            return None
        n_envs = buf.n_envs
        sl = slice(self._buffer_seen, pos)

        def flat(arr: np.ndarray) -> np.ndarray:
            part = arr[sl]
            return part.reshape(part.shape[0] * n_envs, *part.shape[2:])

        self._buffer_seen = pos % buf.buffer_size if buf.full else pos
        return SampleBatch.from_arrays(
            flat(buf.observations), flat(buf.actions).reshape(-1), flat(buf.rewards), flat(buf.next_observations),
            flat(buf.dones).astype(bool) & ~flat(buf.timeouts).astype(bool),
        )

    # ----------------------------------------------------------------- fitting
    def _decompose(self, batch: SampleBatch, callback: BaseCallback | None) -> DecompositionTree:
        config = self.hierarchy or HierarchyConfig()

        def on_node(node: TreeNode) -> None:
            dispatch_tree_event(callback, node=node)

        return decompose(batch, self.solver, self._fit_rng, beta=config.beta, n_min=config.n_min, max_depth=config.max_depth,
                         terminal_reward=config.terminal_reward, shared_features=config.shared_features, on_node=on_node)

    def fit_batch(self, batch: SampleBatch, callback: BaseCallback | None = None) -> DecompositionTree:
        """Fit the final policy on ``batch``: the decomposition (HLSPI/HKLSPI) or one flat API (LSPI/KLSPI)."""
        start = time.perf_counter()
        if len(batch) == 0:
            raise ValueError("no samples to fit: collect some (learn) or pass a non-empty replay buffer")
        if self.hierarchical:
            tree = self._decompose(batch, callback)
        else:
            q_function, info = self.solver.solve(batch, self._fit_rng)
            tree = DecompositionTree([TreeNode(0, 0, -np.inf, len(batch), 0, float(q_function.value(batch.obs).max()),
                                               q_function, info)])
            dispatch_tree_event(callback, node=tree.nodes[0])
        self._set_tree(tree)
        dispatch_tree_event(callback, tree=tree)
        self.fit_time += time.perf_counter() - start
        self._log_tree(tree, len(batch))
        return tree

    def fit(self: SelfApiAlgorithm, replay_buffer: ReplayBuffer, callback: BaseCallback | None = None) -> SelfApiAlgorithm:
        """Fit from an existing SB3 replay buffer without collecting (the paper's fixed-sample protocol)."""
        with self._blas_limit():
            self.fit_batch(batch_from_buffer(replay_buffer), callback)
        return self

    def _log_tree(self, tree: DecompositionTree, n_samples: int) -> None:
        if getattr(self, "_logger", None) is None:
            self.set_logger(configure(None, ["stdout"] if self.verbose >= 1 else []))
        thresholds = [n.threshold for n in tree.nodes if not n.is_last]
        self.logger.record("hapi/tree_nodes", len(tree))
        self.logger.record("hapi/samples", n_samples)
        self.logger.record("hapi/iterations", sum(n.info.iterations for n in tree.nodes))
        self.logger.record("hapi/cycled_nodes", sum(n.info.stop_reason == "cycled" for n in tree.nodes))
        self.logger.record("hapi/features", max(n.q_function.features.n_features for n in tree.nodes))
        if thresholds:
            self.logger.record("hapi/first_threshold", thresholds[0])
            self.logger.record("hapi/last_threshold", thresholds[-1])
        self.logger.record("time/fit_s", self.fit_time)
        self.logger.record("time/collection_s", self.collection_time)
        self.logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------- learn
    def _episode_step_bound(self) -> int:
        assert self.env is not None
        try:
            spec = self.env.get_attr("spec")[0]
            steps = spec.max_episode_steps if spec is not None else None
        except (AttributeError, IndexError):
            steps = None
        return int(steps or DEFAULT_EPISODE_STEPS)

    def learn(  # type: ignore[override]
        self: SelfApiAlgorithm,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfApiAlgorithm:
        """Collect samples adaptively, then fit the final policy on the whole buffer.

        :param total_timesteps: environment steps to collect; ``None`` (default) collects
            ``collection_episodes`` episodes (the paper's budget, 10 by default).
        """
        if self.env is None:
            raise ValueError("this model has no environment: pass env= when loading it, or call fit(replay_buffer)")
        if total_timesteps is None:
            self._episode_budget = (0 if reset_num_timesteps else self._episode_num) + self.collection_episodes
            total_timesteps = self.collection_episodes * self._episode_step_bound() * self.n_envs
        else:
            if int(total_timesteps) != total_timesteps or total_timesteps < 1:
                raise ValueError(f"total_timesteps must be a positive integer, got {total_timesteps!r}")
            self._episode_budget = None
        if reset_num_timesteps:
            self._online = None
            self._collect_tree = None
        total, cb = self._setup_learn(int(total_timesteps), callback, reset_num_timesteps, tb_log_name, progress_bar)
        cb.on_training_start(locals(), globals())
        assert isinstance(self.train_freq, TrainFreq)
        with self._blas_limit():
            while self.num_timesteps < total:
                rollout = self.collect_rollouts(self.env, train_freq=self.train_freq, callback=cb,  # type: ignore[arg-type]
                                                learning_starts=self.learning_starts, replay_buffer=self.replay_buffer,
                                                log_interval=log_interval)
                if not rollout.continue_training:
                    break
                if self.num_timesteps > self.learning_starts:
                    self.train(gradient_steps=1, batch_size=1)
            assert self.replay_buffer is not None
            self.fit_batch(batch_from_buffer(self.replay_buffer), cb)
        cb.on_training_end()
        return self

    # ------------------------------------------------------------- save/load
    def save(self, path: str | pathlib.Path | io.BufferedIOBase, exclude: Iterable[str] | None = None,
             include: Iterable[str] | None = None) -> None:
        """Save atomically: write a temporary file beside ``path``, then rename it over ``path``."""
        if isinstance(path, io.BufferedIOBase):
            super().save(path, exclude, include)
            return
        target = pathlib.Path(path)
        if target.suffix != ".zip":
            target = target.with_suffix(target.suffix + ".zip") if target.suffix else target.with_suffix(".zip")
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=".zip.tmp", dir=target.parent)
        try:
            with os.fdopen(fd, "wb") as handle:
                super().save(handle, exclude, include)  # type: ignore[arg-type]
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)


def _make_env(env_id: str) -> gym.Env:
    """``gym.make`` with a helpful error for an unknown id."""
    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        if env_id in gym.envs.registry:
            raise
        close = difflib.get_close_matches(env_id, list(gym.envs.registry), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown environment id {env_id!r}{hint}") from error

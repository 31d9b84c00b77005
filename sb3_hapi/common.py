"""The shared Stable-Baselines3 plumbing of LSPI, KLSPI, HLSPI and HKLSPI.

An algorithm here is composed of a base API solver (:class:`~sb3_hapi.core.solver.ApiSolver`, with the
features each subclass chooses) and, for the hierarchical algorithms, the HAPI decomposition
(:func:`~sb3_hapi.core.tree.decompose`). SB3 supplies the environment handling, the replay buffer,
callbacks, logging, ``save``/``load`` and ``predict``.
"""

from __future__ import annotations

import difflib
import io
import numbers
import os
import pathlib
import secrets
import time
import warnings
import zipfile
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, TrainFreq
from stable_baselines3.common.utils import should_collect_more_steps
from stable_baselines3.common.vec_env import VecEnv
from threadpoolctl import threadpool_limits

import hapi_envs  # noqa: F401  (registers the paper's environments)
from sb3_hapi.callbacks import dispatch_tree_event
from sb3_hapi.core.features import FeatureMap, KernelFeatures, gaussian_kernel
from sb3_hapi.core.lstdq import NumericalError, q_values
from sb3_hapi.core.online import OnlineApi
from sb3_hapi.core.selection import TransitionModel, choose, episode_starts, jittered, predicted_steps
from sb3_hapi.core.solver import ApiSolver, FeatureSpec, SampleBatch
from sb3_hapi.core.tree import DecompositionTree, RootFit, TreeNode, combine_policies, decompose, fit_root
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.vec_env import wrap_env

__all__ = ["ApiAlgorithm", "HAPIWarning", "HierarchyConfig", "batch_from_buffer", "replay_buffer_from_arrays"]

SelfApiAlgorithm = TypeVar("SelfApiAlgorithm", bound="ApiAlgorithm")

DEFAULT_EPISODE_STEPS = 10_000  # step bound per collection episode when the env has no time limit
SELECTION_HORIZON = 1_000  # longest model rollout of a candidate tree (or the env's time limit, if shorter)
ILL_CONDITIONED = 1e12  # condition number above which a fit's feature matrix is reported as near-singular


@dataclass(frozen=True)
class HierarchyConfig:
    """Hyperparameters of Algorithm 1 (see :func:`sb3_hapi.core.tree.decompose`)."""

    beta: float = 0.3
    n_min: int = 100
    max_depth: int = 50
    terminal_reward: float | str = "auto"
    shared_features: bool = True
    node_init: str = "parent"
    #: ``"model"``: fit one tree per candidate and keep the one with the fewest steps to the goal predicted in a
    #: model of the samples (:mod:`sb3_hapi.core.selection`); ``None``: one tree with the settings above.
    selection: str | None = None
    #: Candidates as ``(beta, width_scale)``; the first should be ``(beta, 1.0)``, the settings above.
    candidates: tuple[tuple[float, float], ...] = ()
    model_neighbours: int = 8
    selection_threads: int | None = None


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


class HAPIWarning(UserWarning):
    """Data or numerics that the algorithms handle but that deserve the user's attention."""


def check_real(name: str, value: Any, low: float, high: float = np.inf, *, closed_low: bool = False,
               closed_high: bool = False, hint: str = "") -> float:
    """``value`` as a float, or a TypeError/ValueError naming ``name``, the allowed interval and ``hint`` (the fix)."""
    hint = f"; {hint}" if hint else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}{hint}")
    number = float(value)
    above = low <= number if closed_low else low < number
    below = number <= high if closed_high else number < high
    if not (np.isfinite(number) and above and below):
        interval = f"{'[' if closed_low else '('}{low:g}, {high:g}{']' if closed_high else ')'}"
        raise ValueError(f"{name} must be a finite number in {interval}, got {value!r}{hint}")
    return number


def check_integer(name: str, value: Any, minimum: int = 1, *, hint: str = "") -> int:
    """``value`` as an int ``>= minimum`` (integral floats such as YAML's ``1e6`` are accepted), else a clear error."""
    hint = f"; {hint}" if hint else ""
    kind = "a positive integer" if minimum == 1 else "a non-negative integer" if minimum == 0 else f"an integer >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be {kind}, got {type(value).__name__} {value!r}{hint}")
    if not float(value).is_integer() or value < minimum:
        raise ValueError(f"{name} must be {kind}, got {value!r}{hint}")
    return int(float(value))


def _check_train_freq(train_freq: Any) -> int | tuple[int, str]:
    hint = "pass a number of steps such as 100, or a tuple (n, 'step') / (n, 'episode')"
    if isinstance(train_freq, tuple | list):
        if len(train_freq) != 2 or train_freq[1] not in ("step", "episode"):
            raise ValueError(f"train_freq must be an int or a tuple (n, 'step' | 'episode'), got {train_freq!r}; {hint}")
        return check_integer("train_freq", train_freq[0], hint=hint), str(train_freq[1])
    return check_integer("train_freq", train_freq, hint=hint)


class ApiAlgorithm(OffPolicyAlgorithm):
    """Approximate policy iteration (flat or hierarchical) as an SB3 off-policy algorithm.

    Subclasses choose the features (:meth:`_feature_spec`) and whether the final fit decomposes
    (``hierarchical``). Collection follows section III-B-1: epsilon-greedy (``exploration_rate``,
    the paper's eta) on the online API estimate, re-solved on the whole buffer (warm-started) every
    ``train_freq`` steps once it grew by ``resolve_growth`` since the last solve. The final policy is fitted
    on the whole buffer at the end of :meth:`learn` (or by :meth:`fit`).

    Bad hyperparameters, spaces and samples raise a ValueError/TypeError that names the argument
    and the fix. What a fit works around (no terminal transition in :meth:`learn`, no positive
    value, an action missing from a node, a near-singular feature matrix) is reported as a
    :class:`HAPIWarning` and in the SB3 logger; cycling policy iteration is logged
    (``hapi/cycled_nodes``, ``hapi/stop_reasons``).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"HAPIPolicy": HAPIPolicy, "MlpPolicy": HAPIPolicy}
    hierarchical: ClassVar[bool] = False
    _saved_attributes: ClassVar[tuple[str, ...]] = ("ridge", "max_iterations", "collection_episodes")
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
        train_freq: int | tuple[int, str] = 100,
        resolve_growth: float = 0.2,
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
        # Hyperparameters first: a bad value fails before an environment is built.
        gamma = check_real("gamma", gamma, 0.0, 1.0, hint="pass a discount factor such as gamma=0.9 (the paper's)")
        ridge = check_real("ridge", ridge, 0.0, closed_low=True, hint="pass a small relative ridge such as ridge=1e-3")
        tol = check_real("tol", tol, 0.0, closed_low=True, hint="pass a small tolerance such as tol=1e-6")
        exploration_rate = check_real("exploration_rate", exploration_rate, 0.0, 1.0, closed_low=True,
                                      hint="pass eta such as exploration_rate=0.1 (the paper's)")
        max_iterations = check_integer("max_iterations", max_iterations,
                                       hint="pass a cap on policy iterations, e.g. max_iterations=30")
        sticky_steps = check_integer("sticky_steps", sticky_steps,
                                     hint="pass e.g. sticky_steps=10, or 1 for the paper's plain epsilon-greedy")
        collection_episodes = check_integer("collection_episodes", collection_episodes,
                                            hint="pass a number of episodes, e.g. the paper's collection_episodes=10")
        tree_refit_freq = check_integer("tree_refit_freq", tree_refit_freq, hint="pass a number of steps, e.g. 250")
        buffer_size = check_integer("buffer_size", buffer_size,
                                    hint="pass a capacity that holds every collected sample, e.g. 1_000_000")
        learning_starts = check_integer("learning_starts", learning_starts, 0,
                                        hint="pass 0 (the default) or a number of random steps before the first solve")
        train_freq = _check_train_freq(train_freq)
        resolve_growth = check_real("resolve_growth", resolve_growth, 0.0, closed_low=True,
                                    hint="pass e.g. resolve_growth=0.2, or 0 to re-solve every train_freq steps")
        if blas_threads is not None:
            blas_threads = check_integer("blas_threads", blas_threads,
                                         hint="pass e.g. blas_threads=1, or None for the BLAS default")
        if collection_policy not in ("online", "tree"):
            raise ValueError(f"collection_policy must be 'online' or 'tree', got {collection_policy!r}; pass 'online' (the "
                             "paper's online flat API) or 'tree' (the combined policy, hierarchical algorithms)")
        policy, env = self._resolve_policy_and_env(policy, env)
        if env is not None:
            self._check_spaces(env.observation_space, env.action_space)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=0.0,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=1,
            gamma=gamma,
            train_freq=train_freq,  # type: ignore[arg-type]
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
        self.max_iterations = max_iterations
        self.tol = tol
        self.exploration_rate = exploration_rate
        self.sticky_steps = sticky_steps
        self.collection_episodes = collection_episodes
        self.collection_policy = collection_policy
        self.tree_refit_freq = tree_refit_freq
        self.resolve_growth = resolve_growth
        self.hierarchy = hierarchy
        self.blas_threads = blas_threads
        self.tree: DecompositionTree | None = None
        self.selection_report: list[dict[str, Any]] | None = None
        self.fit_time = 0.0
        self.collection_time = 0.0
        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        """SB3's wrapping (Monitor, a single-process VecEnv), with :class:`~sb3_hapi.vec_env.LeanDummyVecEnv`."""
        return OffPolicyAlgorithm._wrap_env(wrap_env(env, verbose, monitor_wrapper), verbose, monitor_wrapper)

    @classmethod
    def _resolve_policy_and_env(cls, policy: Any, env: Any) -> tuple[str | type[HAPIPolicy], GymEnv | None]:
        """The policy class or alias and the environment, accepting ``Algo(env_id)`` and ``Algo(env)`` as well."""
        aliases = sorted(cls.policy_aliases)
        if env is None and (isinstance(policy, gym.Env | VecEnv) or (isinstance(policy, str) and policy not in aliases)):
            if isinstance(policy, str) and policy not in gym.envs.registry:
                close = difflib.get_close_matches(policy, [*aliases, *gym.envs.registry], n=3, cutoff=0.6)
                hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
                raise ValueError(
                    f"{policy!r} is neither a policy ({', '.join(aliases)}) nor a registered environment id{hint}; "
                    f"call {cls.__name__}(env_id) or {cls.__name__}('HAPIPolicy', env)"
                )
            policy, env = "HAPIPolicy", policy  # HKLSPI("MountainCar-HAPI-v0") or HKLSPI(env)
        if isinstance(policy, str):
            if policy not in aliases:
                close = difflib.get_close_matches(policy, aliases, n=2, cutoff=0.5)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"unknown policy {policy!r}{hint}; policy must be one of {aliases} or a HAPIPolicy subclass")
        elif not (isinstance(policy, type) and issubclass(policy, HAPIPolicy)):
            raise TypeError(
                f"policy must be one of {aliases} or a HAPIPolicy subclass, got {policy!r}; "
                f"{cls.__name__} acts with its decomposition tree, not with a neural network policy"
            )
        if isinstance(env, str):
            env = _make_env(env)
        return policy, env

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """Raise a ValueError naming the unsupported space of ``env`` and how to wrap it."""
        if not isinstance(action_space, spaces.Discrete):
            if isinstance(action_space, spaces.MultiDiscrete | spaces.MultiBinary):
                fix = ("flatten the joint action into one Discrete(n) space with a gymnasium.ActionWrapper "
                       "(n = the product of the sizes)")
            elif isinstance(action_space, spaces.Box):
                fix = ("discretise the continuous actions into a Discrete space with a gymnasium.ActionWrapper, "
                       "or use SB3's SAC/TD3 for continuous control")
            else:
                fix = "wrap the env so that its action space is a gymnasium.spaces.Discrete"
            raise ValueError(f"env has action space {action_space}, but only Discrete action spaces are supported; {fix}")
        if isinstance(observation_space, spaces.Box):
            if len(observation_space.shape) != 1:
                raise ValueError(
                    f"env has observations of shape {observation_space.shape}, but only flat (1-D) Box observations "
                    "are supported; wrap the env with gymnasium.wrappers.FlattenObservation"
                )
        elif not isinstance(observation_space, spaces.Discrete):
            raise ValueError(
                f"env has a {type(observation_space).__name__} observation space, but only Box or Discrete observations "
                "are supported; flatten Dict/Tuple observations with gymnasium.wrappers.FlattenObservation"
            )

    @property
    def obs_dim(self) -> int:
        """Dimension of the (flat) observations."""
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
        if getattr(self, "observation_space", None) is None:
            raise ValueError(
                f"{type(self).__name__} needs an environment: pass env= (an instance or a registered id such as "
                f"'MountainCar-HAPI-v0'), or use {type(self).__name__}.load(path) for a saved model"
            )
        super()._setup_model()
        self._check_spaces(self.observation_space, self.action_space)
        assert isinstance(self.action_space, spaces.Discrete)
        self.solver = ApiSolver(self._feature_spec(), int(self.action_space.n), self.gamma, self.ridge,
                                self.max_iterations, self.tol)
        # seed=None means a fresh run, as in SB3: exploration and the initial policies draw new entropy.
        fresh = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
        self._rng_seed = int(self.seed) if self.seed is not None else fresh
        self._fit_rng = np.random.default_rng([self._rng_seed, 1])
        self._explore_rng = np.random.default_rng([self._rng_seed, 2])
        self._online: OnlineApi | None = None
        self._collect_tree: DecompositionTree | None = None
        self._sticky_left = np.zeros(self.n_envs, dtype=np.int64)
        self._sticky_action = np.zeros(self.n_envs, dtype=np.int64)
        self._buffer_seen = 0
        self._last_tree_refit = 0
        self._tree_refit_samples = 0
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
    def _acting_tree(self) -> DecompositionTree | None:
        """The tree that collects: the combined collection tree once there is one, else the online estimate."""
        tree = self._collect_tree if self._collect_tree is not None else self.tree
        return tree if tree is not None and len(tree) else None

    def _greedy(self, obs: np.ndarray) -> np.ndarray | None:
        tree = self._acting_tree()
        if tree is None:
            return None
        if len(tree) == 1:  # the online flat estimate: skip Algorithm 2's bookkeeping on this per-step path
            return tree.nodes[0].q_function.greedy(obs)
        return tree.predict(obs)

    def _exploration_actions(self, obs: np.ndarray) -> np.ndarray:
        """Epsilon-greedy actions (eta = ``exploration_rate``); a random action is held ``sticky_steps`` steps."""
        n_envs = len(obs)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        explore = self._explore_rng.random(n_envs) < self.exploration_rate
        random_actions = self._explore_rng.integers(0, n_actions, n_envs)
        new_sticky = explore & (self._sticky_left == 0)
        self._sticky_action[new_sticky] = random_actions[new_sticky]
        self._sticky_left[new_sticky] = self.sticky_steps
        holding = self._sticky_left > 0
        if self._acting_tree() is None:  # nothing solved yet: uniformly random actions
            actions = random_actions
        elif holding.all():  # every env holds an exploratory action: the greedy one is not needed (it draws nothing)
            actions = self._sticky_action.copy()
        else:
            greedy = self._greedy(np.asarray(obs, dtype=np.float64).reshape(n_envs, -1))
            assert greedy is not None
            actions = np.where(holding, self._sticky_action, greedy)
        self._sticky_left[holding] -= 1
        return actions.astype(np.int64)

    def _check_finite_step(self, new_obs: np.ndarray, rewards: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Raise a ValueError naming the step, episode and env index where the env returned inf/NaN."""
        terminal = [info["terminal_observation"] for info in infos if "terminal_observation" in info]
        if np.all(np.isfinite(new_obs)) and np.all(np.isfinite(rewards)) and all(np.all(np.isfinite(t)) for t in terminal):
            return
        for i, info in enumerate(infos):
            for what, value in (("observation", new_obs[i]), ("reward", rewards[i]),
                                ("observation", info.get("terminal_observation", 0.0))):
                if not np.all(np.isfinite(value)):
                    self._raise_non_finite(what, value, f"step {self.num_timesteps // self.n_envs + 1}", i)

    def _raise_non_finite(self, what: str, value: Any, when: str, env_index: int) -> None:
        env_part = f", env {env_index}" if self.n_envs > 1 else ""
        raise ValueError(
            f"the environment returned a non-finite {what} {np.asarray(value).tolist()} at {when} "
            f"(episode {self._episode_num + 1}{env_part}): fix the environment, or clip/transform its {what}s with a "
            f"gymnasium wrapper (gymnasium.wrappers.Transform{what.capitalize()})"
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
                self._check_finite_step(new_obs, rewards, infos)  # type: ignore[arg-type]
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
            self._online = OnlineApi(self.solver, np.random.default_rng([self._rng_seed, 3]))
            self._buffer_seen = 0
        start = time.perf_counter()
        new = self._new_samples()
        if new is not None:
            self._online.add(new)
        # Geometric schedule: re-solve once the buffer grew by resolve_growth since the last solve, so the
        # O(samples) re-solves sum to O(samples) over the run instead of O(samples^2 / train_freq).
        solved = self._online.n_solved
        due = not solved or self._online.n_pending >= self.resolve_growth * solved
        if self._collect_tree is not None:
            # The combined policy collects now and the flat estimate never acts again: its batch (what the
            # tree is refitted on) grows on the same schedule, without the solve.
            if due:
                self._online.extend()
            q_function = None
        else:
            q_function = self._online.solve() if due else None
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
        # Only a grown online batch is refitted: it grows at the (geometric) re-solves, so the refits are geometric too.
        if (not batch.terminated.any() or self.num_timesteps - self._last_tree_refit < self.tree_refit_freq
                or len(batch) <= self._tree_refit_samples):
            return
        self._last_tree_refit, self._tree_refit_samples = self.num_timesteps, len(batch)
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
    def _decompose(self, batch: SampleBatch, callback: BaseCallback | None, *, solver: ApiSolver | None = None,
                   beta: float | None = None, rng: np.random.Generator | None = None,
                   root: RootFit | None = None) -> DecompositionTree:
        config = self.hierarchy or HierarchyConfig()

        def on_node(node: TreeNode) -> None:
            dispatch_tree_event(callback, node=node)

        return decompose(batch, solver or self.solver, rng or self._fit_rng, beta=config.beta if beta is None else beta,
                         n_min=config.n_min, max_depth=config.max_depth, terminal_reward=config.terminal_reward,
                         shared_features=config.shared_features, node_init=getattr(config, "node_init", "parent"),
                         on_node=on_node if callback is not None else None, root=root)

    def _candidate_solver(self, width_scale: float) -> ApiSolver:
        """The solver of a candidate tree whose kernel widths are ``width_scale`` times the model's."""
        if width_scale != 1.0:
            raise ValueError(f"{type(self).__name__} has no kernel widths to scale (width_scale={width_scale:g})")
        return self.solver

    def _fit_candidates(self, batch: SampleBatch, candidates: list[tuple[float, float]]) -> list[DecompositionTree]:
        """One tree per ``(beta, width_scale)`` candidate on ``batch``.

        Candidates with the same kernel widths share one root fit (:func:`~sb3_hapi.core.tree.fit_root`); the first
        candidate (the model's own settings) draws from the fit generator exactly as a single fit would, so it is
        the tree ``selection=None`` gives. Fits run on ``selection_threads`` threads (1: inline).
        """
        config = self.hierarchy or HierarchyConfig()
        scales = list(dict.fromkeys(scale for _, scale in candidates))
        solvers = {scale: self._candidate_solver(scale) for scale in scales}
        rngs = [self._fit_rng] + [np.random.default_rng([self._rng_seed, 4, i]) for i in range(1, len(candidates))]
        root_rngs = {scale: rngs[next(i for i, c in enumerate(candidates) if c[1] == scale)] for scale in scales}
        threads = getattr(config, "selection_threads", None) or min(len(candidates), os.cpu_count() or 1)
        with ThreadPoolExecutor(max_workers=threads) if threads > 1 else nullcontext() as pool:
            run: Callable[..., Any] = pool.map if pool is not None else map
            roots: dict[float, RootFit | None] = {scale: None for scale in scales}
            if config.shared_features:
                fitted = run(lambda sc: fit_root(batch, solvers[sc], root_rngs[sc]), scales)
                roots = dict(zip(scales, fitted, strict=True))
            return list(run(lambda i: self._decompose(batch, None, solver=solvers[candidates[i][1]], beta=candidates[i][0],
                                                      rng=rngs[i], root=roots[candidates[i][1]]),
                            range(len(candidates))))

    def _select_tree(self, batch: SampleBatch, callback: BaseCallback | None) -> DecompositionTree:
        """Fit every candidate tree and keep the one with the fewest predicted steps to the goal (model-based)."""
        config = self.hierarchy or HierarchyConfig()
        candidates = list(getattr(config, "candidates", ()) or ((config.beta, 1.0),))  # deduplicated by _hierarchy
        starts = episode_starts(batch)
        if len(candidates) < 2 or len(starts) == 0 or not batch.terminated.any():
            return self._decompose(batch, callback)  # nothing to choose from, or no start / goal to count steps between
        trees = self._fit_candidates(batch, candidates)
        span = batch.obs.max(axis=0) - batch.obs.min(axis=0)
        span = np.where(span > 0, span, 1.0)
        model = TransitionModel.fit(batch, int(self.action_space.n), 1.0 / span,  # type: ignore[attr-defined]
                                    getattr(config, "model_neighbours", 8))
        horizon = min(self._episode_step_bound() if self.env is not None else SELECTION_HORIZON, SELECTION_HORIZON)
        policies: list[Callable[[np.ndarray], np.ndarray]] = [tree.predict for tree in trees]
        steps, exact = predicted_steps(model, policies, jittered(starts, span), horizon)
        chosen = choose(steps, horizon)
        # predicted_steps: mean over the (jittered) starts that reach the goal in the model; a lower bound where not exact
        self.selection_report = [
            {"beta": beta, "width_scale": scale, "nodes": len(tree), "chosen": i == chosen,
             "predicted_failures": int((row > horizon).sum()), "exact": bool(ok.all()),
             "predicted_steps": float(row[row <= horizon].mean()) if (row <= horizon).any() else None,
             "first_start_steps": int(row[0]) if row[0] <= horizon else None, "first_start_exact": bool(ok[0])}
            for i, ((beta, scale), tree, row, ok) in enumerate(zip(candidates, trees, steps, exact, strict=True))
        ]
        for node in trees[chosen].nodes:
            dispatch_tree_event(callback, node=node)
        return trees[chosen]

    def fit_batch(self, batch: SampleBatch, callback: BaseCallback | None = None) -> DecompositionTree:
        """Fit the final policy on ``batch``: the decomposition (HLSPI/HKLSPI) or one flat API (LSPI/KLSPI).

        Raises a ValueError when HAPI cannot decompose ``batch`` (no terminal transition and
        ``terminal_reward="auto"``); :meth:`learn` falls back to a flat fit instead.
        """
        return self._fit(batch, callback, flat_fallback=False)

    def _fit(self, batch: SampleBatch, callback: BaseCallback | None, *, flat_fallback: bool) -> DecompositionTree:
        start = time.perf_counter()
        self.selection_report = None
        self._check_batch(batch)
        config = self.hierarchy or HierarchyConfig()
        undecomposable = self.hierarchical and isinstance(config.terminal_reward, str) and not batch.terminated.any()
        if undecomposable and not flat_fallback:
            raise ValueError(
                f"none of the {len(batch)} samples is terminal, so HAPI cannot decompose them (eq. 16 needs a terminal "
                "reward): fit with samples that reach the goal at least once, pass terminal_reward= explicitly, or use "
                f"the flat {type(self).__name__.removeprefix('H')}"
            )
        fallback = undecomposable
        if fallback:
            self._warn(
                f"none of the {len(batch)} collected transitions is terminal (the goal was never reached), so HAPI cannot "
                f"decompose (eq. 16 needs a terminal reward): {type(self).__name__} fitted a single flat node instead. "
                "Collect more (raise collection_episodes or total_timesteps) or pass terminal_reward= explicitly"
            )
        with self._blas_limit():
            if self.hierarchical and not fallback:
                selecting = getattr(config, "selection", None) == "model"
                tree = self._select_tree(batch, callback) if selecting else self._decompose(batch, callback)
            else:
                q_function, info = self.solver.solve(batch, self._fit_rng)
                tree = DecompositionTree([TreeNode(0, 0, -np.inf, len(batch), 0, float(q_function.value(batch.obs).max()),
                                                   q_function, info)])
                dispatch_tree_event(callback, node=tree.nodes[0])
            diagnostics = self._diagnose(tree, batch, fallback)
        self._set_tree(tree)
        dispatch_tree_event(callback, tree=tree)
        self.fit_time += time.perf_counter() - start
        self._log_tree(tree, len(batch), diagnostics)
        return tree

    def fit(self: SelfApiAlgorithm, replay_buffer: ReplayBuffer, callback: BaseCallback | None = None) -> SelfApiAlgorithm:
        """Fit from an existing SB3 replay buffer without collecting (the paper's fixed-sample protocol)."""
        with self._blas_limit():
            self.fit_batch(batch_from_buffer(replay_buffer), callback)
        return self

    def _check_batch(self, batch: SampleBatch) -> None:
        """Reject samples that do not belong to this model's spaces, naming the first bad sample."""
        if len(batch) == 0:
            raise ValueError("no samples to fit: collect some (learn) or pass a non-empty replay buffer")
        if batch.obs.shape[1] != self.obs_dim or batch.next_obs.shape[1] != self.obs_dim:
            raise ValueError(
                f"the samples have {batch.obs.shape[1]}-dimensional observations but the model's observation space "
                f"{self.observation_space} has {self.obs_dim}: fit with samples collected in the model's environment"
            )
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        bad = (batch.actions < 0) | (batch.actions >= n_actions)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"sample {i} has action {int(batch.actions[i])}, outside the action space Discrete({n_actions}): "
                "fit with samples collected in the model's environment"
            )

    def _diagnose(self, tree: DecompositionTree, batch: SampleBatch, fallback: bool) -> dict[str, float | str]:
        """Check a fitted tree (finite weights) and warn about what the fit had to work around; logger values."""
        for position, node in enumerate(tree.nodes):
            if not np.all(np.isfinite(node.q_function.weights)):
                raise NumericalError(
                    f"node {position} of the fit has non-finite weights: the LSTDQ system is degenerate; "
                    f"raise ridge (now {self.ridge:g}) or check the samples' rewards"
                )
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        # D_i holds the samples that no earlier node claims (eqs. 20-21): region(x) >= i. Nodes usually share
        # one feature map, so the features are computed once per map rather than through tree.region.
        features: dict[int, np.ndarray] = {}
        q_per_node = []
        for node in tree.nodes:
            fmap = node.q_function.features
            if id(fmap) not in features:
                features[id(fmap)] = fmap(batch.obs)
            q_per_node.append(q_values(features[id(fmap)], node.q_function.weights))
        region = combine_policies(q_per_node, tree.thresholds)[0]
        missing: dict[int, list[int]] = {}
        for position in range(len(tree)):
            in_node = region >= position
            counts = np.bincount(batch.actions[in_node], minlength=n_actions)
            if in_node.any() and (counts == 0).any():
                missing[position] = np.flatnonzero(counts == 0).tolist()
        if missing:
            nodes = ", ".join(f"node {i}: action(s) {acts}" for i, acts in missing.items())
            self._warn(
                f"some actions never occur in a node's samples ({nodes}); the ridge (ridge={self.ridge:g}) keeps the "
                "solve finite and sets their Q-values to 0 there. Collect more varied samples (raise exploration_rate "
                "or collection_episodes)" + (" or raise n_min" if self.hierarchical else "")
            )
        root = tree.nodes[0]
        if self.hierarchical and not fallback and len(tree) == 1 and root.max_value <= 0.0:
            fix = ("none of the samples is terminal (the goal was never reached): collect more (raise collection_episodes "
                   "or total_timesteps)" if not batch.terminated.any() else "HAPI needs a positive terminal reward (a goal "
                   "reward): check the env's rewards or pass a positive terminal_reward=")
            self._warn(
                f"the value function's maximum over the samples is {root.max_value:.4g} <= 0, so HAPI has no threshold "
                f"mu = beta * max V to split at (eq. 19) and the tree is a single flat node. {fix[0].upper()}{fix[1:]}"
            )
        cycled = [i for i, node in enumerate(tree.nodes) if node.info.stop_reason == "cycled"]
        if cycled:
            self._ensure_logger().warn(
                f"policy iteration cycled (a greedy policy came back) in node(s) {cycled} and stopped there with the "
                "last weights; if the policy is poor, raise ridge or collect more samples"
            )
        condition = max(_feature_condition(fmap, batch.obs)
                        for fmap in {id(n.q_function.features): n.q_function.features for n in tree.nodes}.values())
        if condition > ILL_CONDITIONED:
            regularised = (f"the relative ridge (ridge={self.ridge:g}) regularises every solve" if self.ridge > 0 else
                           "ridge=0 leaves the solves unregularised: pass ridge > 0 (default 1e-3)")
            cause = ("the ALD dictionary's kernel matrix" if isinstance(root.q_function.features, KernelFeatures)
                     else "the feature Gram matrix")
            fix = ("raise ald_threshold or the kernel widths" if isinstance(root.q_function.features, KernelFeatures)
                   else "lower degree or set feature_scale")
            self._warn(f"{cause} is near-singular (condition number {condition:.2e}); {regularised}. For a better-"
                       f"conditioned basis, {fix}")
        reasons: dict[str, int] = {}
        for node in tree.nodes:
            reasons[node.info.stop_reason] = reasons.get(node.info.stop_reason, 0) + 1
        return {
            "hapi/cycled_nodes": len(cycled),
            "hapi/stop_reasons": " ".join(f"{reason}={count}" for reason, count in sorted(reasons.items())),
            "hapi/nodes_missing_actions": len(missing),
            "hapi/feature_condition": condition,
            "hapi/flat_fallback": int(fallback),
        }

    def _ensure_logger(self) -> Logger:
        if getattr(self, "_logger", None) is None:
            self.set_logger(configure(None, ["stdout"] if self.verbose >= 1 else []))
        return self.logger

    def _warn(self, message: str) -> None:
        """A :class:`HAPIWarning` and the same line in the SB3 logger."""
        warnings.warn(message, HAPIWarning, stacklevel=3)
        self._ensure_logger().warn(message)

    def _log_tree(self, tree: DecompositionTree, n_samples: int, diagnostics: dict[str, float | str]) -> None:
        logger = self._ensure_logger()
        thresholds = [n.threshold for n in tree.nodes if not n.is_last]
        logger.record("hapi/tree_nodes", len(tree))
        logger.record("hapi/samples", n_samples)
        logger.record("hapi/iterations", sum(n.info.iterations for n in tree.nodes))
        logger.record("hapi/features", max(n.q_function.features.n_features for n in tree.nodes))
        for key, value in diagnostics.items():
            logger.record(key, value)
        if thresholds:
            logger.record("hapi/first_threshold", thresholds[0])
            logger.record("hapi/last_threshold", thresholds[-1])
        report = getattr(self, "selection_report", None)
        if report:
            chosen = next(c for c in report if c["chosen"])
            logger.record("hapi/selected_candidate", report.index(chosen))
            logger.record("hapi/selected_beta", chosen["beta"])
            logger.record("hapi/selected_width_scale", chosen["width_scale"])
            if chosen["predicted_steps"] is not None:
                logger.record("hapi/predicted_steps", chosen["predicted_steps"])
        logger.record("time/fit_s", self.fit_time)
        logger.record("time/collection_s", self.collection_time)
        logger.dump(step=self.num_timesteps)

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
            raise ValueError(
                f"this model has no environment: pass env= when loading it ({type(self).__name__}.load(path, env=env)), "
                "set one with model.set_env(env), or call fit(replay_buffer) to fit without collecting"
            )
        if total_timesteps is None:
            self._episode_budget = (0 if reset_num_timesteps else self._episode_num) + self.collection_episodes
            total_timesteps = self.collection_episodes * self._episode_step_bound() * self.n_envs
        else:
            total_timesteps = check_integer(
                "total_timesteps", total_timesteps,
                hint="pass a number of environment steps, or None (the default) to collect collection_episodes episodes",
            )
            self._episode_budget = None
        if reset_num_timesteps:
            self._online = None
            self._collect_tree = None
            self._last_tree_refit = self._tree_refit_samples = 0
        try:
            total, cb = self._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
            self._check_finite_reset()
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
                self._fit(batch_from_buffer(self.replay_buffer), cb, flat_fallback=True)
        except KeyboardInterrupt:
            # The tree (and so predict/save) is the last one fitted; the online estimate may be half-updated by
            # the interrupted solve, so a later learn() rebuilds it from the replay buffer.
            self._online = None
            self._collect_tree = None
            raise
        cb.on_training_end()
        return self

    def _check_finite_reset(self) -> None:
        if self._last_obs is None or isinstance(self._last_obs, dict):
            return
        for i, obs in enumerate(np.asarray(self._last_obs)):
            if not np.all(np.isfinite(obs)):
                self._raise_non_finite("observation", obs, "reset", i)

    # ------------------------------------------------------------- save/load
    def save(self, path: str | pathlib.Path | io.BufferedIOBase, exclude: Iterable[str] | None = None,
             include: Iterable[str] | None = None) -> None:
        """Save atomically: write a temporary file beside ``path``, then rename it over ``path``.

        A crash or an interrupt during the save leaves any previous file at ``path`` intact. As in
        SB3, a path without a suffix gets ``.zip``.
        """
        if isinstance(path, io.BufferedIOBase):
            super().save(path, exclude, include)
            return
        target = pathlib.Path(path)
        if target.suffix == "":
            target = target.with_suffix(".zip")
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
        try:
            # os.open applies the umask, so the saved file gets the permissions a plain open() would give it.
            with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "wb") as handle:
                super().save(handle, exclude, include)  # type: ignore[arg-type]
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfApiAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfApiAlgorithm:
        """Load a model saved by :meth:`save` (``env`` may be omitted to only predict).

        Raises a ValueError when ``path`` is not a valid saved model of this class (not a zip, truncated,
        corrupted, saved by another algorithm) or when ``env``'s spaces differ from the saved ones.
        """
        raw = _read_bytes(path)
        data = cls._saved_data(raw, path, custom_objects)
        if env is not None:
            env = cls._wrap_env(_make_env(env) if isinstance(env, str) else env, data.get("verbose", 0))
            for kind in ("observation", "action"):
                saved, given = data[f"{kind}_space"], getattr(env, f"{kind}_space")
                if saved != given:
                    raise ValueError(
                        f"env has {kind} space {given}, but the model in {path} was trained with {saved}: pass an env "
                        "with the same observation and action spaces, or load without env= to only predict"
                    )
        return super().load(io.BytesIO(raw), env=env, device=device, custom_objects=custom_objects,  # type: ignore[return-value]
                            print_system_info=print_system_info, force_reset=force_reset, **kwargs)

    @classmethod
    def _saved_data(cls, raw: bytes, path: Any, custom_objects: dict[str, Any] | None) -> dict[str, Any]:
        """The saved class attributes, validated; a ValueError saying why ``raw`` is not a model of ``cls``."""

        def invalid(reason: str) -> ValueError:
            return ValueError(
                f"{path} is not a valid saved {cls.__name__} model: {reason}. Pass a .zip written by {cls.__name__}.save()"
            )

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                data, _, _ = load_from_zip_file(io.BytesIO(raw), device="cpu", custom_objects=custom_objects)
            except Exception as error:  # any failure to parse it (zip, JSON, pickle, torch) means it is no usable model
                cause = error.__cause__ if isinstance(error.__cause__, zipfile.BadZipFile) else error
                if isinstance(cause, zipfile.BadZipFile):
                    raise invalid(f"it is not a readable zip archive ({cause})") from error
                raise invalid(f"{type(error).__name__}: {error}") from error
        # SB3 only warns when an attribute cannot be unpickled and then loads a model without it; other warnings
        # come again from SB3's own parse in load().
        for caught_warning in caught:
            message = str(caught_warning.message)
            if message.startswith("Could not deserialize object"):
                key = message.removeprefix("Could not deserialize object ").split(".")[0]
                reason = message.splitlines()[-1].removeprefix("Exception: ")
                raise invalid(f"its {key!r} cannot be unpickled ({reason}): the file is corrupted or was saved by an "
                              "incompatible version of sb3-hapi")
        if data is None:
            raise invalid("it holds no 'data' entry (a zip file, but not an SB3 model)")
        policy_class = data.get("policy_class")
        if not (isinstance(policy_class, type) and issubclass(policy_class, HAPIPolicy)):
            name = getattr(policy_class, "__name__", repr(policy_class))
            raise invalid(f"it holds a {name} policy, so it was saved by another algorithm; load it with that class")
        missing = [key for key in ("observation_space", "action_space", "tree", *cls._saved_attributes) if key not in data]
        if missing:
            raise invalid(f"it lacks {missing} (saved by another sb3-hapi algorithm, or corrupted)")
        if data["tree"] is not None and not isinstance(data["tree"], DecompositionTree):
            raise invalid(f"its 'tree' is a {type(data['tree']).__name__}, not a DecompositionTree")
        if (data.get("hierarchy") is not None) != cls.hierarchical:
            kind = "hierarchical" if cls.hierarchical else "flat"
            raise invalid(f"it holds a {'flat' if cls.hierarchical else 'hierarchical'} model, not a {kind} one; load it "
                          "with the class that saved it (LSPI/KLSPI are flat, HLSPI/HKLSPI hierarchical)")
        return data


def _read_bytes(path: str | pathlib.Path | io.BufferedIOBase) -> bytes:
    """The bytes of a saved model; a path without the file tries ``path + ".zip"`` as SB3 does."""
    if not isinstance(path, str | pathlib.Path):
        return path.read()
    candidate = pathlib.Path(path)
    if not candidate.exists() and pathlib.Path(f"{path}.zip").exists():
        candidate = pathlib.Path(f"{path}.zip")
    if not candidate.exists():
        also = "" if str(path).endswith(".zip") else f" (nor at {path}.zip)"
        raise FileNotFoundError(f"no saved model at {path}{also}: pass the path given to save()")
    return candidate.read_bytes()


def _feature_condition(feature_map: FeatureMap, obs: np.ndarray) -> float:
    """Condition number of a dictionary's kernel matrix (kernel features) or of the feature Gram matrix on ``obs``."""
    if isinstance(feature_map, KernelFeatures):
        gram = gaussian_kernel(feature_map.centres, feature_map.centres, feature_map.widths)
    else:
        features = feature_map(obs[:: max(1, len(obs) // 2000)])
        gram = features.T @ features
    if gram.size == 0:
        return 1.0
    eigenvalues = np.linalg.eigvalsh(gram)
    top = float(eigenvalues[-1])
    return top / max(float(eigenvalues[0]), top * 1e-17) if top > 0 else float("inf")


def _make_env(env_id: str) -> gym.Env:
    """``gym.make`` with a helpful error for an unknown id."""
    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        if env_id in gym.envs.registry:
            raise
        close = difflib.get_close_matches(env_id, list(gym.envs.registry), n=3, cutoff=0.5)
        hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
        raise ValueError(f"unknown environment id {env_id!r}{hint}; pass env= a registered id or an environment instance") \
            from error

"""The SB3 off-policy algorithm shared by LSPI, KLSPI, HLSPI and HKLSPI.

SB3's ``OffPolicyAlgorithm`` runs the loop (``learn`` -> ``collect_rollouts`` -> ``train``); this class fills its hooks:
``_sample_action`` explores as section III-B-1 says, ``train`` re-solves the online API estimate that drives the
collection, and the final policy comes from :func:`sb3_hapi.core.pipeline.fit_goal_task` on the replay buffer.
"""

from __future__ import annotations

import io
import pathlib
import time
from collections.abc import Iterable
from contextlib import AbstractContextManager, nullcontext
from typing import Any, ClassVar, TypeVar

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import should_collect_more_steps
from stable_baselines3.common.vec_env import VecEnv
from threadpoolctl import threadpool_limits

from sb3_hapi._version import __version__
from sb3_hapi.arguments import (
    HIERARCHY_ARGUMENTS,
    check_sb3_argument,
    explicit_signature,
    hyperparameter_names,
    plain,
    saved_hyperparameters,
    validate,
)
from sb3_hapi.buffers import batch_from_buffer, check_batch, check_buffer_memory, newest_rows
from sb3_hapi.callbacks import (
    FitProgressBar,
    GoalEpisodeBudget,
    RefreshForSB3Tools,
    TrainingEndAfterFit,
    dispatch_tree_event,
    prepend_callbacks,
    walk_callbacks,
)
from sb3_hapi.collection import DEFAULT_STICKY_STEPS, CollectionConfig, OnlineCollection, StickyEpsilonGreedy
from sb3_hapi.core.config import HierarchyConfig, KernelConfig, SolverConfig, config_fields
from sb3_hapi.core.pipeline import SELECTION_HORIZON, FitResult, fit_goal_task, grow_tree
from sb3_hapi.core.solver import ApiSolver, FeatureSpec, SampleBatch
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.core.validation import check_integer, warn_at_caller
from sb3_hapi.env_util import (
    check_finite_step,
    check_spaces,
    check_vec_normalize,
    make_env,
    observation_bounds,
    observation_dim,
    outside_fraction,
    resolve_policy_and_env,
    unbounded_dims,
)
from sb3_hapi.logging_util import record_fit
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.save_util import atomic_write, check_same_spaces, model_path, read_model_bytes, saved_data
from sb3_hapi.vec_env import wrap_env

__all__ = ["ApiAlgorithm"]

SelfApiAlgorithm = TypeVar("SelfApiAlgorithm", bound="ApiAlgorithm")
DEFAULT_EPISODE_STEPS = 10_000  # step bound per collection episode when the env has no time limit


class ApiAlgorithm(OffPolicyAlgorithm):
    """Approximate policy iteration (flat or hierarchical) as an SB3 off-policy algorithm.

    Subclasses name their feature config (``feature_config``) and whether the final fit decomposes (``hierarchical``).
    Hyperparameters are keyword arguments checked by :meth:`validate_hyperparameters`, the one gate for the
    constructor, ``load(**kwargs)`` and rl-zoo3 YAML. ``learn()`` collects (SB3's loop), then fits the final tree;
    just before SB3's ``EvalCallback`` evaluates or ``CheckpointCallback`` saves during ``learn()``, the tree is
    refitted on the samples so far (:meth:`refresh_tree`), so they see the model ``learn()`` would return there.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"HAPIPolicy": HAPIPolicy, "MlpPolicy": HAPIPolicy}
    hierarchical: ClassVar[bool] = False
    feature_config: ClassVar[type]
    candidate_keys: ClassVar[tuple[str, ...]] = ("beta", "gamma")
    default_candidates: ClassVar[tuple[dict[str, float], ...]] = ({},)
    _saved_attributes: ClassVar[tuple[str, ...]] = ("ridge", "max_iterations", "collection_episodes")
    policy: HAPIPolicy
    # Hyperparameters, set from the checked configs (their defaults live there); HierarchyConfig is ``hierarchy``.
    ridge: float = SolverConfig.ridge
    max_iterations: int = SolverConfig.max_iterations
    tol: float = SolverConfig.tol
    bound_values: bool = SolverConfig.bound_values
    exploration_rate: float = CollectionConfig.exploration_rate
    sticky_steps: int | None = CollectionConfig.sticky_steps
    collection_episodes: int = CollectionConfig.collection_episodes
    goal_episodes: int | None = CollectionConfig.goal_episodes
    max_collection_steps: int = CollectionConfig.max_collection_steps
    collection_policy: str = CollectionConfig.collection_policy
    tree_refit_freq: int = CollectionConfig.tree_refit_freq
    resolve_growth: float = CollectionConfig.resolve_growth
    blas_threads: int | None = CollectionConfig.blas_threads
    hierarchy: HierarchyConfig

    def __init__(self, policy: str | type[HAPIPolicy] | GymEnv = "HAPIPolicy", env: GymEnv | str | None = None, *,
                 policy_kwargs: dict[str, Any] | None = None, tensorboard_log: str | None = None, verbose: int = 0,
                 seed: int | None = None, device: str = "auto", _init_setup_model: bool = True, **hyperparameters: Any):
        # Hyperparameters first: a bad value fails before an environment is built.
        values = self.validate_hyperparameters({**hyperparameters, "seed": seed, "verbose": verbose,
                                                "tensorboard_log": tensorboard_log, "device": device})
        seed, verbose, tensorboard_log, device = (values.pop(name) for name in ("seed", "verbose", "tensorboard_log",
                                                                                "device"))
        if policy_kwargs:
            raise ValueError(f"policy_kwargs {policy_kwargs!r} are not taken: HAPI's policy is the decomposition tree, "
                             "with no network; set the features with the algorithm's own arguments (kernel_widths, "
                             "degree, ...) and drop policy_kwargs")
        policy, env = resolve_policy_and_env(type(self).__name__, self.policy_aliases, policy, env)
        if env is not None:
            check_spaces(env.observation_space, env.action_space)
        super().__init__(policy, env, learning_rate=0.0, buffer_size=values["buffer_size"],  # type: ignore[arg-type]
                         learning_starts=values["learning_starts"], batch_size=1, gamma=values["gamma"],
                         train_freq=values["train_freq"], gradient_steps=1, tensorboard_log=tensorboard_log,
                         verbose=verbose, device=device, support_multi_env=True, seed=seed, sde_support=False)
        self.__dict__.update(values)
        self.tree: DecompositionTree | None = None
        self.selection_report: list[dict[str, Any]] | None = None
        self.last_fit: FitResult | None = None
        #: Wall time per stage in seconds, summed over ``learn``/``fit`` calls (a public timing hook for benchmarks).
        self.timings: dict[str, float] = {}
        #: What the last :meth:`save` recorded (a loaded model: what its file recorded): ``{"sb3_hapi": version,
        #: "hyperparameters": {name: value}}``; ``None`` before the first save.
        self.saved_by: dict[str, Any] | None = None
        self._callback: TrainingEndAfterFit | None = None  # learn()'s callbacks, while learn() runs
        self._progress_bar: FitProgressBar | None = None  # learn(progress_bar=True)'s bar, while learn() runs
        self._fitted_at: int | None = None  # num_timesteps of the last fit
        self._fit_was_quiet = False  # whether the last fit was refresh_tree()'s (no warnings or tree events)
        self._warned_wrap = False  # the full-buffer warning is given once
        if _init_setup_model:
            self._setup_model()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__ and hasattr(cls, "feature_config"):  # help() lists every hyperparameter
            cls.__init__.__signature__ = explicit_signature(  # type: ignore[attr-defined]
                cls.feature_config, cls.hierarchical, cls.default_candidates)

    @classmethod
    def validate_hyperparameters(cls, given: dict[str, Any], saved: dict[str, Any] | None = None) -> dict[str, Any]:
        """The checked attribute values for ``given`` (over ``saved`` ones): :func:`sb3_hapi.arguments.validate`."""
        return validate(cls, given, saved)

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        """SB3's wrapping (Monitor, a single-process VecEnv), with :class:`~sb3_hapi.vec_env.LeanDummyVecEnv`."""
        return OffPolicyAlgorithm._wrap_env(wrap_env(env, verbose, monitor_wrapper), verbose, monitor_wrapper)

    @property
    def hyperparameters(self) -> dict[str, Any]:
        """Every hyperparameter's value, by name (the hierarchy's fields too), as JSON-able data."""
        hierarchy = getattr(self, "hierarchy", None)
        return {name: plain(getattr(hierarchy if name in HIERARCHY_ARGUMENTS else self, name))
                for name in hyperparameter_names(type(self))}

    @property
    def obs_dim(self) -> int:
        """Dimension of the (flat) observations."""
        return observation_dim(self.observation_space)

    def _feature_spec(self, width_scale: float = 1.0) -> FeatureSpec:
        config = self.feature_config(**{name: getattr(self, name) for name in config_fields(self.feature_config)})
        low, high = observation_bounds(self.observation_space)
        if isinstance(config, KernelConfig):  # unbounded dimensions: widths from the data's range
            return config.feature_spec(low, high, width_scale, unbounded_dims(self.observation_space))
        return config.feature_spec(low, high, width_scale)  # type: ignore[no-any-return]

    def _solver(self, width_scale: float = 1.0) -> ApiSolver:
        """The API solver over the features with kernel widths scaled by ``width_scale``."""
        settings = SolverConfig(self.gamma, self.ridge, self.max_iterations, self.tol, self.bound_values)
        return settings.solver(self._feature_spec(width_scale), int(self.action_space.n))  # type: ignore[attr-defined]

    def _setup_model(self) -> None:
        if getattr(self, "observation_space", None) is None:
            raise ValueError(f"{type(self).__name__} needs an environment: pass env= (an instance or a registered id such "
                             f"as 'MountainCar-HAPI-v0'), or use {type(self).__name__}.load(path) for a saved model")
        check_spaces(self.observation_space, self.action_space)
        # before SB3 allocates the replay buffer: numpy's MemoryError would not say which argument asked for it
        check_buffer_memory(self.buffer_size, self.observation_space, self.action_space, self.n_envs)
        super()._setup_model()
        check_vec_normalize(self.env)
        self.solver = self._solver()
        # seed=None means a fresh run, as in SB3: exploration and the initial policies draw new entropy.
        fresh = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
        self._rng_seed = int(self.seed) if self.seed is not None else fresh
        self._fit_rng = np.random.default_rng([self._rng_seed, 1])
        sticky = self.sticky_steps if self.sticky_steps is not None else DEFAULT_STICKY_STEPS
        self._explore = StickyEpsilonGreedy(self.n_envs, int(self.action_space.n), self.exploration_rate,  # type: ignore
                                            sticky, np.random.default_rng([self._rng_seed, 2]))
        self._collector: OnlineCollection | None = None
        self._rows_seen = self._rows_added = 0
        self._fitted_at = self.num_timesteps
        self.policy.tree = self.tree

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_collector", "solver", "_explore", "last_fit", "_progress_bar"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy"], []

    def _blas_limit(self) -> AbstractContextManager[Any]:
        """Cap BLAS threads while fitting: the systems are small and extra threads only contend for cores."""
        if self.blas_threads is None:
            return nullcontext()
        return threadpool_limits(limits=self.blas_threads, user_api="blas")

    @property
    def collection_time(self) -> float:
        """Seconds spent stepping the env and choosing actions in ``learn()`` (``timings["collection_s"]``)."""
        return self.timings.get("collection_s", 0.0)

    @property
    def fit_time(self) -> float:
        """Seconds spent fitting: the online re-solves and the final fits (``online_s`` + ``fit_total_s``)."""
        return self.timings.get("online_s", 0.0) + self.timings.get("fit_total_s", 0.0)

    def _time(self, stage: str, seconds: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + seconds

    # ------------------------------------------------------------------ collection (SB3 hooks)
    def _greedy(self, obs: np.ndarray) -> np.ndarray:
        assert self._collector is not None
        tree = self._collector.acting_tree()
        assert tree is not None
        if len(tree) == 1:  # the online flat estimate: skip Algorithm 2's bookkeeping on this per-step path
            return tree.nodes[0].q_function.greedy(obs)
        return tree.predict(obs)

    def _sample_action(self, learning_starts: int, action_noise: ActionNoise | None = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """SB3's action hook: sticky epsilon-greedy on the online estimate (uniform before the first solve)."""
        assert self._last_obs is not None
        acting = self._collector is not None and self._collector.acting_tree() is not None
        acting = acting and self.num_timesteps >= learning_starts
        actions = self._explore(np.asarray(self._last_obs), self._greedy if acting else None)
        return actions, actions

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, train_freq: TrainFreq,  # type: ignore[override]
                         replay_buffer: ReplayBuffer, action_noise: ActionNoise | None = None, learning_starts: int = 0,
                         log_interval: int | None = None) -> RolloutReturn:
        """SB3's collection loop (``OffPolicyAlgorithm.collect_rollouts`` of stable-baselines3 2.9.2, line by line), with
        the callbacks at the end of each step instead of right after ``env.step``.

        SB3 stores after ``callback.on_step()``, so a callback that stops training (the episode budget's
        :class:`~sb3_hapi.callbacks.GoalEpisodeBudget`) would drop the last transition, the goal that ends the run,
        and not count its episode.
        Beside SB3's body: the step's observations and rewards are checked (:func:`~sb3_hapi.env_util.check_finite_step`),
        an env's held exploratory action ends with its episode (SB3 resets that env's action noise), and the loop's
        time is recorded (``timings["collection_s"]``). SDE and action noise do not apply (discrete actions).
        """
        start = time.perf_counter()
        self.policy.set_training_mode(False)
        num_collected_steps, num_collected_episodes = 0, 0
        assert isinstance(env, VecEnv), "You must pass a VecEnv"
        assert train_freq.frequency > 0, "Should at least collect one step or episode."
        if env.num_envs > 1:
            assert train_freq.unit == TrainFrequencyUnit.STEP, "You must use only one env when doing episodic training."
        callback.on_rollout_start()
        try:
            while should_collect_more_steps(train_freq, num_collected_steps, num_collected_episodes):
                actions, buffer_actions = self._sample_action(learning_starts, action_noise, env.num_envs)
                new_obs, rewards, dones, infos = env.step(actions)
                check_finite_step(new_obs, rewards, infos, f"step {self.num_timesteps // env.num_envs + 1}",
                                  self._episode_num + 1, env)
                self.num_timesteps += env.num_envs
                num_collected_steps += 1
                # (SB3 runs the callbacks here; they run at the end of the step instead.)
                self._update_info_buffer(infos, dones)
                self._store_transition(replay_buffer, buffer_actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]
                self._rows_added += 1
                self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
                self._on_step()
                for idx, done in enumerate(dones):
                    if done:
                        num_collected_episodes += 1
                        self._episode_num += 1
                        self._explore.reset(idx)  # SB3: action_noise.reset(indices=[idx])
                        if log_interval is not None and self._episode_num % log_interval == 0:
                            self.dump_logs()
                callback.update_locals(locals())
                if not callback.on_step():
                    return RolloutReturn(num_collected_steps * env.num_envs, num_collected_episodes,
                                         continue_training=False)
        finally:
            self._time("collection_s", time.perf_counter() - start)
        callback.on_rollout_end()
        return RolloutReturn(num_collected_steps * env.num_envs, num_collected_episodes, continue_training=True)

    def _new_samples(self) -> SampleBatch | None:
        """Transitions stored since the last call; when the buffer wrapped, only those it still holds (no duplicates)."""
        assert self.replay_buffer is not None
        if self._rows_added > self.replay_buffer.buffer_size and not self._warned_wrap:
            self._warned_wrap = True
            # SB3 splits buffer_size over the envs: its buffer_size is the steps per env
            per_env = f", {self.replay_buffer.buffer_size} steps of each of the {self.n_envs} envs" if self.n_envs > 1 else ""
            self._warn(f"the replay buffer (buffer_size={self.buffer_size}{per_env}) is full and overwrites its oldest "
                       f"samples: the final fit will see only the last {self.replay_buffer.buffer_size * self.n_envs} "
                       "transitions of those collected. Raise buffer_size to keep every sample")
        new, self._rows_seen = newest_rows(self.replay_buffer, self._rows_added - self._rows_seen), self._rows_added
        return new

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """Add the new samples to the online API estimate and re-solve it when due; it drives the next collection steps."""
        start = time.perf_counter()
        if self._collector is None:
            refit = None
            if self.collection_policy == "tree" and self.hierarchical:
                def refit(batch: SampleBatch) -> DecompositionTree:
                    return grow_tree(batch, self.solver, self._fit_rng, self.hierarchy, self.hierarchy.beta)
            self._collector = OnlineCollection(self.solver, np.random.default_rng([self._rng_seed, 3]), self.resolve_growth,
                                               refit, self.tree_refit_freq)
        for key, value in self._collector.update(self._new_samples(), self.num_timesteps).items():
            self.logger.record(key, value)
        self._time("online_s", time.perf_counter() - start)

    # ------------------------------------------------------------------ fitting
    def _horizon(self) -> int:
        """Step bound of one episode: the env's time limit, else ``DEFAULT_EPISODE_STEPS``."""
        try:
            spec = self.env.get_attr("spec")[0] if self.env is not None else None
            steps = spec.max_episode_steps if spec is not None else None
        except (AttributeError, IndexError):
            steps = None
        return int(steps or DEFAULT_EPISODE_STEPS)

    def _fit(self, batch: SampleBatch, callback: BaseCallback | None, *, flat_fallback: bool,
             quiet: bool = False) -> DecompositionTree:
        """Fit the final tree on ``batch`` (the pipeline), warn and log what it reports, and act with it."""
        check_batch(batch, self.observation_space, int(self.action_space.n))  # type: ignore[attr-defined]
        far, excess = outside_fraction(batch.obs, self.observation_space)
        # A refit for an evaluation draws from its own generator, so the final tree is the same with or without them.
        rng = np.random.default_rng([self._rng_seed, 5, self.num_timesteps]) if quiet else self._fit_rng
        bar = self._progress_bar
        progress = self._fit_progress if self.verbose >= 1 or bar is not None else None
        if bar is not None and not quiet:
            bar.start_fit(len(batch))
        with self._blas_limit():
            result = fit_goal_task(batch, self.solver, self.hierarchy, rng, width_solver=self._solver,
                                   seed=self._rng_seed, horizon=min(self._horizon(), SELECTION_HORIZON),
                                   on_node=lambda node: dispatch_tree_event(callback, node=node),
                                   flat_fallback=flat_fallback, progress=progress)
        if far > 0.01:  # far-off observations make every feature ~0, which the value warnings would blame on rewards
            messages = [f"{far:.0%} of the observations lie far outside the observation space {self.observation_space} "
                        f"(up to {excess:.3g} ranges beyond its bounds): the features, built for that space, are ~0 "
                        "there, so the fitted policy is nearly constant. Rescale the observations with a gymnasium "
                        "wrapper, or give the env an observation space that covers them",
                        *[w.message for w in result.warnings if w.kind != "no_split_value"]]
        else:
            messages = [w.message for w in result.warnings]
        for message in messages if not quiet else []:
            self._warn(message)
        for note in result.notes:
            self._ensure_logger().warn(note)
        self.last_fit, self.selection_report, self.tree = result, result.selection_report, result.tree
        self.policy.tree = result.tree
        self._fitted_at, self._fit_was_quiet = self.num_timesteps, quiet
        for stage, seconds in result.timings.items():
            self._time(f"fit_{stage}", seconds)
        if bar is not None and quiet:  # an evaluation's refit during collection: back to collecting
            bar.describe("collecting")
        elif bar is not None:
            bar.describe(f"fitted: {len(result.tree)} nodes (stopped: {result.tree.stop_reason or 'flat'}) in "
                         f"{result.timings.get('total_s', 0.0):.1f} s")
        dispatch_tree_event(callback, tree=result.tree)
        record_fit(self._ensure_logger(), result, len(batch), self.timings)
        self._ensure_logger().dump(step=self.num_timesteps)
        return result.tree

    def refresh_tree(self) -> None:
        """Refit the tree on the samples collected so far, when some arrived since the last fit: the model ``learn()``
        would return at this step. ``learn()`` calls it just before SB3's ``EvalCallback`` evaluates and
        ``CheckpointCallback`` saves; call it from a callback of your own that evaluates or saves the model.

        The refit warns nothing, reports no tree events (those belong to the final fit) and draws from its own
        generator, so the final tree is the same with or without such refits. A tree fitted before the first goal is
        a single flat node.
        """
        if self._fitted_at is None or self.num_timesteps > self._fitted_at:
            self._fit_buffer(final=False)

    def _final_fit(self) -> None:
        """The final fit of ``learn()``: the tree on the whole replay buffer, with its warnings and tree events (unless
        the last fit was already the final one on these samples)."""
        if self._fitted_at is None or self.num_timesteps > self._fitted_at or self._fit_was_quiet:
            self._fit_buffer(final=True)

    def _fit_buffer(self, final: bool) -> None:
        if self.replay_buffer is not None and (self.replay_buffer.full or self.replay_buffer.pos > 0):
            self._fit(batch_from_buffer(self.replay_buffer), self._callback if final else None, flat_fallback=True,
                      quiet=not final)

    def fit_batch(self, batch: SampleBatch, callback: BaseCallback | None = None) -> DecompositionTree:
        """Fit the final policy on ``batch``: the decomposition (HLSPI/HKLSPI) or one flat API (LSPI/KLSPI).

        Raises a ValueError when HAPI cannot decompose ``batch`` (no terminal transition and
        ``terminal_reward="auto"``); :meth:`learn` falls back to a flat fit instead.
        """
        return self._fit(batch, callback, flat_fallback=False)

    def fit(self: SelfApiAlgorithm, replay_buffer: ReplayBuffer, callback: BaseCallback | None = None) -> SelfApiAlgorithm:
        """Fit from an existing SB3 replay buffer without collecting (the paper's fixed-sample protocol)."""
        self.fit_batch(batch_from_buffer(replay_buffer), callback)
        return self

    def _fit_progress(self, message: str, *, passing: bool = False) -> None:
        """A stage of a long fit: the progress bar's description (``progress_bar=True``) and, at ``verbose >= 1``, a
        line per stage (the nodes grown, ``passing``, only on the bar)."""
        if self._progress_bar is not None:
            self._progress_bar.describe(f"fit: {message}")
        if self.verbose >= 1 and not passing:
            try:
                from tqdm import tqdm
            except ImportError:  # tqdm comes with SB3's progress-bar extra
                print(f"[hapi fit] {message}", flush=True)
            else:
                tqdm.write(f"[hapi fit] {message}")

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's callback set-up, with :class:`~sb3_hapi.callbacks.FitProgressBar` as the progress bar (it also covers
        the final fit) and every ``on_training_end`` after the final fit (:class:`~sb3_hapi.callbacks.TrainingEndAfterFit`)."""
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        self._progress_bar = FitProgressBar() if progress_bar else None
        self._callback = TrainingEndAfterFit([callback, *([self._progress_bar] if self._progress_bar else [])])
        for own in walk_callbacks(callback):
            if isinstance(own, RefreshForSB3Tools):
                own.set_tools(callback)
        self._callback.init_callback(self)
        return self._callback

    def _ensure_logger(self) -> Logger:
        if getattr(self, "_logger", None) is None:  # SB3 creates its logger in learn()
            self.set_logger(configure(None, ["stdout"] if self.verbose >= 1 else []))
        return self.logger

    def _warn(self, message: str) -> None:
        """A :class:`HAPIWarning` and the same line in the SB3 logger."""
        warn_at_caller(message)  # at the user's learn()/fit() line, not inside SB3's loop
        self._ensure_logger().warn(message)

    # ------------------------------------------------------------------ learn, predict, save, load
    def learn(self: SelfApiAlgorithm, total_timesteps: int | None = None, callback: MaybeCallback = None,  # type: ignore
              log_interval: int = 4, tb_log_name: str = "run", reset_num_timesteps: bool = True,
              progress_bar: bool = False) -> SelfApiAlgorithm:
        """Collect samples adaptively (SB3's loop), then fit the final policy on the whole buffer; the HAPI callbacks
        get the final tree (``on_tree``) and then every callback its ``on_training_end``.

        :param total_timesteps: environment steps to collect; ``None`` (default) collects ``collection_episodes``
            episodes per environment (the paper's N, 10), and more until ``goal_episodes`` of them reached the goal,
            for at most ``max_collection_steps`` steps (30,000). A warning says when the goal was reached too rarely.
        """
        if self.env is None:
            raise ValueError(f"this model has no environment: pass env= when loading it ({type(self).__name__}.load(path, "
                             "env=env)), set one with model.set_env(env), or call fit(replay_buffer) to fit without "
                             "collecting")
        check_vec_normalize(self.env)
        own: list[BaseCallback] = [RefreshForSB3Tools()]
        goal_episodes = self.collection_episodes if self.goal_episodes is None else self.goal_episodes
        if total_timesteps is None:  # goal_episodes=0: exactly collection_episodes episodes, however long
            total_timesteps = self.max_collection_steps if goal_episodes else \
                self.collection_episodes * self._horizon() * self.n_envs
            budget = GoalEpisodeBudget(self.collection_episodes, goal_episodes, f"max_collection_steps={total_timesteps}")
        else:  # every one of the user's steps is collected, the goal episodes only counted
            total_timesteps = check_integer("total_timesteps", total_timesteps, hint="pass a number of environment steps, "
                                            "or None (the default) to collect collection_episodes episodes")
            budget = GoalEpisodeBudget(None, goal_episodes, f"total_timesteps={total_timesteps}")
        own.append(budget)
        if reset_num_timesteps:
            self._collector = None
            self._rows_seen = self._rows_added = 0
        try:
            with self._blas_limit():
                # SB3's loop collects (our callbacks first: the refresh before SB3 tools, the episode budget) ...
                super().learn(total_timesteps, prepend_callbacks(own, callback), log_interval, tb_log_name,
                              reset_num_timesteps, progress_bar)
                self._final_fit()  # ... then Algorithm 1 (or a flat fit) on the whole buffer: on_tree reports it ...
            assert self._callback is not None
            self._callback.end_training()  # ... and then the callbacks' on_training_end
        except KeyboardInterrupt:
            # The tree (and so predict/save) is the last one fitted, or else the last online estimate; the online
            # state may be half-updated by the interrupted solve, so a later learn() rebuilds it from the replay buffer.
            if self.tree is None and self._collector is not None and self._collector.estimate is not None:
                self.tree = self.policy.tree = self._collector.estimate
            self._collector = None
            raise
        finally:
            self._callback, self._progress_bar = None, None
        if (shortfall := budget.shortfall()) is not None:
            self._warn(shortfall)
        return self

    def _setup_learn(self, total_timesteps: int, callback: MaybeCallback = None, reset_num_timesteps: bool = True,
                     tb_log_name: str = "run", progress_bar: bool = False) -> tuple[int, BaseCallback]:
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if self._last_obs is not None and not isinstance(self._last_obs, dict):
            check_finite_step(self._last_obs, np.zeros(self.n_envs), [{}] * self.n_envs, "reset", self._episode_num + 1)
        return result

    def predict(self, observation: np.ndarray | dict[str, np.ndarray], state: tuple[np.ndarray, ...] | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` with the current tree (during ``learn()``: the last one fitted, see :meth:`refresh_tree`)."""
        return super().predict(observation, state, episode_start, deterministic)

    def save(self, path: str | pathlib.Path | io.BufferedIOBase, exclude: Iterable[str] | None = None,
             include: Iterable[str] | None = None) -> None:
        """Save atomically (a crash leaves any previous file intact), with the current tree."""
        callback, self._callback = self._callback, None  # callbacks are not saved
        saved_by, self.saved_by = self.saved_by, {"sb3_hapi": __version__, "hyperparameters": self.hyperparameters}
        try:
            if isinstance(path, io.BufferedIOBase):
                super().save(path, exclude, include)
            else:
                atomic_write(model_path(path), lambda handle: super(ApiAlgorithm, self).save(handle, exclude, include))
        except BaseException:
            self.saved_by = saved_by
            raise
        finally:
            self._callback = callback

    @classmethod
    def load(cls: type[SelfApiAlgorithm], path: str | pathlib.Path | io.BufferedIOBase,  # type: ignore[override]
             env: GymEnv | str | None = None, device: str = "auto", custom_objects: dict[str, Any] | None = None,
             print_system_info: bool = False, force_reset: bool = True, **kwargs: Any) -> SelfApiAlgorithm:
        """Load a model saved by :meth:`save` (``env`` may be omitted to only predict).

        Hyperparameters in ``kwargs`` pass the same checks as in the constructor, and so do the values the file holds
        (those not replaced by ``kwargs``). Raises a ValueError when ``path`` is not a valid saved model of this class,
        holds a value that fails its check, or when ``env``'s spaces differ from the saved ones. Warns (a
        :class:`HAPIWarning`) when the model was saved by another sb3-hapi version, naming the hyperparameters it did
        not save (they take today's defaults).
        """
        raw = read_model_bytes(path)
        data = saved_data(raw, path, cls, cls._saved_attributes, cls.hierarchical, custom_objects)
        changed = cls.validate_hyperparameters(kwargs, data) if kwargs else {}
        device = check_sb3_argument("device", device)
        values, missing = saved_hyperparameters(cls, data)
        cls._check_saved_values(path, {name: value for name, value in values.items() if name not in kwargs},
                                data.get("hierarchy") if not set(kwargs) & set(HIERARCHY_ARGUMENTS) else None)
        version_note = cls._version_note(path, data.get("saved_by"), [name for name in missing if name not in kwargs])
        if version_note is not None:
            warn_at_caller(version_note)
        if env is not None:
            env = cls._wrap_env(make_env(env) if isinstance(env, str) else env, data.get("verbose", 0))
            check_same_spaces(data, env, path)
        return super().load(io.BytesIO(raw), env=env, device=device, custom_objects=custom_objects,  # type: ignore
                            print_system_info=print_system_info, force_reset=force_reset, **changed)

    @classmethod
    def _check_saved_values(cls, path: Any, values: dict[str, Any], hierarchy: HierarchyConfig | None) -> None:
        """Raise a ValueError when a value the file holds fails the constructor's check (the file was edited)."""
        saved = {**values, **({name: vars(hierarchy)[name] for name in HIERARCHY_ARGUMENTS if name in vars(hierarchy)}
                              if hierarchy is not None else {})}
        for name, value in saved.items():
            try:
                if name in HIERARCHY_ARGUMENTS:
                    assert hierarchy is not None
                    hierarchy.replace(**{name: value})  # unpickling skipped the config's checks
                else:
                    cls.validate_hyperparameters({name: value}, {"hierarchy": None})
            except (TypeError, ValueError) as error:
                raise ValueError(f"the model in {path} holds {name}={value!r}, which fails its check: {error}. The file "
                                 f"was edited or corrupted: pass a valid value when loading, {cls.__name__}.load(path, "
                                 f"{name}=...)") from error

    @classmethod
    def _version_note(cls, path: Any, saved_by: Any, missing: list[str]) -> str | None:
        """The warning for a model saved by another sb3-hapi version or lacking hyperparameters, or ``None``."""
        version = saved_by.get("sb3_hapi") if isinstance(saved_by, dict) else None
        if version == __version__ and not missing:
            return None
        recorded = saved_by.get("hyperparameters") if isinstance(saved_by, dict) else None
        dropped = sorted(set(recorded or ()) - set(hyperparameter_names(cls)))
        origin = (f"was saved by sb3-hapi {version}" if version is not None else
                  "records no sb3-hapi version (saved before versions were recorded)")
        defaults = validate(cls, {})
        hierarchy = defaults["hierarchy"]
        parts = [f"the model in {path} {origin}; this is sb3-hapi {__version__}"]
        if missing:
            listed = ", ".join(f"{name}={plain(getattr(hierarchy, name) if name in HIERARCHY_ARGUMENTS else defaults[name])!r}"
                               for name in missing)
            parts.append(f"it saved no value for {len(missing)} hyperparameter(s), which take today's defaults: {listed}. "
                         f"Pass the values it was trained with to {cls.__name__}.load(path, ...) to keep them, and save "
                         "it again to record them")
        else:
            parts.append("every hyperparameter it uses was saved and keeps its saved value")
        if dropped:
            parts.append(f"it records {', '.join(dropped)}, which this version no longer has (ignored)")
        return "; ".join(parts)

"""The SB3 off-policy algorithm shared by LSPI, KLSPI, HLSPI and HKLSPI.

SB3's ``OffPolicyAlgorithm`` runs the loop (``learn`` -> ``collect_rollouts`` -> ``train``); this class fills its hooks:
``_sample_action`` explores as section III-B-1 says, ``train`` re-solves the online API estimate that drives the
collection, and the final policy comes from :func:`sb3_hapi.core.pipeline.fit_goal_task` on the replay buffer.
"""

from __future__ import annotations

import io
import pathlib
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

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
from sb3_hapi.buffers import batch_from_buffer, check_batch, check_buffer_memory
from sb3_hapi.callbacks import (
    FitProgressBar,
    GoalEpisodeBudget,
    RefreshForSB3Tools,
    TrainingEndAfterFit,
    dispatch_tree_event,
    fit_progress_reporter,
    prepend_callbacks,
    walk_callbacks,
)
from sb3_hapi.collection import DEFAULT_STICKY_STEPS, CollectionConfig, OnlineCollection, StickyEpsilonGreedy
from sb3_hapi.core import streams
from sb3_hapi.core.config import HierarchyConfig, KernelConfig, SolverConfig, config_fields
from sb3_hapi.core.pipeline import SELECTION_HORIZON, fit_goal_task
from sb3_hapi.core.solver import FeatureSpec, PolicyIterationSolver, SampleBatch
from sb3_hapi.core.stages import FitResult
from sb3_hapi.core.tree import DecompositionTree
from sb3_hapi.core.validation import check_integer, warn_at_caller
from sb3_hapi.env_util import (
    check_finite_step,
    check_spaces,
    check_vec_normalize,
    far_observations_warning,
    make_env,
    observation_bounds,
    observation_dim,
    outside_fraction,
    resolve_policy_and_env,
    unbounded_dims,
)
from sb3_hapi.logging_util import record_fit
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.rollouts import DEFAULT_EPISODE_STEPS, CollectingAlgorithm
from sb3_hapi.save_util import (
    atomic_write,
    check_same_spaces,
    check_saved_values,
    model_path,
    read_model_bytes,
    saved_data,
    saved_version_note,
)
from sb3_hapi.vec_env import wrap_env

__all__ = ["DEFAULT_EPISODE_STEPS", "PolicyIterationAlgorithm"]

SelfPolicyIterationAlgorithm = TypeVar("SelfPolicyIterationAlgorithm", bound="PolicyIterationAlgorithm")


class PolicyIterationAlgorithm(CollectingAlgorithm):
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
    success_streak: int = CollectionConfig.success_streak
    max_collection_steps: int = CollectionConfig.max_collection_steps
    collection_policy: str = CollectionConfig.collection_policy
    tree_refit_freq: int = CollectionConfig.tree_refit_freq
    resolve_growth: float = CollectionConfig.resolve_growth
    resolve_iterations: int | None = CollectionConfig.resolve_iterations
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
        hierarchy = self.hierarchy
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
            return config.feature_spec(low, high, width_scale, unbounded_dims(self.observation_space),
                                       int(self.action_space.n))  # type: ignore[attr-defined]
        return config.feature_spec(low, high, width_scale)  # type: ignore[no-any-return]

    def _solver(self, width_scale: float = 1.0) -> PolicyIterationSolver:
        """The API solver over the features with kernel widths scaled by ``width_scale``."""
        settings = SolverConfig(self.gamma, self.ridge, self.max_iterations, self.tol, self.bound_values)
        return settings.solver(self._feature_spec(width_scale), int(self.action_space.n))  # type: ignore[attr-defined]

    def _setup_model(self) -> None:
        if getattr(self, "observation_space", None) is None:  # SB3 sets it only when an env was given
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
        self._fit_rng = streams.final_fit(self._rng_seed)
        sticky = self.sticky_steps if self.sticky_steps is not None else DEFAULT_STICKY_STEPS
        self._explore = StickyEpsilonGreedy(self.n_envs, int(self.action_space.n), self.exploration_rate,  # type: ignore
                                            sticky, streams.exploration(self._rng_seed))
        self._collector: OnlineCollection | None = None
        self._rows_seen = self._rows_added = 0
        self._fitted_at = self.num_timesteps
        self.policy.tree = self.tree

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_collector", "solver", "_explore", "last_fit", "_progress_bar"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy"], []

    # ------------------------------------------------------------------ fitting
    def _fit(self, batch: SampleBatch, callback: BaseCallback | None, *, flat_fallback: bool,
             quiet: bool = False) -> DecompositionTree:
        """Fit the final tree on ``batch`` (the pipeline), warn and log what it reports, and act with it."""
        check_batch(batch, self.observation_space, int(self.action_space.n))  # type: ignore[attr-defined]
        far, excess = outside_fraction(batch.obs, self.observation_space)
        # A refit for an evaluation draws from its own generator, so the final tree is the same with or without them.
        rng = streams.refresh(self._rng_seed, self.num_timesteps) if quiet else self._fit_rng
        bar = self._progress_bar
        progress = fit_progress_reporter(bar, self.verbose)
        if bar is not None and not quiet:
            bar.start_fit(len(batch))
        with self._blas_limit():
            result = fit_goal_task(batch, self.solver, self.hierarchy, rng, width_solver=self._solver,
                                   seed=self._rng_seed, horizon=min(self._horizon(), SELECTION_HORIZON),
                                   on_node=lambda node: dispatch_tree_event(callback, node=node),
                                   flat_fallback=flat_fallback, progress=progress)
        messages = [w.message for w in result.warnings]
        if far > 0.01:  # far-off observations make every feature ~0, which the value warnings would blame on rewards
            messages = [far_observations_warning(far, excess, self.observation_space),
                        *[w.message for w in result.warnings if w.kind != "no_split_value"]]
        for message in messages if not quiet else []:
            self._warn(message)
        for note in result.notes:
            self._ensure_logger().warn(note)
        self.last_fit, self.selection_report, self.tree = result, result.selection_report, result.tree
        self.policy.tree = result.tree
        self._fitted_at, self._fit_was_quiet = self.num_timesteps, quiet
        for stage, seconds in result.timings.items():
            self._time(f"fit_{stage}", seconds)
        if bar is not None:
            bar.end_fit(result, quiet)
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

    def fit(self: SelfPolicyIterationAlgorithm, replay_buffer: ReplayBuffer,
            callback: BaseCallback | None = None) -> SelfPolicyIterationAlgorithm:
        """Fit from an existing SB3 replay buffer without collecting (the paper's fixed-sample protocol)."""
        self.fit_batch(batch_from_buffer(replay_buffer), callback)
        return self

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

    # ------------------------------------------------------------------ learn, predict, save, load
    def learn(self: SelfPolicyIterationAlgorithm, total_timesteps: int | None = None, callback: MaybeCallback = None,  # type: ignore
              log_interval: int = 4, tb_log_name: str = "run", reset_num_timesteps: bool = True,
              progress_bar: bool = False) -> SelfPolicyIterationAlgorithm:
        """Collect samples adaptively (SB3's loop), then fit the final policy on the whole buffer; the HAPI callbacks
        get the final tree (``on_tree``) and then every callback its ``on_training_end``.

        :param total_timesteps: environment steps to collect; ``None`` (default) collects ``collection_episodes``
            episodes per environment, and more until ``goal_episodes`` of them reached the goal and then
            ``success_streak`` greedy probes in a row reached it, for at most ``max_collection_steps`` steps. A
            warning says when the goal was reached too rarely.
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
            budget = GoalEpisodeBudget(self.collection_episodes, goal_episodes, f"max_collection_steps={total_timesteps}",
                                       streak=self.success_streak if goal_episodes else 0)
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
                atomic_write(model_path(path),
                             lambda handle: super(PolicyIterationAlgorithm, self).save(handle, exclude, include))
        except BaseException:
            self.saved_by = saved_by
            raise
        finally:
            self._callback = callback

    @classmethod
    def load(cls: type[SelfPolicyIterationAlgorithm], path: str | pathlib.Path | io.BufferedIOBase,  # type: ignore[override]
             env: GymEnv | str | None = None, device: str = "auto", custom_objects: dict[str, Any] | None = None,
             print_system_info: bool = False, force_reset: bool = True, **kwargs: Any) -> SelfPolicyIterationAlgorithm:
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
        check_saved_values(cls, path, {name: value for name, value in values.items() if name not in kwargs},
                           data.get("hierarchy") if not set(kwargs) & set(HIERARCHY_ARGUMENTS) else None)
        version_note = saved_version_note(cls, path, data.get("saved_by"), [n for n in missing if n not in kwargs])
        if version_note is not None:
            warn_at_caller(version_note)
        if env is not None:
            env = cls._wrap_env(make_env(env) if isinstance(env, str) else env, data.get("verbose", 0))
            check_same_spaces(data, env, path)
        return super().load(io.BytesIO(raw), env=env, device=device, custom_objects=custom_objects,  # type: ignore
                            print_system_info=print_system_info, force_reset=force_reset, **changed)

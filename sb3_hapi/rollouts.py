"""SB3's collection hooks for the HAPI algorithms: the off-policy loop's actions, steps and online re-solves.

``OffPolicyAlgorithm.learn`` alternates ``collect_rollouts`` and ``train``; :class:`CollectingAlgorithm` fills them
as section III-B-1 says: sticky epsilon-greedy actions on the online API estimate (``_sample_action``), each step
stored before the callbacks run (``collect_rollouts``), and the estimate re-solved on the new samples (``train``).
"""

from __future__ import annotations

import time
from contextlib import AbstractContextManager, nullcontext
from typing import Any, ClassVar

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import should_collect_more_steps
from stable_baselines3.common.vec_env import VecEnv
from threadpoolctl import threadpool_limits

from sb3_hapi.buffers import newest_rows
from sb3_hapi.collection import OnlineCollection, StickyEpsilonGreedy
from sb3_hapi.core import streams
from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.solver import PolicyIterationSolver, SampleBatch
from sb3_hapi.core.tree import DecompositionTree, decompose
from sb3_hapi.core.validation import warn_at_caller
from sb3_hapi.env_util import check_finite_step

__all__ = ["DEFAULT_EPISODE_STEPS", "CollectingAlgorithm"]

DEFAULT_EPISODE_STEPS = 10_000  # step bound per collection episode when the env has no time limit


class CollectingAlgorithm(OffPolicyAlgorithm):
    """The collection half of :class:`~sb3_hapi.base.PolicyIterationAlgorithm`: SB3's hooks, the timings and the warnings."""

    solver: PolicyIterationSolver
    hierarchy: HierarchyConfig | None
    hierarchical: ClassVar[bool]
    collection_policy: str
    tree_refit_freq: int
    resolve_growth: float
    resolve_iterations: int | None
    buffer_size: int
    timings: dict[str, float]
    _explore: StickyEpsilonGreedy
    _collector: OnlineCollection | None
    _fit_rng: np.random.Generator
    _rng_seed: int
    _rows_seen: int
    _rows_added: int
    _warned_wrap: bool
    blas_threads: int | None

    def _blas_limit(self) -> AbstractContextManager[Any]:
        """Cap BLAS threads while fitting: the systems are small and extra threads only contend for cores."""
        if self.blas_threads is None:
            return nullcontext()
        return threadpool_limits(limits=self.blas_threads, user_api="blas")

    @property
    def exploration(self) -> StickyEpsilonGreedy:
        """The rule that picks the collection actions (sticky epsilon-greedy); its ``greedy_only`` flags make an env's
        current episode a greedy probe (:class:`~sb3_hapi.callbacks.GoalEpisodeBudget`)."""
        return self._explore

    @property
    def collection_time(self) -> float:
        """Seconds spent stepping the env and choosing actions in ``learn()`` (``timings["collection_s"]``)."""
        return self.timings.get("collection_s", 0.0)

    @property
    def fit_time(self) -> float:
        """Seconds spent fitting: the online re-solves and the final fits (``online_s`` + ``fit_total_s``)."""
        return self.timings.get("online_s", 0.0) + self.timings.get("fit_total_s", 0.0)

    def _horizon(self) -> int:
        """Step bound of one episode: the env's time limit, else ``DEFAULT_EPISODE_STEPS``."""
        try:
            spec = self.env.get_attr("spec")[0] if self.env is not None else None
            steps = spec.max_episode_steps if spec is not None else None
        except (AttributeError, IndexError):
            steps = None
        return int(steps or DEFAULT_EPISODE_STEPS)

    def _time(self, stage: str, seconds: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + seconds

    def _ensure_logger(self) -> Logger:
        if getattr(self, "_logger", None) is None:  # SB3 creates its logger in learn()
            self.set_logger(configure(None, ["stdout"] if self.verbose >= 1 else []))
        return self.logger

    def _warn(self, message: str) -> None:
        """A :class:`HAPIWarning` and the same line in the SB3 logger."""
        warn_at_caller(message)  # at the user's learn()/fit() line, not inside SB3's loop
        self._ensure_logger().warn(message)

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
                    assert self.hierarchy is not None
                    return decompose(batch, self.solver, self._fit_rng, self.hierarchy)
            self._collector = OnlineCollection(self.solver, streams.online(self._rng_seed), self.resolve_growth,
                                               refit, self.tree_refit_freq, self.resolve_iterations)
        for key, value in self._collector.update(self._new_samples(), self.num_timesteps).items():
            self.logger.record(key, value)
        self._time("online_s", time.perf_counter() - start)

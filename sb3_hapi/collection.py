"""Sample collection of section III-B-1: the collection settings and the (sticky) epsilon-greedy exploration."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sb3_hapi.core.config import hyperparameter
from sb3_hapi.core.goal import goal_reward_from, with_goal_reward
from sb3_hapi.core.online import OnlinePolicyIteration
from sb3_hapi.core.solver import PolicyIterationSolver, SampleBatch
from sb3_hapi.core.tree import DecompositionTree, flat_tree
from sb3_hapi.core.validation import check_choice, check_integer, check_real

__all__ = ["DEFAULT_STICKY_STEPS", "CollectionConfig", "OnlineCollection", "StickyEpsilonGreedy"]

#: Mean number of steps a random exploratory action is held.
DEFAULT_STICKY_STEPS = 10


def _set(config: object, name: str, value: object) -> None:
    object.__setattr__(config, name, value)


@dataclass(frozen=True)
class CollectionConfig:
    """How ``learn()`` collects: exploration, budget, the online re-solve schedule, buffer and BLAS threads."""

    exploration_rate: float = hyperparameter(0.1, "Eta, the probability of a random action (the paper: 0.1).")
    sticky_steps: int | None = hyperparameter(DEFAULT_STICKY_STEPS, """A random exploratory action is held for this
        many steps (``None``: :data:`~sb3_hapi.collection.DEFAULT_STICKY_STEPS`). Until the samples can rank
        policies, every action is a held random one, held for a geometric number of steps with this mean: short and
        long holds mix, which finds far goals in few steps on tasks of very different structure. ``1`` gives the
        paper's plain epsilon-greedy.""")
    collection_episodes: int = hyperparameter(25, """Episodes that ``learn()`` collects (per environment of a VecEnv)
        when no ``total_timesteps`` is given (the paper's N).""")
    goal_episodes: int | None = hyperparameter(None, """``learn()`` without ``total_timesteps`` goes on collecting
        until this many episodes (per environment) reached the goal, so that a task whose first episodes miss the goal
        still gets samples that can rank policies. ``None``: as many as ``collection_episodes``; ``0`` collects exactly
        ``collection_episodes`` episodes (the paper's protocol).""")
    success_streak: int = hyperparameter(10, """``learn()`` without ``total_timesteps`` also goes on collecting until
        this many greedy episodes in a row (all environments together) reached the goal, so that it stops once the
        policy reaches the goal reliably from the env's starts, not at its first goals. Once ``collection_episodes``
        and ``goal_episodes`` are met, and if at least half of the last ``collection_episodes`` episodes reached the
        goal (else collection stops there), every other episode of each env is such a probe, run without exploration
        (its samples are kept); the probes add at most as many steps as were collected before them. ``0`` turns
        this off.""")
    max_collection_steps: int = hyperparameter(30_000, """The most environment steps (all environments together)
        ``learn()`` collects while it waits for ``goal_episodes``. When it runs out, a warning says how many episodes
        reached the goal and what to raise.""")
    collection_policy: str = hyperparameter("online", """``"online"`` collects with the flat online estimate, as the
        paper does. ``"tree"`` (hierarchical algorithms only) collects with the combined policy once a goal has been
        reached.""")
    tree_refit_freq: int = hyperparameter(250, """With ``collection_policy="tree"``, the collecting tree is refitted at
        most every this many steps, and only after a re-solve has grown the online batch.""")
    train_freq: int | tuple[int, str] = hyperparameter(100, """The online API estimate is re-solved on the buffer at
        most every ``train_freq`` steps. It also accepts SB3's ``(n, "step")`` or ``(n, "episode")``.""")
    resolve_growth: float = hyperparameter(0.2, """The online estimate is re-solved only once the buffer has grown by
        this fraction since the last solve (and at most every ``train_freq`` steps). This geometric schedule keeps the
        total cost of the re-solves linear in the number of samples. ``0`` re-solves every ``train_freq`` steps.""")
    resolve_iterations: int | None = hyperparameter(None, """Policy iterations per re-solve of the online estimate
        after its first solve, each from the previous weights (optimistic policy iteration: the estimate goes on
        improving from one re-solve to the next as the samples grow). Where the online re-solves take most of
        ``learn()`` (many actions and centres), a small number such as 3 cuts their cost; it changes what is collected,
        so check the policy. ``None`` runs every re-solve to convergence (at most ``max_iterations``), as the paper's
        API does.""")
    learning_starts: int = hyperparameter(0, """Steps before the online estimate may act. Until then every action is a
        held random one.""")
    buffer_size: int = hyperparameter(1_000_000, """Replay buffer capacity. It should hold every collected sample,
        because the final fit uses the whole buffer.""")
    blas_threads: int | None = hyperparameter(1, """BLAS threads while fitting. These systems are small, and on a
        shared machine extra threads only contend for cores. ``None`` leaves the BLAS default, which is better for fits
        on 10^6 samples on many cores.""")

    def __post_init__(self) -> None:
        _set(self, "exploration_rate", check_real("exploration_rate", self.exploration_rate, 0.0, 1.0, closed_low=True,
                                                  hint="pass eta such as exploration_rate=0.1 (the paper's)"))
        if self.sticky_steps is not None:
            _set(self, "sticky_steps", check_integer("sticky_steps", self.sticky_steps, hint="pass e.g. sticky_steps=10, "
                                                     "1 for the paper's plain epsilon-greedy, or None (the same as 10)"))
        _set(self, "collection_episodes", check_integer("collection_episodes", self.collection_episodes,
                                                        hint="pass a number of episodes, e.g. the paper's 10"))
        if self.goal_episodes is not None:
            _set(self, "goal_episodes", check_integer("goal_episodes", self.goal_episodes, 0, hint="pass a number of "
                                                      "episodes that must reach the goal, e.g. 10, None (as many as "
                                                      "collection_episodes) or 0 (the paper's protocol)"))
        _set(self, "success_streak", check_integer("success_streak", self.success_streak, 0, hint="pass a number of "
                                                   "episodes in a row that must reach the goal, e.g. 10, or 0 (off)"))
        _set(self, "max_collection_steps", check_integer("max_collection_steps", self.max_collection_steps,
                                                         hint="pass a number of environment steps, e.g. 30_000"))
        check_choice("collection_policy", self.collection_policy, ("online", "tree"),
                     hint="'online' is the paper's online flat API, 'tree' the combined policy (hierarchical algorithms)")
        _set(self, "tree_refit_freq", check_integer("tree_refit_freq", self.tree_refit_freq,
                                                    hint="pass a number of steps, e.g. 250"))
        _set(self, "train_freq", _check_train_freq(self.train_freq))
        _set(self, "resolve_growth", check_real("resolve_growth", self.resolve_growth, 0.0, closed_low=True,
                                                hint="pass e.g. resolve_growth=0.2, or 0 to re-solve every train_freq steps"))
        if self.resolve_iterations is not None:
            _set(self, "resolve_iterations", check_integer("resolve_iterations", self.resolve_iterations,
                                                           hint="pass e.g. resolve_iterations=3, or None to run each "
                                                           "re-solve to convergence"))
        _set(self, "learning_starts", check_integer("learning_starts", self.learning_starts, 0, hint="pass 0 (the "
                                                    "default) or a number of random steps before the first solve"))
        _set(self, "buffer_size", check_integer("buffer_size", self.buffer_size,
                                                hint="pass a capacity that holds every collected sample, e.g. 1_000_000"))
        if self.blas_threads is not None:
            _set(self, "blas_threads", check_integer("blas_threads", self.blas_threads,
                                                     hint="pass e.g. blas_threads=1, or None for the BLAS default"))


def _check_train_freq(train_freq: object) -> int | tuple[int, str]:
    hint = "pass a number of steps such as 100, or a tuple (n, 'step') / (n, 'episode')"
    if isinstance(train_freq, tuple | list):
        if len(train_freq) != 2 or train_freq[1] not in ("step", "episode"):
            raise ValueError(f"train_freq must be an int or a tuple (n, 'step' | 'episode'), got {train_freq!r}; {hint}")
        return check_integer("train_freq", train_freq[0], hint=hint), str(train_freq[1])
    return check_integer("train_freq", train_freq, hint=hint)


class StickyEpsilonGreedy:
    """Epsilon-greedy actions (eta = ``rate``); a random exploratory action is held ``sticky_steps`` steps, and while
    there is no greedy policy (every action explores) for a geometric number of steps with that mean.

    Before the first goal, holds of random length mix short moves with long drives, which finds far goals on tasks
    that need a held push to build a swing (mountain cars, Acrobot) and on tasks where long holds only run into
    walls (point masses in 3-D). ``sticky_steps=1`` is the paper's plain epsilon-greedy.
    """

    def __init__(self, n_envs: int, n_actions: int, rate: float, sticky_steps: int, rng: np.random.Generator):
        self.n_actions, self.rate, self.sticky_steps, self.rng = n_actions, rate, sticky_steps, rng
        self.left = np.zeros(n_envs, dtype=np.int64)
        self.action = np.zeros(n_envs, dtype=np.int64)
        #: Envs whose current episode is greedy (a probe of the policy: no exploration).
        self.greedy_only = np.zeros(n_envs, dtype=bool)

    def reset(self, index: int | None = None) -> None:
        """Drop env ``index``'s held action at its episode's end (``None``: every env's)."""
        if index is None:
            self.left[:] = 0
        else:
            self.left[index] = 0

    def __call__(self, obs: np.ndarray, greedy: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
        """Actions ``(n_envs,)`` for observations ``(n_envs, d)``; held random actions while ``greedy`` is None."""
        n_envs = len(obs)
        # Without an estimate (nothing informative solved yet) every step explores, with held actions: held random
        # actions travel much further than uniformly random ones (they reach the goal of the 3-D car at all).
        explore = (self.rng.random(n_envs) < self.rate) & ~self.greedy_only if greedy is not None else \
            np.ones(n_envs, dtype=bool)
        random_actions = self.rng.integers(0, self.n_actions, n_envs)
        new = explore & (self.left == 0)
        self.action[new] = random_actions[new]
        if greedy is None:  # nothing known yet: holds of random length search at every scale
            self.left[new] = self.rng.geometric(1.0 / self.sticky_steps, n_envs)[new]
        else:
            self.left[new] = self.sticky_steps
        holding = self.left > 0
        if greedy is None or holding.all():  # every env holds an exploratory action: no greedy one is needed
            actions = self.action.copy()
        else:
            actions = np.where(holding, self.action, greedy(np.asarray(obs, dtype=np.float64).reshape(n_envs, -1)))
        self.left[holding] -= 1
        return actions.astype(np.int64)


class OnlineCollection:
    """The policy that collects (section III-B-1): the online API estimate, re-solved on a geometric schedule, and,
    with ``refit`` (``collection_policy="tree"``), the combined policy refitted on its batch once a goal was reached.
    The estimate is first solved once the samples can rank policies (a terminal transition, or rewards that differ);
    until then collection explores with held random actions.

    :param refit: fits a tree on the online batch (Algorithm 1), or ``None`` to collect with the flat estimate only.
    :param refit_every: environment steps between two refits of the combined policy.
    :param resolve_iterations: policy iterations per re-solve after the first (``None``: to convergence).
    """

    def __init__(self, solver: PolicyIterationSolver, rng: np.random.Generator, resolve_growth: float,
                 refit: Callable[[SampleBatch], DecompositionTree] | None = None, refit_every: int = 250,
                 resolve_iterations: int | None = None):
        self.online = OnlinePolicyIteration(solver, rng, resolve_iterations=resolve_iterations)
        self.resolve_growth, self.refit, self.refit_every = resolve_growth, refit, refit_every
        self.estimate: DecompositionTree | None = None  # the online flat estimate, as a one-node tree
        self.combined: DecompositionTree | None = None
        self._refit_at = self._refit_samples = 0
        self._informative, self._first_reward = False, None
        #: The goal reward of a cost-form task (:func:`~sb3_hapi.core.goal.cost_form_goal_reward`), fixed at the first
        #: terminal sample from the rewards seen so far; ``None``: the rewards are used as they are.
        self.goal_reward: float | None = None
        self._goal_decided = False
        self._highest, self._lowest_step = -np.inf, np.inf  # the rewards seen before the first terminal sample

    def acting_tree(self) -> DecompositionTree | None:
        """The tree that collects: the combined policy once there is one, else the online estimate (None: random)."""
        tree = self.combined if self.combined is not None else self.estimate
        return tree if tree is not None and len(tree) else None

    def _in_goal_form(self, new: SampleBatch) -> SampleBatch:
        """``new`` with a cost-form task's goal reward, decided at the first terminal sample (as the final fit does)."""
        if not self._goal_decided:
            steps = new.rewards[~new.terminated]
            self._highest = max(self._highest, float(new.rewards.max()))
            self._lowest_step = min(self._lowest_step, float(steps.min(initial=np.inf)))
            if new.terminated.any():
                self._goal_decided = True
                self.goal_reward = goal_reward_from(self._highest, self._lowest_step,
                                                    float(new.rewards[new.terminated].mean()),
                                                    float(np.median(-steps)) if len(steps) else 1.0)
        return with_goal_reward(new, self.goal_reward)

    def update(self, new: SampleBatch | None, num_timesteps: int) -> dict[str, float]:
        """Add ``new`` samples and re-solve when due; the logger values of a re-solve (empty when none ran)."""
        if new is not None:
            new = self._in_goal_form(new)
            self.online.add(new)
            # With one constant reward and no terminal sample every policy has the same value: a greedy policy of
            # that fit is an artefact of the approximation, so collection keeps exploring until the samples say more.
            first = new.rewards[0] if self._first_reward is None else self._first_reward
            self._first_reward = first
            self._informative = self._informative or bool(new.terminated.any() or np.any(new.rewards != first))
        # Geometric schedule: re-solve once the batch grew by resolve_growth since the last solve, so the O(samples)
        # re-solves sum to O(samples) over the run instead of O(samples^2 / train_freq).
        solved = self.online.n_solved
        due = not solved or self.online.n_pending >= self.resolve_growth * solved
        records: dict[str, float] = {}
        if self.combined is not None:
            # The combined policy collects now and the flat estimate never acts again: its batch (what the tree is
            # refitted on) grows on the same schedule, without the solve.
            if due:
                self.online.extend()
        elif due and self._informative and (q_function := self.online.solve()) is not None:
            info = self.online.info
            assert info is not None
            self.estimate = flat_tree(q_function, info, len(self.online.batch or []))
            node = self.estimate.nodes[0]
            records = {"train/online_iterations": info.iterations, "train/online_samples": node.n_samples,
                       "train/online_features": q_function.features.n_features}
        batch = self.online.batch
        # Only a grown batch is refitted: it grows at the (geometric) re-solves, so the refits are geometric too.
        if (self.refit is not None and batch is not None and batch.terminated.any()
                and num_timesteps - self._refit_at >= self.refit_every and len(batch) > self._refit_samples):
            self._refit_at, self._refit_samples = num_timesteps, len(batch)
            self.combined = self.refit(batch)
        return records


"""Callbacks that see the HAPI decomposition tree."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    ConvertCallback,
    EvalCallback,
    EventCallback,
    ProgressBarCallback,
)
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_hapi.core.stages import FitProgress, FitResult
from sb3_hapi.core.tree import DecompositionTree, TreeNode

__all__ = ["FitProgressBar", "GoalEpisodeBudget", "HAPICallback", "RefreshForSB3Tools", "TrainingEndAfterFit",
           "TreeRecorder", "dispatch_tree_event", "fit_progress_reporter", "prepend_callbacks", "sb3_tool_acts",
           "walk_callbacks"]


class HAPICallback(BaseCallback):
    """Base class for callbacks that want the decomposition tree.

    Override :meth:`on_decomposition` (called once per node of the fitted tree, in order)
    and :meth:`on_tree` (called with the finished tree at the end of every fit). The hooks reach
    callbacks nested in :class:`CallbackList` and :class:`EventCallback` (rl-zoo3 passes lists),
    ``EvalCallback``'s ``callback_on_new_best`` and ``callback_after_eval`` included; each callback
    is called once per event even if it is nested twice.
    """

    def on_decomposition(self, node: TreeNode) -> None:
        """Called for each node of the fitted tree, root first."""

    def on_tree(self, tree: DecompositionTree) -> None:
        """Called with the complete tree."""

    def _on_step(self) -> bool:
        return True


class TreeRecorder(HAPICallback):
    """Records every split and every finished tree (handy in notebooks and tests)."""

    def __init__(self, verbose: int = 0):
        super().__init__(verbose)
        self.nodes: list[TreeNode] = []
        self.trees: list[DecompositionTree] = []

    def on_decomposition(self, node: TreeNode) -> None:
        self.nodes.append(node)

    def on_tree(self, tree: DecompositionTree) -> None:
        self.trees.append(tree)


#: ``learn(total_timesteps=...)`` warns when its samples hold fewer goal episodes than this.
GOALS_TO_RANK = 5
#: Greedy probes begin only where at least this share of the last collection episodes reached the goal.
PROBE_GOAL_RATE = 0.5


class GoalEpisodeBudget(BaseCallback):
    """Stops ``learn()`` once ``episodes`` episodes per env ended, ``goal_episodes`` per env ended at the goal
    (SB3's ``StopTrainingOnMaxEpisodes`` counts every episode, and on a hard task most end at the time limit) and the
    last ``streak`` greedy probes (all envs together) ended at the goal; ``episodes=None`` only counts them.
    ``budget`` names the step budget, for :meth:`shortfall`.

    Probes begin once the first two are met, if at least :data:`PROBE_GOAL_RATE` of the last ``episodes`` episodes
    (per env) reached the goal (else collection stops there: where the env's time limit rarely allows the goal, a
    greedy probe says nothing): then every other episode of each env is a probe, with the model's exploration off.
    The probes end at the first episode end after they added as many steps as were collected before them.

    An episode reached the goal when its last step is terminal and not a time-limit truncation (or, where the env
    says it, ``info["is_success"]``). The logger records ``collection/goal_episodes``, ``collection/episodes`` and
    ``collection/probe_streak``.
    """

    def __init__(self, episodes: int | None, goal_episodes: int, budget: str = "the budget", verbose: int = 0,
                 streak: int = 0):
        super().__init__(verbose)
        self.episodes, self.goal_episodes, self.budget, self.streak = episodes, goal_episodes, budget, streak
        self.n_goals = self.n_episodes = self.run = 0  # run: the probes in a row that ended at the goal
        self.n_probes = 0
        self.recent: deque[bool] = deque()  # the last episodes' outcomes (all envs), sized at the start
        self.probing: bool | None = None  # decided when the episodes and goal episodes are in
        self.probing_from = 0  # the step at which the probes began
        self.capped = False  # the probes reached their step cap
        self._explore: Any = None  # the model's StickyEpsilonGreedy, whose greedy_only flags make the probes

    def _init_callback(self) -> None:
        self.recent = deque(maxlen=max(self.episodes or 1, 1) * self.training_env.num_envs)
        self._explore = getattr(self.model, "exploration", None)
        if self._explore is not None:
            self._explore.greedy_only[:] = False  # a probe an earlier learn() ended in does not carry over

    def _on_step(self) -> bool:
        n_envs = self.training_env.num_envs
        explore = self._explore
        for index, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"], strict=True)):
            if not done:
                continue
            self.n_episodes += 1
            goal = bool(info.get("is_success", not info.get("TimeLimit.truncated", False)))
            self.n_goals += goal
            self.logger.record("collection/goal_episodes", self.n_goals)
            self.logger.record("collection/episodes", self.n_episodes)
            if self.probing is None:
                self.recent.append(goal)
                if self.episodes is None or not self._counted(n_envs):
                    continue
                self.probing = bool(self.streak and explore is not None and np.mean(self.recent) >= PROBE_GOAL_RATE)
                self.probing_from = self.num_timesteps
            elif self.probing and explore.greedy_only[index]:  # a probe ended: the next episode of this env explores
                self.n_probes += 1
                self.run = self.run + 1 if goal else 0
                self.logger.record("collection/probe_streak", self.run)
            if self.probing:
                explore.greedy_only[index] = not explore.greedy_only[index]
        if self.probing is None:
            return True
        # The step cap ends collection at an episode's end, as the streak does.
        self.capped = self.capped or (self.num_timesteps >= 2 * self.probing_from and any(self.locals["dones"]))
        return self.probing and self.run < self.streak and not self.capped

    def _counted(self, n_envs: int) -> bool:
        """Whether the episodes and goal episodes wanted are in."""
        assert self.episodes is not None
        return self.n_episodes >= self.episodes * n_envs and self.n_goals >= self.goal_episodes * n_envs

    def shortfall(self) -> str | None:
        """The warning when collection ended with fewer goal episodes than wanted (``goal_episodes`` per env, or
        :data:`GOALS_TO_RANK` when it only counted), else None."""
        wanted = GOALS_TO_RANK if self.episodes is None else self.goal_episodes * self.training_env.num_envs
        if self.n_goals >= wanted:
            return None
        return (f"collection used its budget ({self.budget}) and reached the goal in {self.n_goals} of {self.n_episodes} "
                f"episodes (wanted: {wanted}), so the fitted policy rests on few goal transitions and may not reach the "
                "goal. Raise the budget (total_timesteps= or max_collection_steps=), explore longer moves "
                "(sticky_steps=) or more often (exploration_rate=), and check that the goal is reachable within the "
                "env's time limit")


def walk_callbacks(callback: BaseCallback | None, seen: set[int] | None = None) -> list[BaseCallback]:
    """Every callback inside ``callback``, once each, in order (lists, event callbacks, EvalCallback's hooks)."""
    seen = set() if seen is None else seen
    if callback is None or id(callback) in seen:
        return []
    seen.add(id(callback))
    found = [callback]
    children: list[BaseCallback | None] = []
    if isinstance(callback, CallbackList):
        children += callback.callbacks
    if isinstance(callback, EventCallback):
        # EvalCallback keeps callback_after_eval in .callback and callback_on_new_best beside it.
        children += [callback.callback, getattr(callback, "callback_on_new_best", None)]
    for child in children:
        found += walk_callbacks(child, seen)
    return found


def dispatch_tree_event(
    callback: BaseCallback | None, node: TreeNode | None = None, tree: DecompositionTree | None = None
) -> None:
    """Call ``on_decomposition(node)`` / ``on_tree(tree)`` on every HAPI callback inside ``callback``."""
    for target in walk_callbacks(callback):
        if not isinstance(target, HAPICallback):
            continue
        if node is not None:
            target.on_decomposition(node)
        if tree is not None:
            target.on_tree(tree)


def sb3_tool_acts(callback: BaseCallback) -> bool:
    """Whether ``callback`` is SB3's own ``EvalCallback`` or ``CheckpointCallback`` (not a subclass that changes when
    it acts) and evaluates or saves at its next ``on_step``."""
    if isinstance(callback, EvalCallback) and type(callback)._on_step is EvalCallback._on_step:
        frequency = callback.eval_freq
    elif isinstance(callback, CheckpointCallback) and type(callback)._on_step is CheckpointCallback._on_step:
        frequency = callback.save_freq
    else:
        return False
    return frequency > 0 and (callback.n_calls + 1) % frequency == 0


class RefreshForSB3Tools(BaseCallback):
    """Refits the tree on the samples so far (``model.refresh_tree()``) just before SB3's ``EvalCallback`` evaluates
    or ``CheckpointCallback`` saves, so that they see the model ``learn()`` would return at that step.

    ``learn()`` puts it before the user's callbacks. It finds the two in the callback tree (in lists, and in
    ``EventCallback`` children) at the start of training; a callback that evaluates or saves on another schedule
    calls ``model.refresh_tree()`` itself.
    """

    def __init__(self) -> None:
        super().__init__()
        self.tools: list[BaseCallback] = []

    def set_tools(self, root: BaseCallback) -> None:
        """Watch the SB3 tools found in ``root``'s callback tree."""
        self.tools = [c for c in walk_callbacks(root) if isinstance(c, (EvalCallback, CheckpointCallback))]

    def _on_step(self) -> bool:
        if any(sb3_tool_acts(tool) for tool in self.tools):
            self.model.refresh_tree()  # type: ignore[attr-defined]
        return True


class TrainingEndAfterFit(CallbackList):
    """``learn()``'s callbacks, whose ``on_training_end`` waits for the final fit.

    SB3's ``learn()`` ends the training right after collection; HAPI's ``learn()`` then fits the final tree and calls
    :meth:`end_training`, so that every callback's ``on_training_end`` (the progress bar's close included) sees it.
    """

    def on_training_end(self) -> None:
        """SB3's call at the end of collection: deferred to :meth:`end_training`."""

    def end_training(self) -> None:
        """The callbacks' ``on_training_end``, after the final fit."""
        super().on_training_end()


def prepend_callbacks(own: list[BaseCallback], callback: MaybeCallback) -> CallbackList:
    """``own`` callbacks followed by the user's ``callback`` (a callback, a list of them, a function or None)."""
    if isinstance(callback, list):
        callback = CallbackList(callback)
    if callback is not None and not isinstance(callback, BaseCallback):
        callback = ConvertCallback(callback)
    return CallbackList([*own, *([callback] if callback is not None else [])])


class FitProgressBar(ProgressBarCallback):
    """SB3's progress bar (``learn(progress_bar=True)``) over the collection and the final fit.

    Collection fills the bar as SB3's does. When it ends before ``total_timesteps`` (an episode budget, whose step
    budget is only an upper bound), the bar's total becomes the steps collected, so the bar ends full; its description
    then shows the fit's stages (the candidates, each node as it is grown, the choice) and finally the fitted tree.
    :attr:`stages` keeps every description shown, in order.
    """

    def __init__(self) -> None:
        super().__init__()
        self.stages: list[str] = []

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self.describe("collecting")

    def start_fit(self, n_samples: int) -> None:
        """Collection is over: end its part of the bar at the steps collected, and say that the fit began."""
        if self.pbar.n < (self.pbar.total or 0):
            self.pbar.total = self.pbar.n
            rich_progress = getattr(self.pbar, "_prog", None)  # tqdm.rich keeps its own copy of the total
            if rich_progress is not None:
                rich_progress.update(self.pbar._task_id, total=self.pbar.n)  # type: ignore[attr-defined]
        self.describe(f"fitting on {n_samples:,} samples")

    def end_fit(self, result: FitResult, quiet: bool) -> None:
        """A fit ended: back to collecting after a
        :meth:`~sb3_hapi.base.PolicyIterationAlgorithm.refresh_tree`, else the tree it fitted."""
        if quiet:
            self.describe("collecting")
        else:
            self.describe(f"fitted: {len(result.tree)} nodes (stopped: {result.tree.stop_reason or 'flat'}) in "
                          f"{result.timings.get('total_s', 0.0):.1f} s")

    def describe(self, text: str) -> None:
        """Show ``text`` as the bar's description (the stage under way)."""
        self.stages.append(text)
        self.pbar.set_description(text + " ")


def fit_progress_reporter(bar: FitProgressBar | None, verbose: int) -> FitProgress | None:
    """Where a fit reports its stages: ``bar``'s description (``progress_bar=True``) and, at ``verbose >= 1``, a line
    per stage (the nodes grown, ``passing``, only on the bar); ``None`` when neither is wanted."""
    if bar is None and verbose < 1:
        return None

    def report(message: str, *, passing: bool = False) -> None:
        if bar is not None:
            bar.describe(f"fit: {message}")
        if verbose >= 1 and not passing:
            try:
                from tqdm import tqdm
            except ImportError:  # tqdm comes with SB3's progress-bar extra
                print(f"[hapi fit] {message}", flush=True)
            else:
                tqdm.write(f"[hapi fit] {message}")

    return report

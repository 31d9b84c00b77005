"""HAPI: binary-tree decomposition of the samples (Algorithm 1) and policy combination (Algorithm 2).

Decisions on the paper's open points (documented in the README too):

* **No positive value** (``max V_i <= 0`` on ``D_i``): every sample would fall below ``mu_i`` and
  nothing splits, so node ``i`` becomes the last node and acts everywhere it is reached.
* **Empty split** (no sample below ``mu_i``): node ``i`` is the last node.
* **The last sub-MDP** ``M_2n`` (at most ``n_min`` samples left, or ``max_depth`` reached) gets its
  own API fit on ``D_{n+1}``, as in the paper; it has no threshold (``-inf``).
* **Dictionaries**: with ``shared_features`` (the algorithms' default) every node uses the root's
  features (ALD dictionary); otherwise each node builds its own from its samples, as KLSPI run on the
  sub-MDP would. Sharing derives each node's system from its parent's (``docs/guide/choices.rst`` gives the
  measured effect).
* **Initial policy of a node**: the parent's final policy (a warm start); ``node_init="random"``
  draws a fresh random policy per node.
* **Terminal reward r_T** of the boundary relabel (eq. 16): by default the largest reward seen on a
  terminated sample of the root data (100 on the paper's tasks); any float may be given.
* **A split that stopped helping** (beyond the paper; ``split_tolerance``): a node whose greedy policy differs
  from its parent's on fewer than this fraction of its samples changed (almost) nothing by its split, so it
  becomes the last node. ``split_tolerance=0`` keeps the paper's rule (stop at ``n_min`` samples only).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.features import FeatureMap, KernelFeatures, as_states
from sb3_hapi.core.lstdq import LSTDQSystem, q_values
from sb3_hapi.core.policy_iteration import PolicyIterationInfo
from sb3_hapi.core.solver import PolicyIterationSolver, QFunction, SampleBatch

__all__ = [
    "DecompositionTree",
    "RootFit",
    "TreeNode",
    "combine_policies",
    "decompose",
    "fit_root",
    "boundary_rule",
    "flat_tree",
    "split_rule",
    "split_samples",
    "resolve_terminal_reward",
]


@dataclass
class TreeNode:
    """One sub-MDP of the binary tree: its local Q-function and the threshold ``mu_i`` (eq. 19) of its region."""

    index: int
    depth: int
    threshold: float  # mu_i; -inf for the last node, which acts wherever no earlier node does
    n_samples: int
    n_boundary: int  # samples of D_i relabelled terminal by node i-1's threshold (eq. 22)
    max_value: float  # max_x V_i(x) over D_i
    q_function: QFunction
    info: PolicyIterationInfo
    #: Samples of ``D_i`` per action ``(n_actions,)``, recorded by :func:`decompose` (``None``: not recorded).
    action_counts: np.ndarray | None = field(default=None, repr=False, compare=False)
    #: Fraction of ``D_i`` where this node's greedy action differs from its parent's (``None``: the root, or not
    #: recorded): what the split changed.
    changed_actions: float | None = field(default=None, compare=False)

    @property
    def is_last(self) -> bool:
        return bool(np.isneginf(self.threshold))

    def value(self, obs: np.ndarray) -> np.ndarray:
        """``V_i(x) = max_a Q_i(x, a)`` (eq. 20)."""
        return self.q_function.value(obs)

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """The local greedy policy ``pi_i(x)``."""
        return self.q_function.greedy(obs)


def combine_policies(q_per_node: list[np.ndarray], thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 2, vectorised: the region (first node with ``V_i(x) >= mu_i``, else the last) and its action.

    :param q_per_node: per node, Q-values ``(m, n_actions)``.
    :param thresholds: ``(n_nodes,)``; the last entry is ignored (the last node always acts).
    :return: ``(region, actions)``, both ``(m,)`` int.
    """
    q = np.stack(q_per_node)  # (n_nodes, m, n_actions)
    values = q.max(axis=2)
    reaches = values >= np.asarray(thresholds, dtype=np.float64)[:, None]
    reaches[-1] = True
    region = np.argmax(reaches, axis=0)
    actions = np.argmax(q[region, np.arange(q.shape[1])], axis=1)
    return region, actions


@dataclass(frozen=True)
class _FeaturePlan:
    """Which feature maps ``_q`` evaluates for a tree's nodes, and which columns each node reads.

    Nodes sharing one map (``shared_features``) featurise once; kernel maps of different nodes with the
    same widths (a dictionary per node) are stacked into one map over all their centres, so a state is
    featurised by one kernel evaluation instead of one per node.
    The features, and so the Q-values, are the same numbers as node by node.
    """

    maps: tuple[FeatureMap, ...]
    stacked: tuple[FeatureMap, ...]
    columns: tuple[tuple[int, int, int], ...]  # per node: (index into stacked, first column, end column)

    @classmethod
    def of(cls, maps: tuple[FeatureMap, ...]) -> _FeaturePlan:
        groups: dict[object, list[FeatureMap]] = {}  # group key -> its distinct maps, in order
        start: dict[int, tuple[object, int]] = {}  # id(map) -> (its group's key, its first column there)
        for fmap in maps:
            if id(fmap) not in start:
                key: object = ((np.asarray(fmap.widths).tobytes(), _periods_key(fmap.periods))
                               if isinstance(fmap, KernelFeatures) else id(fmap))
                members = groups.setdefault(key, [])
                start[id(fmap)] = (key, sum(m.n_features for m in members))
                members.append(fmap)
        index = {key: i for i, key in enumerate(groups)}
        stacked = tuple(
            members[0] if len(members) == 1 else
            KernelFeatures(np.concatenate([m.centres for m in members]), members[0].widths,  # type: ignore[attr-defined]
                           members[0].periods)  # type: ignore[attr-defined]
            for members in groups.values()
        )
        columns = tuple((index[key], lo, lo + f.n_features) for f in maps for key, lo in [start[id(f)]])
        return cls(maps, stacked, columns)


def _periodic_note(features: FeatureMap) -> str:
    """`` periodic=[j, ...]``: the dimensions along which a kernel map wraps (empty where none does)."""
    periods = getattr(features, "periods", None)
    return "" if periods is None else f" periodic={np.flatnonzero(np.asarray(periods) > 0).tolist()}"


def _periods_key(periods: np.ndarray | None) -> bytes:
    """A kernel map's periods as a grouping key (``None``: no dimension wraps)."""
    return b"" if periods is None else np.asarray(periods, dtype=np.float64).tobytes()


@dataclass
class DecompositionTree:
    """The HAPI binary tree: nodes ``1..n`` with thresholds, and the last sub-MDP's node ``n+1``."""

    nodes: list[TreeNode] = field(default_factory=list)
    #: Why :func:`decompose` stopped growing: ``"n_min"`` (the last sub-MDP fitted on at most ``n_min`` samples),
    #: ``"max_depth"``, ``"no_positive_value"`` (``max V <= 0``), ``"empty_split"`` (no sample below ``mu``),
    #: ``"split_tolerance"`` (a split that changed too few actions) or ``""`` (not grown by :func:`decompose`).
    stop_reason: str = ""
    # How _q featurises the nodes, rebuilt when the nodes' feature maps change; not pickled.
    _plan: _FeaturePlan | None = field(default=None, init=False, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.nodes)

    def __getstate__(self) -> dict[str, object]:
        return {key: value for key, value in self.__dict__.items() if key != "_plan"}

    @property
    def thresholds(self) -> np.ndarray:
        return np.array([node.threshold for node in self.nodes])

    def _feature_plan(self) -> _FeaturePlan:
        maps = tuple(node.q_function.features for node in self.nodes)
        if self._plan is None or len(self._plan.maps) != len(maps) or any(
                a is not b for a, b in zip(self._plan.maps, maps, strict=True)):
            self._plan = _FeaturePlan.of(maps)
        return self._plan

    def _q(self, obs: np.ndarray) -> list[np.ndarray]:
        if not self.nodes:
            raise RuntimeError("the decomposition tree is empty: fit the model first")
        obs = as_states(obs)
        plan = self._feature_plan()
        features = [fmap(obs) for fmap in plan.stacked]
        q = []
        for node, (group, lo, hi) in zip(self.nodes, plan.columns, strict=True):
            block = features[group] if lo == 0 and hi == features[group].shape[1] else \
                np.ascontiguousarray(features[group][:, lo:hi])
            q.append(q_values(block, node.q_function.weights))
        return q

    def region(self, obs: np.ndarray) -> np.ndarray:
        """Index of the node whose local policy acts in each state ``(m,)`` (Algorithm 2)."""
        return combine_policies(self._q(obs), self.thresholds)[0]

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """Actions of the combined policy (eq. 18, Algorithm 2), ``(m,)``."""
        return combine_policies(self._q(obs), self.thresholds)[1]

    def local_policies(self, obs: np.ndarray) -> np.ndarray:
        """Every node's greedy action in each state, ``(n_nodes, m)``."""
        return np.stack([np.argmax(q, axis=1) for q in self._q(obs)])

    def __str__(self) -> str:
        stop = f" (stopped: {self.stop_reason})" if self.stop_reason else ""
        lines = [f"DecompositionTree with {len(self.nodes)} nodes{stop}"]
        for node in self.nodes:
            mu = "   (last: acts elsewhere)" if node.is_last else f"mu={node.threshold:9.3f}"
            lines.append(
                f"  {'  ' * node.depth}node {node.index}: depth={node.depth} {mu} "
                f"samples={node.n_samples} boundary={node.n_boundary} maxV={node.max_value:.3f} "
                f"features={node.q_function.features.n_features} iterations={node.info.iterations} ({node.info.stop_reason})"
                + ("" if node.changed_actions is None else f" changed={node.changed_actions:.3f}")
                + ("" if node.info.ridge_factor == 1.0 else f" ridge x{node.info.ridge_factor:g}")
                + _periodic_note(node.q_function.features)
            )
        return "\n".join(lines)


def resolve_terminal_reward(batch: SampleBatch, terminal_reward: float | str) -> float:
    """The reward ``r_T`` given to boundary samples (eq. 16)."""
    if not isinstance(terminal_reward, str):
        return float(terminal_reward)
    if terminal_reward != "auto":
        raise ValueError(f"terminal_reward must be a float or 'auto', got {terminal_reward!r}")
    if not batch.terminated.any():
        raise ValueError(
            "HAPI needs terminal transitions to decompose, but the samples contain none: collect more episodes "
            "(increase total_timesteps) so that the goal is reached at least once, or pass terminal_reward explicitly"
        )
    return float(batch.rewards[batch.terminated].max())


def flat_tree(q_function: QFunction, info: PolicyIterationInfo, n_samples: int, max_value: float = float("nan"),
              action_counts: np.ndarray | None = None) -> DecompositionTree:
    """A one-node tree acting with ``q_function`` everywhere: a flat API fit (or the online estimate) as a tree, over
    ``n_samples`` samples with ``max V`` and the per-action counts where they are known."""
    return DecompositionTree([TreeNode(0, 0, -np.inf, n_samples, 0, max_value, q_function, info, action_counts)])


def split_rule(values: np.ndarray, beta: float) -> tuple[float, np.ndarray]:
    """Eqs. (19)-(21): the threshold ``mu_i = beta * max V_i`` and the mask of ``D_{i+1}``, the samples with ``V < mu_i``."""
    mu = beta * float(values.max())
    return mu, values < mu


def boundary_rule(next_values: np.ndarray, mu: float, live: np.ndarray) -> np.ndarray:
    """Eq. (22): the samples of ``D_{i+1}`` whose successor reaches ``mu_i`` (``V(x') >= mu_i``), among the ``live``
    (non-terminal) ones; they become terminal with the reward ``r_T`` (eq. 16)."""
    return (next_values >= mu) & live


def split_samples(
    batch: SampleBatch, q_function: QFunction, beta: float, terminal_reward: float
) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Eqs. (19)-(23) on ``batch`` with ``q_function``: :func:`split_rule` and :func:`boundary_rule`, as
    :func:`decompose` applies them.

    :return: ``(mu, max_value, below, boundary)`` where ``below`` selects ``D_{i+1}`` in ``batch`` and
        ``boundary`` (over ``D_{i+1}``) marks the samples whose successor reaches ``mu`` (eq. 22).
    """
    values = q_function.value(batch.obs)
    mu, below = split_rule(values, beta)
    if not below.any():
        return mu, float(values.max()), below, np.zeros(0, dtype=bool)
    boundary = boundary_rule(q_function.value(batch.next_obs[below]), mu, ~batch.terminated[below])
    return mu, float(values.max()), below, boundary


@dataclass(frozen=True)
class RootFit:
    """The root node of Algorithm 1 with shared features: its system, fit and values, reusable by every tree
    grown from the same samples and features (trees that differ only in ``beta`` share it)."""

    feature_map: FeatureMap
    system: LSTDQSystem
    q_function: QFunction
    info: PolicyIterationInfo
    values: np.ndarray  # V_1 at the samples' states


def fit_root(batch: SampleBatch, solver: PolicyIterationSolver, rng: np.random.Generator,
             initial_weights: np.ndarray | None = None) -> RootFit:
    """API on the whole batch (the root of :func:`decompose`) from ``initial_weights`` (of the same features), else
    from a random policy drawn from ``rng``."""
    feature_map = solver.feature_spec.build(batch)
    system = solver.build_system(batch, feature_map)
    q_function, info = solver.solve_system(system, feature_map, rng, initial_weights)
    return RootFit(feature_map, system, q_function, info, system.values(q_function.weights))


def _values_and_greedy(q_function: QFunction, system: LSTDQSystem | None,
                       data: SampleBatch) -> tuple[np.ndarray, np.ndarray]:
    """``V_i`` (eq. 20) and the greedy actions at a node's samples: from its system's stored features, else ``data``."""
    q = system.state_q_values(q_function.weights) if system is not None else q_function(data.obs)
    return q.max(axis=1), np.argmax(q, axis=1)


def decompose(
    batch: SampleBatch,
    solver: PolicyIterationSolver,
    rng: np.random.Generator,
    config: HierarchyConfig,
    beta: float | None = None,
    *,
    on_node: Callable[[TreeNode], None] | None = None,
    root: RootFit | None = None,
) -> DecompositionTree:
    """Algorithm 1 with the settings of ``config`` (``beta``: the threshold factor, else ``config.beta``): fit API on
    ``D_i``, split at ``mu_i = beta * max V_i``, relabel boundaries, recurse on ``D_{i+1}``.

    ``batch`` is never modified: every relabel is made on a copy. With ``config.shared_features`` every node uses the
    root's feature map, and each node's normal equations are derived from its parent's by removing the rows that left
    and relabelling the boundary rows (:meth:`LSTDQSystem.restrict`), so the whole tree costs about one full system
    build. Otherwise each node builds its own features (e.g. its own ALD dictionary) from its samples.

    :param on_node: called with each node as soon as it is fitted (callbacks' ``on_decomposition``).
    :param root: the root already fitted on ``batch`` by :func:`fit_root` (needs ``shared_features``); it is not
        modified, so several trees may grow from one root. ``fit_root(batch, solver, rng)`` followed by
        ``decompose(..., rng, config, root=...)`` gives the same tree as ``decompose(..., rng, config)``.
    """
    beta = config.beta if beta is None else beta
    if root is not None and not config.shared_features:
        raise ValueError("a precomputed root needs shared_features=True (its features are every node's)")
    r_t = resolve_terminal_reward(batch, config.terminal_reward)
    tree = DecompositionTree()
    if root is not None:
        grower = _NodeGrower(solver, rng, config, batch, root.feature_map, root.system)
    else:
        shared_map = solver.feature_spec.build(batch) if config.shared_features else None
        grower = _NodeGrower(solver, rng, config, batch, shared_map,
                             solver.build_system(batch, shared_map) if shared_map is not None else None)

    def add(node: TreeNode) -> None:
        tree.nodes.append(node)
        if on_node is not None:
            on_node(node)

    fit: tuple[QFunction, PolicyIterationInfo] | None = (root.q_function, root.info) if root is not None else None
    while True:
        node, values = grower.node(len(tree.nodes), fit)
        mu, below = split_rule(values, beta)
        stops = {"max_depth": node.depth + 1 >= config.max_depth, "no_positive_value": node.max_value <= 0.0,
                 "empty_split": not below.any(),
                 "split_tolerance": node.changed_actions is not None and node.changed_actions < config.split_tolerance}
        tree.stop_reason = next((reason for reason, applies in stops.items() if applies), "")
        if not tree.stop_reason:
            node.threshold = mu
        add(node)
        if tree.stop_reason:
            break
        grower.split(below, mu, r_t)
        fit = None
        if int(below.sum()) <= config.n_min:
            # The last sub-MDP M_2n (at most n_min samples) gets its own API fit and acts wherever no node does.
            add(grower.node(len(tree.nodes), None)[0])
            tree.stop_reason = "n_min"
            break
    return tree


class _NodeGrower:
    """The state of Algorithm 1 between nodes: the current sub-MDP ``D_i`` (as a restricted LSTDQ system with shared
    features, else as relabelled samples), its depth and boundary count, and the parent's policy."""

    def __init__(self, solver: PolicyIterationSolver, rng: np.random.Generator, config: HierarchyConfig, data: SampleBatch,
                 shared_map: FeatureMap | None, system: LSTDQSystem | None):
        self.solver, self.rng, self.config = solver, rng, config
        self.data, self.shared_map, self.system = data, shared_map, system
        self.depth = self.n_boundary = 0
        self.q_function: QFunction | None = None  # the last node's fit
        self.weights: np.ndarray | None = None  # the parent's final weights
        self.greedy: np.ndarray | None = None  # this node's greedy actions on its samples
        self.inherited: np.ndarray | None = None  # the parent's greedy actions on this node's samples (None: root)

    def node(self, index: int, fit: tuple[QFunction, PolicyIterationInfo] | None) -> tuple[TreeNode, np.ndarray]:
        """API on ``D_i`` (or the given ``fit``: a precomputed root) as node ``index``, and ``V_i`` at its samples."""
        solver, system = self.solver, self.system
        init = self.weights if self.config.node_init == "parent" else None
        if fit is not None:
            q_function, info = fit
        elif system is not None and self.shared_map is not None:
            q_function, info = solver.solve_system(system, self.shared_map, self.rng, init)
        else:
            q_function, info = solver.solve(self.data, self.rng, feature_map=solver.feature_spec.build(self.data),
                                            initial_weights=None)
        values, self.greedy = _values_and_greedy(q_function, system, self.data)
        self.q_function, self.weights = q_function, q_function.weights
        counts = system.action_counts if system is not None else np.bincount(self.data.actions, minlength=solver.n_actions)
        changed = None if self.inherited is None else float(np.mean(self.greedy != self.inherited))
        return TreeNode(index, self.depth, -np.inf, len(values), self.n_boundary, float(values.max()), q_function, info,
                        counts, changed), values

    def split(self, below: np.ndarray, mu: float, r_t: float) -> None:
        """Move on to ``D_{i+1}`` (the samples ``below``), whose boundary samples (eq. 22) become terminal with ``r_t``."""
        assert self.q_function is not None and self.weights is not None and self.greedy is not None
        if self.system is not None:
            rows = np.flatnonzero(below)
            next_values = self.system.values(self.weights, next_states=True, rows=rows)
            boundary = boundary_rule(next_values, mu, ~self.system.absorbing[below])
            self.system = self.system.restrict(below, boundary, r_t)
        else:
            next_values = self.q_function.value(self.data.next_obs[below])
            boundary = boundary_rule(next_values, mu, ~self.data.terminated[below])
            self.data = self.data.subset(below).relabel_terminal(boundary, r_t)
        self.n_boundary, self.depth, self.inherited = int(boundary.sum()), self.depth + 1, self.greedy[below]

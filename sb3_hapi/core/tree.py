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

from sb3_hapi.core.features import FeatureMap, KernelFeatures, as_states
from sb3_hapi.core.lstdq import LSTDQSystem, PolicyIterationInfo, q_values
from sb3_hapi.core.solver import ApiSolver, QFunction, SampleBatch

__all__ = [
    "DecompositionTree",
    "RootFit",
    "TreeNode",
    "combine_policies",
    "decompose",
    "fit_root",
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
                key: object = (np.asarray(fmap.widths).tobytes() if isinstance(fmap, KernelFeatures) else id(fmap))
                members = groups.setdefault(key, [])
                start[id(fmap)] = (key, sum(m.n_features for m in members))
                members.append(fmap)
        index = {key: i for i, key in enumerate(groups)}
        stacked = tuple(
            members[0] if len(members) == 1 else
            KernelFeatures(np.concatenate([m.centres for m in members]), members[0].widths)  # type: ignore[attr-defined]
            for members in groups.values()
        )
        columns = tuple((index[key], lo, lo + f.n_features) for f in maps for key, lo in [start[id(f)]])
        return cls(maps, stacked, columns)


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


def split_samples(
    batch: SampleBatch, q_function: QFunction, beta: float, terminal_reward: float
) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Eqs. (19)-(23): threshold ``mu_i``, ``max V_i``, the mask of ``D_{i+1}`` and its boundary mask.

    :return: ``(mu, max_value, below, boundary)`` where ``below`` selects ``D_{i+1}`` in ``batch`` and
        ``boundary`` (over ``D_{i+1}``) marks the samples whose successor reaches ``mu`` (eq. 22).
    """
    values = q_function.value(batch.obs)
    max_value = float(values.max())
    mu = beta * max_value
    below = values < mu
    if not below.any():
        return mu, max_value, below, np.zeros(0, dtype=bool)
    boundary = (q_function.value(batch.next_obs[below]) >= mu) & ~batch.terminated[below]
    return mu, max_value, below, boundary


@dataclass(frozen=True)
class RootFit:
    """The root node of Algorithm 1 with shared features: its system, fit and values, reusable by every tree
    grown from the same samples and features (trees that differ only in ``beta`` share it)."""

    feature_map: FeatureMap
    system: LSTDQSystem
    q_function: QFunction
    info: PolicyIterationInfo
    values: np.ndarray  # V_1 at the samples' states


def fit_root(batch: SampleBatch, solver: ApiSolver, rng: np.random.Generator) -> RootFit:
    """API on the whole batch from a random policy drawn from ``rng`` (the root of :func:`decompose`)."""
    feature_map = solver.feature_spec.build(batch)
    system = solver.build_system(batch, feature_map)
    q_function, info = solver.solve_system(system, feature_map, rng, None)
    return RootFit(feature_map, system, q_function, info, system.values(q_function.weights))


def _values_and_greedy(q_function: QFunction, system: LSTDQSystem | None,
                       data: SampleBatch) -> tuple[np.ndarray, np.ndarray]:
    """``V_i`` (eq. 20) and the greedy actions at a node's samples: from its system's stored features, else ``data``."""
    q = system.state_q_values(q_function.weights) if system is not None else q_function(data.obs)
    return q.max(axis=1), np.argmax(q, axis=1)


def decompose(
    batch: SampleBatch,
    solver: ApiSolver,
    rng: np.random.Generator,
    beta: float = 0.3,
    n_min: int = 100,
    max_depth: int = 50,
    terminal_reward: float | str = "auto",
    shared_features: bool = False,
    node_init: str = "parent",
    on_node: Callable[[TreeNode], None] | None = None,
    root: RootFit | None = None,
    split_tolerance: float = 0.0,
) -> DecompositionTree:
    """Algorithm 1: fit API on ``D_i``, split at ``mu_i = beta * max V_i``, relabel boundaries, recurse on ``D_{i+1}``.

    ``batch`` is never modified: every relabel is made on a copy.

    With ``shared_features`` every node uses the root's feature map, and each node's normal equations are
    derived from its parent's by removing the rows that left and relabelling the boundary rows
    (:meth:`LSTDQSystem.restrict`), so the whole tree costs about one full system build. Otherwise each
    node builds its own features (e.g. its own ALD dictionary) from its samples.

    :param node_init: initial policy of each node's policy iteration: ``"parent"`` (the parent's final
        policy, a warm start) or ``"random"`` (a fresh random policy, as the paper's root).
    :param on_node: called with each node as soon as it is fitted (callbacks' ``on_decomposition``).
    :param root: the root already fitted on ``batch`` by :func:`fit_root` (needs ``shared_features``); it is
        not modified, so several trees may grow from one root. ``fit_root(batch, solver, rng)`` followed by
        ``decompose(..., rng, root=...)`` gives the same tree as ``decompose(..., rng)``.
    :param split_tolerance: a node whose greedy action differs from its parent's on fewer than this fraction of its
        samples (:attr:`TreeNode.changed_actions`) becomes the last node (0: never, the paper's rule).
    """
    if node_init not in ("parent", "random"):
        raise ValueError(f"node_init must be 'parent' or 'random', got {node_init!r}")
    if root is not None and not shared_features:
        raise ValueError("a precomputed root needs shared_features=True (its features are every node's)")
    r_t = resolve_terminal_reward(batch, terminal_reward)
    tree = DecompositionTree()
    shared_map: FeatureMap | None
    system: LSTDQSystem | None
    if root is not None:
        shared_map, system = root.feature_map, root.system
    else:
        shared_map = solver.feature_spec.build(batch) if shared_features else None
        system = solver.build_system(batch, shared_map) if shared_map is not None else None
    data, n_boundary, depth = batch, 0, 0
    weights: np.ndarray | None = None
    inherited: np.ndarray | None = None  # the parent's greedy actions on this node's samples (None: the root)

    def add(node: TreeNode) -> None:
        tree.nodes.append(node)
        if on_node is not None:
            on_node(node)

    while True:
        init = weights if node_init == "parent" else None
        if depth == 0 and root is not None:
            q_function, info = root.q_function, root.info
        elif system is not None and shared_map is not None:
            q_function, info = solver.solve_system(system, shared_map, rng, init)
        else:
            fmap = solver.feature_spec.build(data)
            q_function, info = solver.solve(data, rng, feature_map=fmap, initial_weights=None)
        values, greedy = _values_and_greedy(q_function, system, data)
        weights = q_function.weights
        counts = system.action_counts if system is not None else np.bincount(data.actions, minlength=solver.n_actions)
        changed = None if inherited is None else float(np.mean(greedy != inherited))
        node = TreeNode(len(tree.nodes), depth, -np.inf, len(values), n_boundary, float(values.max()), q_function, info,
                        counts, changed)
        mu = beta * node.max_value
        below = values < mu
        stops = {"max_depth": depth + 1 >= max_depth, "no_positive_value": node.max_value <= 0.0,
                 "empty_split": not below.any(),
                 "split_tolerance": changed is not None and changed < split_tolerance}
        stop = next((reason for reason, applies in stops.items() if applies), "")
        if not stop:
            node.threshold = mu
        add(node)
        if stop:
            tree.stop_reason = stop
            break
        # Eq. (22): samples of D_{i+1} whose successor reaches mu_i become terminal with reward r_T (eq. 16).
        if system is not None:
            live = ~system.absorbing[below]
            boundary = (system.values(weights, next_states=True, rows=np.flatnonzero(below)) >= mu) & live
            system = system.restrict(below, boundary, r_t)
        else:
            boundary = (q_function.value(data.next_obs[below]) >= mu) & ~data.terminated[below]
            data = data.subset(below).relabel_terminal(boundary, r_t)
        n_boundary, depth, inherited = int(boundary.sum()), depth + 1, greedy[below]
        if int(below.sum()) <= n_min:
            # The last sub-MDP M_2n (at most n_min samples) gets its own API fit and acts wherever no node does.
            if system is not None and shared_map is not None:
                q_function, info = solver.solve_system(system, shared_map, rng, weights if node_init == "parent" else None)
                counts = system.action_counts
            else:
                q_function, info = solver.solve(data, rng)
                counts = np.bincount(data.actions, minlength=solver.n_actions)
            last_values, greedy = _values_and_greedy(q_function, system, data)
            add(TreeNode(len(tree.nodes), depth, -np.inf, len(last_values), n_boundary, float(last_values.max()),
                         q_function, info, counts, float(np.mean(greedy != inherited))))
            tree.stop_reason = "n_min"
            break
    return tree

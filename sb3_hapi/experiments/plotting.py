"""Figures of a fitted HAPI tree: sub-MDP regions (Figs. 1, 2), policy maps, local policies (Fig. 5), trajectories (Fig. 10).

matplotlib is optional (``pip install 'sb3-hapi[plot]'``) and imported only when a function here is called.
Every function draws on ``ax`` (a new figure when ``None``) and returns that Axes; its figure is ``ax.figure``.
Nothing calls ``plt.show()``, so the functions work under the non-interactive Agg backend.

Nodes are labelled with the paper's 1-based numbering: tree node ``k`` is ``pi_{k+1}`` and, for ``k < n``, acts on
``X_{2k+1}`` (the node with index ``n`` is the last sub-MDP ``M_2n``, acting wherever no earlier node does).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_hapi.core.features import as_states
from sb3_hapi.core.tree import DecompositionTree

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.colors import Colormap

__all__ = [
    "plot_local_policies_1d",
    "plot_node_values_1d",
    "plot_policy",
    "plot_regions",
    "plot_trajectory",
]

ArrayLike = Sequence[float] | np.ndarray


def _pyplot() -> ModuleType:
    try:
        import matplotlib.pyplot as plt
    except ImportError as error:  # matplotlib is the optional "plot" extra
        raise ImportError(
            "sb3_hapi.experiments.plotting needs matplotlib, which is not installed; install the plot extra: "
            "pip install 'sb3-hapi[plot]'"
        ) from error
    return plt


def _axes(ax: Axes | None, figsize: tuple[float, float]) -> Axes:
    if ax is not None:
        return ax
    _, new_ax = _pyplot().subplots(figsize=figsize, layout="constrained")
    return new_ax


def _discrete_colours(n: int, cmap: str | Colormap) -> Colormap:
    """A colormap of ``n`` distinct colours sampled from ``cmap`` (resampled when it is continuous)."""
    import matplotlib
    from matplotlib.colors import ListedColormap

    base = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap
    if isinstance(base, ListedColormap) and base.N <= 20:  # a qualitative map (tab10, Set2): its first n colours
        return ListedColormap(base(np.arange(n) % base.N))
    return ListedColormap(base(np.linspace(0.0, 1.0, n)) if n > 1 else base([0.5]))


def _as_tree(tree: Any) -> DecompositionTree:
    """The tree of a fitted model (anything with a ``.tree``), or ``tree`` itself."""
    found = tree if isinstance(tree, DecompositionTree) else getattr(tree, "tree", None)
    if not isinstance(found, DecompositionTree):
        raise TypeError(f"expected a DecompositionTree or a fitted HAPI model, got {type(tree).__name__}: fit the model first")
    return found


def _bounds(source: Any, low: ArrayLike | None, high: ArrayLike | None, dims: tuple[int, int]) -> tuple[ArrayLike, ArrayLike]:
    """``low``/``high``, each defaulting to the model's observation-space bounds on ``dims``."""
    if low is not None and high is not None:
        return low, high
    space = getattr(source, "observation_space", None)
    if space is None or not hasattr(space, "low"):
        raise ValueError("give low and high (the plotted box), or pass the model itself so that they default to its "
                         "observation space")
    dims_list = list(dims)
    return (np.asarray(space.low, dtype=np.float64)[dims_list] if low is None else low,
            np.asarray(space.high, dtype=np.float64)[dims_list] if high is None else high)


def _n_actions(tree: DecompositionTree) -> int:
    if not tree.nodes:
        raise RuntimeError("the decomposition tree is empty: fit the model first")
    return int(tree.nodes[0].q_function.weights.shape[0])


def _node_label(tree: DecompositionTree, index: int, with_threshold: bool = False) -> str:
    label = rf"$\pi_{{{index + 1}}}$"
    if with_threshold:
        node = tree.nodes[index]
        label += " (last)" if node.is_last else rf" ($\mu$={node.threshold:.3g})"
    return label


def _state_grid(
    low: ArrayLike, high: ArrayLike, resolution: int, dims: tuple[int, int], base_state: ArrayLike | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell centres of a ``resolution x resolution`` grid over the box: ``(xs, ys, states)``.

    ``states`` is ``(resolution**2, d)``, row-major in ``(y, x)`` so that ``f(states).reshape(resolution, resolution)``
    is an image with row ``j`` at ``ys[j]``. Dimensions other than ``dims`` take their value from ``base_state``.
    """
    low_arr = np.asarray(low, dtype=np.float64).reshape(-1)
    high_arr = np.asarray(high, dtype=np.float64).reshape(-1)
    if low_arr.shape != (2,) or high_arr.shape != (2,):
        raise ValueError(f"low and high must hold 2 values (the plotted dimensions), got {low!r} and {high!r}")
    if not np.all(high_arr > low_arr):
        raise ValueError(f"high must exceed low in both dimensions, got low={low!r}, high={high!r}")
    if int(resolution) != resolution or resolution < 2:
        raise ValueError(f"resolution must be an integer >= 2, got {resolution!r}")
    steps = (high_arr - low_arr) / resolution
    xs = low_arr[0] + (np.arange(resolution) + 0.5) * steps[0]
    ys = low_arr[1] + (np.arange(resolution) + 0.5) * steps[1]
    grid_x, grid_y = np.meshgrid(xs, ys)
    if base_state is None:
        if tuple(dims) != (0, 1):
            raise ValueError("give base_state (the values of the other state dimensions) to plot dims other than (0, 1)")
        states = np.column_stack([grid_x.ravel(), grid_y.ravel()])
    else:
        base = np.asarray(base_state, dtype=np.float64).reshape(-1)
        states = np.tile(base, (grid_x.size, 1))
        states[:, dims[0]] = grid_x.ravel()
        states[:, dims[1]] = grid_y.ravel()
    return xs, ys, states


def _extent(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float, float, float]:
    half_x, half_y = (xs[1] - xs[0]) / 2, (ys[1] - ys[0]) / 2
    return float(xs[0] - half_x), float(xs[-1] + half_x), float(ys[0] - half_y), float(ys[-1] + half_y)


def plot_regions(
    tree: DecompositionTree | Any,
    low: ArrayLike | None = None,
    high: ArrayLike | None = None,
    resolution: int = 200,
    ax: Axes | None = None,
    labels: tuple[str, str] = ("p", "v"),
    *,
    dims: tuple[int, int] = (0, 1),
    base_state: ArrayLike | None = None,
    cmap: str | Colormap = "viridis",
    alpha: float = 1.0,
    colorbar: bool = True,
) -> Axes:
    """Return the Axes showing which node's local policy acts in each state (Algorithm 2), over a 2-D box.

    The state space is coloured by ``tree.region`` on a ``resolution x resolution`` grid of cell centres, the
    2-D picture of the paper's Figs. 1 and 2 (e.g. mountain car's ``(p, v)``). The image is the first of
    ``ax.images``; its array holds the node indices.

    :param tree: the tree, or a fitted model (its ``tree``; its observation space then gives the default bounds).
    :param low: lower bounds of the two plotted dimensions, ``(2,)`` (default: the model's observation space).
    :param high: upper bounds, ``(2,)`` (default: the model's observation space).
    :param labels: axis labels of the two dimensions.
    :param dims: the state dimensions on the x and y axes.
    :param base_state: a full state ``(d,)`` supplying the dimensions not plotted (required when ``d > 2``).
    :param cmap: colours of the nodes, in order (node 1, nearest the goal, first).
    :param colorbar: add a colour bar naming each node and its threshold ``mu_i``.
    """
    _pyplot()  # fail early, naming the extra, when matplotlib is missing
    low, high = _bounds(tree, low, high, dims)
    tree = _as_tree(tree)
    xs, ys, states = _state_grid(low, high, resolution, dims, base_state)
    region = tree.region(states).reshape(resolution, resolution)
    n_nodes = len(tree)
    from matplotlib.colors import BoundaryNorm

    colours = _discrete_colours(n_nodes, cmap)
    norm = BoundaryNorm(np.arange(n_nodes + 1) - 0.5, n_nodes)
    ax = _axes(ax, (6.4, 4.8))
    image = ax.imshow(region, origin="lower", extent=_extent(xs, ys), aspect="auto", interpolation="nearest",
                      cmap=colours, norm=norm, alpha=alpha)
    if colorbar:
        step = max(1, int(np.ceil(n_nodes / 16)))  # keep the tick labels readable on deep trees
        ticks = np.arange(0, n_nodes, step)
        bar = ax.figure.colorbar(image, ax=ax, ticks=ticks)
        bar.set_ticklabels([_node_label(tree, int(i), with_threshold=True) for i in ticks])
        bar.set_label("acting local policy")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(f"HAPI sub-MDP regions ({n_nodes} nodes)")
    return ax


def plot_policy(
    tree: DecompositionTree | Any,
    low: ArrayLike | None = None,
    high: ArrayLike | None = None,
    resolution: int = 200,
    ax: Axes | None = None,
    labels: tuple[str, str] = ("p", "v"),
    *,
    action_names: Sequence[str] | None = None,
    dims: tuple[int, int] = (0, 1),
    base_state: ArrayLike | None = None,
    show_regions: bool = True,
    cmap: str | Colormap = "coolwarm",
) -> Axes:
    """Return the Axes showing the combined policy's action (eq. 18) in each state of a 2-D box.

    The image (``ax.images[0]``, array = action indices) has one colour per action, named in the legend;
    with ``show_regions`` the region boundaries of :func:`plot_regions` are drawn over it as black lines.

    :param action_names: a name per action (default ``"action 0"``, ...); mountain car: ``("-1", "+1")``.
    See :func:`plot_regions` for the other arguments.
    """
    _pyplot()  # fail early, naming the extra, when matplotlib is missing
    from matplotlib.colors import BoundaryNorm
    from matplotlib.patches import Patch

    low, high = _bounds(tree, low, high, dims)
    tree = _as_tree(tree)
    n_actions = _n_actions(tree)
    names = [f"action {a}" for a in range(n_actions)] if action_names is None else list(action_names)
    if len(names) != n_actions:
        raise ValueError(f"action_names has {len(names)} names, the tree has {n_actions} actions")
    xs, ys, states = _state_grid(low, high, resolution, dims, base_state)
    actions = tree.predict(states).reshape(resolution, resolution)
    colours = _discrete_colours(n_actions, cmap)
    ax = _axes(ax, (6.4, 4.8))
    ax.imshow(actions, origin="lower", extent=_extent(xs, ys), aspect="auto", interpolation="nearest", cmap=colours,
              norm=BoundaryNorm(np.arange(n_actions + 1) - 0.5, n_actions))
    if show_regions and len(tree) > 1:
        region = tree.region(states).reshape(resolution, resolution)
        ax.contour(xs, ys, region, levels=np.arange(len(tree) - 1) + 0.5, colors="k", linewidths=0.7)
    handles = [Patch(facecolor=colours(a), edgecolor="k", label=name) for a, name in enumerate(names)]
    ax.legend(handles=handles, loc="upper left", framealpha=0.9, fontsize="small")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    title = "combined policy" + (f" and its {len(tree)} regions" if show_regions and len(tree) > 1 else "")
    ax.set_title(title)
    return ax


def _sorted_1d(states: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1-D states sorted: ``(obs (m, 1), x (m,), order)`` with ``obs = states[order]``."""
    obs = as_states(np.asarray(states))
    if obs.shape[1] != 1:
        raise ValueError(f"expected 1-D states (m,) or (m, 1), got shape {np.shape(states)}")
    order = np.argsort(obs[:, 0], kind="stable")
    return obs[order], obs[order, 0], order


#: Half the height of a policy row of :func:`plot_local_policies_1d` (rows are 1 apart).
ROW_HALF_HEIGHT = 0.32


def _policy_row(ax: Axes, x: np.ndarray, centre: float, actions: np.ndarray, n_actions: int, colours: Any,
                acting: np.ndarray | None) -> None:
    """One step row of :func:`plot_local_policies_1d` at height ``centre``: the action's level, its colour band and,
    where ``acting`` is given, the grey band where the node acts."""
    if acting is not None:
        ax.fill_between(x, centre - 0.46, centre + 0.46, where=acting, step="mid", color="0.86", linewidth=0)
    level = centre + ROW_HALF_HEIGHT * (2.0 * actions / max(n_actions - 1, 1) - 1.0)
    for action in range(n_actions):
        ax.fill_between(x, centre, level, where=actions == action, step="mid", color=colours(action), alpha=0.75,
                        linewidth=0)
    ax.step(x, level, where="mid", color="k", linewidth=0.9)


def plot_local_policies_1d(
    tree: DecompositionTree | Any,
    states: ArrayLike,
    ax: Axes | None = None,
    *,
    action_names: Sequence[str] = ("left", "right"),
    optimal_actions: ArrayLike | None = None,
    show_local: bool = True,
    combined_label: str = r"$\pi_c$",
    legend: bool = True,
    cmap: str | Colormap = "tab10",
) -> Axes:
    """Return the Axes with each local policy ``pi_i`` and the combined ``pi_c`` as stacked step rows (Fig. 5).

    One row per node (``pi_1`` at the top) and a last row for the combined policy. Within a row the black step
    line sits on the row's **upper** level where the action is the last one (the chain: 1 = "right") and on its
    **lower** level for action 0 ("left"); the band between level and row centre is filled with the action's
    colour. (The paper's Fig. 5 plots 1 for "left" and -1 for "right"; here up means right, as on the chain's
    axis.) The grey band on a local row marks where that node acts in the combined policy.

    Artists (``ax.lines``): one step line per row, top row first; a separating line when the local rows are drawn;
    then, with ``optimal_actions``, one marker line of the states where ``pi_c`` is not optimal. The y ticks name
    the rows, bottom (``pi_c``) first.

    :param states: 1-D states ``(m,)`` or ``(m, 1)`` (the chain: -100..100 without 0); sorted here.
    :param action_names: a name per action, for the legend.
    :param optimal_actions: the optimal action of each state ``(m,)`` (same order as ``states``): marks errors.
    :param show_local: draw the local rows; ``False`` draws the combined row only (a flat LSPI/KLSPI model).
    :param combined_label: the combined row's tick label.
    :param legend: add the legend (actions, acting band, errors) to the right of the axes.
    """
    _pyplot()  # fail early, naming the extra, when matplotlib is missing
    from matplotlib.patches import Patch

    tree = _as_tree(tree)  # a model (its fitted tree) or a tree, as every plot takes
    n_actions = _n_actions(tree)
    if len(action_names) != n_actions:
        raise ValueError(f"action_names has {len(action_names)} names, the tree has {n_actions} actions")
    obs, x, order = _sorted_1d(states)
    local = tree.local_policies(obs)  # (n_nodes, m)
    combined = tree.predict(obs)
    region = tree.region(obs)
    n_local = len(tree) if show_local else 0
    n_rows = n_local + 1
    colours = _discrete_colours(max(n_actions, 2), cmap)
    ax = _axes(ax, (9.0, 0.45 * n_rows + 1.5))
    for index in range(n_local):
        _policy_row(ax, x, n_rows - 1 - index, local[index], n_actions, colours, region == index)
    _policy_row(ax, x, 0, combined, n_actions, colours, None)
    if n_local:
        ax.axhline(0.5, color="k", linewidth=0.6)  # separates the combined row from the local ones

    handles: list[Artist] = [Patch(facecolor=colours(a), alpha=0.75, label=f"{name} (action {a})")
                             for a, name in enumerate(action_names)]
    if show_local:
        handles.append(Patch(facecolor="0.86", label=r"states where $\pi_i$ acts"))
    if optimal_actions is not None:
        optimal = np.asarray(optimal_actions).reshape(-1)
        optimal = optimal[order] if optimal.shape == order.shape else optimal
        if optimal.shape != combined.shape:
            raise ValueError(f"optimal_actions has {optimal.size} entries, states has {len(x)}")
        wrong = combined != optimal
        (marks,) = ax.plot(x[wrong], np.full(int(wrong.sum()), ROW_HALF_HEIGHT + 0.1), linestyle="none", marker="v",
                           color="red", markersize=4)
        marks.set_label(rf"$\pi_c$ not optimal ({int(wrong.sum())} of {len(x)})")
        handles.append(marks)
    ax.set_yticks(np.arange(n_rows), [combined_label, *[_node_label(tree, i) for i in range(n_local)][::-1]])
    ax.set_ylim(-0.6, n_rows - 0.4)
    gaps = np.diff(np.unique(x))
    spacing = float(gaps.min()) if gaps.size else 1.0
    ax.set_xlim(x[0] - spacing / 2, x[-1] + spacing / 2)
    ax.set_xlabel("state")
    if legend:
        ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small", frameon=False)
    return ax


def plot_node_values_1d(
    tree: DecompositionTree | Any,
    states: ArrayLike,
    ax: Axes | None = None,
    *,
    show_thresholds: bool = True,
    outside_alpha: float = 0.25,
    cmap: str | Colormap = "viridis",
) -> Axes:
    """Return the Axes with each node's value ``V_i(x) = max_a Q_i(x, a)`` (eq. 20) over 1-D states.

    Each node's curve is bold on the states where it acts and faint (``outside_alpha``) elsewhere; with
    ``show_thresholds`` a dashed segment at ``mu_i`` spans its acting states (Algorithm 2 hands a state to
    node ``i`` when ``V_i >= mu_i``). Artists: per node a faint line (left out when ``outside_alpha`` is 0) and
    a bold one, then one threshold line per non-last node.

    :param states: 1-D states ``(m,)`` or ``(m, 1)``; sorted here.
    """
    _pyplot()  # fail early, naming the extra, when matplotlib is missing
    tree = _as_tree(tree)
    obs, x, _ = _sorted_1d(states)
    region = tree.region(obs)
    n_nodes = len(tree)
    colours = _discrete_colours(n_nodes, cmap)
    ax = _axes(ax, (9.0, 4.5))
    for index, node in enumerate(tree.nodes):
        values = node.value(obs)
        if outside_alpha > 0:
            ax.plot(x, values, color=colours(index), linewidth=0.8, alpha=outside_alpha)
        ax.plot(x, np.where(region == index, values, np.nan), color=colours(index), linewidth=2.0,
                label=_node_label(tree, index))
    if show_thresholds:
        for index, node in enumerate(tree.nodes):
            if node.is_last:
                continue
            acting = x[region == index]
            span = (float(acting.min()), float(acting.max())) if acting.size else (float(x[0]), float(x[-1]))
            ax.plot(span, (node.threshold, node.threshold), color=colours(index), linestyle="--", linewidth=1.0)
    ax.set_xlabel("state")
    ax.set_ylabel(r"$V_i(x)$")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small", frameon=False,
              ncol=1 if n_nodes <= 16 else 2)
    return ax


def plot_trajectory(
    trajectory: ArrayLike,
    tree: DecompositionTree | Any | None = None,
    low: ArrayLike | None = None,
    high: ArrayLike | None = None,
    ax: Axes | None = None,
    labels: tuple[str, str] = ("p", "v"),
    *,
    label: str | None = None,
    color: str | None = None,
    events: Sequence[int] = (),
    resolution: int = 200,
    region_alpha: float = 0.45,
    region_kwargs: dict[str, Any] | None = None,
) -> Axes:
    """Return the Axes with a 2-D trajectory drawn over the tree's regions (mountain car's ``(p, v)``; Fig. 10).

    The path is a line (``ax.lines``: the path, then the start marker, then the end marker, then the events),
    with a circle at the start and a star at the end. ``events`` are step indices marked with large hexagrams
    (the paper's Fig. 10 marks the first arrival in an absorbing state). Call it again on the same ``ax`` with
    ``tree=None`` to add more trajectories (KLSPI against HKLSPI, say) over one background.

    :param trajectory: points ``(T, 2)`` in the plotted coordinates.
    :param tree: a tree (with ``low`` and ``high``) or a fitted model (bounds from its observation space): draws
        :func:`plot_regions` underneath (``region_alpha`` transparent).
    :param region_kwargs: keyword arguments of :func:`plot_regions` (``dims``, ``base_state``, ``cmap``, ``colorbar``).
    """
    _pyplot()  # fail early, naming the extra, when matplotlib is missing
    points = np.asarray(trajectory, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
        raise ValueError(f"trajectory must be a non-empty (T, 2) array, got shape {points.shape}")
    if tree is not None:
        low, high = _bounds(tree, low, high, (0, 1))
        ax = plot_regions(tree, low, high, resolution, ax, labels, alpha=region_alpha, **(region_kwargs or {}))
    ax = _axes(ax, (6.4, 4.8))
    (path,) = ax.plot(points[:, 0], points[:, 1], color=color, linewidth=1.5, label=label)
    colour = path.get_color()
    ax.plot(points[0, 0], points[0, 1], marker="o", color=colour, markeredgecolor="k", linestyle="none")
    ax.plot(points[-1, 0], points[-1, 1], marker="*", markersize=12, color=colour, markeredgecolor="k", linestyle="none")
    if len(events):
        marked = points[np.asarray(events, dtype=np.int64)]
        ax.plot(marked[:, 0], marked[:, 1], marker="h", markersize=12, color=colour, markeredgecolor="k", linestyle="none")
    if tree is None and not ax.get_xlabel():
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
    if label is not None:
        ax.legend(loc="best", fontsize="small")
    return ax

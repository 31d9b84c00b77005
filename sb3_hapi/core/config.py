"""Validated hyperparameters of the fit, each default in one place.

A config checks its values when it is built (a TypeError/ValueError that names the argument and the fix), so every
way a hyperparameter enters a model (constructor, ``load(**kwargs)``, rl-zoo3 YAML) goes through the same checks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sb3_hapi.core.features import KernelFeatures, PolynomialFeatures
from sb3_hapi.core.validation import check_choice, check_integer, check_real

if TYPE_CHECKING:  # the solver module takes its defaults from these configs
    from sb3_hapi.core.solver import FeatureSpec, PolicyIterationSolver

__all__ = ["GAMMA_RULES", "PAPER_GAMMA", "Candidate", "HierarchyConfig", "KernelConfig", "PolynomialConfig", "SolverConfig",
           "config_fields", "hyperparameter"]

#: The paper's discount factor.
PAPER_GAMMA = 0.9
#: The ``gamma`` values that name a rule instead of a discount (:class:`SolverConfig`).
GAMMA_RULES = ("auto", "horizon")

#: Default Gaussian width per state dimension as a fraction of the observation range in up to 2 dimensions:
#: (0.2, 0.014) on mountain car. See :func:`default_width_fraction` for more dimensions.
DEFAULT_WIDTH_FRACTION = 0.1
#: Default cap on the LSTDQ system's unknowns (actions x centres): 500 centres with up to 5 actions.
MAX_UNKNOWNS = 2_500


def default_width_fraction(obs_dim: int) -> float:
    """The default kernel width as a fraction of each dimension's range: ``0.1`` up to 2-D, ``100 ** (-1 / d)`` above.

    A kernel of width ``f * range`` covers about ``1 / f`` cells per dimension, so an ALD dictionary over the visited
    states grows like ``f ** -d``. Keeping ``f ** -d`` at the 2-D default's 100 cells keeps the dictionary (and the
    fit's cost) about the same in any dimension: 0.32 of each range in 4-D (the 3-D mountain car), 0.46 in 6-D.
    """
    return DEFAULT_WIDTH_FRACTION if obs_dim <= 2 else float(100.0 ** (-1.0 / obs_dim))
#: Candidate trees of the model-based choice, as ``{}`` (the model's own settings) or changes of ``beta``, ``gamma``
#: and, with kernel features, ``width_scale`` (a factor on the kernel widths). A ``gamma`` candidate, e.g.
#: ``{"gamma": 0.97}``, tries a longer horizon than the model's (a goal 80 steps away is worth ``0.9 ** 80 = 2e-4`` of
#: its reward, at 0.97 ``0.09``).
KERNEL_CANDIDATES: tuple[dict[str, float], ...] = ({}, {"beta": 0.4}, {"beta": 0.5}, {"width_scale": 1.25})
LINEAR_CANDIDATES: tuple[dict[str, float], ...] = ({}, {"beta": 0.4}, {"beta": 0.5})


def _set(config: Any, name: str, value: Any) -> None:
    object.__setattr__(config, name, value)


def _floats(name: str, value: Any, hint: str) -> np.ndarray:
    """``value`` as a float64 array, or a TypeError naming ``name`` when it holds something that is not a number."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:  # numpy's "could not convert string to float: 'a'" named nothing
        raise TypeError(f"{name} must hold numbers, got {value!r}; {hint}") from error


def hyperparameter(default: Any, doc: str, *, shown_default: str | None = None, compare: bool = True) -> Any:
    """A config field with its text: the one place a hyperparameter's default and documentation are written.

    ``metadata["doc"]`` is the text of the algorithms' ``:param:`` lines (:mod:`sb3_hapi._docs`) and of the guide's
    parameter lists (the ``hyperparameters`` directive in ``docs/conf.py``); ``shown_default``, where set, is what the
    guide shows instead of the default's value (a default that differs by algorithm).
    """
    metadata = {"doc": " ".join(doc.split()), **({"shown_default": shown_default} if shown_default else {})}
    return field(default=default, metadata=metadata, compare=compare)


def config_fields(config_class: type) -> tuple[str, ...]:
    """The hyperparameter names a config class owns (its constructor keywords)."""
    return tuple(f.name for f in dataclasses.fields(config_class) if f.init and not f.name.startswith("_"))


@dataclass(frozen=True)
class SolverConfig:
    """Policy iteration over LSTDQ (eq. 8): discount, relative ridge, iteration cap and weight tolerance."""

    gamma: float | str = hyperparameter("auto", """Discount factor. ``"auto"`` (the default) is the paper's 0.9, except
        where the model-based choice (HLSPI, HKLSPI) finds that every candidate fails from most of the collected starts
        in its model of the samples: the discount is then too short for the task, and the final tree is the first
        candidate refitted at the discount of the samples' horizon, ``0.01 ** (1 / H)`` within ``[0.9, 0.97]``, ``H``
        the median steps of the collected episodes that reached the goal (a goal ``H`` steps away keeps 1% of its
        reward; :func:`~sb3_hapi.core.horizon.horizon_gamma`). A flat algorithm (LSPI, KLSPI) has no model-based
        choice and fits at 0.9. ``"horizon"`` fits every candidate at the horizon's discount, with the paper's 0.9 as
        one more candidate; a float is that discount everywhere. Collection (the online estimate) uses 0.9 unless a
        float is given. ``hapi/gamma`` logs the fit's discount.""")
    ridge: float = hyperparameter(1e-3, """Relative ridge of every LSTDQ solve: ``ridge * mean(diag(Phi^T Phi))`` is
        added to the diagonal. A solve that still gives non-finite weights raises
        :class:`~sb3_hapi.core.lstdq.NumericalError`.""")
    max_iterations: int = hyperparameter(30, """Cap on policy iterations per API solve. Policy iteration also stops on
        convergence and on a repeated greedy policy (cycling); each node's ``info.stop_reason`` says which of these
        happened.""")
    tol: float = hyperparameter(1e-6, "Relative change of the weights below which policy iteration has converged.")
    bound_values: bool = hyperparameter(True, """An API solve (a tree node, the flat fit, the online estimate) whose
        values leave the range its rewards allow (a return lies between the worst reward forever and the best terminal
        reward, or the best step reward forever; 25% of that range is tolerated) is redone with a 10 x, then 100 x
        ridge: LSTDQ can diverge on sparse samples. A run still outside that range after 10 policy iterations is
        redone at once rather than run on to ``max_iterations``. The node's ``info.ridge_factor`` and the logger's
        ``hapi/raised_ridge_nodes`` record it, and a warning names the nodes. ``False`` solves once, as the paper
        does.""")

    def __post_init__(self) -> None:
        if not (isinstance(self.gamma, str) and self.gamma in GAMMA_RULES):
            _set(self, "gamma", check_real("gamma", self.gamma, 0.0, 1.0, hint="pass a discount factor such as "
                                           "gamma=0.9 (the paper's), 'auto' (the default) or 'horizon'"))
        _set(self, "ridge", check_real("ridge", self.ridge, 0.0, closed_low=True,
                                       hint="pass a small relative ridge such as ridge=1e-3 (in YAML: 1.0e-3)"))
        _set(self, "max_iterations", check_integer("max_iterations", self.max_iterations,
                                                   hint="pass a cap on policy iterations, e.g. max_iterations=30"))
        _set(self, "tol", check_real("tol", self.tol, 0.0, closed_low=True, hint="pass a small tolerance such as tol=1e-6"))
        if not isinstance(self.bound_values, bool | np.bool_):
            raise TypeError(f"bound_values must be True or False, got {self.bound_values!r}; pass bound_values=False for "
                            "the paper's LSPI (each solve once, whatever its values)")
        _set(self, "bound_values", bool(self.bound_values))

    def solver(self, feature_spec: FeatureSpec, n_actions: int) -> PolicyIterationSolver:
        """The API solver with these settings over ``feature_spec``."""
        from sb3_hapi.core.solver import PolicyIterationSolver
        rule = self.gamma if isinstance(self.gamma, str) else None
        return PolicyIterationSolver(feature_spec, n_actions, PAPER_GAMMA if rule else float(self.gamma), self.ridge,
                                     self.max_iterations, self.tol, bound_values=self.bound_values, gamma_rule=rule)


@dataclass(frozen=True)
class PolynomialConfig:
    """The polynomial basis of eq. (46): degree per state dimension and state scale ``s`` (``None``: 1 / max|bound|)."""

    degree: int = hyperparameter(4, "Polynomial degree per state dimension (the paper: 4).")
    feature_scale: float | tuple[float, ...] | None = hyperparameter(None, """The scale ``s`` of eq. (46), one number or
        one per dimension (the paper's chain: ``10/201``). ``None`` uses ``1 / max(|low|, |high|)`` per dimension of the
        observation space, so that the scaled state lies in [-1, 1].""")

    def __post_init__(self) -> None:
        _set(self, "degree", check_integer("degree", self.degree,
                                           hint="pass the polynomial degree of eq. (46), e.g. the paper's degree=4"))
        if self.feature_scale is not None:
            scale = np.atleast_1d(_floats("feature_scale", self.feature_scale, "pass e.g. feature_scale=10/201 (the "
                                          "paper's chain), one positive number per observation dimension, or None"))
            if scale.ndim != 1 or not np.all(np.isfinite(scale)) or not np.all(scale > 0):
                raise ValueError(f"feature_scale must be a positive finite number or one per observation dimension, got "
                                 f"{self.feature_scale!r}; pass e.g. feature_scale=10/201 (the paper's chain) or None")

    def feature_spec(self, low: np.ndarray, high: np.ndarray, width_scale: float = 1.0) -> FeatureSpec:
        """Fixed polynomial features for observations bounded by ``low``/``high``."""
        from sb3_hapi.core.solver import FixedFeatureSpec
        obs_dim = len(low)
        if self.feature_scale is None:
            scale: Any = tuple(1.0 / np.maximum(np.maximum(np.abs(low), np.abs(high)), 1e-12))
        elif np.ndim(self.feature_scale) == 0:
            scale = self.feature_scale
        else:
            scale = tuple(float(x) for x in self.feature_scale)  # type: ignore[union-attr]
            if len(scale) not in (1, obs_dim):
                raise ValueError(f"feature_scale has {len(scale)} entries but observations have {obs_dim} dimensions; "
                                 "give one scale per observation dimension, or a single number")
        return FixedFeatureSpec(PolynomialFeatures(self.degree, scale, obs_dim))


@dataclass(frozen=True)
class KernelConfig:
    """Gaussian kernel features (eqs. 47, 50) over an ALD-sparsified dictionary (or a fixed one)."""

    kernel_widths: float | tuple[float, ...] | None = hyperparameter(None, """One width ``sigma_j`` per state dimension
        (eq. 50), or one number for all. ``None`` uses a tenth of each dimension's observation range in up to 2
        dimensions: (0.2, 0.014) on mountain car, where the paper uses (0.5, 0.05). In d > 2 dimensions it uses
        ``100 ** (-1/d)`` of each range: 0.32 in 4-D (the 3-D mountain car), 0.46 in 6-D. A kernel of width ``f`` times
        the range covers about ``1/f`` cells per dimension, so the ALD dictionary grows like ``f ** -d``, and this
        fraction keeps it about as large as in 2-D (:func:`sb3_hapi.core.config.default_width_fraction`). A dimension
        whose observation space has an infinite bound has no range to take this fraction of: its width is the fraction
        of the range the samples span there (their 1%-99% quantiles), taken from the batch each dictionary is built
        from (:func:`sb3_hapi.core.solver.data_widths`). So is, in the final fit, a bounded dimension whose samples
        span less than half its range (a loose bound, such as Acrobot's velocities:
        :func:`sb3_hapi.core.solver.loose_bound_widths`); the online estimate keeps the bound range's width there,
        as its first batch does not yet span the task. The final fit also counts an angle observed as its cosine and
        sine (Acrobot) as one dimension, with the fraction of its period ``2 pi`` as the pair's width
        (:func:`sb3_hapi.core.solver.circle_widths`).""")
    dictionary: np.ndarray | None = hyperparameter(None, """A fixed array of centres ``(n, d)`` (eq. 47; the paper's
        chain: ``{10 i | i = -9..9}``). ``None`` builds an approximately-linearly-dependent (ALD) dictionary from the
        samples' states.""", compare=False)
    ald_threshold: float = hyperparameter(0.05, """The ALD threshold delta. A state joins the dictionary when its kernel
        residual against the current centres exceeds delta, so a smaller delta gives a larger dictionary. The paper
        states 0.01 (for the robot), and its configuration files use 0.01.""")
    max_dictionary_size: int = hyperparameter(500, """Cap on the number of ALD centres. Where the samples would give
        more, the capped centres are spread over all of them (:func:`sb3_hapi.core.features.covering_dictionary`).""")
    max_unknowns: int | None = hyperparameter(MAX_UNKNOWNS, """Cap on the unknowns of the LSTDQ system, actions x
        centres, whose solve costs grow with their cube: the ALD dictionary has at most ``max_unknowns // n_actions``
        centres where that is below ``max_dictionary_size`` (with the default, 500 centres up to 5 actions, 357 with
        7). ``None``: ``max_dictionary_size`` alone.""")

    def __post_init__(self) -> None:
        _set(self, "ald_threshold", check_real("ald_threshold", self.ald_threshold, 0.0, 1.0,
                                               hint="pass the ALD threshold delta, e.g. ald_threshold=0.05"))
        _set(self, "max_dictionary_size", check_integer("max_dictionary_size", self.max_dictionary_size,
                                                        hint="pass a cap on the ALD dictionary, e.g. 500"))
        if self.max_unknowns is not None:
            _set(self, "max_unknowns", check_integer("max_unknowns", self.max_unknowns, hint="pass a cap on actions x "
                                                     f"centres, e.g. {MAX_UNKNOWNS}, or None (max_dictionary_size alone)"))
        if self.kernel_widths is not None:
            widths = np.atleast_1d(_floats("kernel_widths", self.kernel_widths, "give one Gaussian width per observation "
                                           "dimension, e.g. kernel_widths=(0.5, 0.05) on mountain car, or None"))
            if widths.ndim != 1 or not np.all(np.isfinite(widths)) or not np.all(widths > 0):
                raise ValueError(f"kernel_widths must be positive and finite, got {self.kernel_widths!r}; give one Gaussian "
                                 "width per observation dimension, e.g. kernel_widths=(0.5, 0.05) on mountain car")
            _set(self, "kernel_widths", float(widths[0]) if np.ndim(self.kernel_widths) == 0
                 else tuple(float(w) for w in widths))
        if self.dictionary is not None:
            centres = _floats("dictionary", self.dictionary, "pass the centres of eq. (47) as an array of states (n, d), "
                              "or None for an ALD dictionary")
            centres = centres.reshape(-1, 1) if centres.ndim == 1 else centres
            if centres.ndim != 2 or len(centres) == 0 or not np.all(np.isfinite(centres)):
                raise ValueError(f"dictionary must be a non-empty finite array of states (n, d), got shape "
                                 f"{centres.shape}; pass the centres of eq. (47), or None for an ALD dictionary")
            _set(self, "dictionary", centres)

    def check_dimension(self, obs_dim: int) -> None:
        """Raise a ValueError when the widths or the dictionary do not match ``obs_dim``."""
        if isinstance(self.kernel_widths, tuple) and len(self.kernel_widths) != obs_dim:
            raise ValueError(f"kernel_widths has {len(self.kernel_widths)} entries but observations have {obs_dim} "
                             "dimensions; give one width per observation dimension (or a single number for all)")
        if self.dictionary is not None and self.dictionary.shape[1] != obs_dim:
            raise ValueError(f"dictionary has states of dimension {self.dictionary.shape[1]}, observations have {obs_dim}; "
                             "pass centres of shape (n, observation dimension)")

    def widths(self, low: np.ndarray, high: np.ndarray) -> tuple[float, ...]:
        """One width per dimension: the given ones, or :func:`default_width_fraction` of each observation range."""
        if self.kernel_widths is None:
            return tuple(float(w) for w in np.maximum(default_width_fraction(len(low)) * (high - low), 1e-12))
        return tuple(float(w) for w in np.broadcast_to(np.asarray(self.kernel_widths, dtype=float), low.shape))

    def dictionary_cap(self, n_actions: int | None) -> int:
        """The most ALD centres: ``max_dictionary_size``, and at most ``max_unknowns // n_actions``."""
        if self.max_unknowns is None or n_actions is None:
            return self.max_dictionary_size
        return max(1, min(self.max_dictionary_size, self.max_unknowns // max(int(n_actions), 1)))

    def feature_spec(self, low: np.ndarray, high: np.ndarray, width_scale: float = 1.0,
                     unbounded: np.ndarray | None = None, n_actions: int | None = None) -> FeatureSpec:
        """ALD kernel features (or fixed centres) with the widths scaled by ``width_scale``.

        :param unbounded: per dimension, whether the observation space has no finite range there; without given
            ``kernel_widths`` such a dimension's width is :func:`default_width_fraction` of the observed range
            (of the batch each dictionary is built from), not of the placeholder bounds ``low``/``high``.
        :param n_actions: the actions, for the dictionary's cap (:meth:`dictionary_cap`).
        """
        from sb3_hapi.core.solver import AldKernelSpec, FixedFeatureSpec
        self.check_dimension(len(low))
        widths = tuple(w * width_scale for w in self.widths(low, high))
        if self.dictionary is not None:
            return FixedFeatureSpec(KernelFeatures(self.dictionary, np.asarray(widths)))
        fractions = default = None
        free = ~np.isfinite(high - low) if unbounded is None else np.asarray(unbounded, dtype=bool)
        if self.kernel_widths is None and unbounded is not None:
            default = default_width_fraction(len(low))
            fractions = tuple(default * width_scale if f else None for f in free) if free.any() else None
        bounds = tuple(None if f else (float(lo), float(hi)) for f, lo, hi in zip(free, low, high, strict=True))
        return AldKernelSpec(widths, self.ald_threshold, self.dictionary_cap(n_actions), fractions, bounds, default)


#: One candidate of the model-based choice: ``(beta, width_scale, gamma)``; ``gamma=None`` is the model's own discount.
Candidate = tuple[float, float, float | None]


def candidate_settings(candidates: Sequence[Mapping[str, float]] | Sequence[tuple[float, ...]], beta: float,
                       allowed: tuple[str, ...] = ("beta", "width_scale", "gamma")) -> tuple[Candidate, ...]:
    """``(beta, width_scale, gamma)`` per candidate, the model's own settings first, duplicates dropped.

    A stored ``(beta, width_scale)`` pair (models saved before candidates could change ``gamma``) keeps the model's
    discount.
    """
    if isinstance(candidates, Mapping | str) or not isinstance(candidates, Sequence) or not candidates:
        raise ValueError(f"candidates must be a non-empty list of dicts, got {candidates!r}; pass e.g. "
                         "candidates=[{}, {'beta': 0.4}] ({} is the model's own settings)")
    out: list[Candidate] = [(beta, 1.0, None)]
    for candidate in candidates:
        if isinstance(candidate, tuple) and len(candidate) in (2, 3):  # already a stored candidate
            candidate = dict(zip(("beta", "width_scale", "gamma"), candidate, strict=False))
            if candidate.get("gamma") is None:
                candidate.pop("gamma", None)
        if not isinstance(candidate, Mapping) or set(candidate) - set(allowed):
            raise ValueError(f"each candidate must be a dict with keys from {allowed}, got {candidate!r}"
                             + ("" if "width_scale" in allowed else " (width_scale needs kernel features: HKLSPI)"))
        b = check_real("candidate beta", candidate.get("beta", beta), 0.0, 1.0, hint="pass e.g. {'beta': 0.4}")
        w = check_real("candidate width_scale", candidate.get("width_scale", 1.0), 0.0,
                       hint="pass a positive factor on the kernel widths, e.g. {'width_scale': 1.25}")
        g = None if candidate.get("gamma") is None else check_real(
            "candidate gamma", candidate["gamma"], 0.0, 1.0, hint="pass a discount factor, e.g. {'gamma': 0.97}")
        if "width_scale" not in allowed and w != 1.0:
            raise ValueError(f"candidate width_scale={w:g} needs kernel features: use HKLSPI, or drop width_scale")
        out.append((float(b), float(w), g))
    return tuple(dict.fromkeys(out))


@dataclass(frozen=True)
class HierarchyConfig:
    """Algorithm 1 (decomposition, eqs. 19-23) and the model-based choice of the final tree (beyond the paper)."""

    beta: float = hyperparameter(0.3, """Threshold factor of eq. (19): ``mu_i = beta * max V_i`` over node ``i``'s
        samples (the paper: 0.3).""")
    n_min: int = hyperparameter(100, """The decomposition stops when at most ``n_min`` samples remain (the paper: 100,
        and 20 on the chain).""")
    max_depth: int = hyperparameter(50, "Cap on the number of nodes.")
    terminal_reward: float | str = hyperparameter("auto", """The reward ``r_T`` given to boundary samples (eq. 16).
        ``"auto"`` uses the largest reward seen on a terminated sample (100 on the paper's tasks), and any float may be
        given.""")
    shared_features: bool = hyperparameter(True, """Every node uses the root's features (its ALD dictionary). Each
        node's normal equations are then derived from its parent's by removing and relabelling rows, so a whole tree
        costs about one system build. ``False`` builds an ALD dictionary per node from its own samples, as KLSPI run on
        each sub-MDP would.""")
    node_init: str = hyperparameter("parent", """The initial policy of a node's policy iteration: ``"parent"`` (the
        parent's final policy, a warm start) or ``"random"`` (a fresh seeded random policy, as the root's).""")
    split_tolerance: float = hyperparameter(0.01, """Beyond the paper: a node whose greedy action differs from its
        parent's on fewer than this fraction of its samples ends the tree, since its split changed (almost) nothing;
        each node's fraction is ``TreeNode.changed_actions``. ``0`` is the paper's rule (stop at ``n_min`` samples
        only).""")
    selection: str | None = hyperparameter("model", """How the final tree is chosen (beyond the paper). ``"model"``:
        fit one tree per candidate on the same samples, roll each tree's policy out in a k-nearest-neighbour
        local-linear model of the samples from the collected episodes' start states, and keep the tree with the fewest
        predicted steps to the goal, with no environment interaction (:mod:`sb3_hapi.core.selection`). Without
        terminal samples or identifiable start states the model's own settings are fitted alone. ``None`` fits one
        tree, as the paper does.""")
    candidates: Any = hyperparameter(KERNEL_CANDIDATES, """The candidate trees, as a list of dicts of ``beta``,
        ``gamma`` and (HKLSPI) ``width_scale``, a factor on the kernel widths. A ``gamma`` entry fits that candidate
        with another discount, e.g. ``{"gamma": 0.97}`` for a longer horizon where goals lie 50 or more steps away.
        ``{}`` stands for the model's own settings, which are always the first candidate. The flat fit is always
        considered too, after the listed candidates.""",
        shown_default=f"HLSPI ``{LINEAR_CANDIDATES}``, HKLSPI ``{KERNEL_CANDIDATES}``")
    model_neighbours: int = hyperparameter(8, "Neighbours of each local-linear fit in the selection's model of the "
                                              "dynamics.")
    selection_threads: int | None = hyperparameter(None, """Threads that fit the candidates: ``None`` uses one per core
        (at most one per candidate), ``1`` fits them inline. The choice does not depend on it.""")

    def __post_init__(self) -> None:
        _set(self, "beta", check_real("beta", self.beta, 0.0, 1.0,
                                      hint="pass the threshold factor of eq. (19), e.g. the paper's beta=0.3"))
        _set(self, "n_min", check_integer("n_min", self.n_min,
                                          hint="pass N_min of Algorithm 1, e.g. the paper's n_min=100 (20 on the chain)"))
        _set(self, "max_depth", check_integer("max_depth", self.max_depth,
                                              hint="pass a cap on the number of tree nodes, e.g. max_depth=50"))
        if isinstance(self.terminal_reward, str) and self.terminal_reward != "auto":
            raise ValueError(f"terminal_reward must be a float or 'auto', got {self.terminal_reward!r}; pass the goal "
                             "reward, e.g. terminal_reward=100.0, or 'auto' (the largest terminal reward seen)")
        if not isinstance(self.terminal_reward, str):
            _set(self, "terminal_reward", check_real("terminal_reward", self.terminal_reward, -np.inf,
                                                     hint="pass the goal reward, e.g. terminal_reward=100.0, or 'auto'"))
        _set(self, "split_tolerance", check_real(
            "split_tolerance", self.split_tolerance, 0.0, 1.0, closed_low=True, closed_high=True,
            hint="pass a fraction of a node's samples, e.g. split_tolerance=0.01, or 0 for the paper's rule (stop at "
                 "n_min samples only)"))
        _set(self, "shared_features", bool(self.shared_features))
        check_choice("node_init", self.node_init, ("parent", "random"), hint="'parent' warm-starts from the parent "
                     "node's policy (the default), 'random' draws a fresh random policy per node")
        check_choice("selection", self.selection, ("model", None), hint="'model' chooses among the candidate trees by "
                     "steps to the goal predicted in a model of the samples, None fits one tree")
        _set(self, "model_neighbours", check_integer("model_neighbours", self.model_neighbours, 2,
                                                     hint="pass the neighbours of the selection's local-linear model, e.g. 8"))
        if self.selection_threads is not None:
            _set(self, "selection_threads", check_integer("selection_threads", self.selection_threads,
                                                          hint="pass e.g. selection_threads=2, or None for one per core"))
        _set(self, "candidates", candidate_settings(self.candidates, self.beta))

    def replace(self, **changes: Any) -> HierarchyConfig:
        """A checked copy with ``changes``; a new ``beta`` keeps the candidates' other betas."""
        if "beta" in changes and "candidates" not in changes:
            changes["candidates"] = self.candidates[1:] or ({},)
        return dataclasses.replace(self, **changes)

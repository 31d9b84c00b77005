"""LSPI, KLSPI, HLSPI and HKLSPI: the paper's algorithms as Stable-Baselines3 off-policy algorithms."""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_hapi.common import ApiAlgorithm, HierarchyConfig, check_integer, check_real
from sb3_hapi.core.features import KernelFeatures, PolynomialFeatures
from sb3_hapi.core.solver import AldKernelSpec, ApiSolver, FeatureSpec, FixedFeatureSpec

__all__ = ["HIERARCHY_ARGUMENTS", "HKLSPI", "HLSPI", "KERNEL_CANDIDATES", "KLSPI", "LINEAR_CANDIDATES", "LSPI"]

# Default Gaussian width per state dimension, as a fraction of the observation range: (0.2, 0.014) on
# mountain car. The paper's (0.5, 0.05) is a quarter of the range; narrower kernels measured better
# (docs/results: success 0.40 -> 1.00 at N = 10 with sticky exploration). The `paper` configs restore it.
DEFAULT_WIDTH_FRACTION = 0.1


#: Candidate trees of the model-based selection (HKLSPI): ``{}`` is the model's own settings; the others change
#: ``beta`` (eq. 19) or scale the kernel widths. Chosen from ten candidates on 40 seeds of mountain car (README,
#: 'The model-based choice'; `benchmarks/ablation.py` measures the betas-only set).
KERNEL_CANDIDATES: tuple[dict[str, float], ...] = ({}, {"beta": 0.4}, {"beta": 0.5}, {"width_scale": 1.25})
#: HLSPI's candidates (polynomial features: beta only).
LINEAR_CANDIDATES: tuple[dict[str, float], ...] = ({}, {"beta": 0.4}, {"beta": 0.5})


def _candidates(candidates: Sequence[Mapping[str, float]], beta: float, kernel: bool) -> tuple[tuple[float, float], ...]:
    """``(beta, width_scale)`` per candidate, the model's own settings first, duplicates dropped."""
    if isinstance(candidates, Mapping | str) or not isinstance(candidates, Sequence) or not candidates:
        raise ValueError(f"candidates must be a non-empty list of dicts, got {candidates!r}; pass e.g. "
                         "candidates=[{}, {'beta': 0.4}] ({} is the model's own settings)")
    allowed = ("beta", "width_scale") if kernel else ("beta",)
    out = [(beta, 1.0)]
    for candidate in candidates:
        if not isinstance(candidate, Mapping) or set(candidate) - set(allowed):
            raise ValueError(f"each candidate must be a dict with keys from {allowed}, got {candidate!r}"
                             + ("" if kernel else " (width_scale needs kernel features: HKLSPI)"))
        b = check_real("candidate beta", candidate.get("beta", beta), 0.0, 1.0, hint="pass e.g. {'beta': 0.4}")
        w = check_real("candidate width_scale", candidate.get("width_scale", 1.0), 0.0,
                       hint="pass a positive factor on the kernel widths, e.g. {'width_scale': 1.25}")
        out.append((float(b), float(w)))
    return tuple(dict.fromkeys(out))


def _hierarchy(
    beta: float, n_min: int, max_depth: int, terminal_reward: float | str, shared_features: bool, node_init: str,
    selection: str | None = None, candidates: Sequence[Mapping[str, float]] = ({},), model_neighbours: int = 8,
    selection_threads: int | None = None, kernel: bool = False,
) -> HierarchyConfig:
    beta = check_real("beta", beta, 0.0, 1.0, hint="pass the threshold factor of eq. (19), e.g. the paper's beta=0.3")
    n_min = check_integer("n_min", n_min, hint="pass N_min of Algorithm 1, e.g. the paper's n_min=100 (20 on the chain)")
    max_depth = check_integer("max_depth", max_depth, hint="pass a cap on the number of tree nodes, e.g. max_depth=50")
    if isinstance(terminal_reward, str):
        if terminal_reward != "auto":
            raise ValueError(f"terminal_reward must be a float or 'auto', got {terminal_reward!r}; pass e.g. the goal reward "
                             "terminal_reward=100.0, or 'auto' (the largest terminal reward seen)")
    else:
        terminal_reward = check_real("terminal_reward", terminal_reward, -np.inf,
                                     hint="pass the goal reward, e.g. terminal_reward=100.0, or 'auto'")
    if node_init not in ("parent", "random"):
        raise ValueError(f"node_init must be 'parent' or 'random', got {node_init!r}; pass 'parent' (warm start from the "
                         "parent node's policy, the default) or 'random' (a fresh random policy per node)")
    if selection not in ("model", None):
        raise ValueError(f"selection must be 'model' or None, got {selection!r}; pass 'model' (choose among the candidate "
                         "trees by steps to the goal predicted in a model of the samples) or None (one tree)")
    model_neighbours = check_integer("model_neighbours", model_neighbours, 2,
                                     hint="pass the neighbours of the selection's local-linear model, e.g. 8")
    if selection_threads is not None:
        selection_threads = check_integer("selection_threads", selection_threads,
                                          hint="pass e.g. selection_threads=2, or None for one per core")
    return HierarchyConfig(beta, n_min, max_depth, terminal_reward, bool(shared_features), node_init, selection,
                           _candidates(candidates, beta, kernel), model_neighbours, selection_threads)


#: Keyword arguments only the hierarchical algorithms (HLSPI, HKLSPI) take.
HIERARCHY_ARGUMENTS = ("beta", "n_min", "max_depth", "terminal_reward", "shared_features", "node_init", "selection",
                       "candidates", "model_neighbours", "selection_threads")


def _check_keywords(algo: type[ApiAlgorithm], kwargs: dict[str, Any]) -> None:
    """A TypeError naming an unknown keyword argument, with the closest valid one (rl-zoo3 YAML typos)."""
    known: set[str] = set()
    for cls in algo.__mro__:
        if "__init__" in cls.__dict__ and issubclass(cls, ApiAlgorithm):
            known |= {name for name, p in inspect.signature(cls.__dict__["__init__"]).parameters.items()
                      if p.kind is p.KEYWORD_ONLY}
    for name in kwargs:
        if name in known:
            continue
        if name in HIERARCHY_ARGUMENTS:
            raise TypeError(f"{algo.__name__} got {name}=, a hierarchy argument, but {algo.__name__} is flat: use "
                            f"H{algo.__name__} for the HAPI decomposition, or drop {name}")
        close = difflib.get_close_matches(name, sorted(known), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise TypeError(f"{algo.__name__} got an unknown keyword argument {name!r}{hint}; "
                        f"see help({algo.__name__}) for its hyperparameters")


class _PolynomialMixin(ApiAlgorithm):
    """Linear features: the polynomial basis of eq. (46) per state dimension."""

    _saved_attributes = (*ApiAlgorithm._saved_attributes, "degree", "feature_scale")
    degree: int
    feature_scale: float | Sequence[float] | None

    def _init_polynomial(self, degree: int, feature_scale: float | Sequence[float] | None) -> None:
        self.degree = check_integer("degree", degree, hint="pass the polynomial degree of eq. (46), e.g. the paper's degree=4")
        if feature_scale is not None:
            scale = np.atleast_1d(np.asarray(feature_scale, dtype=float))
            if scale.ndim != 1 or not np.all(np.isfinite(scale)) or not np.all(scale > 0):
                raise ValueError(f"feature_scale must be a positive finite number or one per observation dimension, got "
                                 f"{feature_scale!r}; pass e.g. feature_scale=10/201 (the paper's chain) or None")
        self.feature_scale = feature_scale

    def _feature_spec(self) -> FeatureSpec:
        if self.feature_scale is None:
            low, high = self._obs_bounds()
            scale: Any = tuple(1.0 / np.maximum(np.maximum(np.abs(low), np.abs(high)), 1e-12))
        elif np.ndim(self.feature_scale) == 0:
            scale = self.feature_scale
        else:
            scale = tuple(float(x) for x in self.feature_scale)  # type: ignore[union-attr]
            if len(scale) not in (1, self.obs_dim):
                raise ValueError(
                    f"feature_scale has {len(scale)} entries but observations have {self.obs_dim} dimensions; "
                    "give one scale per observation dimension, or a single number"
                )
        return FixedFeatureSpec(PolynomialFeatures(self.degree, scale, self.obs_dim))


class _KernelMixin(ApiAlgorithm):
    """Gaussian kernel features (eqs. 47, 50) over an ALD-sparsified or a fixed dictionary."""

    _saved_attributes = (*ApiAlgorithm._saved_attributes, "kernel_widths", "dictionary", "ald_threshold")
    kernel_widths: Sequence[float] | None
    dictionary: np.ndarray | None
    ald_threshold: float
    max_dictionary_size: int

    def _init_kernel(self, kernel_widths: Sequence[float] | float | None, dictionary: Any, ald_threshold: float,
                     max_dictionary_size: int) -> None:
        self.ald_threshold = check_real("ald_threshold", ald_threshold, 0.0, 1.0,
                                        hint="pass the ALD threshold delta, e.g. ald_threshold=0.05 (the paper's robot: 0.01)")
        self.max_dictionary_size = check_integer("max_dictionary_size", max_dictionary_size,
                                                 hint="pass a cap on the ALD dictionary, e.g. max_dictionary_size=500")
        obs_dim = self.obs_dim if getattr(self, "observation_space", None) is not None else None
        if kernel_widths is not None:
            widths = np.asarray(kernel_widths, dtype=float)
            if widths.ndim == 0 and obs_dim is not None:
                widths = np.full(obs_dim, float(widths))  # one width for every dimension (the paper's robot: 4)
            widths = np.atleast_1d(widths)
            if widths.ndim != 1 or not np.all(np.isfinite(widths)) or not np.all(widths > 0):
                raise ValueError(f"kernel_widths must be positive and finite, got {kernel_widths!r}; give one Gaussian width "
                                 "per observation dimension, e.g. kernel_widths=(0.5, 0.05) on mountain car")
            if obs_dim is not None and len(widths) != obs_dim:
                raise ValueError(
                    f"kernel_widths has {len(widths)} entries but observations have {obs_dim} dimensions; "
                    "give one width per observation dimension (or a single number for all)"
                )
            kernel_widths = tuple(float(w) for w in widths)
        if dictionary is not None:
            dictionary = np.asarray(dictionary, dtype=np.float64)
            dictionary = dictionary.reshape(-1, 1) if dictionary.ndim == 1 else dictionary
            if dictionary.ndim != 2 or len(dictionary) == 0 or not np.all(np.isfinite(dictionary)):
                raise ValueError(f"dictionary must be a non-empty finite array of states (n, d), got shape "
                                 f"{dictionary.shape}; pass the centres of eq. (47), or None for an ALD dictionary")
            if obs_dim is not None and dictionary.shape[1] != obs_dim:
                raise ValueError(f"dictionary has states of dimension {dictionary.shape[1]}, observations have {obs_dim}; "
                                 "pass centres of shape (n, observation dimension)")
        self.kernel_widths = kernel_widths  # type: ignore[assignment]
        self.dictionary = dictionary

    def _widths(self) -> tuple[float, ...]:
        if self.kernel_widths is not None:
            return tuple(self.kernel_widths)
        low, high = self._obs_bounds()
        return tuple(float(w) for w in np.maximum(DEFAULT_WIDTH_FRACTION * (high - low), 1e-12))

    def _feature_spec(self, width_scale: float = 1.0) -> FeatureSpec:
        widths = tuple(w * width_scale for w in self._widths())
        if self.dictionary is not None:
            return FixedFeatureSpec(KernelFeatures(self.dictionary, np.asarray(widths)))
        return AldKernelSpec(widths, self.ald_threshold, self.max_dictionary_size)

    def _candidate_solver(self, width_scale: float) -> ApiSolver:
        if width_scale == 1.0:
            return self.solver
        return dataclasses.replace(self.solver, feature_spec=self._feature_spec(width_scale))


_COMMON_DOC = """
    Common keyword arguments (all algorithms):

    :param gamma: discount factor (paper: 0.9).
    :param ridge: relative ridge of every LSTDQ solve (times the mean diagonal of ``Phi^T Phi``).
    :param max_iterations: cap on policy iterations per API solve.
    :param tol: relative weight-change tolerance that stops policy iteration.
    :param exploration_rate: eta of the epsilon-greedy collection (paper: 0.1).
    :param sticky_steps: a random exploratory action is held this many steps (default 10; 1: the paper's plain
        epsilon-greedy). Held actions explore the swing-up much further (success at N = 10: 0.40 -> 0.75).
    :param collection_episodes: episodes collected by ``learn()`` without ``total_timesteps`` (paper: 10).
    :param collection_policy: ``"online"`` (the paper: online flat API) or ``"tree"`` (hierarchical algorithms:
        collect with the combined policy once a goal was reached, refitted at most every ``tree_refit_freq`` steps and
        only after a re-solve grew the online batch).
    :param train_freq: the online API is re-solved on the buffer at most every ``train_freq`` steps.
    :param resolve_growth: ... and only once the buffer grew by this fraction since the last solve (default 0.2;
        0: every ``train_freq`` steps). A geometric schedule keeps the total re-solve cost linear in the samples.
    :param learning_starts: steps of uniformly random actions before the first online solve.
    :param buffer_size: replay buffer capacity.
    :param blas_threads: BLAS threads while fitting (default 1: fastest for these small systems on a
        shared machine; ``None`` leaves the BLAS default, better for 10^6-sample fits on many cores).
    :param seed: seeds exploration, the random initial policies and the environment.
"""


class LSPI(_PolynomialMixin):
    """Least-squares policy iteration (Lagoudakis and Parr) with the polynomial basis of eq. (46).

    :param policy: ``"HAPIPolicy"``, or an environment id when it is the only positional argument.
    :param env: the environment (an instance or a registered id).
    :param degree: polynomial degree per state dimension (paper: 4).
    :param feature_scale: state scale ``s`` of eq. (46) (paper, chain: 10/201); ``None``: ``1 / max|bound|``
        per dimension, so the scaled state lies in [-1, 1].
    """

    __doc__ = (__doc__ or "") + _COMMON_DOC

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, *, degree: int = 4,
                 feature_scale: float | Sequence[float] | None = None, **kwargs: Any):
        _check_keywords(type(self), kwargs)
        self._init_polynomial(degree, feature_scale)
        super().__init__(policy, env, **kwargs)


class KLSPI(_KernelMixin):
    """Kernel-based LSPI (Xu et al. 2007): Gaussian kernel features over an ALD dictionary.

    :param policy: ``"HAPIPolicy"``, or an environment id when it is the only positional argument.
    :param env: the environment (an instance or a registered id).
    :param kernel_widths: one Gaussian width per state dimension (eq. 50; paper, mountain car: (0.5, 0.05));
        ``None``: a tenth of each dimension's range ((0.2, 0.014) on mountain car).
    :param dictionary: a fixed dictionary of states ``(n, d)`` (eq. 47) instead of ALD sparsification.
    :param ald_threshold: ALD threshold delta (paper, robot: 0.01).
    :param max_dictionary_size: cap on the ALD dictionary.
    """

    __doc__ = (__doc__ or "") + _COMMON_DOC

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, *, kernel_widths: Sequence[float] | float | None = None,
                 dictionary: Any = None, ald_threshold: float = 0.05, max_dictionary_size: int = 500, **kwargs: Any):
        init_setup_model = kwargs.pop("_init_setup_model", True)
        _check_keywords(type(self), kwargs)
        # The widths are checked against the observation space, known only once SB3 has the env.
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        self._init_kernel(kernel_widths, dictionary, ald_threshold, max_dictionary_size)
        if init_setup_model:
            self._setup_model()


_HIER_DOC = """
    Hierarchy (Algorithm 1):

    :param beta: threshold factor of eq. (19), ``mu_i = beta * max V_i`` (paper: 0.3).
    :param n_min: the decomposition stops when at most ``n_min`` samples remain (paper: 100; chain: 20).
    :param max_depth: cap on the number of nodes.
    :param terminal_reward: ``r_T`` given to boundary samples (eq. 16); ``"auto"``: the largest terminal reward seen.
    :param shared_features: every node uses the root's features (dictionary); ``False``: each node builds its own
        ALD dictionary from its samples, as KLSPI run on the sub-MDP would (measured: no loss in success, fewer steps).
    :param node_init: initial policy of each node's policy iteration: ``"parent"`` (the parent's final policy, a warm
        start; default) or ``"random"`` (a fresh seeded random policy, as the root's).

    Choice of the final tree (beyond the paper; **model-based**, :mod:`sb3_hapi.core.selection`):

    :param selection: ``"model"`` (default): fit one tree per candidate on the same samples, roll each tree's policy out
        in a k-nearest-neighbour local-linear model of the samples from the collected episodes' start states, and keep
        the tree with the fewest predicted steps to the goal (no environment interaction). ``None``: one tree (the paper).
        Without terminal samples or identifiable start states the model's own settings are fitted alone.
    :param candidates: the candidate trees, dicts of ``beta`` and (HKLSPI) ``width_scale`` (a factor on the kernel
        widths); ``{}`` is the model's own settings, always the first candidate.
    :param model_neighbours: neighbours of each local-linear fit of the selection's model.
    :param selection_threads: threads fitting the candidates (``None``, the default: one per core, at most one per
        candidate; 1: inline). On mountain car's ~5,000 samples two threads fit the four candidates in 1.55 s against
        1.79 s (median of 5; the fits are many small numpy calls, partly holding the GIL). The choice is the same.
"""


class HLSPI(LSPI):
    """Hierarchical LSPI: HAPI's binary-tree decomposition over LSPI with polynomial features."""

    __doc__ = (__doc__ or "") + _HIER_DOC + (LSPI.__doc__ or "")
    hierarchical = True

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, *, beta: float = 0.3, n_min: int = 100,
                 max_depth: int = 50, terminal_reward: float | str = "auto", shared_features: bool = True,
                 node_init: str = "parent", selection: str | None = "model",
                 candidates: Sequence[Mapping[str, float]] = LINEAR_CANDIDATES, model_neighbours: int = 8,
                 selection_threads: int | None = None, **kwargs: Any):
        hierarchy = _hierarchy(beta, n_min, max_depth, terminal_reward, shared_features, node_init, selection, candidates,
                               model_neighbours, selection_threads, kernel=False)
        super().__init__(policy, env, hierarchy=hierarchy, **kwargs)


class HKLSPI(KLSPI):
    """Hierarchical KLSPI: HAPI's binary-tree decomposition over KLSPI (kernel features, ALD dictionary)."""

    __doc__ = (__doc__ or "") + _HIER_DOC + (KLSPI.__doc__ or "")
    hierarchical = True

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, *, beta: float = 0.3, n_min: int = 100,
                 max_depth: int = 50, terminal_reward: float | str = "auto", shared_features: bool = True,
                 node_init: str = "parent", selection: str | None = "model",
                 candidates: Sequence[Mapping[str, float]] = KERNEL_CANDIDATES, model_neighbours: int = 8,
                 selection_threads: int | None = None, **kwargs: Any):
        hierarchy = _hierarchy(beta, n_min, max_depth, terminal_reward, shared_features, node_init, selection, candidates,
                               model_neighbours, selection_threads, kernel=True)
        super().__init__(policy, env, hierarchy=hierarchy, **kwargs)

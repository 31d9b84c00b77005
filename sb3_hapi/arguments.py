"""The keyword arguments of the algorithms, for type checkers and IDEs (``**kwargs: Unpack[HKLSPIArguments]``) and
for ``help()`` (:func:`explicit_signature` lists them with their defaults, taken from the config dataclasses)."""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping, Sequence
from typing import Any, TypedDict

import numpy as np

from sb3_hapi.collection import CollectionConfig
from sb3_hapi.core.config import HierarchyConfig, SolverConfig

__all__ = ["HKLSPIArguments", "HLSPIArguments", "KLSPIArguments", "LSPIArguments", "explicit_signature"]


class _Common(TypedDict, total=False):
    gamma: float
    ridge: float
    max_iterations: int
    tol: float
    exploration_rate: float
    sticky_steps: int
    collection_episodes: int
    collection_policy: str
    tree_refit_freq: int
    train_freq: int | tuple[int, str]
    resolve_growth: float
    learning_starts: int
    buffer_size: int
    blas_threads: int | None
    policy_kwargs: dict[str, Any] | None
    tensorboard_log: str | None
    verbose: int
    seed: int | None
    device: str
    _init_setup_model: bool


class _Hierarchy(TypedDict, total=False):
    beta: float
    n_min: int
    max_depth: int
    terminal_reward: float | str
    shared_features: bool
    node_init: str
    selection: str | None
    candidates: Sequence[Mapping[str, float]]
    model_neighbours: int
    selection_threads: int | None


class LSPIArguments(_Common, total=False):
    """Keyword arguments of :class:`~sb3_hapi.LSPI`."""

    degree: int
    feature_scale: float | Sequence[float] | None


class KLSPIArguments(_Common, total=False):
    """Keyword arguments of :class:`~sb3_hapi.KLSPI`."""

    kernel_widths: float | Sequence[float] | None
    dictionary: np.ndarray | None
    ald_threshold: float
    max_dictionary_size: int


class HLSPIArguments(LSPIArguments, _Hierarchy, total=False):
    """Keyword arguments of :class:`~sb3_hapi.HLSPI`."""


class HKLSPIArguments(KLSPIArguments, _Hierarchy, total=False):
    """Keyword arguments of :class:`~sb3_hapi.HKLSPI`."""


_SB3_DEFAULTS = {"policy_kwargs": None, "tensorboard_log": None, "verbose": 0, "seed": None, "device": "auto"}


def explicit_signature(feature_config: type, hierarchical: bool, candidates: Any) -> inspect.Signature:
    """``(policy, env, *, <every hyperparameter with its default>, <SB3's arguments>)`` of an algorithm."""
    groups: list[type] = [feature_config, *([HierarchyConfig] if hierarchical else []), SolverConfig, CollectionConfig]
    keyword = inspect.Parameter.KEYWORD_ONLY
    parameters = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD),
                  inspect.Parameter("policy", inspect.Parameter.POSITIONAL_OR_KEYWORD, default="HAPIPolicy"),
                  inspect.Parameter("env", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None)]
    for group in groups:
        for field in dataclasses.fields(group):
            default = candidates if field.name == "candidates" else field.default
            parameters.append(inspect.Parameter(field.name, keyword, default=default, annotation=field.type))
    parameters += [inspect.Parameter(name, keyword, default=default) for name, default in _SB3_DEFAULTS.items()]
    return inspect.Signature(parameters)

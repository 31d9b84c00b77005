"""The keyword arguments of the algorithms, for type checkers and IDEs (``**kwargs: Unpack[HKLSPIArguments]``) and
for ``help()`` (:func:`explicit_signature` lists them with their defaults, taken from the config dataclasses)."""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Mapping, Sequence
from typing import Any, TypedDict

import numpy as np

from sb3_hapi.collection import CollectionConfig
from sb3_hapi.core.config import HierarchyConfig, SolverConfig, candidate_pairs, config_fields
from sb3_hapi.core.validation import numeric

__all__ = ["HKLSPIArguments", "HLSPIArguments", "KLSPIArguments", "LSPIArguments", "explicit_signature", "validate"]

HIERARCHY_ARGUMENTS = config_fields(HierarchyConfig)


class _Common(TypedDict, total=False):
    gamma: float
    ridge: float
    max_iterations: int
    tol: float
    bound_values: bool
    exploration_rate: float
    sticky_steps: int | None
    collection_episodes: int
    goal_episodes: int | None
    max_collection_steps: int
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
    split_tolerance: float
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


def validate(algo: Any, given: dict[str, Any], saved: dict[str, Any] | None = None) -> dict[str, Any]:
    """The checked attribute values of algorithm class ``algo`` for the hyperparameters ``given``.

    The one gate of the constructor, ``load(**kwargs)`` and rl-zoo3 YAML: each value goes through its config's checks
    (over the ``saved`` hierarchy when loading; only the given names are returned then). Numeric strings count as the
    numbers they spell (PyYAML reads ``1e-3`` without a dot as the string ``"1e-3"``). Raises a TypeError for an
    unknown or misplaced name, with the closest valid one, and the config's TypeError/ValueError for a bad value.
    """
    given = {name: numeric(value) for name, value in given.items()}
    groups: list[type] = [SolverConfig, CollectionConfig, algo.feature_config]
    known = {name for group in groups for name in config_fields(group)}
    name_ = algo.__name__
    for name in given:
        if name in known or (algo.hierarchical and name in HIERARCHY_ARGUMENTS):
            continue
        if name in HIERARCHY_ARGUMENTS:
            raise TypeError(f"{name_} got {name}=, a hierarchy argument, but {name_} is flat: use H{name_} for the HAPI "
                            f"decomposition, or drop {name}")
        close = difflib.get_close_matches(name, sorted(known | set(HIERARCHY_ARGUMENTS)), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise TypeError(f"{name_} got an unknown keyword argument {name!r}{hint}; see help({name_}) for its hyperparameters")
    values: dict[str, Any] = {}
    for group in groups:  # each field is checked on its own, so a config over the given names checks them all
        fields = {name: given[name] for name in config_fields(group) if name in given}
        values.update({name: value for name, value in dataclasses.asdict(group(**fields)).items()
                       if name in fields or not saved})
    hierarchy = {name: value for name, value in given.items() if name in HIERARCHY_ARGUMENTS}
    if algo.hierarchical and (hierarchy or not saved):
        previous: HierarchyConfig | None = (saved or {}).get("hierarchy")
        beta = hierarchy.get("beta", previous.beta if previous is not None else HierarchyConfig.beta)
        if "candidates" in hierarchy:
            hierarchy["candidates"] = candidate_pairs(hierarchy["candidates"], beta, algo.candidate_keys)
        values["hierarchy"] = (previous.replace(**hierarchy) if previous is not None
                               else HierarchyConfig(**{"candidates": algo.default_candidates, **hierarchy}))
    elif not saved:
        values["hierarchy"] = None
    return values

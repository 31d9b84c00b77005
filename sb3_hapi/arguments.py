"""The keyword arguments of the algorithms, for type checkers and IDEs (``**kwargs: Unpack[HKLSPIArguments]``) and
for ``help()`` (:func:`explicit_signature` lists them with their defaults, taken from the config dataclasses).

The config dataclasses declare each hyperparameter (default and text); the TypedDicts here must be written out for
static type checkers, and ``tests/test_hyperparameters.py`` checks that they list the same names."""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import os
from collections.abc import Mapping, Sequence
from typing import Any, TypedDict

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import TrainFreq

from sb3_hapi.collection import CollectionConfig
from sb3_hapi.core.config import HierarchyConfig, SolverConfig, candidate_settings, config_fields
from sb3_hapi.core.validation import check_integer, numeric

__all__ = ["HKLSPIArguments", "HLSPIArguments", "KLSPIArguments", "LSPIArguments", "check_sb3_argument",
           "explicit_signature", "hyperparameter_names", "plain", "saved_hyperparameters", "validate"]

HIERARCHY_ARGUMENTS = config_fields(HierarchyConfig)
#: SB3's own constructor arguments that the gate checks too (``policy_kwargs`` is refused by the constructor).
SB3_ARGUMENTS = ("seed", "verbose", "tensorboard_log", "device")
#: numpy's and SB3's seeding take seeds in [0, 2**32 - 1].
MAX_SEED = 2**32 - 1


class _Common(TypedDict, total=False):
    gamma: float | str
    ridge: float
    max_iterations: int
    tol: float
    bound_values: bool
    exploration_rate: float
    sticky_steps: int | None
    collection_episodes: int
    goal_episodes: int | None
    success_streak: int
    max_collection_steps: int
    collection_policy: str
    tree_refit_freq: int
    train_freq: int | tuple[int, str]
    resolve_growth: float
    resolve_iterations: int | None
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
    max_unknowns: int | None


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


def check_sb3_argument(name: str, value: Any) -> Any:
    """``value`` of SB3's constructor argument ``name`` (:data:`SB3_ARGUMENTS`) if SB3 can use it, else a clear error.

    SB3 itself fails late and without naming them: ``seed='x'`` in a numpy cast, ``verbose='loud'`` at the first
    comparison, ``tensorboard_log=123`` only in ``learn()``.
    """
    if name == "seed":
        if value is None:
            return None
        seed = check_integer("seed", value, 0, hint="pass an integer seed such as seed=0, or None for a fresh run")
        if seed > MAX_SEED:
            raise ValueError(f"seed must be at most 2**32 - 1 = {MAX_SEED} (numpy's and SB3's seeding), got {value!r}; "
                             "pass a smaller seed such as seed=0")
        return seed
    if name == "verbose":
        if isinstance(value, bool):  # verbose=True is a common spelling of 1
            return int(value)
        return check_integer("verbose", value, 0, hint="pass verbose=0 (silent), 1 (progress) or 2 (debug)")
    if name == "tensorboard_log":
        if value is not None and not isinstance(value, str | os.PathLike):
            raise TypeError(f"tensorboard_log must be a folder path (str or pathlib.Path) or None, got "
                            f"{type(value).__name__} {value!r}; pass e.g. tensorboard_log='runs/'")
        return value
    if name == "device":
        if isinstance(value, th.device):
            return value
        try:
            if not isinstance(value, str):
                raise TypeError(type(value).__name__)
            if value != "auto":
                th.device(value)
        except (TypeError, RuntimeError) as error:
            raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or another torch device name, got {value!r}; "
                             "pass device='auto' (HAPI fits with numpy, so the device only holds SB3's empty policy)") \
                from error
        return value
    raise KeyError(f"{name} is not one of SB3's arguments {SB3_ARGUMENTS}")


def hyperparameter_names(algo: Any) -> tuple[str, ...]:
    """Every hyperparameter of algorithm class ``algo``: its configs' fields (the hierarchy's last, if it has one)."""
    groups: list[type] = [algo.feature_config, SolverConfig, CollectionConfig]
    names = [name for group in groups for name in config_fields(group)]
    return (*names, *(HIERARCHY_ARGUMENTS if algo.hierarchical else ()))


def plain(value: Any) -> Any:
    """``value`` as JSON-able data: tuples and arrays as lists, numpy scalars as Python numbers, TrainFreq as a pair."""
    if isinstance(value, TrainFreq):
        return [int(value.frequency), value.unit.value]
    if isinstance(value, np.ndarray | tuple | list):
        return [plain(item) for item in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, np.generic):
        return value.item()
    return value


def saved_hyperparameters(algo: Any, data: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The hyperparameter values a saved model of ``algo`` holds (``data``: its saved attributes), and the names it lacks.

    A name the file lacks (saved by a version without it) takes today's default on load. The values are as the
    constructor takes them (SB3's ``TrainFreq`` as ``(n, unit)``), so that they can pass :func:`validate`.
    """
    hierarchy = data.get("hierarchy")
    values: dict[str, Any] = {}
    missing = []
    for name in hyperparameter_names(algo):
        if name in HIERARCHY_ARGUMENTS:
            present = hierarchy is not None and name in vars(hierarchy)
            value = vars(hierarchy).get(name) if present else None
        else:
            present, value = name in data, data.get(name)
        if not present:
            missing.append(name)
        elif name not in HIERARCHY_ARGUMENTS:
            values[name] = tuple(plain(value)) if isinstance(value, TrainFreq) else value
    return values, missing


def validate(algo: Any, given: dict[str, Any], saved: dict[str, Any] | None = None) -> dict[str, Any]:
    """The checked attribute values of algorithm class ``algo`` for the hyperparameters ``given``.

    The one gate of the constructor, ``load(**kwargs)`` and rl-zoo3 YAML: each value goes through its config's checks
    (over the ``saved`` hierarchy when loading; only the given names are returned then), and SB3's own arguments
    (:data:`SB3_ARGUMENTS`) through :func:`check_sb3_argument`. Numeric strings count as the numbers they spell
    (PyYAML reads ``1e-3`` without a dot as the string ``"1e-3"``). Raises a TypeError for an unknown or misplaced
    name, with the closest valid one, and the config's TypeError/ValueError for a bad value.
    """
    sb3 = {name: check_sb3_argument(name, given[name]) for name in SB3_ARGUMENTS if name in given}
    given = {name: numeric(value) for name, value in given.items() if name not in SB3_ARGUMENTS}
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
            hierarchy["candidates"] = candidate_settings(hierarchy["candidates"], beta, algo.candidate_keys)
        values["hierarchy"] = (previous.replace(**hierarchy) if previous is not None
                               else HierarchyConfig(**{"candidates": algo.default_candidates, **hierarchy}))
    elif not saved:
        values["hierarchy"] = None
    return {**values, **sb3}

"""Constructor arguments: the forms of the call, the one hyperparameter check (constructor, load kwargs, YAML strings),
policy and env ids, policy_kwargs, and help() signatures.

Every error is a ValueError or TypeError that names the argument and the fix, raised at construction.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from helpers import MC

from benchmarks.suite.envs import register_suite_envs
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI, HAPIPolicy, HAPIWarning, PolicyIterationAlgorithm, arguments
from sb3_hapi.collection import CollectionConfig
from sb3_hapi.core.config import HierarchyConfig, KernelConfig, PolynomialConfig, SolverConfig

ALGORITHMS = (LSPI, KLSPI, HLSPI, HKLSPI)

pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")  # see conftest.py


# ---------------------------------------------------------------------------------------------------- call forms
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_constructor_forms(algo) -> None:
    hierarchy = dict(beta=0.3, n_min=50) if algo in (HLSPI, HKLSPI) else {}
    by_id = algo(MC)
    positional = algo("HAPIPolicy", gym.make(MC))
    keywords = algo(env=gym.make(MC), policy="HAPIPolicy", gamma=0.9, seed=1, **hierarchy)  # rl-zoo3's call
    env_only = algo(gym.make(MC))
    alias = algo("MlpPolicy", MC)
    for model in (by_id, positional, keywords, env_only, alias):
        assert isinstance(model.policy, HAPIPolicy)
        assert model.env is not None and model.observation_space.shape == (2,) and model.action_space.n == 2
        assert model.tree is None
    if hierarchy:
        assert keywords.hierarchy is not None and keywords.hierarchy.beta == 0.3 and keywords.hierarchy.n_min == 50


@pytest.mark.parametrize("algo", [LSPI, KLSPI, HLSPI, HKLSPI])
def test_help_lists_every_hyperparameter_with_its_default(algo) -> None:
    parameters = inspect.signature(algo).parameters
    assert parameters["gamma"].default == "auto" and parameters["exploration_rate"].default == 0.1
    assert ("beta" in parameters) == algo.hierarchical
    assert ("kernel_widths" in parameters) == (algo in (KLSPI, HKLSPI))
    assert "kwargs" not in parameters


# ------------------------------------------------------------------------------------------- bad hyperparameters
BAD_ARGUMENTS = [
    # (algorithm, keyword arguments, exception, message pattern: the argument and the fix)
    (HKLSPI, dict(gamma=1.0), ValueError, r"gamma must be a finite number in \(0, 1\), got 1.0; pass .*gamma=0.9"),
    (HKLSPI, dict(gamma=0.0), ValueError, r"gamma must be .*\(0, 1\)"),
    (LSPI, dict(gamma=float("nan")), ValueError, r"gamma must be a finite number"),
    (KLSPI, dict(gamma="high"), TypeError, r"gamma must be a real number, got str"),
    (HKLSPI, dict(beta=1.0), ValueError, r"beta must be a finite number in \(0, 1\).*beta=0.3"),
    (HLSPI, dict(beta=-0.1), ValueError, r"beta must be"),
    (HKLSPI, dict(kernel_widths=(0.5, 0.0)), ValueError, r"kernel_widths must be positive and finite.*one Gaussian width"),
    (KLSPI, dict(kernel_widths=-1.0), ValueError, r"kernel_widths must be positive"),
    (HKLSPI, dict(kernel_widths=(0.5, 0.05, 1.0)), ValueError, r"kernel_widths has 3 entries but observations have 2"),
    (KLSPI, dict(kernel_widths=(0.5,)), ValueError, r"kernel_widths has 1 entries but observations have 2"),
    (HKLSPI, dict(ald_threshold=0.0), ValueError, r"ald_threshold must be a finite number in \(0, 1\).*ald_threshold=0.05"),
    (KLSPI, dict(ald_threshold=1.5), ValueError, r"ald_threshold must be"),
    (HKLSPI, dict(n_min=0), ValueError, r"n_min must be a positive integer, got 0; pass N_min"),
    (HLSPI, dict(n_min=2.5), ValueError, r"n_min must be a positive integer, got 2.5"),
    (HKLSPI, dict(split_tolerance=-0.1), ValueError, r"split_tolerance must be a finite number in \[0, 1\].*paper's rule"),
    (HLSPI, dict(split_tolerance=1.5), ValueError, r"split_tolerance must be"),
    (HKLSPI, dict(collection_episodes=-1), ValueError, r"collection_episodes must be a positive integer, got -1"),
    (KLSPI, dict(collection_episodes=2.5), ValueError, r"collection_episodes must be a positive integer"),
    (LSPI, dict(buffer_size=0), ValueError, r"buffer_size must be a positive integer"),
    (LSPI, dict(learning_starts=-5), ValueError, r"learning_starts must be a non-negative integer"),
    (KLSPI, dict(train_freq=0), ValueError, r"train_freq must be a positive integer"),
    (KLSPI, dict(train_freq=(10, "epoch")), ValueError, r"train_freq must be an int or a tuple"),
    (KLSPI, dict(max_iterations=0), ValueError, r"max_iterations must be a positive integer"),
    (KLSPI, dict(ridge=-1.0), ValueError, r"ridge must be a finite number in \[0, inf\).*ridge=1e-3"),
    (KLSPI, dict(tol=-1.0), ValueError, r"tol must be"),
    (KLSPI, dict(exploration_rate=1.0), ValueError, r"exploration_rate must be a finite number in \[0, 1\)"),
    (KLSPI, dict(max_dictionary_size=0), ValueError, r"max_dictionary_size must be a positive integer"),
    (KLSPI, dict(max_unknowns=0), ValueError, r"max_unknowns must be a positive integer.*or None"),
    (KLSPI, dict(dictionary=np.zeros((3, 5))), ValueError, r"dictionary has states of dimension 5, observations have 2"),
    (LSPI, dict(degree=0), ValueError, r"degree must be a positive integer.*degree=4"),
    (LSPI, dict(feature_scale=0.0), ValueError, r"feature_scale must be a positive finite number"),
    (LSPI, dict(feature_scale=(1.0, 2.0, 3.0)), ValueError, r"feature_scale has 3 entries but observations have 2"),
    (HKLSPI, dict(terminal_reward="goal"), ValueError, r"terminal_reward must be a float or 'auto'"),
    (HKLSPI, dict(max_depth=0), ValueError, r"max_depth must be a positive integer"),
    (KLSPI, dict(collection_policy="greedy"), ValueError, r"collection_policy must be 'online' or 'tree'"),
    (KLSPI, dict(beta=0.3), TypeError, r"KLSPI got beta=, a hierarchy argument.*use HKLSPI"),
    (HKLSPI, dict(kernel_width=(0.5, 0.05)), TypeError,
     r"unknown keyword argument 'kernel_width' \(did you mean 'kernel_widths'"),
]


@pytest.mark.parametrize(("algo", "kwargs", "error", "match"), BAD_ARGUMENTS,
                         ids=[f"{a.__name__}-{next(iter(k))}" for a, k, _, _ in BAD_ARGUMENTS])
def test_bad_hyperparameters_fail_at_construction(algo, kwargs, error, match) -> None:
    with pytest.raises(error, match=match):
        algo("HAPIPolicy", gym.make(MC), **kwargs)


def test_the_dictionary_cap_bounds_the_unknowns_of_the_system() -> None:
    """500 centres up to 5 actions; with more actions at most max_unknowns // n_actions, unless max_unknowns=None."""
    assert [KernelConfig().dictionary_cap(n) for n in (2, 5, 7, 9)] == [500, 500, 357, 277]
    assert KernelConfig(max_unknowns=None).dictionary_cap(7) == 500
    assert KernelConfig(max_dictionary_size=100).dictionary_cap(7) == 100
    register_suite_envs()
    spec = HKLSPI("SuitePointMass6D-v0", seed=0).solver.feature_spec  # 7 actions
    assert getattr(spec, "max_size", None) == 357


def test_unknown_policy_and_env_ids_list_the_valid_ones_and_close_matches() -> None:
    with pytest.raises(ValueError, match=r"unknown policy 'HAPIPolicyy' \(did you mean 'HAPIPolicy'\?\); policy must be"):
        HKLSPI("HAPIPolicyy", MC)
    with pytest.raises(ValueError, match=r"unknown policy 'CnnPolicy'.*\['HAPIPolicy', 'MlpPolicy'\]"):
        HKLSPI("CnnPolicy", MC)
    with pytest.raises(ValueError, match=r"'MountainCar-HAPI-v9' is neither a policy .* nor a registered environment id "
                                         r"\(did you mean 'MountainCar-HAPI-v0'"):
        HKLSPI("MountainCar-HAPI-v9")
    with pytest.raises(ValueError, match=r"unknown environment id 'MountainCarHAPI-v0' \(did you mean 'MountainCar-HAPI-v0'"):
        HKLSPI(env="MountainCarHAPI-v0", policy="HAPIPolicy")
    with pytest.raises(TypeError, match=r"policy must be one of .* or a HAPIPolicy subclass"):
        HKLSPI(dict, MC)
    with pytest.raises(ValueError, match=r"HKLSPI needs an environment: pass env="):
        HKLSPI()


def test_policy_kwargs_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match=r"policy_kwargs .*net_arch.* not taken"):
        HKLSPI(MC, policy_kwargs={"net_arch": [64, 64]})


def test_yaml_style_numeric_strings_are_numbers() -> None:
    """PyYAML reads 1e-3 as the string '1e-3'; numeric strings are accepted as the numbers they spell."""
    model = HKLSPI(MC, seed=0, ridge="1e-3", buffer_size="1e6")
    assert model.ridge == 1e-3 and model.buffer_size == 1_000_000
    with pytest.raises(TypeError, match="ridge must be a real number, got str 'small'"):
        HKLSPI(MC, ridge="small")


# ------------------------------------------------------------------------------------- load(path, env, **kwargs)
@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        path = tmp_path_factory.mktemp("gate") / "hklspi.zip"
        HKLSPI(MC, seed=0, collection_episodes=2).learn().save(path)
    return path


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"gamma": 2.0}, r"gamma must be a finite number in \(0, 1\), got 2.0"),
    ({"beta": 5.0}, r"beta must be a finite number in \(0, 1\), got 5.0"),
    ({"n_min": 0}, r"n_min must be a positive integer, got 0"),
    ({"ridge": "much"}, r"ridge must be a real number"),
    ({"betta": 0.4}, r"unknown keyword argument 'betta' \(did you mean 'beta'\?\)"),
])
def test_load_kwargs_pass_the_constructor_checks(saved: Path, kwargs, match) -> None:
    """load(path, env, **kwargs) used to skip every check (gamma=2.0 trained; beta=5.0 became a stray attribute)."""
    with pytest.raises((ValueError, TypeError), match=match):
        HKLSPI.load(saved, env=MC, **kwargs)


def test_load_kwargs_reach_the_hierarchy(saved: Path) -> None:
    model = HKLSPI.load(saved, env=MC, beta=0.4, n_min=50, exploration_rate=0.2)
    assert model.hierarchy.beta == 0.4 and model.hierarchy.n_min == 50 and model.exploration_rate == 0.2
    assert model.hierarchy.candidates[0] == (0.4, 1.0, None)
    assert not hasattr(model, "beta")


# ------------------------------------------------------------------------- one declaration per hyperparameter
# The config dataclasses declare each hyperparameter once: its default and its text (``metadata["doc"]``). The
# signature (help()), the :param: lines and the guide's parameter lists are generated from them; what cannot be
# generated (the TypedDicts that type checkers read, the class-attribute mirror in base.py, _saved_attributes, the
# guide's table of defaults that differ from the paper) is checked against them here.
ROOT = Path(__file__).resolve().parents[1]
SB3_KEYWORDS = {"policy_kwargs", "tensorboard_log", "verbose", "seed", "device", "_init_setup_model"}


def _fields(algo: type) -> dict[str, dataclasses.Field]:
    groups = [algo.feature_config, SolverConfig, CollectionConfig, *([HierarchyConfig] if algo.hierarchical else [])]
    return {field.name: field for group in groups for field in dataclasses.fields(group)}


def test_every_config_field_has_a_text() -> None:
    for group in (SolverConfig, CollectionConfig, HierarchyConfig, PolynomialConfig, KernelConfig):
        for field in dataclasses.fields(group):
            assert len(field.metadata.get("doc", "")) > 10, f"{group.__name__}.{field.name} has no doc text"


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_the_signature_lists_every_hyperparameter_with_its_config_default(algo) -> None:
    parameters = inspect.signature(algo).parameters
    fields = _fields(algo)
    assert set(parameters) - {"self", "policy", "env"} == set(fields) | SB3_KEYWORDS - {"_init_setup_model"}
    for name, field in fields.items():
        expected = algo.default_candidates if name == "candidates" else field.default
        assert parameters[name].default is expected, name


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_the_typeddict_lists_the_same_names_as_the_configs(algo) -> None:
    typed = getattr(arguments, f"{algo.__name__}Arguments")
    assert set(typed.__optional_keys__) | set(typed.__required_keys__) == set(_fields(algo)) | SB3_KEYWORDS


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_the_docstring_has_one_param_line_per_argument_with_the_config_text(algo) -> None:
    doc = inspect.getdoc(algo) or ""
    names = re.findall(r"^:param (\w+):", doc, flags=re.M)
    assert sorted(names) == sorted({"policy", "env", *_fields(algo), *SB3_KEYWORDS} - {"_init_setup_model"})
    flat = " ".join(doc.split())
    for name, field in _fields(algo).items():
        assert f":param {name}: {field.metadata['doc']}" in flat, name


def test_the_guide_lists_every_config_through_the_directive() -> None:
    guide = (ROOT / "docs" / "guide" / "algorithms.rst").read_text()
    listed = re.findall(r"^\.\. hyperparameters:: (\S+)$", guide, flags=re.M)
    assert sorted(listed) == sorted(f"{c.__module__}.{c.__name__}" for c in (
        SolverConfig, CollectionConfig, HierarchyConfig, PolynomialConfig, KernelConfig))
    assert not re.search(r"^``\w+`` \(default", guide, flags=re.M), "a hand-written parameter entry in the guide"


def test_the_class_attribute_mirror_and_saved_attributes_name_real_hyperparameters() -> None:
    fields = _fields(HKLSPI)
    mirrored = [name for name in vars(PolicyIterationAlgorithm) if name in fields]
    assert mirrored and set(mirrored) <= set(vars(PolicyIterationAlgorithm).get("__annotations__", {}))
    for name in mirrored:
        assert getattr(PolicyIterationAlgorithm, name) == fields[name].default, name
    for algo in ALGORITHMS:
        assert set(algo._saved_attributes) <= set(_fields(algo)), algo.__name__


def test_the_guides_table_of_defaults_that_differ_from_the_paper_states_the_defaults() -> None:
    """docs/guide/choices.rst: each row whose default cell opens with a value shows the config's default."""
    table = (ROOT / "docs" / "guide" / "choices.rst").read_text().split("Defaults that differ from the paper")[1]
    rows = re.findall(r"^   \* - (.+)\n     - (.+)$", table, flags=re.M)
    fields = _fields(HKLSPI)
    checked = 0
    for names, default in rows:
        values = [value.strip() for value in re.split(r"[,:]", default)]
        for name, value in zip(re.findall(r"``(\w+)``", names), values, strict=False):
            if name in fields and fields[name].default is not None and not isinstance(fields[name].default, tuple):
                assert value.strip("`") in (repr(fields[name].default), f'"{fields[name].default}"'), (name, value)
                checked += 1
    assert checked >= 5

"""The algorithms' docstrings: each hyperparameter's ``:param:`` line is its config field's ``metadata["doc"]``."""

from __future__ import annotations

import dataclasses
import textwrap
from typing import Any

from sb3_hapi.collection import CollectionConfig
from sb3_hapi.core.config import HierarchyConfig, SolverConfig

__all__ = ["algorithm_doc", "guide_entries", "parameter_lines", "shown_default"]

#: SB3's own arguments, which no config of this package owns.
POSITIONAL_DOC = """
    :param policy: ``"HAPIPolicy"``, or an environment id when it is the only positional argument.
    :param env: the environment (an instance or a registered id).
"""
SB3_DOC = """
    :param seed: seeds exploration, the random initial policies and the environment.
    :param policy_kwargs: not taken (HAPI's policy is the tree; a non-empty dict raises a ValueError).
    :param tensorboard_log: TensorBoard log folder, as in SB3.
    :param verbose: 0 silent, 1 the SB3 logger's table after each fit and one line per stage of a long fit.
    :param device: torch device of the (parameter-free) policy, as in SB3.
"""
_WIDTH = 116


def parameter_lines(config_class: type) -> str:
    """``:param name: text`` for every field of ``config_class``, indented as a class docstring's body."""
    lines = []
    for field in dataclasses.fields(config_class):
        lines += textwrap.wrap(f":param {field.name}: {field.metadata['doc']}", _WIDTH, initial_indent="    ",
                               subsequent_indent="        ", break_on_hyphens=False, break_long_words=False)
    return "\n" + "\n".join(lines) + "\n"


def algorithm_doc(summary: str | None, feature_config: type, hierarchical: bool) -> str:
    """An algorithm's docstring: ``summary``, then every constructor argument, the hyperparameters from the configs."""
    doc = (summary or "") + "\n" + POSITIONAL_DOC + parameter_lines(feature_config)
    if hierarchical:
        doc += "\n    Hierarchy (Algorithm 1) and the choice of the final tree:\n" + parameter_lines(HierarchyConfig)
    return (doc + "\n    Common keyword arguments (all algorithms):\n" + parameter_lines(SolverConfig)
            + parameter_lines(CollectionConfig) + SB3_DOC)


def shown_default(field: dataclasses.Field[Any]) -> str:
    """A field's default as the guide shows it: ``"online"``, ``30_000``, ``1e-3``, or its ``shown_default`` text."""
    if "shown_default" in field.metadata:
        return str(field.metadata["shown_default"])
    value = field.default
    if isinstance(value, str):
        text = f'"{value}"'
    elif isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10_000:
        text = f"{value:_}"
    elif isinstance(value, float) and 0 < abs(value) < 1e-2:
        text = f"{value:.0e}".replace("e-0", "e-")
    else:
        text = repr(value)
    return f"``{text}``"


def guide_entries(config_class: type) -> list[str]:
    """The guide's definition list of ``config_class``'s fields: ``name`` (default ...), then the field's text.

    The ``hyperparameters`` directive of ``docs/conf.py`` renders these lines.
    """
    lines = []
    for field in dataclasses.fields(config_class):
        lines += [f"``{field.name}`` (default {shown_default(field)})",
                  *textwrap.wrap(field.metadata["doc"], _WIDTH, initial_indent="    ", subsequent_indent="    ",
                                 break_on_hyphens=False, break_long_words=False)]
    return lines

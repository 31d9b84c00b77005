"""Sphinx configuration of the sb3-hapi user guide and API reference.

Build (from the repository root, with the ``docs`` extra installed)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html
    python -m sphinx -W --keep-going -b doctest docs docs/_build/doctest
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The package and its environments import from a checkout without an install too (hapi_envs lives in envs/).
for path in (ROOT, ROOT / "envs"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

import importlib  # noqa: E402

from docutils import nodes  # noqa: E402
from docutils.statemachine import StringList  # noqa: E402
from sphinx.util.docutils import SphinxDirective  # noqa: E402

import sb3_hapi  # noqa: E402
from sb3_hapi._docs import guide_entries  # noqa: E402

project = "sb3-hapi"
author = "sb3-hapi contributors"
copyright = "sb3-hapi contributors, MIT licence"
release = sb3_hapi.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.doctest",
    "sphinx.ext.viewcode",
]

# results/ holds the measured tables (.md, .png) that the benchmarks write; the guide links to them by path.
exclude_patterns = ["_build", "results", "Thumbs.db", ".DS_Store"]
templates_path: list[str] = []

html_theme = "alabaster"
html_theme_options = {
    "description": "Hierarchical approximate policy iteration for Stable-Baselines3",
    "fixed_sidebar": True,
}
html_static_path: list[str] = []

# Docstrings use reST field lists (:param x:); signatures keep their type hints.
autodoc_default_options = {
    "member-order": "bysource",
}
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
autoclass_content = "class"

# Every doctest block starts from the same imports and one BLAS thread (the collaborators share two cores).
doctest_global_setup = """
import warnings
import numpy as np
import gymnasium as gym
import sb3_hapi
warnings.simplefilter("ignore")
"""

# Methods without a docstring of their own stay without one: the inherited Gymnasium / SB3 docstrings are
# Google style (Args:, Returns:), which plain autodoc does not parse (TemplateEnv.step, P3ATTrackerEnv.step).
autodoc_inherit_docstrings = False


# --------------------------------------------------------------------------------------------------------------
# Docstring normalisers. Each makes one kind of existing docstring valid reST without editing the code; the
# objects each one touches are listed beside it. When those docstrings are rewritten in reST, the rule has
# nothing to do and can go.
# --------------------------------------------------------------------------------------------------------------
import re  # noqa: E402

_LITERAL = re.compile(r"(``.*?``)")


def _escape_pipes(line: str) -> str:
    """``|x|`` outside inline literals is an absolute value, not a reST substitution."""
    return "".join(piece if piece.startswith("``") else piece.replace("|", r"\|") for piece in _LITERAL.split(line))


def _markdown_sections(lines: list[str]) -> list[str]:
    """Gymnasium-style env manuals: ``## Heading`` -> a rubric, a pipe table -> a list-table, ``|y|`` escaped.

    Touches the docstrings of ChainEnv, MountainCarEnv and P3ATTrackerEnv.
    """
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## "):
            out += [f".. rubric:: {line[3:].strip()}", ""]
        elif line.startswith("|") and i + 1 < len(lines) and re.fullmatch(r"\|[-|: ]+\|", lines[i + 1].strip()):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                if not re.fullmatch(r"\|[-|: ]+\|", lines[i].strip()):
                    rows.append([cell.strip() for cell in lines[i].strip().strip("|").split("|")])
                i += 1
            out += [".. list-table::", "   :header-rows: 1", ""]
            for row in rows:
                out += [f"   * - {row[0]}", *(f"     - {cell}" for cell in row[1:])]
            out.append("")
            continue
        else:
            out.append(_escape_pipes(line))
        i += 1
    return out


def _literal_commands(lines: list[str]) -> list[str]:
    """An indented block right after a paragraph (command lines in a module docstring) becomes a literal block.

    Touches the module docstrings of sb3_hapi.experiments.zoo and sb3_hapi.experiments.compare, which double as
    their ``--help`` text.
    """
    out: list[str] = []
    for i, line in enumerate(lines):
        previous = next((p for p in reversed(out) if p.strip()), "")
        opens_block = (line.startswith(" ") and line.strip() and i > 0 and not lines[i - 1].strip()
                       and not previous.startswith(" ") and not previous.rstrip().endswith("::"))
        if opens_block:
            out += ["::", ""]
        out.append(line)
    return out


_FIELD = re.compile(r":[^:`]+:(\s|$)")  # a field-list line (":param x: ..."), not a line opening with a role (":func:`f`")


def _close_field_lists(lines: list[str]) -> list[str]:
    """A blank line between a field list and the unindented paragraph that follows it (plot_policy)."""
    out: list[str] = []
    in_fields = False
    for line in lines:
        if _FIELD.match(line):
            in_fields = True
        elif in_fields and line.strip() and not line.startswith(" "):
            out.append("")
            in_fields = False
        elif not line.strip():
            in_fields = False
        out.append(line)
    return out


def _normalise_docstring(app, what, name, obj, options, lines) -> None:  # noqa: ANN001
    if what == "class" and getattr(obj, "__module__", "").startswith("hapi_envs"):
        lines[:] = _markdown_sections(lines)
    if what == "module" and name.startswith("sb3_hapi."):
        lines[:] = _literal_commands(lines)
    if name.startswith("sb3_hapi."):
        lines[:] = _close_field_lists(lines)


class Hyperparameters(SphinxDirective):
    """``.. hyperparameters:: sb3_hapi.core.config.SolverConfig``: the config's fields, each with its default and text.

    The texts are the fields' ``metadata["doc"]``, the same that the algorithms' ``:param:`` lines show.
    """

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        module, _, name = self.arguments[0].rpartition(".")
        config = getattr(importlib.import_module(module), name)
        container = nodes.container()
        self.state.nested_parse(StringList(guide_entries(config), source=self.arguments[0]), self.content_offset,
                                container)
        return list(container.children)


def setup(app):  # noqa: ANN001, ANN201
    app.connect("autodoc-process-docstring", _normalise_docstring)
    app.add_directive("hyperparameters", Hyperparameters)
    return {"parallel_read_safe": True}

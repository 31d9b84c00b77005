"""The code stays easy to carry on: the layout page names every module, and no class or function outgrows its limit."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_CLASS_LINES = 350
MAX_FUNCTION_LINES = 80


def test_the_layout_page_names_every_module() -> None:
    page = (ROOT / "docs" / "guide" / "layout.rst").read_text()
    for package in ("sb3_hapi", "envs/hapi_envs"):
        missing = [str(path.relative_to(ROOT)) for path in sorted((ROOT / package).rglob("*.py"))
                   if f"``{path.name}``" not in page]
        assert not missing, f"modules the layout page (docs/guide/layout.rst) does not name: {missing}"


def test_no_class_or_function_outgrows_its_limit() -> None:
    too_long = []
    for path in sorted((ROOT / "sb3_hapi").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            limit = MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else \
                MAX_FUNCTION_LINES if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) else None
            if limit is not None and node.end_lineno is not None and node.end_lineno - node.lineno + 1 > limit:
                too_long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} "
                                f"({node.end_lineno - node.lineno + 1} lines > {limit})")
    assert not too_long, "split these: " + "; ".join(too_long)

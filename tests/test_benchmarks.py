"""The benchmarks package: every module of benchmarks/ and tools/ on the public API alone (checked statically);
benchmarks.speed records each measured part as soon as it is measured, and benchmarks.speed_report renders the report
from those records alone; benchmarks.selection_oracle's summaries by hand and one quick seed of it end to end."""

from __future__ import annotations

import ast
import importlib.util
import json
import re
import sys
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any

import pytest
from helpers import ROOT

from benchmarks import ablation, harness, mountain_car_tables, selection_oracle, speed, speed_report, split_changes
from benchmarks.harness import TreePolicy, make_task_eval_env
from sb3_hapi import HKLSPI
from sb3_hapi.experiments.compare import evaluate_starts, evaluation_starts

# ------------------------------------------------------------------------------------ the public API alone
#: The packages whose imports are checked: a benchmark takes from them only what the API reference documents.
LIBRARIES = ("sb3_hapi", "hapi_envs")
PATH_METHODS = {"append", "extend", "insert", "remove", "pop", "clear", "__setitem__"}


@cache
def documented() -> tuple[frozenset[str], frozenset[str]]:
    """The modules with an ``automodule`` directive in docs/api/, and the dotted names of the other ``auto*`` ones."""
    directives = re.findall(r"^\.\. (auto\w+):: ([\w.]+)", "\n".join(
        path.read_text() for path in sorted((ROOT / "docs" / "api").glob("*.rst"))), flags=re.M)
    return (frozenset(name for kind, name in directives if kind == "automodule"),
            frozenset(name for kind, name in directives if kind != "automodule"))


def is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


@cache
def module_names(module: str) -> tuple[list[str] | None, set[str]]:
    """A module's ``__all__`` (``None`` without one) and its top-level names, read from its source (not imported)."""
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin is not None, module
    tree = ast.parse(Path(spec.origin).read_text())
    exported: list[str] | None = None
    defined: set[str] = set()
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        for target in targets:
            if isinstance(target, ast.Name):
                defined.add(target.id)
                if target.id == "__all__" and node.value is not None:
                    exported = list(ast.literal_eval(node.value))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            defined.add(node.name)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            defined.update((alias.asname or alias.name).split(".")[0] for alias in node.names)
    return exported, defined


def is_public(module: str, name: str) -> bool:
    """``module.name`` is public: no leading underscore, in ``module.__all__`` (or, in a module without one, defined
    there), and its module documented in docs/api/ (``sb3_hapi`` itself: its names are documented one by one), or the
    name documented by an ``autofunction`` / ``autoclass`` / ``autodata`` directive of its own. A documented package's
    documented submodule is public too."""
    if name.startswith("_"):
        return False
    modules, names = documented()
    if is_module(f"{module}.{name}"):
        return f"{module}.{name}" in modules
    exported, defined = module_names(module)
    listed = name in exported if exported is not None else name in defined
    return listed and (module in modules or module == "sb3_hapi" or f"{module}.{name}" in names)


def _root_name(node: ast.expr) -> str | None:
    while isinstance(node, ast.Attribute | ast.Subscript):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def _is_sys_path(node: ast.expr) -> bool:
    return isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name) \
        and node.value.id == "sys"


def violations(source: str) -> Iterator[tuple[int, str]]:
    """``(line, what)`` for each thing ``source`` does that a benchmark must not: edit ``sys.path``, import a name that
    is not public, or assign to an attribute of an imported library module or name (monkeypatching)."""
    tree = ast.parse(source)
    modules: dict[str, str] = {}  # local name -> library module it is bound to
    library_names: set[str] = set()  # local names bound by an import from a library
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and \
                node.module.split(".")[0] in LIBRARIES:
            for alias in node.names:
                if not is_public(node.module, alias.name):
                    yield node.lineno, f"from {node.module} import {alias.name}: not public"
                local = alias.asname or alias.name
                library_names.add(local)
                if is_module(f"{node.module}.{alias.name}"):
                    modules[local] = f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] not in LIBRARIES:
                    continue
                parent, _, last = alias.name.rpartition(".")
                if parent and not is_public(parent, last):
                    yield node.lineno, f"import {alias.name}: not a documented module"
                local = alias.asname or alias.name.split(".")[0]
                modules[local] = alias.name if alias.asname else alias.name.split(".")[0]
                library_names.add(local)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) and isinstance(node.value, ast.Name) \
                and node.value.id in modules and not (node.attr.startswith("__") and node.attr.endswith("__")) \
                and not is_public(modules[node.value.id], node.attr):
            yield node.lineno, f"{node.value.id}.{node.attr}: not public"
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign | ast.Delete):
            targets = list(node.targets)
        elif isinstance(node, ast.AugAssign | ast.AnnAssign):
            targets = [node.target]
        for target in targets:
            if isinstance(target, ast.Attribute | ast.Subscript) and _root_name(target) in library_names:
                yield node.lineno, f"assigns to {ast.unparse(target)}: monkeypatching"
            if _is_sys_path(target) or isinstance(target, ast.Subscript) and _is_sys_path(target.value):
                yield node.lineno, "assigns to sys.path"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and _is_sys_path(node.func.value) \
                and node.func.attr in PATH_METHODS:
            yield node.lineno, f"sys.path.{node.func.attr}(...)"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("setattr", "delattr") \
                and node.args and _root_name(node.args[0]) in library_names:
            yield node.lineno, f"{node.func.id}({ast.unparse(node.args[0])}, ...): monkeypatching"


def benchmark_violations(root: Path) -> list[str]:
    """Every violation in the modules under ``root``'s benchmarks/ and tools/."""
    paths = sorted(path for folder in ("benchmarks", "tools") for path in (root / folder).rglob("*.py"))
    return [f"{path.relative_to(root)}:{line}: {what}" for path in paths
            for line, what in sorted(set(violations(path.read_text())))]


def test_benchmarks_use_the_public_api_alone() -> None:
    """No sys.path edit, no monkeypatching, and only public names imported, in every module of benchmarks/ and tools/."""
    assert list((ROOT / "benchmarks").rglob("*.py")) and (ROOT / "tools" / "same_trees.py").is_file()
    assert benchmark_violations(ROOT) == []


def test_the_public_api_check_finds_what_it_forbids(tmp_path: Path) -> None:
    """The check on a module that does each forbidden thing once."""
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "bad.py").write_text(
        "import sys\n"
        "import sb3_hapi.core.pipeline as pipeline\n"
        "from sb3_hapi.base import DEFAULT_EPISODE_STEPS\n"
        "from sb3_hapi.core.selection import START_JITTER, choose\n"
        "sys.path[:0] = ['.']\n"
        "sys.path.insert(0, '.')\n"
        "pipeline.select_tree = choose\n"
        "print(pipeline.MIN_MODEL_GOALS, pipeline.SELECTION_HORIZON)\n")
    found = benchmark_violations(tmp_path)
    assert [line.split(": ", 1)[1] for line in found] == [
        "from sb3_hapi.base import DEFAULT_EPISODE_STEPS: not public", "assigns to sys.path",
        "sys.path.insert(...)", "assigns to pipeline.select_tree: monkeypatching",
        "pipeline.MIN_MODEL_GOALS: not public"], found


# ------------------------------------------------------------------------------------ speed
def test_speed_keeps_each_measured_part_when_the_report_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A report step that raises loses no measurement, and ``--report-only`` renders the records alone."""
    report = speed_report
    assert speed.PARTS.keys() == report.REPORTS.keys() == report.PART_TITLES.keys()
    measured: list[bool] = []

    def fake_part(quick: bool) -> dict[str, Any]:  # a measured part in microseconds instead of minutes
        measured.append(quick)
        return {"rows": [{"m": 10, "k": 2, "ratio": 0.75}], "repeats": 1}

    def failing_plots(results: dict[str, Any], out_dir: Path) -> list[str]:
        raise RuntimeError("the plotting step failed")

    monkeypatch.setattr(speed, "ROOT", tmp_path)  # the records and the report go under tmp_path, not the repository
    monkeypatch.setattr(speed, "part_lstdq", fake_part)
    monkeypatch.setattr(report, "plot_all", failing_plots)  # render_report looks plot_all up in speed_report
    monkeypatch.setattr(sys, "argv", ["speed", "--quick", "--parts", "1"])
    with pytest.raises(RuntimeError, match="plotting step failed"):
        speed.main()
    records_dir = tmp_path / "benchmarks" / "records"
    records = json.loads((records_dir / "speed_quick.json").read_text())
    assert measured == [True] and records["results"]["1"]["rows"][0]["ratio"] == 0.75
    assert [path.name for path in records_dir.iterdir() if path.is_file()] == ["speed_quick.json"]  # no temp file left

    rendered: list[dict[str, Any]] = []
    monkeypatch.setattr(report, "plot_all", lambda results, out_dir: rendered.append(results) or [])
    monkeypatch.setattr(report, "write_markdown", lambda results, meta, plots, path: path.write_text(str(sorted(results))))
    monkeypatch.setattr(sys, "argv", ["speed", "--quick", "--report-only"])
    speed.main()
    assert measured == [True] and rendered == [records["results"]]  # rendered from the records, nothing measured again
    assert (records_dir / "speed_quick" / "speed.md").read_text() == "['1']"


# ------------------------------------------------------------------------------------ selection oracle
def _candidate(beta: float | None, success: list[bool], steps: list[int], optimum: list[float], chosen: bool = False,
               width_scale: float = 1.0) -> dict[str, Any]:
    return {"beta": beta, "width_scale": width_scale, "chosen": chosen, "success": success, "steps": steps,
            "optimum": optimum}


def test_selection_oracle_summaries_by_hand() -> None:
    """benchmarks.selection_oracle's oracle, rows and agreement check on two hand-made seeds of three candidates."""
    oracle = selection_oracle
    records = [
        {"seed": 0, "jitter": 0.005, "cands": [_candidate(0.3, [True, True], [10, 12], [9.0, 10.0]),
                              _candidate(0.4, [True, False], [8, 50], [9.0, 10.0]),
                              _candidate(None, [True, True], [9, 11], [9.0, 10.0], chosen=True)]},
        {"seed": 1, "jitter": 0.005, "cands": [_candidate(0.3, [True, True], [20, 20], [18.0, 19.0], chosen=True),
                              _candidate(0.4, [True, True], [20, 20], [18.0, 19.0]),
                              _candidate(None, [False, False], [50, 50], [18.0, 19.0])]},
    ]
    # the most successes, then the fewest mean steps; a tie keeps the first candidate
    assert [oracle.oracle_pick(r) for r in records] == [2, 0]
    assert [oracle.recorded_pick(r) for r in records] == [2, 0]
    fixed = oracle.summary_row("fixed", records, [1, 1])
    assert (fixed["successes"], fixed["episodes"], fixed["failing_seeds"]) == (3, 4, 1)
    assert (fixed["success_lo"], fixed["success_hi"]) == oracle.wilson_interval(3, 4)
    assert fixed["steps"] == pytest.approx(16.0) and fixed["over"] == pytest.approx(2 / 3)  # over: -1, 2, 1
    assert (fixed["same_as_recorded"], fixed["same_as_oracle"]) == (0, 0)
    best = oracle.summary_row("oracle", records, [2, 0])
    assert (best["success"], best["steps"], best["over"], best["failing_seeds"]) == (1.0, 15.0, 1.0, 0)
    no_optima = [{**r, "cands": [{**c, "optimum": [None, None]} for c in r["cands"]]} for r in records]
    assert oracle.summary_row("fixed", no_optima, [1, 1])["over"] is None
    choices = {0.005: [2, 1], oracle.LIBRARY_JITTER: [0, 0]}  # the records' jitter is checked, not the library's
    rows = oracle.summary_rows(records, choices)
    assert [row["choice"] for row in rows] == [
        "fixed: beta 0.3", "fixed: beta 0.4", "fixed: flat fit (KLSPI)", "model-based choice as recorded",
        "model-based choice, jitter 0.005 (recorded with)",
        f"model-based choice, jitter {oracle.LIBRARY_JITTER:g} (library default)", "oracle (best candidate per seed)"]
    assert oracle.agreement_line(records, choices).endswith("recorded one on 1 of 2 seeds; it differs on seeds 1.")
    assert oracle.agreement_line([{**r, "jitter": None} for r in records], choices).startswith("The records' start jitter")
    assert oracle.candidate_label(_candidate(0.3, [], [], [], width_scale=1.25)) == "beta 0.3, widths x 1.25"
    assert harness.parse_seeds("3") == [0, 1, 2] and harness.parse_seeds("5-7") == [5, 6, 7]


def test_selection_oracle_quick_run_replays_the_recorded_choice(tmp_path: Path) -> None:
    """One quick seed end to end: the fit's compared candidates are recorded, and the offline choice is the fit's."""
    oracle = selection_oracle
    oracle.main(["--quick", "--seeds", "1", "--out", str(tmp_path)])
    records_path = tmp_path / "records" / "MountainCar-HAPI-v0_3.jsonl"
    (record,) = [json.loads(line) for line in records_path.read_text().splitlines()]
    assert record["status"] == "ok" and len(record["cands"]) == 5 and record["cands"][-1]["beta"] is None
    assert sum(c["chosen"] for c in record["cands"]) == 1 and all(len(c["success"]) == 5 for c in record["cands"])
    assert (tmp_path / "records" / "MountainCar-HAPI-v0_3" / "0.pkl").is_file()
    text = (tmp_path / "selection_oracle_MountainCar-HAPI-v0_3.md").read_text()
    assert "the offline choice is the recorded one on 1 of 1 seeds." in text
    oracle.main(["--quick", "--seeds", "1", "--out", str(tmp_path), "--report-only"])  # nothing refitted
    assert len(records_path.read_text().splitlines()) == 1


def test_the_table_and_ablation_runs_work_at_a_small_budget() -> None:
    """One paired run of each (their imports are lazy, inside the run: only a run shows a stale one)."""
    record = mountain_car_tables.run_one({"config": "default", "model": 1, "episodes": 2, "seed": 0})
    assert record["samples"] > 0 and isinstance(record["hklspi_success"], bool) and isinstance(record["klspi_success"], bool)
    record = ablation.run_one({"variant": "flat", "env_id": "MountainCar-HAPI-v0", "seed": 0})
    assert record["samples"] > 0


def test_split_changes_lockstep_rollouts_are_the_envs() -> None:
    """benchmarks.split_changes rolls tree prefixes out on the vectorised dynamics: the env's rollouts, all at once."""
    changes = split_changes
    for env_id, n_starts in (("MountainCar-HAPI-v0", 4), ("MountainCar3D-HAPI-v0", 2)):
        model = HKLSPI(env_id, seed=0, collection_episodes=2, selection=None).learn()
        env, starts = make_task_eval_env(env_id), evaluation_starts(env_id, n_starts)
        for length in {1, len(model.tree)} if n_starts > 2 else {len(model.tree)}:
            tree = changes.prefix(model.tree, length)
            assert len(tree) == length and tree.nodes[-1].is_last
            rollouts = evaluate_starts(TreePolicy(tree), env, starts)
            assert changes.lockstep_rollouts(tree, env, starts) == [(r["success"], r["steps"]) for r in rollouts]

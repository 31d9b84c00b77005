"""The benchmark scripts: benchmarks/speed.py records each measured part as soon as it is measured, and
benchmarks/speed_report.py renders the report from those records alone; benchmarks/selection_oracle.py's summaries
by hand and one quick seed of it end to end."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from helpers import load_benchmark


def test_speed_keeps_each_measured_part_when_the_report_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A report step that raises loses no measurement, and ``--report-only`` renders the records alone."""
    speed = load_benchmark("speed")
    report = importlib.import_module("speed_report")  # speed.py puts benchmarks/ on sys.path and imports it by name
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
    monkeypatch.setattr(sys, "argv", ["speed.py", "--quick", "--parts", "1"])
    with pytest.raises(RuntimeError, match="plotting step failed"):
        speed.main()
    records_dir = tmp_path / "benchmarks" / "records"
    records = json.loads((records_dir / "speed_quick.json").read_text())
    assert measured == [True] and records["results"]["1"]["rows"][0]["ratio"] == 0.75
    assert [path.name for path in records_dir.iterdir() if path.is_file()] == ["speed_quick.json"]  # no temp file left

    rendered: list[dict[str, Any]] = []
    monkeypatch.setattr(report, "plot_all", lambda results, out_dir: rendered.append(results) or [])
    monkeypatch.setattr(report, "write_markdown", lambda results, meta, plots, path: path.write_text(str(sorted(results))))
    monkeypatch.setattr(sys, "argv", ["speed.py", "--quick", "--report-only"])
    speed.main()
    assert measured == [True] and rendered == [records["results"]]  # rendered from the records, nothing measured again
    assert (records_dir / "speed_quick" / "speed.md").read_text() == "['1']"


@pytest.fixture(scope="module")
def oracle() -> ModuleType:
    return load_benchmark("selection_oracle")


def _candidate(beta: float | None, success: list[bool], steps: list[int], optimum: list[float], chosen: bool = False,
               width_scale: float = 1.0) -> dict[str, Any]:
    return {"beta": beta, "width_scale": width_scale, "chosen": chosen, "success": success, "steps": steps,
            "optimum": optimum}


def test_selection_oracle_summaries_by_hand(oracle: ModuleType) -> None:
    """benchmarks/selection_oracle.py's oracle, rows and agreement check on two hand-made seeds of three candidates."""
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
    assert oracle.parse_seeds("3") == [0, 1, 2] and oracle.parse_seeds("5-7") == [5, 6, 7]


def test_selection_oracle_quick_run_replays_the_recorded_choice(oracle: ModuleType, tmp_path: Path) -> None:
    """One quick seed end to end: the candidates are captured and restored, and the offline choice is the fit's."""
    pipeline = importlib.import_module("sb3_hapi.core.pipeline")
    select_tree = pipeline.select_tree
    with pytest.raises(RuntimeError, match="inside"), oracle.capture_comparisons():
        assert pipeline.select_tree is not select_tree
        raise RuntimeError("inside the block")
    assert pipeline.select_tree is select_tree  # restored on an exception too

    oracle.main(["--quick", "--seeds", "1", "--out", str(tmp_path)])
    assert pipeline.select_tree is select_tree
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
    tables = load_benchmark("mountain_car_tables")
    record = tables.run_one({"config": "default", "model": 1, "episodes": 2, "seed": 0})
    assert record["samples"] > 0 and isinstance(record["hklspi_success"], bool) and isinstance(record["klspi_success"], bool)
    ablation = load_benchmark("ablation")
    record = ablation.run_one({"variant": "flat", "env_id": "MountainCar-HAPI-v0", "seed": 0})
    assert record["samples"] > 0


def test_split_changes_lockstep_rollouts_are_the_envs() -> None:
    """benchmarks/split_changes.py rolls tree prefixes out on the vectorised dynamics: the env's rollouts, all at once."""
    from sb3_hapi import HKLSPI
    from sb3_hapi.experiments.starts import evaluate_starts, evaluation_starts

    changes = load_benchmark("split_changes")
    generality = load_benchmark("generality")
    for env_id, n_starts in (("MountainCar-HAPI-v0", 4), ("MountainCar3D-HAPI-v0", 2)):
        model = HKLSPI(env_id, seed=0, collection_episodes=2, selection=None).learn()
        env, starts = generality.make_task_eval_env(env_id), evaluation_starts(env_id, n_starts)
        for length in {1, len(model.tree)} if n_starts > 2 else {len(model.tree)}:
            tree = changes.prefix(model.tree, length)
            assert len(tree) == length and tree.nodes[-1].is_last
            rollouts = evaluate_starts(changes.TreePolicy(tree), env, starts)
            assert changes.lockstep_rollouts(tree, env, starts) == [(r["success"], r["steps"]) for r in rollouts]

"""The benchmark scripts: benchmarks/speed.py records each measured part as soon as it is measured, and
benchmarks/speed_report.py renders the report from those records alone."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import pytest
from helpers import ROOT


def test_speed_keeps_each_measured_part_when_the_report_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A report step that raises loses no measurement, and ``--report-only`` renders the records alone."""
    spec = importlib.util.spec_from_file_location("speed_benchmark", ROOT / "benchmarks" / "speed.py")
    assert spec is not None and spec.loader is not None
    speed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(speed)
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

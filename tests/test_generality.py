"""The start-distribution evaluation of sb3_hapi.experiments.compare (``--starts``) and benchmarks.generality's pieces
(seconds)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip("rl_zoo3")

from helpers import ROOT  # noqa: E402

from benchmarks import generality, harness  # noqa: E402
from sb3_hapi.experiments.compare import (  # noqa: E402
    MOUNTAIN_CAR_GRID,
    evaluate_starts,
    evaluation_starts,
    is_near_optimal,
    make_eval_env,
    near_optimal_reference,
    rollout_summary,
    run_one,
)


class PumpEnergy:
    """Push along the velocity (the textbook mountain-car controller), with ``predict`` as an SB3 model."""

    def __init__(self, n_actions: int = 2):
        self.right = n_actions - 1

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.asarray(self.right if obs[1] >= 0 else 0), None


# ------------------------------------------------------------------------------------ starts
def test_grid_starts_carry_the_reference_optima() -> None:
    starts = evaluation_starts("MountainCar-HAPI-v0", 21)
    assert [s.state for s in starts] == [(p, 0.0) for p, _ in MOUNTAIN_CAR_GRID]
    assert starts[0].state == (-0.6, 0.0) and starts[-1].state == (-0.4, 0.0) and starts[10].optimum == 86
    assert np.mean([s.optimum for s in starts]) == pytest.approx(87.1, abs=0.05)  # docs/results/mountain_car_optima.md
    # the noisy models share the grid, but the optima are Model 1's
    assert all(s.optimum is None for s in evaluation_starts("MountainCarGravityUniform-HAPI-v0", 21))


def test_other_starts_are_seeded_draws_of_the_start_distribution() -> None:
    drawn = evaluation_starts("MountainCar-HAPI-v0", 20)
    positions = [s.state[0] for s in drawn if s.state is not None]
    assert len(positions) == 20 and all(-0.6 <= p <= -0.4 for p in positions) and len(set(positions)) == 20
    assert drawn == evaluation_starts("MountainCar-HAPI-v0", 20)  # the same starts for every run
    resets = evaluation_starts("MountainCar3D-HAPI-v0", 4)
    assert [s.seed for s in resets] == [10_000, 10_001, 10_002, 10_003] and all(s.options is None for s in resets)
    with pytest.raises(ValueError, match="starts"):
        evaluation_starts("MountainCar-HAPI-v0", 0)


def test_no_rollout_beats_the_per_start_optimum() -> None:
    env = make_eval_env("MountainCar-HAPI-v0", random_start=True)
    rollouts = evaluate_starts(PumpEnergy(), env, evaluation_starts("MountainCar-HAPI-v0", 21))
    assert all(r["success"] for r in rollouts)
    assert all(r["steps"] >= r["optimum"] for r in rollouts)  # the optima are lower bounds of any policy
    summary = rollout_summary(rollouts)
    assert summary["success"] == 1.0 and summary["optimum"] == pytest.approx(87.1, abs=0.05)


def test_eval_envs_follow_the_config_and_the_start_distribution() -> None:
    wrapped = make_eval_env("MountainCar-v0", {"env_wrapper": "sb3_hapi.wrappers.GoalReward"})
    wrapped.reset(seed=0)
    assert wrapped.step(0)[1] == -1.0 and "is_success" in wrapped.step(0)[4]
    fixed = make_eval_env("P3ATTracker-HAPI-v0")
    random = make_eval_env("P3ATTracker-HAPI-v0", random_start=True)
    assert fixed.spec is not None and fixed.spec.max_episode_steps == 400
    assert not np.allclose(fixed.reset(seed=1)[0], random.reset(seed=1)[0])
    assert not np.allclose(random.reset(seed=1)[0], random.reset(seed=2)[0])


def test_near_optimal_reference_and_test() -> None:
    per_start = [{"success": 1.0, "steps_to_goal": 95.0, "optimum": 87.0}, {"success": 0.5, "steps_to_goal": None,
                                                                           "optimum": None}]
    assert near_optimal_reference("MountainCar-HAPI-v0", per_start) == ("per start", None)
    assert is_near_optimal(per_start[0], None) and not is_near_optimal({**per_start[0], "steps_to_goal": 96.0}, None)
    assert near_optimal_reference("MountainCar-v0", [{"success": 1.0, "steps_to_goal": 120.0}]) == (
        "known mean optimum", 97.55)
    cells = [{"success": 1.0, "steps_to_goal": 60.0}, {"success": 0.5, "steps_to_goal": 40.0}]
    kind, best = near_optimal_reference("P3ATTracker-HAPI-v0", cells)
    assert best == 60.0 and "0.9" in kind  # the better mean of a cell below the success target does not count
    assert is_near_optimal(cells[0], best) and not is_near_optimal(cells[1], best)


def test_run_one_with_starts_records_rollouts_along_the_curve(tmp_path: Path) -> None:
    config = yaml.safe_load((ROOT / "zoo_configs" / "dqn.yml").read_text())["Chain-HAPI-v0"]
    record = run_one("dqn", "Chain-HAPI-v0", 0, 200, {**config, "learning_starts": 50}, eval_every=100, starts=3)
    assert len(record["rollouts"]) == 3 and 0.0 <= record["success"] <= 1.0
    assert [p["env_steps"] for p in record["curve"]] == [100, 200]
    assert all(len(p["rollouts"]) == 3 and p["train_s"] >= 0 for p in record["curve"])


def test_compare_starts_option_reports_the_starts(tmp_path: Path) -> None:
    from sb3_hapi.experiments.compare import main

    out = tmp_path / "out"
    main(["--env", "Chain-HAPI-v0", "--algos", "klspi", "--seeds", "2", "--starts", "4", "--hapi-scales", "0.05",
          "--workers", "1", "--out", str(out), "--log-folder", str(tmp_path / "logs")])
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert len(records) == 2 and all(len(r["rollouts"]) == 4 for r in records)
    text = (out / "results.md").read_text()
    assert "4 seeded resets (seeds 10,000 to 10,003)" in text and "| 2 x 4 |" in text
    assert "env steps to near-optimal" in text
    with pytest.raises(SystemExit):
        main(["--env", "Chain-HAPI-v0", "--algos", "klspi", "--starts", "0"])


# ------------------------------------------------------------------------------------ the benchmark
def _rollouts(successes: list[bool], steps: int, optimum: float | None = None) -> list[dict[str, Any]]:
    return [{"success": s, "steps": steps if s else 1000, "optimum": optimum, "tracking_error": 0.0} for s in successes]


def test_tasks_put_hapi_first_and_baselines_seed_by_seed() -> None:
    tasks = generality.make_tasks(list(harness.TASKS), ["hklspi", "klspi", "dqn"], seeds=2, baseline_seeds=2,
                                  quick=False)
    kinds = [t["kind"] for t in tasks]
    first_baseline = kinds.index("baseline")
    assert set(kinds[:first_baseline]) == {"hapi"} and kinds[first_baseline:first_baseline + 8] == ["baseline"] * 8
    assert [(t["env_id"], t["episodes"]) for t in tasks[first_baseline + 8:]] == [
        ("MountainCar3D-HAPI-v0", 10)] * 2 + [("MountainCar3D-HAPI-v0", 20)] * 2
    baselines = [t for t in tasks if t["kind"] == "baseline"]
    assert [t["seed"] for t in baselines] == [0] * 4 + [1] * 4
    assert next(t for t in tasks if t["env_id"] == "MountainCar-HAPI-v0")["starts"] == 21
    quick = generality.make_tasks(["MountainCar-HAPI-v0"], ["hklspi", "ppo"], seeds=3, baseline_seeds=3, quick=True)
    assert [(t["kind"], t.get("episodes"), t.get("budget"), t["starts"]) for t in quick] == [
        ("hapi", 3, None, 5), ("baseline", None, 2_000, 5)]
    assert harness.constructor_kwargs("P3ATTracker-HAPI-v0", "hklspi")["kernel_widths"] == [4.0, 4.0]
    assert harness.constructor_kwargs("MountainCar3D-HAPI-v0", "hklspi") == {}
    collection = harness.make_train_env("P3ATTracker-HAPI-v0")  # trained on the collection env, not the evaluation one
    assert collection.spec is not None and collection.spec.max_episode_steps == 10


def test_cells_report_and_rerun(tmp_path: Path) -> None:
    hapi = {"kind": "hapi", "env_id": "MountainCar-HAPI-v0", "episodes": 10, "seed": 0, "starts": 2, "status": "ok",
            "hklspi": {"env_steps": 2000, "train_s": 3.0, "rollouts": _rollouts([True, True], 90, 86.0)},
            "klspi": {"env_steps": 2000, "train_s": 1.0, "rollouts": _rollouts([True, False], 150, 86.0)}}
    point = {"env_steps": 500, "train_s": 2.0, "rollouts": _rollouts([False, True], 200, 86.0)}
    dqn = {"kind": "baseline", "algo": "dqn", "env_id": "MountainCar-HAPI-v0", "budget": 500, "seed": 0, "starts": 2,
           "status": "ok", "curve": [point]}
    found = generality.cells([dqn, hapi])
    assert [(c["algo"], c["budget"], c["success"]) for c in found] == [("hklspi", 10, 1.0), ("klspi", 10, 0.5),
                                                                       ("dqn", 500, 0.5)]
    path = generality.report([hapi, dqn], tmp_path, "python -m benchmarks.generality", "generality_test")
    text = path.read_text()
    assert "| HKLSPI | 10 episodes | 1 x 2 | 2,000 | 1.00 [" in text and "| 4.0 [4.0, 4.0] |" in text  # 90 - 86
    assert "- HKLSPI: 2,000 (10 episodes)" in text and "- DQN: not reached" in text
    assert (tmp_path / "generality_test_success.png").is_file() and (tmp_path / "generality_test_steps.png").is_file()
    records = tmp_path / "records.jsonl"
    records.write_text("".join(json.dumps({**r, "key": str(i)}) + "\n" for i, r in enumerate([hapi, dqn])))
    assert generality.drop_records(records, ["hklspi", "klspi"], ["MountainCar-v0"]) == 0  # another task's
    assert generality.drop_records(records, ["hklspi", "klspi"]) == 1
    assert [json.loads(line)["kind"] for line in records.read_text().splitlines()] == ["baseline"]

"""The comparison's report: records to tables, learning curves, plots and ``results.md``."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_hapi.experiments.starts import (
    EVAL_ENVS,
    MOUNTAIN_CAR_GRID,
    NEAR_OPTIMAL_FACTOR,
    RANDOM_START_KWARGS,
    START_SEED,
    SUCCESS_TARGET,
    evaluation_starts,
    is_near_optimal,
    near_optimal_reference,
    rollout_summary,
)
from sb3_hapi.experiments.sweep import format_interval, markdown_table, summarise, t_interval, wilson_interval
from sb3_hapi.experiments.zoo import HAPI_ALGOS
from sb3_hapi.save_util import save_figure_atomic, write_text_atomic

__all__ = ["parse_algo", "write_report"]

Rows = list[dict[str, Any]]
METRICS = ("success", "steps_to_goal", "env_steps", "train_s", "tracking_error")


def _ok(records: Sequence[Mapping[str, Any]], **match: Any) -> list[Mapping[str, Any]]:
    return [r for r in records if r.get("status", "ok") == "ok" and all(r.get(k) == v for k, v in match.items())]


def _name(record: Mapping[str, Any]) -> str:
    """The ``--algos`` entry a record belongs to (``algo`` or ``algo:conf``)."""
    return f"{record['algo']}:{record['conf']}" if record.get("conf") else str(record["algo"])


def _display(name: str) -> str:
    algo, conf = parse_algo(name)
    return algo.upper() if conf == algo else f"{algo.upper()} [{conf}]"


def _per_rollout(items: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Records (or curve points) evaluated from several starts (``--starts``), as one entry per rollout."""
    expanded: list[Mapping[str, Any]] = []
    for item in items:
        rollouts = item.get("rollouts")
        if not rollouts:
            expanded.append(item)
            continue
        expanded += [{**item, "success": r["success"], "steps_to_goal": r["steps"] if r["success"] else None,
                      "tracking_error": r["tracking_error"]} for r in rollouts]
    return expanded


def _rollouts(items: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [rollout for item in items for rollout in item.get("rollouts") or []]


def _curve(records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Success rate and steps to goal across seeds (and starts) at each evaluation step of the runs' learning curves."""
    by_step: dict[int, list[Mapping[str, Any]]] = {}
    for record in records:
        for point in record.get("curve") or []:
            by_step.setdefault(int(point["env_steps"]), []).append(point)
    rows = []
    for step in sorted(by_step):
        points = by_step[step]
        row = _rate_row(float(step), [p["success"] for p in _per_rollout(points)],
                        [p["steps_to_goal"] for p in _per_rollout(points)])
        if _rollouts(points):
            row["quality"] = rollout_summary(_rollouts(points))
        rows.append(row)
    return rows


def _rate_row(env_steps: float, successes: Sequence[bool], steps: Sequence[int | None]) -> dict[str, Any]:
    n, k = len(successes), int(sum(bool(s) for s in successes))
    lo, hi = wilson_interval(k, n)
    reached = [float(s) for s in steps if s is not None]
    steps_lo, steps_hi = (None if math.isnan(bound) else bound for bound in t_interval(reached))
    return {"env_steps": env_steps, "n": n, "rate": k / n if n else math.nan, "rate_lo": lo, "rate_hi": hi,
            "steps": float(np.mean(reached)) if reached else None, "steps_lo": steps_lo, "steps_hi": steps_hi}


def _reaching(rows: Sequence[Mapping[str, Any]]) -> tuple[float | None, float | None]:
    """The first env steps where the success rate reaches the target, and the first from which it stays there."""
    reached = [row["rate"] >= SUCCESS_TARGET for row in rows]
    first = next((row["env_steps"] for row, ok in zip(rows, reached, strict=True) if ok), None)
    held = next((rows[i]["env_steps"] for i in range(len(rows)) if all(reached[i:])), None)
    return first, held


def _fmt_steps(value: float | None) -> str:
    return "-" if value is None else f"{value:,.0f}"


# ------------------------------------------------------------------------------------ report
def _plot(series: list[dict[str, Any]], out: Path, env_id: str, max_steps: float) -> list[Path]:
    """Success rate and steps to goal against env steps; intervals are clipped to what can occur (0..1, 0..max_steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for kind, ylabel, name in (("rate", "success rate (greedy rollout)", "success_vs_env_steps.png"),
                               ("steps", "steps to goal (successful runs)", "steps_to_goal_vs_env_steps.png")):
        fig, ax = plt.subplots(figsize=(11, 4.8), layout="constrained")
        colours: dict[str, str] = {}
        for item in series:
            colour = colours.setdefault(item["name"], f"C{len(colours)}")
            rows = item["rows"]
            if kind == "rate":
                xs = [r["env_steps"] for r in rows]
                ys, lo, hi = ([r[key] for r in rows] for key in ("rate", "rate_lo", "rate_hi"))
            else:
                rows = [r for r in rows if r["steps"] is not None]
                xs = [r["env_steps"] for r in rows]
                ys = [r["steps"] for r in rows]
                lo = [r["steps"] if r["steps_lo"] is None else max(r["steps_lo"], 0.0) for r in rows]
                hi = [r["steps"] if r["steps_hi"] is None else min(r["steps_hi"], max_steps) for r in rows]
            if not xs:
                continue
            if item["curve"]:
                ax.plot(xs, ys, "-", color=colour, marker=".", label=item["label"])
                ax.fill_between(xs, lo, hi, color=colour, alpha=0.15, linewidth=0)
            else:
                # clipped: a Wilson bound at 0/n or n/n can miss the rate by a rounding error
                yerr = np.maximum([np.subtract(ys, lo), np.subtract(hi, ys)], 0.0)
                ax.errorbar(xs, ys, yerr=yerr, fmt=item.get("marker", "o") + ("-" if len(xs) > 1 else ""), color=colour,
                            capsize=3, label=item["label"])
        if kind == "rate":
            ax.axhline(SUCCESS_TARGET, color="grey", linestyle="--", linewidth=0.8)
            ax.set_ylim(-0.03, 1.03)
        ax.set_xscale("log")
        ax.set_xlabel("environment steps used for training")
        ax.set_ylabel(ylabel)
        ax.set_title(env_id)
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
        else:  # no run reached the goal: nothing drawn, and an empty legend would only warn
            ax.text(0.5, 0.5, "no successful run", transform=ax.transAxes, ha="center", va="center", color="grey")
        path = out / name
        save_figure_atomic(fig, path, dpi=120)  # a full disk or a kill leaves the previous plot whole
        plt.close(fig)
        paths.append(path)
    return paths


def _summaries(records: Sequence[Mapping[str, Any]], algos: Sequence[str]) -> tuple[Rows, Rows]:
    """Table rows (one per algorithm and budget) and plot series (a curve or points per algorithm and budget)."""
    table_rows: list[dict[str, Any]] = []
    series: list[dict[str, Any]] = []
    for name in algos:
        algo, display = parse_algo(name)[0], _display(name)
        variants = list(dict.fromkeys(r["variant"] for r in records if _name(r) == name))
        hapi_points, hapi_rows = [], []
        evidence: list[dict[str, Any]] = []  # a baseline's curve points and its smaller budgets' final points
        zoo_row: dict[str, Any] | None = None
        for variant in variants:
            every_run = [r for r in records if _name(r) == name and r.get("variant") == variant]
            # a failed run (an exception, listed in the report) produced no policy: it counts as unsuccessful
            scored = [r if r.get("status", "ok") == "ok" else {**r, "status": "ok", "success": False} for r in every_run]
            scored = _per_rollout(scored)  # --starts: rates and steps pool the runs' rollouts
            row = summarise(scored, by=["label"], metrics=METRICS)[0]
            row["name"], row["failed"] = display, len(every_run) - len(_ok(every_run))
            row["runs"], row["rollouts_n"] = len(every_run), len(scored)
            row["hapi"] = algo in HAPI_ALGOS
            table_rows.append(row)
            ok = _ok(every_run)
            row["to_target"] = (None, None)
            if not ok:
                continue
            final = _rate_row(float(np.mean([r["env_steps"] for r in ok])), [r["success"] for r in scored],
                              [r.get("steps_to_goal") for r in scored])
            if _rollouts(ok):
                final["quality"] = rollout_summary(_rollouts(ok))
            row["quality_points"] = [final] if algo in HAPI_ALGOS or variant != "zoo" else []
            if algo in HAPI_ALGOS:
                hapi_points.append(final)
                hapi_rows.append(row)
            elif variant == "zoo":
                curve = _curve(ok)
                row["to_target"] = _reaching(curve)
                row["quality_points"] = curve
                evidence += curve
                zoo_row = row
                series.append({"name": name, "label": f"{display} ({row['label']}, learning curve)", "rows": curve,
                               "curve": True})
            else:
                row["to_target"] = _reaching([final])
                evidence.append(final)
                series.append({"name": name, "label": f"{display} ({row['label']})", "rows": [final], "curve": False,
                               "marker": "s"})
        if zoo_row is not None:  # a separately trained smaller budget may reach the target before the curve shows it
            zoo_row["to_target_any"] = _reaching(sorted(evidence, key=lambda point: point["env_steps"]))
        if hapi_points:
            for row in hapi_rows:
                row["to_target"] = _reaching(hapi_points)
                row["quality_points"] = hapi_points
            labels = ", ".join(row["label"] for row in hapi_rows)
            series.append({"name": name, "label": f"{display} ({labels})", "rows": hapi_points, "curve": False,
                           "marker": "o"})
    return table_rows, series


def _steps_cell(row: Mapping[str, Any]) -> str:
    return f"{format_interval(row, 'steps_to_goal', '.0f')} ({row['steps_to_goal_n']})" if row["steps_to_goal_n"] else "-"


def _target_cell(row: Mapping[str, Any]) -> str:
    first, held = row["to_target"]
    return f"{_fmt_steps(first)} ({_fmt_steps(held)})"


def _near_optimal_column(table_rows: Rows, env_id: str) -> tuple[str, Any] | None:
    """The ``--starts`` quality column: env steps to near-optimal per row, and how its reference was set."""
    points = [p for row in table_rows for p in row.get("quality_points", []) if "quality" in p]
    if not points:
        return None
    kind, reference = near_optimal_reference(env_id, [p["quality"] for p in points])
    if reference is not None:
        what = f"{kind}: {reference:.1f}"
    else:
        what = "the per-start optima" if kind == "per start" else "no reference: no success"
    title = f"env steps to near-optimal (success >= {SUCCESS_TARGET}, steps <= {NEAR_OPTIMAL_FACTOR} x {what})"

    def cell(row: Mapping[str, Any]) -> str:
        mine = sorted((p for p in row.get("quality_points", []) if "quality" in p), key=lambda p: p["env_steps"])
        first = next((p for p in mine if is_near_optimal(p["quality"], reference)), None)
        return "-" if first is None else _fmt_steps(first["env_steps"])

    return title, cell


def _efficiency_lines(table_rows: Rows, reference: str) -> list[str]:
    """Each baseline's env steps to the success target as a multiple of the reference (HAPI) algorithm's.

    A baseline's steps count its zoo-budget learning curve and its runs at smaller budgets (``to_target_any``):
    the curve is evaluated every ``budget / --curve-points`` steps, so a smaller budget can show the target earlier.
    """
    ref = next((r["to_target"] for r in table_rows if r["name"] == reference and r["to_target"][0] is not None), None)
    if ref is None:
        return []
    lines = []
    for row in table_rows:
        first, held = row.get("to_target_any") or row["to_target"]
        if row["name"] == reference or first is None or not str(row["label"]).startswith("zoo budget"):
            continue
        ratios = [f"{first / ref[0]:.1f} times {reference}'s by the first crossing"]
        if held is not None and ref[1] is not None:
            ratios.append(f"{held / ref[1]:.1f} times by the crossing it holds")
        curve_first = row["to_target"][0]
        source = ("" if first == curve_first else
                  f", at a smaller budget's runs (its learning curve: {_fmt_steps(curve_first)})")
        lines.append(f"- {row['name']} ({row['label']}): {_fmt_steps(first)} env steps to success >= {SUCCESS_TARGET}"
                     f"{source} ({_fmt_steps(held)} held), {' and '.join(ratios)} ({_fmt_steps(ref[0])} / "
                     f"{_fmt_steps(ref[1])}).")
    return [f"Environment steps to a success rate of {SUCCESS_TARGET}, against {reference}:", "", *lines, ""] if lines else []


def write_report(records: Sequence[Mapping[str, Any]], env_id: str, algos: Sequence[str], out: Path, command: str,
                 elapsed_s: float, workers: int, matched: tuple[str, int] | None, starts: int | None = None) -> None:
    """Write ``results.md`` and the two PNG plots from the comparison's records (``starts``: ``--starts``), each
    atomically (:func:`~sb3_hapi.save_util.atomic_write`): an interrupted or failed write keeps the previous file."""
    table_rows, series = _summaries(records, algos)
    out.mkdir(parents=True, exist_ok=True)
    eval_env = EVAL_ENVS.get(env_id, env_id)
    plots = _plot(series, out, env_id, float(gym.spec(eval_env).max_episode_steps or 10_000))
    columns: dict[str, Any] = {
        "algorithm": "name",
        "budget": "label",
        "runs": lambda r: f"{r['runs']}" + (f" ({r['failed']} failed)" if r["failed"] else ""),
        "env steps, mean": lambda r: _fmt_steps(r["env_steps_mean"]),
        "success rate [95% CI]": lambda r: format_interval(r, "success", ".2f"),
        "steps to goal [95% CI] (successes)": _steps_cell,
        "training wall time s, mean": lambda r: f"{r['train_s_mean']:.1f}",
        f"env steps to success >= {SUCCESS_TARGET}: first (held from)": _target_cell,
    }
    if starts is not None:
        def runs_x_starts(row: Mapping[str, Any]) -> str:
            failed = f" ({row['failed']} failed)" if row["failed"] else ""
            return f"{row['runs']} x {row['rollouts_n'] // max(row['runs'], 1)}{failed}"

        columns = {("runs x starts" if key == "runs" else key): (runs_x_starts if key == "runs" else value)
                   for key, value in columns.items()}
        near_optimal = _near_optimal_column(table_rows, env_id)
        if near_optimal is not None:
            columns[near_optimal[0]] = near_optimal[1]
    if any(r.get("tracking_error") for r in records):  # the P3-AT tracker: Table III's summed |y - 5| per rollout
        columns["summed tracking error [95% CI]"] = lambda r: format_interval(r, "tracking_error", ".1f")
    table = markdown_table(table_rows, columns)
    run_s = sum(float(r.get("wall_s") or 0.0) for r in records)
    failures = [r for r in records if r.get("status") == "failed"]
    evaluation = (f"one greedy rollout (`predict(deterministic=True)`) from the evaluation start of `{eval_env}`, "
                  "seeded with the run's seed, gives *success* and *steps to goal*")
    if starts is not None:
        evaluation = (f"{_starts_description(env_id, starts)} (one greedy rollout each, the same starts for every "
                      "run) give *success* and *steps to goal*, pooled over runs x starts")
    lines = [
        f"# {', '.join(_display(name) for name in algos)} on {env_id}",
        "",
        f"Generated by `{command}` (do not edit by hand): {len(records)} runs (seeds 0 to N - 1), "
        f"{run_s / 60:.0f} min of run time on {workers} worker process(es) (this invocation: {elapsed_s / 60:.1f} min; "
        "a rerun resumes from `records.jsonl`).",
        "",
        "Protocol (`python -m sb3_hapi.experiments.compare --help`): each run trains with the algorithm's rl-zoo3 entry in "
        f"`zoo_configs/<algo>.yml` for its env (`ALGO [conf]`: `zoo_configs/<conf>.yml`), then {evaluation}. "
        "*env steps* are the environment steps used for training; the wall "
        "time covers training only, on one thread per run. A failed run (an exception, listed at the end) counts "
        "as unsuccessful. Success rates: Wilson 95% intervals; steps to goal: mean over the successful runs with "
        f"a Student-t 95% interval. *Env steps to success >= {SUCCESS_TARGET}*: baselines, the first evaluation "
        "along the zoo-budget learning curve where the success rate across seeds reaches it, and in brackets the "
        "first from which it stays there to the end of the budget; HAPI algorithms, the same over their budgets "
        "(`--hapi-scales`, at each budget's mean env steps); `-` where it is not reached. The multiples below also "
        "count each baseline's runs at the smaller budget as a point of its curve.",
        "",
    ]
    if matched is not None:
        lines += [f"The baselines' second budget, {matched[1]:,} steps, is the mean number of environment steps "
                  f"{matched[0].upper()} used at its own budget, so the sample-efficiency gap is read at equal data.", ""]
    lines += [table, ""]
    if matched is not None:  # against the matched algorithm first, then against each other HAPI entry
        for reference in dict.fromkeys([_display(matched[0]), *(r["name"] for r in table_rows if r["hapi"])]):
            lines += _efficiency_lines(table_rows, reference)
    lines += [*[f"![{path.stem}]({path.name})" for path in plots], ""]
    if failures:
        lines += ["## Failed runs", ""]
        lines += [f"- {_display(_name(r))} {r['label']} seed {r['seed']}: {r.get('error', '')[:200]}" for r in failures]
        lines.append("")
    write_text_atomic(out / "results.md", "\n".join(lines))


def _starts_description(env_id: str, n: int) -> str:
    """Which starts ``--starts n`` used, in words, for the report."""
    starts = evaluation_starts(env_id, n)
    if starts[0].state is not None and n == len(MOUNTAIN_CAR_GRID):
        known = (" (optimal steps known per start, docs/results/mountain_car_optima.md)" if starts[0].optimum is not None
                 else "")
        return f"the {n} grid starts p0 = -0.60, -0.59, ..., -0.40, v0 = 0{known}"
    if starts[0].state is not None:
        return f"{n} starts p0 ~ U[-0.6, -0.4], v0 = 0 (drawn with seed {START_SEED})"
    eval_id = EVAL_ENVS.get(env_id, env_id)
    kwargs = RANDOM_START_KWARGS.get(eval_id)
    where = f"`{eval_id}`" + (f" with {kwargs}" if kwargs else "")
    return f"{n} seeded resets (seeds {START_SEED:,} to {START_SEED + n - 1:,}) of {where}'s start distribution"


# ------------------------------------------------------------------------------------ command line


def parse_algo(spec: str) -> tuple[str, str]:
    """The (algorithm, config stem) of an ``--algos`` entry: ``"hklspi:hklspi_paper"`` -> ``("hklspi", "hklspi_paper")``."""
    algo, _, conf = spec.partition(":")
    return algo, conf or algo

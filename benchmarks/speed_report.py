"""The speed benchmark's report: ``speed.md`` and its plots, rendered from the records file alone.

``benchmarks.speed`` measures and records; it calls :func:`render_report` after a run and for ``--report-only``.
This module never measures and never imports ``benchmarks.speed``: every number it writes comes from the records.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from benchmarks.speed_common import GAMMA, PART_TITLES, median


# ------------------------------------------------------------------------------------------------ tables
def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A markdown table of ``rows`` under ``header``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def profile_table(rows: list[tuple[str, int, float, float]]) -> str:
    """The markdown table of ``profile_summary`` rows: function, calls, own and cumulative seconds."""
    return markdown_table(["function", "calls", "own s", "cumulative s"],
                          [[f"`{name}`", calls, f"{own:.3f}", f"{cum:.3f}"] for name, calls, own, cum in rows])


def verdict(ok: bool) -> str:
    """The bold verdict on a target: met or not met."""
    return "**met**" if ok else "**not met**"


# ------------------------------------------------------------------------------------------------- plots
def plot_lstdq(part: dict[str, Any], plt: Any, out_dir: Path) -> str:
    """Part 1's plot, ``speed_lstdq.png``: throughput ratio against m, one line per k; returns its name."""
    fig, ax = plt.subplots(figsize=(6, 4))
    rows = [r for r in part["rows"] if "skipped" not in r]
    for k in sorted({r["k"] for r in rows}):
        sel = [r for r in rows if r["k"] == k]
        ax.plot([r["m"] for r in sel], [r["ratio"] for r in sel], "o-", label=f"k = {k}")
    ax.axhline(0.5, color="grey", ls="--", label="target 0.5")
    ax.set(xscale="log", xlabel="samples m", ylabel="LSTDQ evaluation / matrix-product throughput",
           title="1. LSTDQ efficiency (1 BLAS thread)")
    return save_figure(fig, [ax], out_dir / "speed_lstdq.png")


def plot_collection(part: dict[str, Any], plt: Any, out_dir: Path) -> str:
    """Part 3's plots, ``speed_collection.png``: re-solve cost, cost per sample, dictionary size."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for name, run in part["schedules"].items():
        axes[0].plot(run["samples_curve"], np.array(run["seconds_curve"]) * 1e3, ".", ms=3, label=name)
        axes[1].plot(run["call_samples_curve"], np.array(run["per_sample_curve"]) * 1e6, "-", label=name)
        axes[2].plot(run["samples_curve"], run["features_curve"], "-", label=name)
    axes[0].set(xlabel="samples collected", ylabel="one re-solve (ms)", yscale="log", title="3. cost of each online re-solve")
    axes[1].set(xlabel="samples collected", ylabel="cumulative re-solve time / samples (us)",
                title="re-solve cost per collected sample")
    axes[2].set(xlabel="samples collected", ylabel="ALD dictionary size", title="features of the online estimate")
    return save_figure(fig, axes, out_dir / "speed_collection.png")


def plot_end_to_end(part: dict[str, Any], plt: Any, out_dir: Path) -> str:
    """Part 4's plot, ``speed_end_to_end.png``: learn()'s stages, stacked; returns its name."""
    fig, ax = plt.subplots(figsize=(7, 4))
    labels = [f"N={n}" for n in part["runs"]]
    parts = [[median([r[key] for r in runs]) for key in ("collection_s", "online_s", "final_fit_s")]
             for runs in part["runs"].values()]
    bottom = np.zeros(len(labels))
    for j, name in enumerate(("collection", "online re-solves", "final fit")):
        values = np.array([p[j] for p in parts])
        ax.bar(labels, values, bottom=bottom, label=name)
        bottom += values
    ax.tick_params(axis="x", labelsize=8)
    ax.set(ylabel="seconds (median)", title=f"4. HKLSPI learn(); DQN at its zoo budget: {part['dqn']['budget_s']:.0f} s")
    return save_figure(fig, [ax], out_dir / "speed_end_to_end.png")


def plot_scale(part: dict[str, Any], plt: Any, out_dir: Path) -> str:
    """Part 5's plots, ``speed_scale.png``: fit time and peak memory against m, the dictionary sweep."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for name, points in part["points"].items():
        ok = [p for p in points if "failed" not in p]
        if name != "sweep":
            axes[0].plot([p["m"] for p in ok], [p["seconds"] for p in ok], "o-", label=name)
            axes[1].plot([p["m"] for p in ok], [p["peak_rss_gib"] for p in ok], "o-", label=name)
    axes[0].axhline(60, color="grey", ls="--", label="target at 10^6: 60 s")
    axes[1].axhline(4, color="grey", ls="--", label="target at 10^6: 4 GiB")
    axes[0].set(xscale="log", yscale="log", xlabel="transitions m", ylabel="fit time (s)", title="5. HKLSPI.fit time")
    axes[1].set(xscale="log", xlabel="transitions m", ylabel="peak RSS (GiB)", title="peak memory")
    sweep = [p for p in part["points"]["sweep"] if "failed" not in p]
    axes[2].plot([p["dictionary"] for p in sweep], [p["seconds"] for p in sweep], "o-", label="time (s)")
    twin = axes[2].twinx()
    twin.plot([p["dictionary"] for p in sweep], [p["peak_rss_gib"] for p in sweep], "s--", color="C3", label="peak GiB")
    axes[2].set(xlabel="dictionary size", ylabel="fit time (s)", title=f"one tree, m = {part['sweep_m']:,}")
    twin.set_ylabel("peak RSS (GiB)")
    return save_figure(fig, axes[:2], out_dir / "speed_scale.png")


def save_figure(fig: Any, legend_axes: Any, path: Path) -> str:
    """Legends on ``legend_axes``, tight layout, write ``path`` and close the figure; returns the file name."""
    import matplotlib.pyplot as plt

    from sb3_hapi.save_util import save_figure_atomic

    for ax in legend_axes:
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)
    return path.name


# ---------------------------------------------------------------------------------------------- markdown
def md_header(meta: dict[str, Any]) -> list[str]:
    """The title and the run's line (command, date, machine, load) from the records' ``meta``."""
    return [
        "# Speed benchmark (issues 5 and 16)",
        "",
        f"`{meta['command']}`: {meta['date']}, {meta['wall_s']:.0f} s in all. {meta['machine']}. "
        f"Load average (1/5/15 min) {meta['load_start']} at the start, {meta['load_end']} at the end: the machine is "
        "shared, so absolute times are noisy; every comparison is a ratio of runs made side by side. numpy "
        f"{meta['numpy']}, torch {meta['torch']}; one BLAS / torch thread everywhere. Every stage time comes from the "
        "library's public timing hooks (`model.timings`, `model.last_fit.timings`) or from calling the core functions "
        "directly; nothing is patched."
        + (f" Parts kept from an earlier run (`--update`): {meta['kept_parts']}." if meta.get("kept_parts") else ""),
        "",
    ]


def md_lstdq(part: dict[str, Any]) -> list[str]:
    """Part 1's section: the throughput table, its target, the numpy / torch backends."""
    rows = []
    for r in part["rows"]:
        if "skipped" in r:
            rows.append([f"{r['m']:,}", r["k"], "", "", "", "", f"not run: {r['skipped']}"])
            continue
        rows.append([f"{r['m']:,}", r["k"], f"{r['reference_gflops']:.1f}", f"{r['evaluation_gflops']:.1f}",
                     f"**{r['ratio']:.2f}** ({r['ratio_min']:.2f}-{r['ratio_max']:.2f})",
                     f"{r['evaluation_s']:.3f} / {r['iteration_s']:.3f}", f"{100 * r['changed_fraction']:.0f}%"])
    large = [r for r in part["rows"] if "skipped" not in r and r["m"] * r["k"] ** 2 >= 1e9]
    lines = [
        "## 1. LSTDQ efficiency",
        "",
        "One policy evaluation (`LSTDQSystem` build of the blocks `G_a`, `b_a`, `set_policy` of the greedy next actions "
        "on every sample, `solve`) against `F.T @ F'` of the same `(m, k)` shapes, timed in alternation (after an "
        f"untimed pair, {3 * part['repeats']} pairs where m k^2 <= 10^9, else {part['repeats']}, 2 where m k^2 > 10^10). "
        "Ratio = median over the pairs of evaluation FLOP/s / product FLOP/s, counting the evaluation's nominal "
        "`4 m k^2 + 2 m k (1 + n_a) + (2/3)(n_a k)^3` operations against the product's `2 m k^2` (in brackets: the "
        "lowest and highest pair; times are medians). Random dense features, 2 actions. Last columns: the evaluation "
        "and one warm policy-iteration step (greedy actions of new weights, delta update of the samples whose next "
        "action changed, solve), and the share of samples that changed in that step.",
        "",
        markdown_table(["m", "k per action", "product GFLOP/s", "evaluation GFLOP/s", "ratio",
                        "evaluation / warm step (s)", "changed"], rows),
        "",
        "Target: at least 0.5 for the large cases, taken as those with m k^2 >= 10^9 (compute-bound: below that, both "
        "sides are limited by memory traffic, and the evaluation reads its samples several times where the product "
        "reads them once): "
        + (verdict(min(r["ratio"] for r in large) >= 0.5) + f" (lowest {min(r['ratio'] for r in large):.2f})."
           if large else "no such case in this run."),
        "",
    ]
    b = part.get("backends")
    if b:
        lines += [
            f"Backends, same problem (m = {b['m']:,}, k = {b['k']}, random initial policy; {b['iterations']} iterations, "
            f"{b['stop_reason']}): numpy {b['numpy_s']:.2f} s, torch on the CPU {b['torch_s']:.2f} s "
            f"(torch / numpy = {b['torch_s'] / b['numpy_s']:.2f}); weights agree to {b['relative_difference']:.1e} relative "
            f"(torch: {b['torch_iterations']} iterations). CUDA available: {b['cuda']}.",
            "",
        ]
    return lines


def md_mushroom(part: dict[str, Any]) -> list[str]:
    """Part 2's section: our LSPI against mushroom-rl's, times and weights."""
    lines = ["## 2. Against mushroom-rl's LSPI", ""]
    if "skipped" in part:
        return lines + [f"Not run: {part['skipped']}.", ""]
    rows = []
    for name, v in part["variants"].items():
        if "ours_s" not in v:
            rows.append([name, "", "", v.get("mushroom", ""), "", "", "", ""])
            continue
        iterations = f"{v['mushroom_iterations']} / {v['ours_iterations']} ({v['ours_stop']}) / {v['reference_iterations']}"
        rows.append([name, v["terminal_samples"], f"{v['mushroom_s']:.2f}", f"{v['ours_s']:.3f}", f"**{v['ratio']:.0f}**",
                     iterations, f"{v['ours_vs_reference']:.1e}", f"{v['mushroom_vs_reference']:.1e}"])
    clean = part["variants"].get("no terminal samples", {})
    return lines + [
        f"mushroom-rl {part['mushroom_versions']} (numpy {part['mushroom_numpy']}) in `benchmarks/.venv-mushroom`, "
        f"its `LSPI.fit` unchanged, in a subprocess; ours: `LSTDQSystem` + `policy_iteration`. Same {part['m']:,} "
        f"uniform random mountain-car transitions, same {part['k']} Gaussian features per action (10 x 10 grid), "
        f"gamma {GAMMA}, zero initial weights, no ridge, both run until the greedy policy repeats (mushroom: "
        "`epsilon=1e-9`). Times are of the fit alone (features given), medians of repeated fits. Reference: "
        "textbook dense LSPI with the next-state features zeroed at terminal samples.",
        "",
        markdown_table(["data", "terminal samples", "mushroom s", "ours s", "speed ratio",
                        "iterations mushroom / ours / reference", "ours vs reference", "mushroom vs reference"], rows),
        "",
        f"Target: at least 20 times faster: {verdict(bool(clean) and clean.get('ratio', 0) >= 20)}. Without terminal "
        f"samples our weights agree with the reference to {clean.get('ours_vs_reference', float('nan')):.1e} and with "
        f"mushroom's to {clean.get('ours_vs_mushroom', float('nan')):.1e} (relative). With terminal samples mushroom "
        "leaves the next-state features in `A` (it zeroes only the next Q-value used to pick the next action), so its "
        "weights solve a different system.",
        "",
    ]


def md_collection(part: dict[str, Any]) -> list[str]:
    """Part 3's section: learn()'s stages per collection config, then the online re-solves."""
    learn_rows = [[name, run["episodes"], f"{run['samples']:,}", f"{run['total_s']:.2f}", f"{run['collection_s']:.2f}",
                   f"{run['online_s']:.2f}", f"{run['final_fit_s']:.2f}"] for name, run in part["runs"].items()]
    rows = []
    for name, run in part["schedules"].items():
        early, late = run["early"], run["late"]
        rows.append([name, run["n_resolves"], f"{run['online_s']:.2f}",
                     f"{early['seconds'] * 1e3:.1f} ms at {early['samples']:,.0f} ({early['features']:.0f} features)",
                     f"{late['seconds'] * 1e3:.1f} ms at {late['samples']:,.0f} ({late['features']:.0f} features)",
                     f"{run['exponent']:.2f}",
                     " -> ".join(f"{run['per_sample_curve'][int(q * (run['n_calls'] - 1))] * 1e6:.0f}"
                                 for q in (0.25, 0.5, 1.0)),
                     f"**{run['per_sample_curve'][-1] / run['per_sample_curve'][(run['n_calls'] - 1) // 2]:.2f}**"])
    return [
        "## 3. Adaptive collection",
        "",
        f"`HKLSPI(\"MountainCar-HAPI-v0\", seed=3, collection_episodes={part['episodes']}).learn()` per collection config, "
        "its stages from `model.timings` (collection = env steps and action choice, online = `train()`: the re-solves and, "
        "with tree collection, the tree refits; final = the final fit):",
        "",
        markdown_table(["config", "episodes", "samples", "learn() s", "collection s", "online s", "final fit s"], learn_rows),
        "",
        f"The online re-solves one by one: the defaults' {part['samples']:,} samples fed to `OnlinePolicyIteration` 100 at"
        " a time (`train_freq`) in collection order, re-solved on `train()`'s schedule: when the samples queued since the"
        " last solve reach `resolve_growth` times those solved (0: at every call). One re-solve costs O(samples) (greedy "
        "actions at every stored successor, plus the new samples' rows): exponent e is the slope of log(re-solve time) "
        "against log(samples) over the second half. Re-solving at every call makes the total O(m^(1+e)); the geometric "
        "schedule makes it O(m) whatever e is. Cost per collected sample = all calls' time so far / samples, at a "
        "quarter, half and the end; flat (end / half near 1) means a linear total.",
        "",
        markdown_table(["schedule", "re-solves", "total s", "one re-solve, first quarter", "one re-solve, last quarter",
                        "exponent e", "cost per sample (us): 1/4 -> 1/2 -> end", "end / half"], rows),
        "",
    ]


def md_end_to_end(part: dict[str, Any]) -> list[str]:
    """Part 4's section: learn() per N against DQN at its zoo budget, the targets, a profile."""
    rows = []
    for n, runs in part["runs"].items():
        stages = {key: median([r["fit_stages"].get(key, 0.0) for r in runs])
                  for key in ("root_s", "tree_s", "candidates_s", "selection_s")}
        fit_split = ", ".join(f"{key[:-2]} {value:.2f}" for key, value in stages.items() if value)
        rows.append([f"HKLSPI N={n}", len(runs), f"{median([r['samples'] for r in runs]):,.0f}",
                     f"**{median([r['total_s'] for r in runs]):.2f}** ({min(r['total_s'] for r in runs):.2f}-"
                     f"{max(r['total_s'] for r in runs):.2f})",
                     f"{1e3 * median([r['total_s'] / r['samples'] for r in runs]):.3f}",
                     f"{median([r['collection_s'] for r in runs]):.2f}", f"{median([r['online_s'] for r in runs]):.2f}",
                     f"{median([r['final_fit_s'] for r in runs]):.2f} ({fit_split})"])
    dqn = part["dqn"]
    note = (f"{dqn['steps_timed']:,} steps timed ({dqn['measured_s']:.0f} s), extrapolated linearly to {dqn['budget']:,} "
            f"at the steady rate of the second half ({dqn['seconds_per_step'] * 1e3:.2f} ms/step)" if dqn["extrapolated"]
            else f"the full {dqn['budget']:,} steps timed")
    rows.append(["DQN (zoo)", 1, f"{dqn['budget']:,}", f"**{dqn['budget_s']:.0f}**", "", "", "", ""])
    seeds = len(next(iter(part["runs"].values())))
    return [
        "## 4. End to end",
        "",
        "`HKLSPI(\"MountainCar-HAPI-v0\", seed=s, collection_episodes=N).learn()` with every other setting at its "
        f"default, {seeds} seeds, after a warm-up run; *one tree*: the same with `selection=None` (no model-based choice "
        "among four candidate trees), all variants in alternation. Stages from `model.timings`: collection = env steps "
        "and action choice; online = the re-solves during collection; final fit = the tree(s) on the whole buffer, split "
        "by `model.last_fit.timings` (root = the root fits, candidates = every candidate tree, roots included, selection "
        "= the k-NN model and its rollouts). DQN: SB3's `DQN` with `zoo_configs/dqn.yml` (rl-zoo's MountainCar "
        f"hyperparameters), `torch.set_num_threads(1)`, {note}.",
        "",
        markdown_table(["run", "runs", "samples", "total s (min-max)", "ms per sample", "collection s", "online s",
                        "final fit s"], rows),
        "",
        *md_end_to_end_targets(part),
        f"cProfile of one N = {part['profile_episodes']} `learn()` (`selection_threads=1`, so that the candidates' work "
        "shows; functions with the most own time):",
        "",
        profile_table([tuple(row) for row in part["profile"]]),  # type: ignore[misc]
        "",
    ]


def md_end_to_end_targets(part: dict[str, Any]) -> list[str]:
    """Part 4's targets (issue 16), from the N = 10 and 30 medians."""
    runs, dqn = part["runs"], part["dqn"]
    total = {name: median([r["total_s"] for r in rs]) for name, rs in runs.items()}
    if "10" not in total:
        return [f"No N = 10 run (quick run: N = {', '.join(runs)}); the targets are stated at N = 10 and 30.", ""]
    lines = [f"Targets (issue 16): N = 10 median <= 0.5 s: {verdict(total['10'] <= 0.5)} ({total['10']:.2f} s)"]
    if "30" in total:
        lines[0] += f"; N = 30 <= 1.5 s: {verdict(total['30'] <= 1.5)} ({total['30']:.2f} s)"
    if "10, one tree" in total:
        ratio = total["10"] / total["10, one tree"]
        lines[0] += (f"; defaults / one tree at N = 10 <= 1.2: {verdict(ratio <= 1.2)} (**{ratio:.2f}**, one tree "
                     f"{total['10, one tree']:.2f} s)")
    per_sample = 1e3 * median([r["total_s"] / r["samples"] for r in runs["10"]])
    lines[0] += (f"; at most 0.2 ms per collected sample (half of a straightforward single tree's 0.4): "
                 f"{verdict(per_sample <= 0.2)} ({per_sample:.3f} ms); DQN at its zoo budget / HKLSPI N = 10 >= 300: "
                 f"{verdict(dqn['budget_s'] / total['10'] >= 300)} (**{dqn['budget_s'] / total['10']:.0f}**).")
    return lines + [""]


def md_scale(part: dict[str, Any]) -> list[str]:
    """Part 5's section: fit time and peak memory per m and setting, the dictionary sweep, profiles."""
    rows = []
    for name, points in part["points"].items():
        for p in points if name != "sweep" else []:
            if "failed" in p:
                peak = f"{p['peak_rss_gib']:.2f}" if p.get("peak_rss_gib") else ""
                rows.append([f"{p['m']:,}", name, "", "", peak, "", f"failed: {p['failed']}"])
                continue
            stages = {k: v for k, v in p["stages"].items() if k not in ("total_s", "candidates_s") and v >= 0.005}
            top = sorted(stages.items(), key=lambda x: -x[1])[:5]
            rows.append([f"{p['m']:,}", name, f"{p['seconds']:.2f}", p["dictionary"], f"{p['peak_rss_gib']:.2f}",
                         p["nodes"], ", ".join(f"{stage.removesuffix('_s')} {value:.1f}" for stage, value in top)])
    sweep_rows = [[p["max_dictionary_size"], p.get("dictionary", ""), f"{p['seconds']:.2f}" if "seconds" in p else "",
                   f"{p['peak_rss_gib']:.2f}" if "peak_rss_gib" in p else "", p.get("failed", "")]
                  for p in part["points"]["sweep"]]
    baselines = [p["baseline_rss_gib"] for points in part["points"].values() for p in points if "baseline_rss_gib" in p]
    million = [(name, p) for name in ("default", "one tree") for p in part["points"].get(name, [])
               if p["m"] == 1_000_000 and "failed" not in p]
    lines = [
        "## 5. Scale",
        "",
        "`HKLSPI(\"HAPIPolicy\", env, seed=0).fit(replay_buffer_from_arrays(...))` on m uniform random one-step "
        "transitions (p ~ U[-1.5, 0.5], v ~ U[-0.07, 0.07], random actions, `mountain_car_step`), each point in its own "
        "subprocess; peak = the child's peak resident set (`VmHWM`, including Python, torch and the data: "
        f"{median(baselines):.2f} GiB before the fit); a child is killed past {part['memory_limit_gib']:g} GiB. *default*: "
        "every setting at its default (the model-based choice among four candidate trees); *one tree*: `selection=None`; "
        f"and the defaults with the dictionary capped at {part['capped']}. Largest stages (s) from "
        "`model.last_fit.timings` (candidate_i = candidate i's growth after its root; stages run in threads sum their "
        "threads' times; buffer -> batch and checks = `fit()`'s time outside the pipeline).",
        "",
        markdown_table(["m", "settings", "fit s", "dictionary", "peak GiB", "nodes", "largest stages (s)"], rows),
        "",
        f"One tree against the dictionary size at m = {part['sweep_m']:,}:",
        "",
        markdown_table(["max_dictionary_size", "dictionary", "fit s", "peak GiB", ""], sweep_rows),
        "",
        "Target at 10^6 samples with the defaults (at most 60 s and 4 GiB): "
        + ("; ".join(f"{name}: {p['seconds']:.0f} s, {p['peak_rss_gib']:.1f} GiB "
                     f"{verdict(p['seconds'] <= 60 and p['peak_rss_gib'] <= 4) if name == 'default' else ''}"
                     for name, p in million) or "no 10^6 point finished") + ".",
        "",
    ]
    for name, points in part["points"].items():
        for p in points:
            if "profile" in p:
                lines += [f"cProfile of the m = {p['m']:,} fit, {name} (most own time):", "",
                          profile_table([tuple(row) for row in p["profile"]]), ""]  # type: ignore[misc]
    return lines


# -------------------------------------------------------------------------------------------- the report
class Report(NamedTuple):
    """How one part is reported: its markdown section and its plot (``None``: none)."""

    markdown: Callable[[dict[str, Any]], list[str]]
    plot: Callable[[dict[str, Any], Any, Path], str] | None


# Keyed as speed_common.PART_TITLES (``--parts`` and the records file).
REPORTS: dict[str, Report] = {
    "1": Report(md_lstdq, plot_lstdq),
    "2": Report(md_mushroom, None),
    "3": Report(md_collection, plot_collection),
    "4": Report(md_end_to_end, plot_end_to_end),
    "5": Report(md_scale, plot_scale),
}


def plot_all(results: dict[str, Any], out_dir: Path) -> list[str]:
    """The plots of the parts in ``results``, written into ``out_dir``; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return [plot(results[key], plt, out_dir) for key in sorted(results) if (plot := REPORTS[key].plot) is not None]


def write_markdown(results: dict[str, Any], meta: dict[str, Any], plots: list[str], path: Path) -> None:
    """``speed.md`` from the records: the run's header, each part's section, the plots."""
    lines = md_header(meta)
    missing = [f"{key} ({title})" for key, title in PART_TITLES.items() if key not in results]
    if missing:
        lines += [f"Not measured in this run (pass `--parts` to add them): part {', '.join(missing)}.", ""]
    for key in sorted(results):
        lines += REPORTS[key].markdown(results[key])
    lines += ["## Plots", ""] + [f"![{name}]({name})" for name in plots] + [""]
    from sb3_hapi.save_util import write_text_atomic

    write_text_atomic(path, "\n".join(lines))


def render_report(records_path: Path, out_dir: Path) -> list[str]:
    """Write ``speed.md`` and the plots into ``out_dir`` from the records file; returns the plots' file names."""
    records = json.loads(records_path.read_text())
    out_dir.mkdir(parents=True, exist_ok=True)
    plots = plot_all(records["results"], out_dir)
    write_markdown(records["results"], records["meta"], plots, out_dir / "speed.md")
    return plots

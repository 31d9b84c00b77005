"""rl-zoo3's own plots of HKLSPI zoo runs, and what the collection-milestone evaluations cost.

Run from the repository root::

    python -m benchmarks.zoo_plots --update     # 3 seeds, about a minute: rewrites docs/results/zoo_plots*
    python -m benchmarks.zoo_plots              # the same, into benchmarks/records/zoo_plots/ (not committed)

Trains ``--seeds`` rl-zoo3 runs of HKLSPI on ``MountainCar-HAPI-v0`` with its zoo entry
(``zoo_configs/hklspi.yml``: the library defaults, 10 collection episodes) and rl-zoo3's default evaluation (5 episodes), which
evaluates a HAPI run after 1, 2, 4 and 8 collection episodes and on its final policy. It then runs rl-zoo3's
``all_plots`` and ``plot_train`` (through ``python -m sb3_hapi.experiments.zoo``) and saves the figures they draw:
``zoo_plots_all_plots.png`` (mean evaluation reward against steps) and ``zoo_plots_plot_train.png`` (training
episode rewards). ``zoo_plots.md`` gives the evaluation points and the wall time of each run with the default
evaluation and with ``--eval-freq -1`` (no evaluation), the cost of the evaluations.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.harness import RECORDS, RESULTS  # noqa: E402
from sb3_hapi.experiments.configs import config_file  # noqa: E402
from sb3_hapi.experiments.zoo import main as zoo  # noqa: E402
from sb3_hapi.save_util import save_figure_atomic, write_text_atomic  # noqa: E402

SCRATCH = RECORDS / "zoo_plots"  # benchmarks/records/ is git-ignored
ENV = "MountainCar-HAPI-v0"


def train(logs: Path, seed: int, *extra: str) -> float:
    """One ``python -m sb3_hapi.experiments.zoo train`` run (a fresh process, as a user runs it); its wall time in seconds."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "sb3_hapi.experiments.zoo", "train", "--algo", "hklspi", "--env", ENV, "--conf-file",
                    str(config_file("hklspi")), "-f", str(logs), "--seed", str(seed), *extra],
                   check=True, capture_output=True, text=True)
    return time.perf_counter() - start


def figures(script: list[str]) -> list[plt.Figure]:
    """The figures an rl-zoo3 plot script draws (its ``plt.show`` replaced by nothing)."""
    plt.close("all")
    show, plt.show = plt.show, lambda *args, **kwargs: None
    try:
        zoo(script)
    finally:
        plt.show = show
    return [plt.figure(number) for number in plt.get_fignums()]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--update", action="store_true", help="write the committed docs/results/ files")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: benchmarks/records/zoo_plots)")
    args = parser.parse_args(argv)
    out = args.out or (RESULTS if args.update else SCRATCH)
    work = SCRATCH / "runs"
    if work.exists():
        import shutil

        shutil.rmtree(work)
    rows = []
    for seed in range(args.seeds):
        with_eval = train(work / "logs", seed)
        without = train(work / "plain", seed, "--eval-freq", "-1")
        evaluations = np.load(work / "logs" / "hklspi" / f"{ENV}_{seed + 1}" / "evaluations.npz")
        points = ", ".join(f"{t} ({r:.0f})" for t, r in zip(evaluations["timesteps"], evaluations["results"].mean(axis=1),
                                                           strict=True))
        rows.append(f"| {seed} | {points} | {with_eval:.1f} | {without:.1f} | {with_eval / without:.2f} |")
    curves = figures(["all_plots", "-a", "hklspi", "-e", ENV, "-f", str(work / "logs"), "--no-display", "--no-million"])
    save_figure_atomic(curves[0], out / "zoo_plots_all_plots.png", dpi=100)
    episodes = figures(["plot_train", "--algo", "hklspi", "--env", ENV, "-f", str(work / "logs")])
    save_figure_atomic(episodes[0], out / "zoo_plots_plot_train.png", dpi=100)
    command = "python -m benchmarks.zoo_plots" + (" --update" if args.update else "") + \
        (f" --seeds {args.seeds}" if args.seeds != 3 else "")
    write_text_atomic(out / "zoo_plots.md", "\n".join([
        "# rl-zoo3's plots of HKLSPI zoo runs",
        "",
        f"`{command}`: HKLSPI on `{ENV}` with `zoo_configs/hklspi.yml` (the library defaults, 10 collection "
        "episodes), rl-zoo3's default evaluation (5 episodes each, after 1, 2, 4 and 8 collection episodes and on "
        "the final policy).",
        "",
        "| seed | evaluations: step (mean reward) | run with evaluations (s) | run with `--eval-freq -1` (s) | ratio |",
        "|---|---|---|---|---|",
        *rows,
        "",
        "Wall times are whole `python -m sb3_hapi.experiments.zoo train` processes (start-up included), on one machine in one "
        "run.",
        "",
        "![all_plots](zoo_plots_all_plots.png)",
        "",
        "![plot_train](zoo_plots_plot_train.png)",
        "",
    ]))
    print(f"wrote {out / 'zoo_plots.md'}")


if __name__ == "__main__":
    main()

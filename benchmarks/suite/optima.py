"""Fewest steps to the goal of the mountain cars, by the merged breadth-first search of :func:`plan_steps`.

    python -m benchmarks.suite.optima --resolutions 1800x1400 --v0-starts 51   # docs/results/mountain_car_optima.md, 13 min
    python -m benchmarks.suite.optima            # two resolutions, 101 starts: over an hour on 2 cores

``MountainCar-HAPI-v0`` (the paper's Model 1) from its 21 grid starts ``(p0, 0)``, ``p0 = -0.60, ..., -0.40``, and
Gymnasium's ``MountainCar-v0`` from evenly spaced ``p0`` in ``[-0.6, -0.4]`` (its start distribution is
``U[-0.6, -0.4]``, ``v0 = 0``), at one or more grid resolutions. Every plan found is a real trajectory, so each
number is an upper bound on the optimum; the search merges only states of one level that share a grid cell, and
where two resolutions agree the merging did not cost a step.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.suite.references import mountain_car_v0_transition, plan_steps
from hapi_envs import MountainCarParams, mountain_car_terminal, mountain_car_transition
from sb3_hapi.save_util import write_text_atomic

__all__ = ["hapi_transition", "mountain_car_optima"]

ROOT = Path(__file__).resolve().parents[2]
RESOLUTIONS = ((1800, 1400), (3600, 2800))
HAPI = MountainCarParams()


def hapi_transition(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``MountainCar-HAPI-v0``'s dynamics (eq. 48, Model 1), vectorised for :func:`plan_steps`."""
    position, velocity = mountain_car_transition(states[:, 0], states[:, 1], actions, HAPI)
    return np.stack([position, velocity], axis=1), mountain_car_terminal(position, HAPI)


def mountain_car_optima(task: str, starts: np.ndarray, cells: tuple[int, ...]) -> list[int | None]:
    """The searched fewest steps from each start position (zero velocity) of ``task``."""
    if task == "MountainCar-HAPI-v0":
        transition, n_actions, low, high, limit = hapi_transition, 2, HAPI.low, HAPI.high, 1000
    else:
        transition, n_actions, limit = mountain_car_v0_transition, 3, 200
        low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    return [plan_steps(transition, np.array([p, 0.0]), n_actions, low, high, cells, limit) for p in starts]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.suite.optima", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "mountain_car_optima.md")
    parser.add_argument("--v0-starts", type=int, default=101)
    parser.add_argument("--resolutions", nargs="+", default=[f"{a}x{b}" for a, b in RESOLUTIONS],
                        help="grid cells (position x velocity) of each search, e.g. 1800x1400")
    args = parser.parse_args(argv)
    resolutions = [tuple(int(n) for n in r.split("x")) for r in args.resolutions]
    grid = np.round(np.linspace(-0.6, -0.4, 21), 2)
    v0 = np.linspace(-0.6, -0.4, args.v0_starts)
    command = " ".join(["python -m benchmarks.suite.optima", *(argv if argv is not None else sys.argv[1:])])
    lines = ["# Mountain-car optima by search", "", f"Command: `{command}`", "",
             __doc__.split("\n\n", 2)[2].strip().replace("\n", " "), "",
             f"This run: {len(v0)} MountainCar-v0 starts, grids of {', '.join(args.resolutions)} cells.", ""]
    start = time.perf_counter()
    hapi = {cells: mountain_car_optima("MountainCar-HAPI-v0", grid, cells) for cells in resolutions}
    lines += ["## MountainCar-HAPI-v0 (Model 1), grid starts", "",
              "| p0 | " + " | ".join(f"steps, {a} x {b} cells" for a, b in resolutions) + " |",
              "|---|" + "---|" * len(resolutions)]
    lines += [f"| {p:.2f} | " + " | ".join(str(hapi[c][i]) for c in resolutions) + " |" for i, p in enumerate(grid)]
    lines.append("| mean | " + " | ".join(f"{np.mean([s for s in hapi[c] if s is not None]):.2f}" for c in resolutions)
                 + " |")
    v0_steps = {cells: mountain_car_optima("MountainCar-v0", v0, cells) for cells in resolutions}
    lines += ["", f"## MountainCar-v0, {len(v0)} evenly spaced starts in [-0.6, -0.4]", "",
              "| cells | mean | min | median | max | from -0.50 |", "|---|---|---|---|---|---|"]
    middle = int(np.argmin(np.abs(v0 + 0.5)))
    for cells, steps in v0_steps.items():
        values = np.array([s for s in steps if s is not None], dtype=float)
        lines.append(f"| {cells[0]} x {cells[1]} | {values.mean():.2f} | {values.min():.0f} | {np.median(values):.0f} | "
                     f"{values.max():.0f} | {steps[middle]} |")
    lines += ["", f"Search time: {time.perf_counter() - start:.0f} s.", ""]
    text = "\n".join(lines)
    write_text_atomic(args.out, text)
    print(text)


if __name__ == "__main__":
    main()

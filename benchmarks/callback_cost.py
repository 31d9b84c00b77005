"""What SB3's EvalCallback and CheckpointCallback cost during a HAPI ``learn()``, and that they change no result.

Run from the repository root::

    python -m benchmarks.callback_cost --update    # about 2 minutes: rewrites docs/results/callback_cost.md
    python -m benchmarks.callback_cost             # the same, into benchmarks/records/callback_cost/

For each env and seed, ``HKLSPI(env, seed=s).learn()`` runs at the defaults without callbacks, with
``EvalCallback(eval_freq=F, n_eval_episodes=5)`` for each ``--eval-freqs`` F, and with
``CheckpointCallback(save_freq=1000)``. Each evaluation or checkpoint refits the tree on the samples so far; the table
gives each run's wall time over the plain run's (measured back to back in one process), the refits it made, and
whether its final tree is the plain run's (the callbacks' refits draw from their own generator).
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback

from sb3_hapi import HKLSPI, DecompositionTree
from sb3_hapi.save_util import write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
SCRATCH = ROOT / "benchmarks" / "records" / "callback_cost"  # benchmarks/records/ is git-ignored


def same_tree(a: DecompositionTree, b: DecompositionTree) -> bool:
    """Whether two trees have the same nodes, thresholds and weights."""
    return len(a) == len(b) and all(
        x.threshold == y.threshold and np.array_equal(x.q_function.weights, y.q_function.weights)
        for x, y in zip(a.nodes, b.nodes, strict=True))


def timed_learn(env_id: str, seed: int, callback: Any) -> tuple[HKLSPI, float, int]:
    """``learn()`` with ``callback(env_id, folder)`` (or none): the model, its wall time and the evaluations or
    checkpoints made during it (each one a refit)."""
    model = HKLSPI(env_id, seed=seed)
    with tempfile.TemporaryDirectory() as folder, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        made: BaseCallback | None = None if callback is None else callback(env_id, folder)
        start = time.perf_counter()
        model.learn(callback=made)
        seconds = time.perf_counter() - start
        if isinstance(made, EvalCallback):
            events = len(made.evaluations_timesteps)
        else:
            events = len(list(Path(folder).glob("*.zip")))
    return model, seconds, events


def evaluation(freq: int) -> Any:
    """``(env_id, folder) -> EvalCallback`` every ``freq`` steps, 5 episodes, saving the best model and the log."""
    return lambda env_id, folder: EvalCallback(gym.make(env_id), eval_freq=freq, n_eval_episodes=5,
                                               best_model_save_path=folder, log_path=folder, verbose=0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["MountainCar-HAPI-v0", "Chain-HAPI-v0"])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--eval-freqs", type=int, nargs="+", default=[1000, 250])
    parser.add_argument("--update", action="store_true", help="write the committed docs/results/ file")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    out = args.out or (RESULTS if args.update else SCRATCH)
    variants: dict[str, Any] = {
        **{f"EvalCallback(eval_freq={freq})": evaluation(freq) for freq in args.eval_freqs},
        "CheckpointCallback(save_freq=1000)": lambda env_id, folder: CheckpointCallback(save_freq=1000, save_path=folder),
    }
    rows = []
    for env_id in args.envs:
        for seed in range(args.seeds):
            plain, plain_s, _ = timed_learn(env_id, seed, None)
            for name, callback in variants.items():
                model, seconds, refits = timed_learn(env_id, seed, callback)
                assert model.tree is not None and plain.tree is not None
                rows.append(f"| {env_id} | {seed} | {plain.num_timesteps:,} | {name} | {plain_s:.2f} | {seconds:.2f} | "
                            f"{seconds / plain_s:.2f} | {refits} | {'yes' if same_tree(model.tree, plain.tree) else 'no'} |")
                print(rows[-1], flush=True)
    command = "python -m benchmarks.callback_cost" + (" --update" if args.update else "")
    write_text_atomic(out / "callback_cost.md", "\n".join([
        "# SB3 callbacks during a HAPI learn(): cost and results",
        "",
        f"`{command}`: `HKLSPI(env, seed=s).learn()` at the defaults, plain and with each callback, back to back in one "
        "process on the 2-core machine. Each evaluation or checkpoint during `learn()` refits the tree on the samples "
        "so far (the model-based choice included); `refits` counts the evaluations or checkpoints.",
        "",
        "| env | seed | env steps | callback | plain learn (s) | with callback (s) | ratio | refits | same final tree |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]))
    print(f"wrote {out / 'callback_cost.md'}")


if __name__ == "__main__":
    main()

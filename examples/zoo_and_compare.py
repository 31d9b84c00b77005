"""rl-zoo3 and the comparison with DQN: train HKLSPI through the zoo, load its model, then compare it with DQN.

    python examples/zoo_and_compare.py             # the packaged budgets: a few minutes (DQN's 50,000 steps)
    python examples/zoo_and_compare.py --quick     # tiny budgets, seconds: only shows the workflow

Both run on the chain (``Chain-HAPI-v0``) with the packaged ``zoo_configs/``; the same commands take any id that
has an entry there (``--env MountainCar-HAPI-v0``, ``MountainCar-v0``, ...). Needs the ``zoo`` extra.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from sb3_hapi import HKLSPI
from sb3_hapi.experiments.compare import main as compare
from sb3_hapi.experiments.zoo import main as zoo


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Chain-HAPI-v0")
    parser.add_argument("--quick", action="store_true", help="tiny budgets (seconds)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the logs and results (default: temporary)")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp())
    quick = ["-n", "1000"] if args.quick else []

    # 1. python -m sb3_hapi.experiments.zoo train --algo hklspi --env Chain-HAPI-v0 -f logs (zoo_configs/hklspi.yml's entry)
    zoo(["train", "--algo", "hklspi", "--env", args.env, "-f", str(out / "logs"), "--seed", "0", *quick])
    path = next((out / "logs" / "hklspi").glob(f"{args.env}_*/{args.env}.zip"))
    model = HKLSPI.load(path)
    print(f"zoo run saved {path}: {len(model.tree or [])} nodes on {model.num_timesteps} samples")

    # 2. python -m sb3_hapi.experiments.compare --env Chain-HAPI-v0 --algos hklspi dqn: a table and two plots in results/
    scales = ["--seeds", "1", "--budget-scale", "0.02", "--hapi-scales", "0.1", "--curve-points", "2"] if args.quick \
        else ["--seeds", "2"]
    compare(["--env", args.env, "--algos", "hklspi", "dqn", *scales, "--out", str(out / "results"),
             "--log-folder", str(out / "compare_logs"), "--workers", "1"])
    print((out / "results" / "results.md").read_text())


if __name__ == "__main__":
    main()

"""Train HKLSPI on the paper's mountain car, print and walk its tree, roll the policy out and save it.

    python examples/train_and_inspect.py                 # 10 collection episodes (the paper's N), a few seconds
    python examples/train_and_inspect.py --episodes 3    # quicker
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from sb3_hapi import HKLSPI
from sb3_hapi.core.choice import candidate_label
from sb3_hapi.evaluation import goal_rollout


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10, help="collection episodes (default 10)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the saved model (default: a temporary one)")
    args = parser.parse_args(argv)

    model = HKLSPI("MountainCar-HAPI-v0", seed=0, collection_episodes=args.episodes).learn()
    tree = model.tree
    assert tree is not None
    # The printout: one line per node (threshold mu, samples, boundary samples, max V, features, policy iterations
    # and why policy iteration stopped); the first line says why the tree stopped growing (docs: "Reading a tree").
    print(tree)
    for node in tree.nodes:  # the same, walked: the nodes are small dataclasses
        acts = "wherever no earlier node does" if node.is_last else f"where V >= {node.threshold:.2f}"
        print(f"node {node.index}: acts {acts}; {node.n_samples} samples; stopped after {node.info.iterations} "
              f"iterations ({node.info.stop_reason})")
    for candidate in model.selection_report or []:  # the model-based choice among trees
        name = "flat" if candidate["flat"] else candidate_label((candidate["beta"], candidate["width_scale"],
                                                                 candidate["gamma"]))
        refit = " (refitted at the horizon's discount)" if candidate.get("horizon_refit") else ""
        print(f"candidate {name}{refit}: {candidate['nodes']} nodes{'  <- kept' if candidate['chosen'] else ''}")
    print(goal_rollout(model, "MountainCar-HAPI-v0", seed=0))
    print(f"{model.num_timesteps} samples; collection {model.collection_time:.1f} s, fitting {model.fit_time:.1f} s")

    out = args.out or Path(tempfile.mkdtemp())
    model.save(out / "hklspi_mountain_car.zip")
    loaded = HKLSPI.load(out / "hklspi_mountain_car.zip")
    assert loaded.tree is not None and len(loaded.tree) == len(tree)
    print(f"saved and reloaded {out / 'hklspi_mountain_car.zip'}")


if __name__ == "__main__":
    main()

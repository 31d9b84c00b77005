"""Train one algorithm on one environment and print the greedy policy's result.

    python -m sb3_hapi                       # HKLSPI on MountainCar-HAPI-v0 at the defaults (25 collection episodes)
    python -m sb3_hapi --algo klspi --seed 3 --episodes 10   # the paper's N = 10
"""

from __future__ import annotations

import argparse
import time

from hapi_envs import ENV_IDS
from sb3_hapi import HKLSPI, HLSPI, KLSPI, LSPI
from sb3_hapi.core.choice import candidate_label
from sb3_hapi.evaluation import goal_rollout
from sb3_hapi.save_util import check_writable

ALGOS = {"lspi": LSPI, "klspi": KLSPI, "hlspi": HLSPI, "hklspi": HKLSPI}


def main(argv: list[str] | None = None) -> None:
    epilog = "environment ids (registered on import sb3_hapi):\n  " + "\n  ".join(ENV_IDS)
    parser = argparse.ArgumentParser(prog="python -m sb3_hapi", description=__doc__, epilog=epilog,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(ALGOS), default="hklspi")
    parser.add_argument("--env", default="MountainCar-HAPI-v0", help="a registered id (listed below) or any Gymnasium id")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=None, help="collection episodes (the paper's N = 10; default: "
                        "the algorithm's collection_episodes)")
    parser.add_argument("--save", default=None, help="save the trained model to this path")
    args = parser.parse_args(argv)
    if args.save:  # before training: a save that fails afterwards would lose the model
        try:
            check_writable(args.save)
        except OSError as error:
            parser.error(f"--save {args.save}: {error}")
    start = time.perf_counter()
    budget = {} if args.episodes is None else {"collection_episodes": args.episodes}
    model = ALGOS[args.algo](args.env, seed=args.seed, **budget).learn()
    wall = time.perf_counter() - start
    result = goal_rollout(model, args.env, seed=args.seed)
    print(model.tree)
    flat_name = "KLSPI" if isinstance(model, KLSPI) else "LSPI"  # the flat fit of HKLSPI is KLSPI, of HLSPI LSPI
    for i, c in enumerate(getattr(model, "selection_report", None) or []):  # the model-based choice among trees
        first = "n/a" if c["first_start_steps"] is None else c["first_start_steps"]
        mean = "n/a" if c["predicted_steps"] is None else f"{c['predicted_steps']:.1f}"
        label = (f"flat ({flat_name} on the same samples)" if c.get("flat")
                 else candidate_label((c["beta"], c["width_scale"], c.get("gamma"))))
        if c.get("horizon_refit"):  # gamma="auto" where the model could rank none of the candidates above
            print(f"candidate {i}: the first candidate refitted at the horizon's discount ({label}) nodes={c['nodes']}"
                  f"{'  <- kept' if c['chosen'] else ''}")
            continue
        print(f"candidate {i}: {label} nodes={c['nodes']} predicted steps: "
              f"from the start {first}{'' if c['first_start_exact'] else ' (at least)'}, over the displaced "
              f"starts {mean}{'' if c['exact'] else ' (at least)'}, failures {c['predicted_failures']}"
              f"{'  <- kept' if c['chosen'] else ''}")
    # a termination whose reward is no goal's (CartPole's pole falling) is no success: say how the episode ended
    ended = "" if result.success else (f" (terminated after {result.steps} steps, not at a goal: the terminal reward is "
                                        "not above the others)" if result.terminated else
                                        f" (no goal within {result.steps} steps)")
    print(
        f"{args.algo.upper()} on {args.env} (seed {args.seed}, {model.collection_episodes} collection episodes, "
        f"{model.num_timesteps} samples): success={result.success}{ended} "
        f"steps_to_goal={result.steps if result.success else 'n/a'} "
        f"time={wall:.2f}s (collection {model.collection_time:.2f}s, fitting {model.fit_time:.2f}s)"
    )
    if args.save:
        model.save(args.save)
        print(f"saved to {args.save}")


if __name__ == "__main__":
    main()

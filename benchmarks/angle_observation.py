"""An angle observed as it is (kept in ``[-pi, pi)``) against its ``(cos, sin)``, at the defaults, on the suite's
two tasks with a wrapped angle: the pendulum swing-up and the car-like robot.

    python -m benchmarks.angle_observation      # docs/results/angle_observation.md, about 5 min

``HKLSPI(env, seed=s).learn()`` on the suite's env, and on the same env behind an observation wrapper that replaces
the angle by its cosine and sine (each in ``[-1, 1]``); both are evaluated from the suite's 20 starts of each task
(the wrapped model sees the wrapped observation). Seeds 0-2.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from benchmarks.suite.run import evaluate
from benchmarks.suite.tasks import TASKS, make_env
from sb3_hapi import HKLSPI, HAPIWarning
from sb3_hapi.save_util import write_text_atomic

__all__ = ["CosSin", "main"]

ROOT = Path(__file__).resolve().parents[1]
#: task -> index of its wrapped angle in the observation
ANGLES = {"pendulum2d": 0, "unicycle3d": 2}


def cos_sin(obs: np.ndarray, angle: int) -> np.ndarray:
    """``obs`` ``(..., d)`` with dimension ``angle`` replaced by its cosine and sine ``(..., d + 1)``."""
    obs = np.asarray(obs, dtype=np.float64)
    turn = obs[..., angle : angle + 1]
    return np.concatenate([obs[..., :angle], np.cos(turn), np.sin(turn), obs[..., angle + 1 :]], axis=-1)


class CosSin(gym.ObservationWrapper[np.ndarray, np.int64, np.ndarray]):
    """The env with one angle of its observation replaced by ``(cos, sin)`` of it."""

    def __init__(self, env: gym.Env[np.ndarray, np.int64], angle: int) -> None:
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, gym.spaces.Box)
        low = np.concatenate([box.low[:angle], [-1.0, -1.0], box.low[angle + 1 :]])
        high = np.concatenate([box.high[:angle], [1.0, 1.0], box.high[angle + 1 :]])
        self.angle = angle
        self.observation_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return cos_sin(observation, self.angle).astype(np.float32)


class _OnRawObservations:
    """A model trained on ``(cos, sin)`` observations, predicting from the raw ones (for the suite's evaluation)."""

    def __init__(self, model: HKLSPI, angle: int) -> None:
        self.model, self.angle = model, angle

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return self.model.predict(cos_sin(obs, self.angle), deterministic=True)


def run(key: str, seed: int, wrapped: bool) -> dict[str, Any]:
    task, angle = TASKS[key], ANGLES[key]
    env = make_env(task)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        model = HKLSPI(CosSin(env, angle) if wrapped else env, seed=seed).learn()
    seconds = time.perf_counter() - start
    result = evaluate(_OnRawObservations(model, angle) if wrapped else model, task, 20)
    return {**result, "env_steps": model.num_timesteps, "learn_s": seconds}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.angle_observation", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "angle_observation.md")
    args = parser.parse_args(argv)
    lines = ["# An angle observed as it is against its (cos, sin)", "", "Command: `python -m benchmarks.angle_observation`",
             "", __doc__.split("\n\n", 2)[2].strip(), "",
             "| task | observation | seed | success | steps | env steps | learn s |", "|---|---|---|---|---|---|---|"]
    for key in ANGLES:
        for wrapped in (False, True):
            for seed in range(args.seeds):
                r = run(key, seed, wrapped)
                steps = "" if r["steps"] is None else f"{r['steps']:.1f}"
                lines.append(f"| {key} | {'(cos, sin)' if wrapped else 'angle'} | {seed} | {r['success']:.2f} | {steps} | "
                             f"{r['env_steps']:,} | {r['learn_s']:.1f} |")
                print(lines[-1], flush=True)
    write_text_atomic(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

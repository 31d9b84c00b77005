"""HKLSPI on a task of your own: a Gymnasium env written here, checked, trained and evaluated.

    python examples/own_env.py                  # the library's default budget
    python examples/own_env.py --steps 2000     # a fixed step budget instead

The task: a point on [-1, 1] moves left or right by 0.1 (and a little noise) and must reach the goal at x >= 0.9.
Every step costs -1 and the episode terminates at the goal (the cost form of Gymnasium's MountainCar-v0): the fit
gives the goal transitions a goal reward itself (docs: "Using HAPI on your own task").
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import register, registry
from stable_baselines3.common.env_checker import check_env

from sb3_hapi import HKLSPI, KLSPI
from sb3_hapi.evaluation import goal_rollout


class Corridor(gym.Env[np.ndarray, np.int64]):
    """A 1-D corridor: position in [-1, 1], actions 0 (left) and 1 (right), goal at x >= 0.9, -1 per step."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.position = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.position = float(self.np_random.uniform(-1.0, 0.5))
        return np.array([self.position], dtype=np.float32), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict]:
        move = 0.1 if int(action) == 1 else -0.1
        self.position = float(np.clip(self.position + move + self.np_random.normal(0.0, 0.02), -1.0, 1.0))
        terminated = self.position >= 0.9
        return np.array([self.position], dtype=np.float32), -1.0, terminated, False, {"is_success": terminated}


def make_corridor(**kwargs: Any) -> gym.Env:
    """Gymnasium's entry point: a function of the env's keyword arguments (or a "module:Class" string)."""
    return Corridor(**kwargs)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=None, help="environment steps (default: the library's budget)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the saved model (default: a temporary one)")
    args = parser.parse_args(argv)

    if "Corridor-v0" not in registry:  # the time limit lives in the registration, as Gymnasium's own tasks
        register(id="Corridor-v0", entry_point=make_corridor, max_episode_steps=100)
    check_env(Corridor())  # SB3's checker: spaces, reset and step as SB3 expects them

    model = HKLSPI("Corridor-v0", seed=0).learn(total_timesteps=args.steps)
    assert model.replay_buffer is not None
    flat = KLSPI("Corridor-v0", seed=0).fit(model.replay_buffer)  # the flat solver on the same samples
    print(model.tree)
    for name, fitted in (("HKLSPI", model), ("KLSPI", flat)):
        results = [goal_rollout(fitted, "Corridor-v0", seed=seed) for seed in range(10)]
        reached = [r.steps for r in results if r.success]
        print(f"{name}: {len(reached)}/10 starts reach the goal"
              + (f", {np.mean(reached):.1f} steps on average" if reached else ""))
    path = (args.out or Path(tempfile.mkdtemp())) / "hklspi_corridor.zip"
    model.save(path)  # HKLSPI.load(path) needs Corridor-v0 registered only to learn() again, not to predict
    print(f"saved {path}")


if __name__ == "__main__":
    main()

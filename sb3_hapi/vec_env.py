"""A leaner ``DummyVecEnv`` for the environments the HAPI algorithms wrap themselves.

SB3's ``DummyVecEnv.step_wait`` deep-copies the list of info dicts and rebuilds the observation through the
dict-observation helpers on every step. On these tasks (a mountain-car step is a few microseconds) that was
about a third of the collection time. :class:`LeanDummyVecEnv` behaves the same for Box/Discrete observation
spaces, copying each step's info dict shallowly (the env returns a fresh dict per step) and the observation
buffer directly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from stable_baselines3.common.vec_env.patch_gym import _patch_env

__all__ = ["LeanDummyVecEnv", "wrap_env"]


class LeanDummyVecEnv(DummyVecEnv):
    """``DummyVecEnv`` with shallow info copies and a direct observation copy (Box / Discrete observations).

    It also keeps each env's last reward and observation as the env returned them (``returned_rewards``,
    ``returned_observations``), before the float32 buffers hold them: a finite value beyond float32's range becomes
    inf there, and the check of the step names the value the env really returned.
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]]):
        super().__init__(env_fns)
        self.returned_rewards: list[Any] = [0.0] * self.num_envs
        self.returned_observations: list[Any] = [None] * self.num_envs

    def reset(self) -> VecEnvObs:
        obs = super().reset()
        self.returned_observations = [None] * self.num_envs  # reset() went through DummyVecEnv's own path
        return obs

    def step_wait(self) -> VecEnvStepReturn:
        for i in range(self.num_envs):
            obs, reward, terminated, truncated, info = self.envs[i].step(self.actions[i])
            self.buf_rews[i] = self.returned_rewards[i] = reward
            self.buf_dones[i] = terminated or truncated
            info = dict(info)
            info["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[i]:
                info["terminal_observation"] = obs
                obs, self.reset_infos[i] = self.envs[i].reset()
            self.buf_infos[i] = info
            self.returned_observations[i] = obs
            self._save_obs(i, obs)
        # Each info is already this step's own copy: the list is returned as SB3's deepcopy would, without the copying.
        return self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones), list(self.buf_infos)

    def _obs_from_buf(self) -> VecEnvObs:
        if isinstance(self.observation_space, spaces.Dict | spaces.Tuple):
            return super()._obs_from_buf()
        return np.copy(self.buf_obs[None])  # type: ignore[index]  # SB3 keys a non-dict space's buffer by None


def wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv | Any:
    """What SB3's ``BaseAlgorithm._wrap_env`` does before its checks, with :class:`LeanDummyVecEnv`."""
    if isinstance(env, VecEnv):
        return env
    env = _patch_env(env)
    if monitor_wrapper and not is_wrapped(env, Monitor):
        if verbose >= 1:
            print("Wrapping the env with a `Monitor` wrapper")
        env = Monitor(env)
    if verbose >= 1:
        print("Wrapping the env in a LeanDummyVecEnv.")
    return LeanDummyVecEnv([lambda: env])

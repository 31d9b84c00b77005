"""Environments of Xu et al., "Hierarchical approximate policy iteration with binary-tree state space decomposition".

Importing the package registers the gymnasium ids listed in ``ENV_IDS`` by entry-point strings, so nothing heavy
is imported until an env is made: highway-env (and pygame) load only with the P3-AT tracker.
"""

from typing import Any

from hapi_envs.chain import (
    ChainEnv,
    ChainParams,
    chain_next_states,
    chain_optimal_actions,
    chain_rewards,
    chain_states,
    chain_terminal,
    chain_transitions,
    chain_uniform_samples,
)
from hapi_envs.core import TemplateEnv, Transitions
from hapi_envs.mountain_car import (
    MOUNTAIN_CAR_NOISE,
    MountainCarEnv,
    MountainCarParams,
    mountain_car_reward,
    mountain_car_step,
    mountain_car_terminal,
    mountain_car_transition,
)
from hapi_envs.mountain_car3d import (
    ACTION_THRUSTS,
    MountainCar3DEnv,
    MountainCar3DParams,
    mountain_car3d_reward,
    mountain_car3d_terminal,
    mountain_car3d_transition,
)
from hapi_envs.registration import ENV_IDS, register_envs

register_envs()

_P3AT_NAMES = ("P3ATParams", "P3ATTrackerEnv", "pd_turn_rate", "unicycle_step")


def __getattr__(name: str) -> Any:
    """The P3-AT names, imported on first use (they need highway-env)."""
    if name in _P3AT_NAMES:
        from hapi_envs import p3at

        return getattr(p3at, name)
    raise AttributeError(f"module 'hapi_envs' has no attribute {name!r}")


__all__ = [
    "ACTION_THRUSTS",
    "ENV_IDS",
    "MOUNTAIN_CAR_NOISE",
    "ChainEnv",
    "ChainParams",
    "MountainCar3DEnv",
    "MountainCar3DParams",
    "MountainCarEnv",
    "MountainCarParams",
    "P3ATParams",
    "P3ATTrackerEnv",
    "TemplateEnv",
    "Transitions",
    "chain_next_states",
    "chain_optimal_actions",
    "chain_rewards",
    "chain_states",
    "chain_terminal",
    "chain_transitions",
    "chain_uniform_samples",
    "mountain_car3d_reward",
    "mountain_car3d_terminal",
    "mountain_car3d_transition",
    "mountain_car_reward",
    "mountain_car_step",
    "mountain_car_terminal",
    "mountain_car_transition",
    "pd_turn_rate",
    "register_envs",
    "unicycle_step",
]

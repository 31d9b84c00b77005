"""Gymnasium registration of the HAPI environments (idempotent)."""

from __future__ import annotations

from typing import Any

from gymnasium.envs.registration import register, registry

ENV_SPECS: tuple[tuple[str, str, int, dict[str, Any]], ...] = (
    # (id, entry point, max_episode_steps, kwargs)
    ("Chain-HAPI-v0", "hapi_envs.chain:ChainEnv", 200, {}),
    ("StochasticChain-HAPI-v0", "hapi_envs.chain:ChainEnv", 200, {"slip": 0.1}),
    ("MountainCar-HAPI-v0", "hapi_envs.mountain_car:MountainCarEnv", 1000, {}),
    ("MountainCarGravityUniform-HAPI-v0", "hapi_envs.mountain_car:MountainCarEnv", 1000, {"noise": "gravity_uniform"}),
    ("MountainCarGravityGaussian-HAPI-v0", "hapi_envs.mountain_car:MountainCarEnv", 1000, {"noise": "gravity_gaussian"}),
    ("MountainCarActionUniform-HAPI-v0", "hapi_envs.mountain_car:MountainCarEnv", 1000, {"noise": "action_uniform"}),
    ("MountainCarActionGaussian-HAPI-v0", "hapi_envs.mountain_car:MountainCarEnv", 1000, {"noise": "action_gaussian"}),
    # 2000: about 12x the 3-D car's best known plan from the valley, 164 (1000 is 12x the 2-D car's 86)
    ("MountainCar3D-HAPI-v0", "hapi_envs.mountain_car3d:MountainCar3DEnv", 2000, {}),
    ("P3ATTracker-HAPI-v0", "hapi_envs.p3at:P3ATTrackerEnv", 10, {}),
    ("P3ATTrackerEval-HAPI-v0", "hapi_envs.p3at:P3ATTrackerEnv", 400, {"start": "evaluation", "command_noise": 0.0}),
)

ENV_IDS: tuple[str, ...] = tuple(spec[0] for spec in ENV_SPECS)


def register_envs() -> None:
    """Register every HAPI environment id with gymnasium, skipping ids already registered."""
    for env_id, entry_point, max_episode_steps, kwargs in ENV_SPECS:
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point, max_episode_steps=max_episode_steps, kwargs=kwargs)

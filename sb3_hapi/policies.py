"""A thin SB3 policy that acts with a HAPI decomposition tree (Algorithm 2)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy

from sb3_hapi.core.tree import DecompositionTree

__all__ = ["HAPIPolicy"]


class HAPIPolicy(BasePolicy):
    """Greedy policy of a :class:`~sb3_hapi.core.tree.DecompositionTree` (a single node for flat LSPI/KLSPI).

    It has no torch parameters: the tree (weights, thresholds, dictionaries) is numpy data owned by
    the algorithm and saved with it. ``predict`` is deterministic and vectorised over a batch.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule: Any = None, **kwargs: Any):
        super().__init__(observation_space, action_space, **kwargs)
        self.tree: DecompositionTree | None = None

    def _predict(self, observation: th.Tensor | dict[str, th.Tensor], deterministic: bool = True) -> th.Tensor:
        assert isinstance(observation, th.Tensor), "HAPIPolicy needs flat observations"
        # The row width from the shape, not -1: an empty batch (0, d) must stay (0, d), not fail to reshape.
        width = int(np.prod(observation.shape[1:]))
        obs = observation.detach().cpu().numpy().astype(np.float64).reshape(observation.shape[0], width)
        return th.as_tensor(self.predict_numpy(obs), device=observation.device)

    def predict_numpy(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``(m,)`` for states ``(m, d)``; action 0 everywhere before any fit; ``(0,)`` for an empty batch."""
        if len(obs) == 0:
            return np.zeros(0, dtype=np.int64)
        finite = np.isfinite(obs).reshape(len(obs), -1).all(axis=1)
        if not finite.all():
            # A NaN makes every Q-value NaN and argmax silently returns action 0.
            raise ValueError(
                f"predict got a non-finite observation (row {int(np.flatnonzero(~finite)[0])}): "
                "pass finite observations from the model's observation space"
            )
        if self.tree is None or len(self.tree) == 0:
            return np.zeros(len(obs), dtype=np.int64)
        return self.tree.predict(obs)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(observation_space=self.observation_space, action_space=self.action_space)

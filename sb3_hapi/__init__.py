"""sb3-hapi: hierarchical approximate policy iteration (HAPI) with binary-tree state-space decomposition.

``import sb3_hapi`` also registers the paper's environments (package ``hapi_envs``) with Gymnasium.
"""

import hapi_envs  # noqa: F401  (registers Chain-HAPI-v0, MountainCar-HAPI-v0, P3ATTracker-HAPI-v0, ...)
from sb3_hapi.algorithms import HKLSPI, HLSPI, KLSPI, LSPI
from sb3_hapi.callbacks import HAPICallback, TreeRecorder
from sb3_hapi.common import HAPIWarning, batch_from_buffer, replay_buffer_from_arrays
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.tree import DecompositionTree, TreeNode

__version__ = "0.1.0"

__all__ = [
    "HKLSPI",
    "HLSPI",
    "KLSPI",
    "LSPI",
    "DecompositionTree",
    "HAPICallback",
    "HAPIPolicy",
    "HAPIWarning",
    "TreeNode",
    "TreeRecorder",
    "batch_from_buffer",
    "replay_buffer_from_arrays",
]

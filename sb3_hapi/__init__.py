"""sb3-hapi: hierarchical approximate policy iteration (HAPI) with binary-tree state-space decomposition.

``import sb3_hapi`` also registers the paper's environments (package ``hapi_envs``) with Gymnasium.
"""

import hapi_envs  # noqa: F401  (registers Chain-HAPI-v0, MountainCar-HAPI-v0, P3ATTracker-HAPI-v0, ...)
from sb3_hapi._version import __version__ as __version__
from sb3_hapi.base import PolicyIterationAlgorithm
from sb3_hapi.buffers import batch_from_buffer, replay_buffer_from_arrays
from sb3_hapi.callbacks import HAPICallback, TreeRecorder
from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.tree import DecompositionTree, TreeNode
from sb3_hapi.core.validation import HAPIWarning
from sb3_hapi.klspi import HKLSPI, KLSPI
from sb3_hapi.lspi import HLSPI, LSPI
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.wrappers import GoalReward

__all__ = [
    "PolicyIterationAlgorithm",
    "HierarchyConfig",
    "HKLSPI",
    "HLSPI",
    "KLSPI",
    "LSPI",
    "DecompositionTree",
    "GoalReward",
    "HAPICallback",
    "HAPIPolicy",
    "HAPIWarning",
    "TreeNode",
    "TreeRecorder",
    "batch_from_buffer",
    "replay_buffer_from_arrays",
]

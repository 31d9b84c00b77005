"""sb3-hapi: hierarchical approximate policy iteration (HAPI) with binary-tree state-space decomposition.

``import sb3_hapi`` also registers the paper's environments (package ``hapi_envs``) with Gymnasium.
"""

import sys

import hapi_envs  # noqa: F401  (registers Chain-HAPI-v0, MountainCar-HAPI-v0, P3ATTracker-HAPI-v0, ...)
from sb3_hapi._version import __version__ as __version__
from sb3_hapi.base import ApiAlgorithm
from sb3_hapi.buffers import batch_from_buffer, replay_buffer_from_arrays
from sb3_hapi.callbacks import HAPICallback, TreeRecorder
from sb3_hapi.core import config as _config
from sb3_hapi.core import features as _features
from sb3_hapi.core import lstdq as _lstdq
from sb3_hapi.core import solver as _solver
from sb3_hapi.core import tree as _tree
from sb3_hapi.core.config import HierarchyConfig
from sb3_hapi.core.tree import DecompositionTree, TreeNode
from sb3_hapi.core.validation import HAPIWarning
from sb3_hapi.klspi import HKLSPI, KLSPI
from sb3_hapi.lspi import HLSPI, LSPI
from sb3_hapi.policies import HAPIPolicy
from sb3_hapi.wrappers import GoalReward

# Models saved before the math moved to sb3_hapi.core pickle their trees under the old module names.
for _old, _new in (("api", _solver), ("tree", _tree), ("features", _features), ("lstdq", _lstdq), ("common", _config)):
    sys.modules.setdefault(f"{__name__}.{_old}", _new)

__all__ = [
    "ApiAlgorithm",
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

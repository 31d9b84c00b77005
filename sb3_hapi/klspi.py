"""KLSPI and HKLSPI: policy iteration over Gaussian kernel features with an ALD dictionary, flat and hierarchical."""

from __future__ import annotations

from typing import Any

from typing_extensions import Unpack

from sb3_hapi._docs import algorithm_doc
from sb3_hapi.arguments import HKLSPIArguments, KLSPIArguments
from sb3_hapi.base import PolicyIterationAlgorithm
from sb3_hapi.core.config import KERNEL_CANDIDATES, KernelConfig

__all__ = ["HKLSPI", "KLSPI"]


class KLSPI(PolicyIterationAlgorithm):
    """Kernel-based LSPI (Xu et al. 2007): Gaussian kernel features over an ALD dictionary."""

    __doc__ = algorithm_doc(__doc__, KernelConfig, hierarchical=False)
    feature_config = KernelConfig
    candidate_keys = ("beta", "width_scale", "gamma")
    _saved_attributes = (*PolicyIterationAlgorithm._saved_attributes, "kernel_widths", "dictionary", "ald_threshold")

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, **kwargs: Unpack[KLSPIArguments]) -> None:
        super().__init__(policy, env, **kwargs)


class HKLSPI(KLSPI):
    """Hierarchical KLSPI: HAPI's binary-tree decomposition over KLSPI (kernel features, ALD dictionary)."""

    __doc__ = algorithm_doc(__doc__, KernelConfig, hierarchical=True)
    hierarchical = True
    default_candidates = KERNEL_CANDIDATES

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, **kwargs: Unpack[HKLSPIArguments]) -> None:
        super().__init__(policy, env, **kwargs)  # type: ignore[misc]

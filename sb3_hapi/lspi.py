"""LSPI and HLSPI: policy iteration over the polynomial basis of eq. (46), flat and with HAPI's decomposition."""

from __future__ import annotations

from typing import Any

from typing_extensions import Unpack

from sb3_hapi._docs import algorithm_doc
from sb3_hapi.arguments import HLSPIArguments, LSPIArguments
from sb3_hapi.base import PolicyIterationAlgorithm
from sb3_hapi.core.config import LINEAR_CANDIDATES, PolynomialConfig

__all__ = ["HLSPI", "LSPI"]


class LSPI(PolicyIterationAlgorithm):
    """Least-squares policy iteration (Lagoudakis and Parr) with the polynomial basis of eq. (46)."""

    __doc__ = algorithm_doc(__doc__, PolynomialConfig, hierarchical=False)
    feature_config = PolynomialConfig
    _saved_attributes = (*PolicyIterationAlgorithm._saved_attributes, "degree", "feature_scale")

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, **kwargs: Unpack[LSPIArguments]) -> None:
        super().__init__(policy, env, **kwargs)


class HLSPI(LSPI):
    """Hierarchical LSPI: HAPI's binary-tree decomposition over LSPI with polynomial features."""

    __doc__ = algorithm_doc(__doc__, PolynomialConfig, hierarchical=True)
    hierarchical = True
    default_candidates = LINEAR_CANDIDATES

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, **kwargs: Unpack[HLSPIArguments]) -> None:
        super().__init__(policy, env, **kwargs)  # type: ignore[misc]

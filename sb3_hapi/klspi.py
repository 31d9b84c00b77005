"""KLSPI and HKLSPI: policy iteration over Gaussian kernel features with an ALD dictionary, flat and hierarchical."""

from __future__ import annotations

from typing import Any

from typing_extensions import Unpack

from sb3_hapi._docs import COMMON_DOC, HIERARCHY_DOC
from sb3_hapi.arguments import HKLSPIArguments, KLSPIArguments
from sb3_hapi.base import ApiAlgorithm
from sb3_hapi.core.config import KERNEL_CANDIDATES, KernelConfig

__all__ = ["HKLSPI", "KLSPI"]


class KLSPI(ApiAlgorithm):
    """Kernel-based LSPI (Xu et al. 2007): Gaussian kernel features over an ALD dictionary.

    :param policy: ``"HAPIPolicy"``, or an environment id when it is the only positional argument.
    :param env: the environment (an instance or a registered id).
    :param kernel_widths: one Gaussian width per state dimension, or one for all (eq. 50; paper, mountain car:
        (0.5, 0.05)); ``None``: a tenth of each dimension's range up to 2-D ((0.2, 0.014) on mountain car), and
        ``100 ** (-1/d)`` of it in ``d > 2`` dimensions (0.32 in 4-D), so the dictionary stays about as large; where
        the observation space is unbounded, of the range the samples span.
    :param dictionary: a fixed dictionary of states ``(n, d)`` (eq. 47) instead of ALD sparsification.
    :param ald_threshold: ALD threshold delta (paper, robot: 0.01).
    :param max_dictionary_size: cap on the ALD dictionary.
    """

    __doc__ = (__doc__ or "") + COMMON_DOC
    feature_config = KernelConfig
    candidate_keys = ("beta", "width_scale", "gamma")
    _saved_attributes = (*ApiAlgorithm._saved_attributes, "kernel_widths", "dictionary", "ald_threshold")

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, **kwargs: Unpack[KLSPIArguments]) -> None:
        super().__init__(policy, env, **kwargs)


class HKLSPI(KLSPI):
    """Hierarchical KLSPI: HAPI's binary-tree decomposition over KLSPI (kernel features, ALD dictionary)."""

    __doc__ = (__doc__ or "") + HIERARCHY_DOC + (KLSPI.__doc__ or "")
    hierarchical = True
    default_candidates = KERNEL_CANDIDATES

    def __init__(self, policy: Any = "HAPIPolicy", env: Any = None, **kwargs: Unpack[HKLSPIArguments]) -> None:
        super().__init__(policy, env, **kwargs)  # type: ignore[misc]

"""The named random streams of a seeded run: each part of a run draws from its own generator, seeded ``[seed, k, ...]``.

Separate streams keep the parts independent: an evaluation's refit or one more candidate changes no other draw, so
the final tree is the same with or without them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["candidate", "compared_candidate", "exploration", "final_fit", "online", "refresh", "subsample"]


def final_fit(seed: int) -> np.random.Generator:
    """The final fit's initial policies (and the first candidate's, which is the tree ``selection=None`` fits)."""
    return np.random.default_rng([seed, 1])


def exploration(seed: int) -> np.random.Generator:
    """The sticky epsilon-greedy exploration of the collection."""
    return np.random.default_rng([seed, 2])


def online(seed: int) -> np.random.Generator:
    """The online API estimate's initial policy during collection."""
    return np.random.default_rng([seed, 3])


def candidate(seed: int, index: int) -> np.random.Generator:
    """The initial policies of candidate ``index >= 1`` of the model-based choice."""
    return np.random.default_rng([seed, 4, index])


def refresh(seed: int, num_timesteps: int) -> np.random.Generator:
    """The refit of ``refresh_tree()`` at step ``num_timesteps`` (an evaluation or checkpoint during ``learn()``)."""
    return np.random.default_rng([seed, 5, num_timesteps])


def subsample(seed: int) -> np.random.Generator:
    """The random subsample a large batch's candidates are compared on."""
    return np.random.default_rng([seed, 6])


def compared_candidate(seed: int, index: int) -> np.random.Generator:
    """The initial policies of candidate ``index`` when the candidates are compared on a subsample."""
    return np.random.default_rng([seed, 6, index])

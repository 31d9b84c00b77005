"""Fixtures shared by several test modules: a HAPIWarning filter and the mountain-car models learned once."""

from __future__ import annotations

import warnings

import pytest
from helpers import MC, SEEDS

from sb3_hapi import HKLSPI, HAPIWarning


@pytest.fixture
def quiet_hapi_warnings():
    """Ignore HAPIWarning during the test; ``pytest.warns`` inside it still records them.

    Not autouse: a module asks for it with ``pytestmark = pytest.mark.usefixtures("quiet_hapi_warnings")``.
    """
    # Short runs legitimately trigger HAPIWarning (a node without some action); tests/test_numerics.py checks them.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        yield


@pytest.fixture(scope="session")
def mountain_car_models() -> dict[int, HKLSPI]:
    """HKLSPI learned on mountain car per seed (the default 25 collection episodes, about 6 s each).

    Learned once per session and shared by test_learn, test_predict, test_save_load and test_tree,
    which only read them (predict, save, compare weights).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HAPIWarning)
        return {seed: HKLSPI(MC, seed=seed).learn() for seed in SEEDS}

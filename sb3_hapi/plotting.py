"""Compatibility name for :mod:`sb3_hapi.experiments.plotting` (the same module object)."""

import sys

from sb3_hapi.experiments import plotting as _module

sys.modules[__name__] = _module

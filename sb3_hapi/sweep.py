"""Compatibility name for :mod:`sb3_hapi.experiments.sweep` (the same module object)."""

import sys

from sb3_hapi.experiments import sweep as _module

sys.modules[__name__] = _module

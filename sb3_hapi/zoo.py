"""Compatibility name for :mod:`sb3_hapi.experiments.zoo` (the same module object)."""

import sys

from sb3_hapi.experiments import zoo as _module

if __name__ == "__main__":
    _module.main()
else:
    sys.modules[__name__] = _module

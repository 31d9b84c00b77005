"""What the speed benchmark's measuring (``speed.py``) and its report (``speed_report.py``) share.

A module of its own so that the report never imports ``speed.py``: it renders the records alone.
"""

from __future__ import annotations

import numpy as np

# The parts, keyed as on the command line (``--parts 1,5``) and in the records file.
PART_TITLES = {"1": "LSTDQ efficiency", "2": "mushroom-rl", "3": "adaptive collection", "4": "end to end", "5": "scale"}
GAMMA = 0.9  # the discount of parts 1 and 2's LSTDQ problems; part 2's report states it


def median(values: list[float]) -> float:
    """The median of ``values``; nan for none."""
    return float(np.median(values)) if values else float("nan")

"""Checks of a refactor, not benchmarks: ``python -m tools.same_trees`` (the same trees on the default seeds) and
``python -m tools.fit_ab`` (the default fit of two checkouts timed on the same samples)."""

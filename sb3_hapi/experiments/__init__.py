"""Experiment glue around the algorithms: rl-zoo3 entry point, the DQN/PPO comparison, resumable sweeps and plots.

These modules need the ``zoo`` (rl-zoo3, Optuna, PyYAML) or ``plot`` (matplotlib) extras.
"""

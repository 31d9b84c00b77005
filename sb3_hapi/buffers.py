"""SB3 replay buffers to and from :class:`~sb3_hapi.core.solver.SampleBatch` (copies; a buffer is never edited)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_hapi.core.solver import SampleBatch

__all__ = ["batch_from_buffer", "buffer_rows", "replay_buffer_from_arrays"]


def buffer_rows(replay_buffer: ReplayBuffer, rows: np.ndarray | slice) -> SampleBatch:
    """The transitions at buffer positions ``rows`` (all envs of each position) as a :class:`SampleBatch`.

    ``terminated = done and not timeout``: time-limit truncations bootstrap.
    """
    if replay_buffer.optimize_memory_usage:
        raise ValueError("replay buffers with optimize_memory_usage=True are not supported; create it with the default False")

    def flat(arr: np.ndarray) -> np.ndarray:
        part = arr[rows]
        return part.reshape(part.shape[0] * part.shape[1], *part.shape[2:])

    return SampleBatch.from_arrays(
        flat(replay_buffer.observations),
        flat(replay_buffer.actions).reshape(-1),
        flat(replay_buffer.rewards),
        flat(replay_buffer.next_observations),
        flat(replay_buffer.dones).astype(bool) & ~flat(replay_buffer.timeouts).astype(bool),
    )


def batch_from_buffer(replay_buffer: ReplayBuffer) -> SampleBatch:
    """All transitions of an SB3 replay buffer as a :class:`SampleBatch`; a ValueError for an empty buffer."""
    size = replay_buffer.buffer_size if replay_buffer.full else replay_buffer.pos
    if size == 0:
        raise ValueError("the replay buffer is empty: no samples to fit. Collect some with learn(), or fill a buffer "
                         "with replay_buffer_from_arrays(obs, actions, rewards, next_obs, terminated, ...)")
    return buffer_rows(replay_buffer, slice(0, size))


def replay_buffer_from_arrays(
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    next_obs: np.ndarray,
    terminated: np.ndarray,
    observation_space: spaces.Space,
    action_space: spaces.Space,
) -> ReplayBuffer:
    """An SB3 :class:`ReplayBuffer` holding the given transitions (for ``model.fit``).

    Raises a ValueError naming the argument when the arrays are empty, disagree in length, do not fit the spaces'
    shapes or hold non-finite values.
    """
    arrays = {"obs": np.asarray(obs), "actions": np.asarray(actions), "rewards": np.asarray(rewards),
              "next_obs": np.asarray(next_obs), "terminated": np.asarray(terminated)}
    m = len(arrays["obs"])
    if m == 0:
        raise ValueError("obs is empty: pass at least one transition (arrays of shape (m, ...) with m >= 1)")
    for name, array in arrays.items():
        if len(array) != m:
            raise ValueError(f"{name} has {len(array)} rows but obs has {m}: pass one row per transition in every array")
        if name != "terminated" and not np.all(np.isfinite(array.astype(np.float64))):
            row = int(np.flatnonzero(~np.isfinite(array.astype(np.float64)).reshape(m, -1).all(axis=1))[0])
            raise ValueError(f"non-finite {name} in the samples (first at sample {row}): pass finite transitions, or "
                             "drop that row")
    buffer = ReplayBuffer(m, observation_space, action_space, device="cpu", handle_timeout_termination=True)
    obs_shape = buffer.observations.shape[2:]
    for name in ("obs", "next_obs"):
        if int(np.prod(arrays[name].shape[1:])) != int(np.prod(obs_shape)):
            raise ValueError(f"{name} rows have shape {arrays[name].shape[1:]}, but the observation space "
                             f"{observation_space} has shape {obs_shape}: pass observations of that space")
    buffer.observations[:m, 0] = arrays["obs"].reshape(m, *obs_shape)
    buffer.next_observations[:m, 0] = arrays["next_obs"].reshape(m, *obs_shape)
    buffer.actions[:m, 0] = arrays["actions"].reshape(m, -1)
    buffer.rewards[:m, 0] = arrays["rewards"].reshape(m)
    buffer.dones[:m, 0] = arrays["terminated"].astype(np.float32).reshape(m)
    buffer.timeouts[:m, 0] = 0.0
    buffer.pos = m % buffer.buffer_size
    buffer.full = m == buffer.buffer_size
    return buffer

"""SB3 replay buffers to and from :class:`~sb3_hapi.core.solver.SampleBatch` (copies; a buffer is never edited)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_hapi.core.solver import SampleBatch

__all__ = ["batch_from_buffer", "buffer_rows", "check_batch", "newest_rows", "replay_buffer_from_arrays"]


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


def newest_rows(replay_buffer: ReplayBuffer, rows: int) -> SampleBatch | None:
    """The last ``rows`` buffer positions written, oldest first (at most ``buffer_size``: older ones are overwritten)."""
    rows = min(rows, replay_buffer.buffer_size)
    if rows <= 0:
        return None
    return buffer_rows(replay_buffer, (replay_buffer.pos - rows + np.arange(rows)) % replay_buffer.buffer_size)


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


def check_batch(batch: SampleBatch, observation_space: spaces.Space, n_actions: int) -> None:
    """Reject samples that do not belong to a model's spaces (empty, wrong width, non-finite, bad action), naming the first."""
    if len(batch) == 0:
        raise ValueError("no samples to fit: collect some (learn) or pass a non-empty replay buffer")
    obs_dim = 1 if isinstance(observation_space, spaces.Discrete) else int(np.prod(observation_space.shape or (1,)))
    if batch.obs.shape[1] != obs_dim or batch.next_obs.shape[1] != obs_dim:
        raise ValueError(f"the samples have {batch.obs.shape[1]}-dimensional observations but the model's observation "
                         f"space {observation_space} has {obs_dim}: fit with samples collected in the model's environment")
    for name, values in (("observation", batch.obs), ("reward", batch.rewards), ("next observation", batch.next_obs)):
        bad = ~np.isfinite(values).reshape(len(batch), -1).all(axis=1)
        if bad.any():
            raise ValueError(f"sample {int(np.flatnonzero(bad)[0])} has a non-finite {name}: pass finite samples")
    bad = (batch.actions < 0) | (batch.actions >= n_actions)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"sample {i} has action {int(batch.actions[i])}, outside the action space Discrete({n_actions}): "
                         "fit with samples collected in the model's environment")

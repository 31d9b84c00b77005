"""SB3 replay buffers to and from :class:`~sb3_hapi.core.solver.SampleBatch` (copies; a buffer is never edited)."""

from __future__ import annotations

import os

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_hapi.core.solver import SampleBatch

__all__ = ["batch_from_buffer", "buffer_bytes", "buffer_rows", "check_batch", "check_buffer_memory", "newest_rows",
           "physical_memory", "replay_buffer_from_arrays"]

#: The largest float32 (SB3 stores rewards, and float32 observations, in float32: a larger value becomes inf).
FLOAT32_MAX = float(np.finfo(np.float32).max)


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


def buffer_bytes(buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space, n_envs: int = 1) -> int:
    """The bytes of SB3's ``ReplayBuffer(buffer_size, ...)`` over ``n_envs`` envs (``optimize_memory_usage=False``).

    SB3 keeps ``max(buffer_size // n_envs, 1)`` positions of every env: observations and next observations in the
    observation space's dtype, actions (int64 for ``Discrete``), rewards, dones and timeouts in float32.
    """
    positions = max(buffer_size // n_envs, 1) * n_envs
    obs_bytes = int(np.prod(observation_space.shape or (1,))) * np.dtype(observation_space.dtype or np.float32).itemsize
    action_bytes = int(np.prod(action_space.shape or (1,))) * np.dtype(np.int64).itemsize
    return positions * (2 * obs_bytes + action_bytes + 3 * np.dtype(np.float32).itemsize)


def physical_memory() -> int | None:
    """The machine's physical memory in bytes (POSIX ``sysconf``), or ``None`` where it cannot be read."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover  (Windows, or an unknown name)
        return None


def check_buffer_memory(buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space,
                        n_envs: int = 1) -> None:
    """Raise a ValueError naming ``buffer_size`` when its replay buffer would not fit in the machine's memory.

    numpy reserves the buffer at once, so a capacity beyond the memory fails in SB3's constructor with a bare
    MemoryError; one that fits is only touched as samples arrive.
    """
    needed, memory = buffer_bytes(buffer_size, observation_space, action_space, n_envs), physical_memory()
    if memory is not None and needed > memory:
        per_sample = needed // (max(buffer_size // n_envs, 1) * n_envs)
        fits = memory // 2 // per_sample
        raise ValueError(f"buffer_size={buffer_size:,} needs a replay buffer of {needed:,} bytes ({needed / 2**30:,.1f} "
                         f"GiB, {per_sample} bytes per sample), more than this machine's memory ({memory / 2**30:,.1f} "
                         f"GiB): pass a buffer_size that holds the samples you collect, e.g. the default 1_000_000 "
                         f"(at most about {fits:,} fit in half the memory)")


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
    shapes or hold non-finite values, when ``terminated`` holds anything but booleans (or 0 and 1), when a
    ``Discrete`` action is not one of its integers, or a reward lies beyond float32's range (SB3's buffer stores
    rewards in float32).
    """
    arrays = {"obs": np.asarray(obs), "actions": np.asarray(actions), "rewards": np.asarray(rewards),
              "next_obs": np.asarray(next_obs), "terminated": np.asarray(terminated)}
    m = len(arrays["obs"])
    if m == 0:
        raise ValueError("obs is empty: pass at least one transition (arrays of shape (m, ...) with m >= 1)")
    for name, array in arrays.items():
        if len(array) != m:
            raise ValueError(f"{name} has {len(array)} rows but obs has {m}: pass one row per transition in every array")
        if not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
            raise TypeError(f"{name} must be a numeric array, got dtype {array.dtype}: pass numbers (terminated: "
                            "booleans)")
        if name != "terminated" and not np.all(np.isfinite(array.astype(np.float64))):
            row = int(np.flatnonzero(~np.isfinite(array.astype(np.float64)).reshape(m, -1).all(axis=1))[0])
            raise ValueError(f"non-finite {name} in the samples (first at sample {row}): pass finite transitions, or "
                             "drop that row")
    flags = arrays["terminated"].reshape(m, -1).astype(np.float64)  # NaN or 0.7 is no flag: refused below
    _check_rows("terminated", flags, (flags == 0) | (flags == 1), "one boolean per transition (True where next_obs is "
                "absorbing)", "pass terminated as booleans or 0/1 (terminated = done and not truncated)")
    if isinstance(action_space, spaces.Discrete):  # SB3 casts actions to int64: 0.5 would become action 0
        indices = arrays["actions"].reshape(m, -1).astype(np.float64)
        _check_rows("actions", indices, (indices == np.round(indices)) & (indices >= 0) & (indices < action_space.n),
                    f"one integer per transition in 0..{action_space.n - 1} (the indices of {action_space})",
                    "pass the integer actions the env was stepped with")
    huge = np.abs(arrays["rewards"].astype(np.float64)).reshape(m, -1).max(axis=1) > FLOAT32_MAX
    if huge.any():
        row = int(np.flatnonzero(huge)[0])
        reward = float(arrays["rewards"].reshape(m, -1)[row, 0])
        raise ValueError(f"rewards beyond float32's range (+-{FLOAT32_MAX:.3g}), first {reward:g} at sample {row}: SB3's "
                         "replay buffer stores rewards in float32, where it would become inf. Scale the rewards down")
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


def _check_rows(name: str, values: np.ndarray, ok: np.ndarray, expected: str, fix: str) -> None:
    """Raise a ValueError at the first of the ``(m, k)`` rows ``values`` that is not one value (``k != 1``) or not ``ok``."""
    bad = ~ok.all(axis=1) if values.shape[1] == 1 else np.ones(len(values), dtype=bool)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        shown = values[row, 0].item() if values.shape[1] == 1 else values[row].tolist()
        raise ValueError(f"{name} must hold {expected}, got {shown!r} at sample {row}: {fix}")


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

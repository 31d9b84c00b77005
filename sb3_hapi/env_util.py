"""Environment checks of the SB3 layer: ids to envs, supported spaces, observation bounds, VecNormalize."""

from __future__ import annotations

import difflib
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_wrapper

__all__ = ["check_finite_step", "check_spaces", "check_vec_normalize", "far_observations_warning", "make_env",
           "observation_bounds", "observation_dim", "outside_fraction", "resolve_policy_and_env"]


def make_env(env_id: str) -> gym.Env:
    """``gym.make`` with a helpful error for an unknown id."""
    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        if env_id in gym.envs.registry:
            raise
        close = difflib.get_close_matches(env_id, list(gym.envs.registry), n=3, cutoff=0.5)
        hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
        raise ValueError(f"unknown environment id {env_id!r}{hint}; pass env= a registered id or an environment instance") \
            from error


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """Raise a ValueError naming the unsupported space of an env and how to wrap it."""
    if not isinstance(action_space, spaces.Discrete):
        if isinstance(action_space, spaces.MultiDiscrete | spaces.MultiBinary):
            fix = ("flatten the joint action into one Discrete(n) space with a gymnasium.ActionWrapper "
                   "(n = the product of the sizes)")
        elif isinstance(action_space, spaces.Box):
            fix = ("discretise the continuous actions into a Discrete space with a gymnasium.ActionWrapper, "
                   "or use SB3's SAC/TD3 for continuous control")
        else:
            fix = "wrap the env so that its action space is a gymnasium.spaces.Discrete"
        raise ValueError(f"env has action space {action_space}, but only Discrete action spaces are supported; {fix}")
    if int(action_space.start) != 0:
        # SB3 collects and predicts action indices 0..n-1: the env would get 0 (invalid) and never n + start - 1
        raise ValueError(f"env has action space {action_space}, whose actions start at {int(action_space.start)}, but the "
                         f"algorithms act with the indices 0..{int(action_space.n) - 1} (as SB3 does): wrap the env in a "
                         f"gymnasium.ActionWrapper whose action(a) returns a + {int(action_space.start)} and whose "
                         f"action_space is Discrete({int(action_space.n)})")
    if isinstance(observation_space, spaces.Box):
        if len(observation_space.shape) != 1:
            raise ValueError(f"env has observations of shape {observation_space.shape}, but only flat (1-D) Box "
                             "observations are supported; wrap the env with gymnasium.wrappers.FlattenObservation")
        if observation_space.shape[0] == 0:
            raise ValueError("env has observations of shape (0,), with no dimension to build features on or to split "
                             "the state space along; give the env an observation space of at least one dimension")
    elif not isinstance(observation_space, spaces.Discrete):
        raise ValueError(f"env has a {type(observation_space).__name__} observation space, but only Box or Discrete "
                         "observations are supported; flatten Dict/Tuple observations with "
                         "gymnasium.wrappers.FlattenObservation")


def check_vec_normalize(env: VecEnv | None) -> None:
    """Raise a ValueError for ``VecNormalize(norm_obs=True)``: the fit reads raw observations, ``predict`` normalised ones."""
    wrapper = unwrap_vec_wrapper(env, VecNormalize) if env is not None else None
    if isinstance(wrapper, VecNormalize) and wrapper.norm_obs:
        raise ValueError(
            "env is wrapped in VecNormalize(norm_obs=True): SB3 stores raw observations in the replay buffer, which the "
            "HAPI fit reads, while predict would get normalised ones. Pass VecNormalize(env, norm_obs=False) "
            "(reward normalisation is fine: the buffer keeps the raw rewards), or rescale the observations with a "
            "gymnasium wrapper (gymnasium.wrappers.TransformObservation) so both see the same values"
        )


def observation_dim(space: spaces.Space) -> int:
    """Dimension of the (flat) observations."""
    return 1 if isinstance(space, spaces.Discrete) else int(np.prod(space.shape or (1,)))


def observation_bounds(space: spaces.Space) -> tuple[np.ndarray, np.ndarray]:
    """Finite lower/upper bounds of an observation space (infinite bounds become -1 / 1)."""
    if isinstance(space, spaces.Discrete):
        return np.array([float(space.start)]), np.array([float(space.start + space.n - 1)])
    assert isinstance(space, spaces.Box)
    low = np.where(np.isfinite(space.low), space.low, -1.0).astype(np.float64).reshape(-1)
    high = np.where(np.isfinite(space.high), space.high, 1.0).astype(np.float64).reshape(-1)
    return low, high


def unbounded_dims(space: spaces.Space) -> np.ndarray:
    """Per flat observation dimension, whether the space has no finite range there (an infinite bound)."""
    if not isinstance(space, spaces.Box):
        return np.zeros(1, dtype=bool)
    return np.asarray(~(np.isfinite(space.low) & np.isfinite(space.high))).reshape(-1)


def outside_fraction(obs: np.ndarray, space: spaces.Space, margin: float = 0.5) -> tuple[float, float]:
    """The fraction of rows of ``obs`` further than ``margin`` ranges outside a bounded Box, and the largest excess.

    The excess is in units of the dimension's range (0: inside). Unbounded dimensions count as inside.
    """
    if not isinstance(space, spaces.Box) or len(obs) == 0:
        return 0.0, 0.0
    low, high = space.low.astype(np.float64).reshape(-1), space.high.astype(np.float64).reshape(-1)
    bounded = np.isfinite(low) & np.isfinite(high) & (high > low)
    if not bounded.any():
        return 0.0, 0.0
    span = (high - low)[bounded]
    values = obs[:, bounded]
    excess = np.maximum(low[bounded] - values, values - high[bounded]).clip(min=0.0) / span
    far = (excess > margin).any(axis=1)
    return float(far.mean()), float(excess.max())


def resolve_policy_and_env(algo: str, policy_aliases: dict[str, Any], policy: Any,
                           env: Any) -> tuple[Any, gym.Env | VecEnv | None]:
    """The policy class or alias and the environment, accepting ``Algo(env_id)`` and ``Algo(env)`` as well."""
    from sb3_hapi.policies import HAPIPolicy

    aliases = sorted(policy_aliases)
    if env is None and (isinstance(policy, gym.Env | VecEnv) or (isinstance(policy, str) and policy not in aliases)):
        if isinstance(policy, str) and policy not in gym.envs.registry:
            close = difflib.get_close_matches(policy, [*aliases, *gym.envs.registry], n=3, cutoff=0.6)
            hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
            raise ValueError(f"{policy!r} is neither a policy ({', '.join(aliases)}) nor a registered environment id{hint}; "
                             f"call {algo}(env_id) or {algo}('HAPIPolicy', env)")
        policy, env = "HAPIPolicy", policy  # HKLSPI("MountainCar-HAPI-v0") or HKLSPI(env)
    if isinstance(policy, str) and policy not in aliases:
        close = difflib.get_close_matches(policy, aliases, n=2, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown policy {policy!r}{hint}; policy must be one of {aliases} or a HAPIPolicy subclass")
    if not isinstance(policy, str) and not (isinstance(policy, type) and issubclass(policy, HAPIPolicy)):
        raise TypeError(f"policy must be one of {aliases} or a HAPIPolicy subclass, got {policy!r}; "
                        f"{algo} acts with its decomposition tree, not with a neural network policy")
    return policy, make_env(env) if isinstance(env, str) else env


def check_finite_step(new_obs: Any, rewards: np.ndarray, infos: list[dict[str, Any]], at: str, episode: int,
                      env: VecEnv | None = None) -> None:
    """Raise a ValueError naming the step (or reset), episode and env index where the env returned inf/NaN.

    :param env: the VecEnv stepped; a :class:`~sb3_hapi.vec_env.LeanDummyVecEnv` keeps the values its envs returned
        before SB3's float32 buffers held them, so a finite value beyond float32's range is named as what it was.
    """
    terminal = [info["terminal_observation"] for info in infos if "terminal_observation" in info]
    if np.isfinite(new_obs).all() and np.isfinite(rewards).all() and all(np.isfinite(t).all() for t in terminal):
        return  # the per-step fast path: one check over the batch
    terminal = [info.get("terminal_observation", 0.0) for info in infos]
    returned_obs, returned_rewards = (getattr(env, name, None) for name in ("returned_observations", "returned_rewards"))
    n_envs = len(infos)
    for i, (obs, reward, last) in enumerate(zip(np.asarray(new_obs), np.asarray(rewards), terminal, strict=False)):
        # the terminal observation is the env's own array; the others went through SB3's float32 buffers
        for what, value, returned in (("observation", obs, returned_obs[i] if returned_obs else None),
                                      ("reward", reward, returned_rewards[i] if returned_rewards else None),
                                      ("observation", last, None)):
            if not np.all(np.isfinite(value)):
                env_part = f", env {i}" if n_envs > 1 else ""
                if returned is not None and np.all(np.isfinite(np.asarray(returned, dtype=np.float64))):
                    raise ValueError(
                        f"the environment returned the {what} {np.asarray(returned, dtype=np.float64).tolist()} at {at} "
                        f"(episode {episode}{env_part}), beyond float32's range (+-{np.finfo(np.float32).max:.3g}): SB3 "
                        f"stores {what}s in float32, where it became {np.asarray(value).tolist()}. Scale the {what}s "
                        f"down with a gymnasium wrapper (gymnasium.wrappers.Transform{what.capitalize()})")
                raise ValueError(
                    f"the environment returned a non-finite {what} {np.asarray(value).tolist()} at {at} (episode "
                    f"{episode}{env_part}): fix the environment, or clip/transform its {what}s with a gymnasium wrapper "
                    f"(gymnasium.wrappers.Transform{what.capitalize()})")


def far_observations_warning(far: float, excess: float, space: Any) -> str:
    """The warning for a batch whose observations lie, for the share ``far``, up to ``excess`` ranges outside ``space``."""
    return (f"{far:.0%} of the observations lie far outside the observation space {space} (up to {excess:.3g} ranges "
            "beyond its bounds): the features, built for that space, are ~0 there, so the fitted policy is nearly "
            "constant. Rescale the observations with a gymnasium wrapper, or give the env an observation space that "
            "covers them")

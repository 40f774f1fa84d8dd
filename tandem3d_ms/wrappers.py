"""Wrappers that make TactileRecognize-v0 fit RL libraries that expect plain gymnasium envs.

``make_sb3_env`` builds what stable-baselines3 (``PPO("MultiInputPolicy", env)``, ``check_env``) accepts:
ManiSkill's ``CPUGymWrapper`` (numpy, one env) under ``ArrayObservations``, which gives every observation
entry an array of at least one dimension (the wrapper below ManiSkill's turns one-element entries such as
``num_readings`` into Python scalars, which SB3's checks and flattening refuse).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ArrayObservations(gym.ObservationWrapper):
    """Every entry of the dict observation as a numpy array of its space's dtype, scalars as shape (1,)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        if not isinstance(env.observation_space, spaces.Dict):
            raise TypeError(f"ArrayObservations wraps a Dict observation space; got {env.observation_space}")
        entries = {}
        for key, space in env.observation_space.spaces.items():
            if not isinstance(space, spaces.Box):
                raise TypeError(f"ArrayObservations: observation {key!r} has space {space}; expected a Box")
            shape = space.shape or (1,)
            entries[key] = spaces.Box(np.broadcast_to(space.low, shape), np.broadcast_to(space.high, shape), shape,
                                      space.dtype)
        self.observation_space = spaces.Dict(entries)

    def observation(self, observation: dict) -> dict:
        return {key: np.asarray(observation[key], dtype=space.dtype).reshape(space.shape)
                for key, space in self.observation_space.spaces.items()}


def make_sb3_env(env_id: str = "TactileRecognize-v0", **kwargs) -> gym.Env:
    """One TactileRecognize-v0 env as stable-baselines3 takes it (`kwargs` go to ``gym.make``)."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    import tandem3d_ms  # noqa: F401  (registers the env)

    return ArrayObservations(CPUGymWrapper(gym.make(env_id, **kwargs)))

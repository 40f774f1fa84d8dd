"""Wrappers between TactileRecognize-v0's ManiSkill observations and the code that reads them.

The env gives ManiSkill's layout: ``{"agent": {...}, "extra": {...}}`` (``obs_mode="state_dict"``) or one
vector (``obs_mode="state"``).  ``FlatObservations`` turns the first, as ``CPUGymWrapper`` unbatches it,
into the flat dict that the learner, explorers and baselines read, one-value entries as scalars;
``make_cpu_env`` builds that stack.  ``make_sb3_env`` builds what stable-baselines3's
``PPO("MultiInputPolicy", env)`` and ``check_env`` accept (SB3 takes no nested dicts, nor scalar
entries): the flat dict under ``ArrayObservations``.  For a plain vector, ``CPUGymWrapper(gym.make(...,
obs_mode="state"))`` works with SB3's ``MlpPolicy`` as it is.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker
from mani_skill.utils.registration import TimeLimitWrapper
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper


class FlatObservations(gym.ObservationWrapper):
    """ManiSkill's nested observation (unbatched: ``CPUGymWrapper`` below) as one flat dict, the agent's
    entries first; entries of one value (``num_readings``, ``new_reading``, ``steps``) become scalars."""

    PARTS = ("agent", "extra")

    def __init__(self, env: gym.Env):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or tuple(space.spaces) != self.PARTS:
            raise TypeError(f"FlatObservations wraps the {self.PARTS} observation of obs_mode='state_dict' "
                            f"under CPUGymWrapper; got {space}")
        entries = {}
        for part in self.PARTS:
            for key, box in space[part].spaces.items():
                shape = () if box.shape == (1,) else box.shape
                entries[key] = spaces.Box(box.low.reshape(shape), box.high.reshape(shape), shape, box.dtype)
        self.observation_space = spaces.Dict(entries)
        self._scalars = {key for key, box in entries.items() if box.shape == ()}

    def observation(self, observation: dict) -> dict:
        return {key: value[0] if key in self._scalars else value
                for part in self.PARTS for key, value in observation[part].items()}


def _unbatched(value):
    """ManiSkill's ``common.unbatch(common.to_numpy(value))`` for this env's outputs (dicts of CPU tensors
    with a batch of one), in one pass: a one-element tensor becomes a Python scalar, others lose the batch."""
    if isinstance(value, dict):
        return {k: _unbatched(v) for k, v in value.items()}
    if isinstance(value, torch.Tensor):
        value = value.numpy()
        return value.item() if value.shape == (1,) else value[0]
    return value


class FastCPUGymWrapper(CPUGymWrapper):
    """ManiSkill's ``CPUGymWrapper`` with the same values and types (``tests/test_wrappers.py`` compares
    them), faster: reset converts in one pass, and step, after a reset, goes straight to the env's
    ``step_unbatched`` (numpy, no batched tensors) and applies the time limit itself.  The tensors and their
    generic conversion took about half of an env step."""

    def __init__(self, env, **kwargs):
        super().__init__(env, **kwargs)
        base = env.unwrapped
        self._direct = (hasattr(base, "step_unbatched") and base.obs_mode == "state_dict" and base.reward_mode == "none"
                        and not (self.record_metrics or self.ignore_terminations))
        self._max_steps = None
        layer = env
        while isinstance(layer, gym.Wrapper):  # gym.make's layers only: any other wrapper's step must run
            if isinstance(layer, TimeLimitWrapper):
                self._max_steps = layer._max_episode_steps
            elif not isinstance(layer, (OrderEnforcing, PassiveEnvChecker)):
                self._direct = False
            layer = layer.env
        self._has_reset = False

    def step(self, action):
        if self._direct and self._has_reset:
            obs, info = self.env.unwrapped.step_unbatched(action)
            return obs, 0.0, False, self._max_steps is not None and info["elapsed_steps"] >= self._max_steps, info
        if self.record_metrics or self.ignore_terminations:
            return super().step(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return (_unbatched(obs), _unbatched(reward), _unbatched(terminated), _unbatched(truncated),
                _unbatched(info))

    def reset(self, *, seed=None, options=None):
        self._has_reset = True
        if self.record_metrics:
            return super().reset(seed=seed, options=options)
        obs, info = self.env.reset(seed=seed, options=options)
        return _unbatched(obs), _unbatched(info)


def make_cpu_env(env_id: str = "TactileRecognize-v0", **kwargs) -> gym.Env:
    """One env as the project's code reads it: numpy, unbatched, the flat dict (`kwargs` go to ``gym.make``)."""
    return FlatObservations(FastCPUGymWrapper(gym.make(env_id, **kwargs)))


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
    return ArrayObservations(make_cpu_env(env_id, **kwargs))

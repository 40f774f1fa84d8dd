"""Many TactileRecognize-v0 envs at once: one process per env (the PhysX CPU backend allows one env per
process), gymnasium's AsyncVectorEnv (or one Ray actor per env: ``ray_backend.RayVectorEnv``), same-step
autoreset so ``final_obs``/``final_info`` are available."""
from __future__ import annotations

import importlib.util
from typing import Callable

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from tandem3d_ms.env.ray_backend import RayVectorEnv
from tandem3d_ms.env.wrappers import make_cpu_env


def _env_thunk(env_id: str, kwargs: dict, wrap: Callable | None) -> Callable[[], gym.Env]:
    def make() -> gym.Env:
        import torch

        torch.set_num_threads(1)  # one core per worker process
        env = FreshSeeds(make_cpu_env(env_id, **kwargs))
        return wrap(env) if wrap is not None else env

    return make


class FreshSeeds(gym.Wrapper):
    """An unseeded first reset draws its seed from the operating system's entropy.  ManiSkill seeds every
    env it makes with 2022, so unseeded workers would otherwise all play the same episodes, autoresets
    included; a seeded reset (``reset(seed=s)``: worker i gets s + i) is passed on as it is."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._seeded = False

    def reset(self, *, seed=None, options=None):
        if seed is None and not self._seeded:
            seed = int(np.random.SeedSequence().generate_state(1)[0] % 2**31)
        self._seeded = self._seeded or seed is not None
        return self.env.reset(seed=seed, options=options)


class EpisodeSeeds(gym.Wrapper):
    """Gives every episode a seed: ``reset(seed=s)`` plays s, every later unseeded reset (an autoreset) the
    next of s + stride, s + 2 stride, ...; ``info["episode_seed"]`` of a reset says which.  With worker i
    first reset to base + i and stride the number of workers, no two episodes share a seed."""

    def __init__(self, env: gym.Env, stride: int):
        super().__init__(env)
        self.stride, self._next = int(stride), None

    def reset(self, *, seed=None, options=None):
        if seed is None:
            if self._next is None:
                raise ValueError("EpisodeSeeds: the first reset needs a seed")
            seed = self._next
        self._next = int(seed) + self.stride
        obs, info = self.env.reset(seed=int(seed), options=options)
        info["episode_seed"] = int(seed)
        return obs, info


BACKENDS = ("process", "ray")  # where envs and episodes run: worker processes, or Ray actors and tasks


def check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}; expected one of {list(BACKENDS)}")


def check_backend_flags(backend: str, address: str | None) -> None:
    """The command line's --backend and --address, refused before any work: a known backend, an address
    only for Ray, and Ray installed where it is asked for."""
    check_backend(backend)
    if address is not None and backend != "ray":
        raise ValueError(f"--address {address} needs --backend ray; got --backend {backend}")
    if backend == "ray" and importlib.util.find_spec("ray") is None:
        raise ValueError("--backend ray needs Ray; expected it installed: pip install 'tandem3d-ms[ray]'")


def make_vec_env(num_envs: int, env_id: str = "TactileRecognize-v0", asynchronous: bool = True,
                 wrap: Callable | None = None, backend: str = "process", address: str | None = None,
                 **kwargs) -> gym.vector.VectorEnv:
    """`num_envs` envs in worker processes (or in this process with asynchronous=False; or, with
    ``backend="ray"``, in Ray actors, on the cluster at `address` or a local Ray)."""
    if num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r}; expected a positive integer")
    check_backend(backend)
    thunks = [_env_thunk(env_id, kwargs, wrap) for _ in range(num_envs)]
    if backend == "ray":
        return RayVectorEnv(thunks, address)
    if asynchronous:
        # Observations go through the pipes with the infos: gymnasium's shared-memory copy of the readings took
        # a third of a worker's step, pickling them with the info a tenth of that.
        return AsyncVectorEnv(thunks, context="forkserver", autoreset_mode=AutoresetMode.SAME_STEP,
                              shared_memory=False)
    return SyncVectorEnv(thunks, autoreset_mode=AutoresetMode.SAME_STEP)

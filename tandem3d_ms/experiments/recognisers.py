"""The recognition episode with each of the methods' recognisers: the network discriminator
(``learner.recognition.RecognitionWrapper``), ICP (``baselines.icp``) or none (All-in-one's own guesses),
in this process or in worker processes."""
from __future__ import annotations

from typing import Callable

import gymnasium as gym

from tandem3d_ms.baselines.icp import ICPRecognitionWrapper
from tandem3d_ms.env.vector import EpisodeSeeds, make_vec_env
from tandem3d_ms.learner.models import Discriminator
from tandem3d_ms.learner.recognition import DEFAULT_THRESHOLD, MAX_POINTS, AllInOneWrapper, RecognitionWrapper


def recognition_env(env: gym.Env, recogniser: str = "network", discriminator: Discriminator | None = None,
                    threshold: float = DEFAULT_THRESHOLD, max_points: int = MAX_POINTS) -> gym.Env:
    """A ``CPUGymWrapper``-wrapped TactileRecognize-v0 as a recognition episode.  `recogniser`: "network"
    (`RecognitionWrapper` with `discriminator`, a fresh one when None), "icp" (``icp.ICPRecognitionWrapper``)
    or "none" (`AllInOneWrapper`: the explorer guesses)."""
    if recogniser == "network":
        return RecognitionWrapper(env, discriminator if discriminator is not None else Discriminator(), threshold,
                                  max_points)
    if recogniser == "icp":
        return ICPRecognitionWrapper(env, threshold, max_points)
    if recogniser == "none":
        return AllInOneWrapper(env)
    raise ValueError(f"recogniser={recogniser!r}; expected 'network', 'icp' or 'none'")


def make_recognition_envs(num_envs: int, threshold: float = DEFAULT_THRESHOLD, max_points: int = MAX_POINTS,
                          recogniser: str = "network", seeded: bool = False, num_objects: int | None = None,
                          backend: str = "process", address: str | None = None,
                          outer: Callable[[gym.Env], gym.Env] | None = None, **env_kwargs) -> gym.vector.VectorEnv:
    """Worker processes (``backend="ray"``: Ray actors) of recognition episodes (`recognition_env`); with the
    "network" recogniser each worker holds a discriminator (of `num_objects` objects, default 10), loaded afterwards with
    ``envs.call("set_discriminator_state", state_dict)``.  With `seeded`, every episode has a seed of its own
    (``vector.EpisodeSeeds``): reset with seeds base + i, and autoresets go on from there.  `outer` wraps each
    worker's env last (the trainer's rollout worker)."""
    if recogniser not in ("network", "icp", "none"):  # refused here, not in every worker
        raise ValueError(f"recogniser={recogniser!r}; expected 'network', 'icp' or 'none'")

    def wrap(env):
        discriminator = Discriminator(num_objects) if num_objects and recogniser == "network" else None
        env = recognition_env(env, recogniser, discriminator, threshold, max_points)
        env = EpisodeSeeds(env, num_envs) if seeded else env
        return outer(env) if outer is not None else env

    return make_vec_env(num_envs, wrap=wrap, backend=backend, address=address, **env_kwargs)

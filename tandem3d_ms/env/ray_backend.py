"""Ray for ``--backend ray`` (``pip install tandem3d-ms[ray]``): whole recognition episodes as Ray tasks
(evaluation, tables, the trainer's validation), and a vector env of Ray actors (the trainer's rollouts).

Each task runs ``play(spec, seed)`` (a module-level function of the caller: ``methods`` plays an
episode with a runner that keeps one env for every later episode of the same spec in that Ray worker
process, as the process backend's workers do); an episode depends on its seed alone, so both backends
give the same episodes.  The checkpoint's bytes travel through Ray's object store,
so a worker on another machine needs the installed package (with its meshes) but not the file; a folder
given as ``object_dir`` must exist on every machine.  ``address=None`` starts a local Ray with
`num_workers` CPUs; ``address="auto"`` (or ``ray://host:10001``) joins a running cluster (``ray start --head``).

``RayVectorEnv`` steps one env per Ray actor exactly as gymnasium's ``AsyncVectorEnv`` steps one per worker
process (same-step autoreset, infos batched the same way), so the trainer's rollouts are the same on both.
"""
from __future__ import annotations

import dataclasses
import hashlib
from copy import deepcopy
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

from tandem3d_ms.env.objects import atomic_write_bytes, cache_dir


def init_ray(num_cpus: int, address: str | None = None):
    """Ray, started locally with `num_cpus` CPUs or joined at `address`, unless already running."""
    try:
        import ray
    except ImportError:
        raise ImportError("--backend ray needs Ray: pip install 'tandem3d-ms[ray]'") from None
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=False)
        ray.init(address=address, **kwargs) if address else ray.init(num_cpus=num_cpus, **kwargs)
    return ray


_LOCAL_CHECKPOINTS: dict[str, str] = {}  # digest -> a file with those bytes on this worker's machine


def _local_checkpoint(path: str, digest: str, blob_ref: list) -> str:
    """A file on this machine with the checkpoint's bytes: `path` itself if it holds them, else a copy in
    the cache folder, written once per machine from the object store."""
    if digest in _LOCAL_CHECKPOINTS:
        return _LOCAL_CHECKPOINTS[digest]
    local = Path(path)
    if not (local.is_file() and hashlib.sha256(local.read_bytes()).hexdigest() == digest):
        import ray  # only where Ray runs (an optional dependency)

        local = cache_dir() / "checkpoints" / f"{digest}.pt"
        if not local.is_file():
            atomic_write_bytes(local, ray.get(blob_ref[0]))
    _LOCAL_CHECKPOINTS[digest] = str(local)
    return str(local)


def _localised(spec, digest: str | None, blob_ref: list):
    """`spec` with its checkpoint as a file on this worker's machine."""
    if spec.checkpoint is not None:
        spec = dataclasses.replace(spec, checkpoint=_local_checkpoint(spec.checkpoint, digest, blob_ref))
    return spec


def _play(play: Callable, spec, seed: int, digest: str | None, blob_ref: list) -> dict:
    return play(_localised(spec, digest, blob_ref), seed)


def _shared_checkpoint(ray, spec) -> tuple[str | None, list]:
    """The checkpoint's digest and its bytes in the object store (in a list: resolved only where needed)."""
    if spec.checkpoint is None:
        return None, [None]
    data = Path(spec.checkpoint).read_bytes()
    return hashlib.sha256(data).hexdigest(), [ray.put(data)]


def _in_order(ray, refs: list) -> list:
    try:
        return ray.get(refs)
    except BaseException:  # stopped early (an error, a kill): nothing keeps running
        for ref in refs:
            ray.cancel(ref, force=True)
        raise


def _submit(play: Callable, spec, seeds: list[int], num_workers: int, address: str | None) -> tuple:
    """(ray, a task ref per seed) of ``play(spec, seed)``, as Ray tasks of one CPU each."""
    ray = init_ray(num_workers, address)
    digest, blob_ref = _shared_checkpoint(ray, spec)
    task = ray.remote(num_cpus=1, max_retries=0)(_play)
    return ray, [task.remote(play, spec, s, digest, blob_ref) for s in seeds]


def ray_episodes(play: Callable, spec, seeds: list[int], num_workers: int,
                 address: str | None = None) -> Iterator[dict]:
    """``play(spec, seed)`` of each seed, each as it finishes (in any order), as Ray tasks of one CPU each."""
    ray, pending = _submit(play, spec, seeds, num_workers, address)
    try:
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            yield ray.get(finished[0])
    finally:
        for ref in pending:  # stopped early (an error, a kill): nothing keeps running
            ray.cancel(ref, force=True)


def ray_trajectories(play: Callable, spec, seeds: list[int], num_workers: int,
                     address: str | None = None) -> list[dict]:
    """``play(spec, seed)`` of each seed as Ray tasks of one CPU each, in seed order."""
    return _in_order(*_submit(play, spec, seeds, num_workers, address))


def ray_map(fn: Callable, jobs: list, num_workers: int, address: str | None = None) -> list:
    """fn(job) for each job as Ray tasks of one CPU each, in order (``fn`` a module-level function)."""
    ray = init_ray(num_workers, address)
    task = ray.remote(num_cpus=1, max_retries=0)(fn)
    return _in_order(ray, [task.remote(job) for job in jobs])


class _EnvActor:
    """One env in a Ray actor, doing what gymnasium's ``AsyncVectorEnv`` worker does with its env."""

    def __init__(self, make_env: Callable):
        self.env = make_env()

    def spaces(self):
        return self.env.observation_space, self.env.action_space

    def reset(self, seed, options):
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:  # same-step autoreset, with the finished episode's end in the info
            reset_observation, reset_info = self.env.reset()
            info = {"final_info": info, "final_obs": observation, **reset_info}
            observation = reset_observation
        return observation, reward, terminated, truncated, info

    def call(self, name, packed):
        args, kwargs = packed
        attr = self.env.get_wrapper_attr(name)
        return attr(*args, **kwargs) if callable(attr) else attr

    def close(self):
        self.env.close()


class RayVectorEnv(VectorEnv):
    """`env_fns` (thunks, as for ``AsyncVectorEnv``), one per Ray actor, spread over the cluster's machines.
    ``reset``, ``step`` and ``call`` give what ``AsyncVectorEnv(env_fns, autoreset_mode=SAME_STEP)`` gives.
    Actors hold no CPU once placed (Ray's default), so Ray tasks, such as validation episodes, still run
    beside them."""

    def __init__(self, env_fns: list[Callable], address: str | None = None):
        self._ray = ray = init_ray(len(env_fns), address)
        actor = ray.remote(_EnvActor).options(scheduling_strategy="SPREAD")
        self._actors = [actor.remote(fn) for fn in env_fns]
        self.num_envs = len(env_fns)
        self.single_observation_space, self.single_action_space = ray.get(self._actors[0].spaces.remote())
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}
        self.copy = True
        self._observations = create_empty_array(self.single_observation_space, n=self.num_envs, fn=np.zeros)

    def _gather(self, results: list) -> tuple:
        observations, infos = [], {}
        for i, (observation, *rest) in enumerate(results):
            observations.append(observation)
            infos = self._add_info(infos, rest[-1], i)
        self._observations = concatenate(self.single_observation_space, observations, self._observations)
        return deepcopy(self._observations) if self.copy else self._observations, infos

    def reset(self, *, seed=None, options=None):
        if seed is None:
            seed = [None] * self.num_envs
        elif isinstance(seed, int):
            seed = [seed + i for i in range(self.num_envs)]
        if len(seed) != self.num_envs:
            raise ValueError(f"{len(seed)} seeds for {self.num_envs} envs; expected one per env")
        results = self._ray.get([a.reset.remote(s, options) for a, s in zip(self._actors, seed)])
        return self._gather(results)

    def step(self, actions):
        results = self._ray.get([a.step.remote(action)
                                 for a, action in zip(self._actors, iterate(self.action_space, actions))])
        observations, infos = self._gather(results)
        rewards = np.array([r[1] for r in results], dtype=np.float64)
        terminations = np.array([r[2] for r in results], dtype=np.bool_)
        truncations = np.array([r[3] for r in results], dtype=np.bool_)
        return observations, rewards, terminations, truncations, infos

    def call(self, name: str, *args, **kwargs) -> tuple:
        packed = self._ray.put((args, kwargs))  # one copy in the object store (network weights), resolved by Ray
        return tuple(self._ray.get([a.call.remote(name, packed) for a in self._actors]))

    def close_extras(self, **kwargs):
        actors, self._actors = self._actors, []
        try:
            self._ray.get([a.close.remote() for a in actors])
        finally:
            for a in actors:
                self._ray.kill(a)


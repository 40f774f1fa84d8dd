"""The explorer's own trajectories, recorded without a discriminator ending them.

In a recognition episode the explorer never reads the discriminator's belief: the discriminator only
decides when the episode ends.  So one trajectory of the explorer, recorded for `steps` moves with
nothing stopping it, holds the episode of *any* discriminator up to that step: it ends after the first
reading at which that discriminator is sure (``demonstrations.end_step``), with its prediction there.
That makes two things cheap:

* fine-tuning the discriminator on the clouds the evaluation will show it, every prefix of them, under
  the noise it will have (the trainer's ``trajectories`` phase, ``train.phases.trajectories``);
* scoring a discriminator as the episode's stopper (success rate, #actions) on held-out trajectories,
  without running the simulator again (``stopping_summary``).

A trajectory is a dict of numpy arrays in the demonstrations' format (``tandem3d_ms.train.demonstrations``):
``seed``, ``label`` (object id), ``steps`` (moves recorded), ``readings`` (R, 6, in arrival order) and
``reading_steps`` (R,: the step, from 1, that produced each reading).
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tandem3d_ms.env.ray_backend import ray_trajectories
from tandem3d_ms.experiments.methods import method_spec, worker_runner
from tandem3d_ms.learner.checkpoint import load_checkpoint, save_checkpoint
from tandem3d_ms.learner.models import Discriminator
from tandem3d_ms.train.demonstrations import _random_yaw, end_step

NEVER = 1.0  # a threshold no confidence passes: the recording runs to its step limit


def _trajectory(spec, seed: int) -> dict:
    obs, _, info = worker_runner(spec).play(seed)
    count = int(obs["num_readings"])
    if count >= len(obs["readings"]):
        raise ValueError(f"a trajectory of {info['count_steps']} steps gave {count} readings, more than the "
                         f"env keeps ({len(obs['readings'])}); record fewer steps")
    return dict(seed=seed, label=int(info["object_id"]), steps=int(info["count_steps"]),
                readings=np.array(obs["readings"][:count], np.float32),
                reading_steps=np.array(obs["reading_steps"][:count], np.int64))


def record_trajectories(checkpoint: str | Path, episodes: int, steps: int = 100, seed: int = 0,
                        num_workers: int = 2, noise: str = "low", greedy: bool = True, recovery_after: int = 20,
                        progress: bool = False, backend: str = "process", address: str | None = None,
                        **env_kwargs) -> list[dict]:
    """`episodes` trajectories (seeds seed .. seed + episodes - 1) of `checkpoint`'s explorer, moving as
    ``tandem3d eval`` moves it (greedy, recovery after `recovery_after` steps without a reading by default),
    `steps` moves each with no discriminator ending them, in `num_workers` processes (``backend="ray"``: Ray
    tasks, at `address`).  An episode depends on its seed alone, so the same arguments give the same
    trajectories."""
    for name, value in dict(episodes=episodes, steps=steps, num_workers=num_workers).items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name}={value!r}; expected a positive integer")
    spec, _ = method_spec("tandem3d", noise, checkpoint=checkpoint, threshold=NEVER, max_episode_steps=steps,
                          greedy=greedy, recovery_after=recovery_after, **env_kwargs)
    seeds = range(seed, seed + episodes)
    if backend == "ray":
        return ray_trajectories(_trajectory, spec, list(seeds), num_workers, address)
    bar = None
    if progress:
        bar = tqdm(total=episodes, unit="trajectory", dynamic_ncols=True)
    out = []
    with ProcessPoolExecutor(min(num_workers, episodes), mp_context=get_context("forkserver")) as pool:
        for trajectory in pool.map(_trajectory, [spec] * episodes, seeds, chunksize=4):
            out.append(trajectory)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return out


def all_prefixes(trajectories: list[dict]) -> np.ndarray:
    """(N, 2) every (trajectory index, readings k >= 1) prefix of the trajectories."""
    rows = [(i, k) for i, t in enumerate(trajectories) for k in range(1, len(t["readings"]) + 1)]
    return np.array(rows, np.int64).reshape(-1, 2)


def prefix_batch(trajectories: list[dict], prefixes: np.ndarray, max_points: int,
                 rng: np.random.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The clouds of `prefixes` ((B, 2) rows of `all_prefixes`): the most recent `max_points` readings of each,
    as the recognition episode shows them (clouds (B, P, 6), mask (B, P), labels (B,)); with `rng` each is
    turned by a random yaw (the env's object yaw is uniform, so it is a cloud the env could give)."""
    clouds = np.zeros((len(prefixes), max_points, 6), np.float32)
    mask = np.zeros((len(prefixes), max_points), bool)
    labels = np.zeros(len(prefixes), np.int64)
    for b, (i, k) in enumerate(prefixes):
        cloud = trajectories[i]["readings"][max(0, k - max_points):k]
        if rng is not None:
            turn = _random_yaw(rng)
            cloud = np.concatenate([cloud[:, :3] @ turn.T, cloud[:, 3:] @ turn.T], axis=1)
        clouds[b, :len(cloud)], mask[b, :len(cloud)] = cloud, True
        labels[b] = trajectories[i]["label"]
    width = max(1, int(mask.sum(1).max())) if len(prefixes) else 1
    return torch.from_numpy(clouds[:, :width]), torch.from_numpy(mask[:, :width]), torch.from_numpy(labels)


def stopping_summary(discriminator: Discriminator, trajectories: list[dict], threshold: float, max_points: int
                     ) -> dict:
    """`discriminator` as the stopper of the recorded episodes: success rate, mean #actions and the share
    that it ends within the recorded steps (an episode it does not end counts as a failure of the recorded
    length: the recording's step limit bounds the #actions from below)."""
    was_training = discriminator.training
    discriminator.eval()
    actions, success, ended = [], [], []
    for trajectory in trajectories:
        end, right = end_step(discriminator, trajectory, threshold, max_points)
        actions.append(trajectory["steps"] if end is None else end)
        success.append(end is not None and right)
        ended.append(end is not None)
    discriminator.train(was_training)
    return dict(success_rate=float(np.mean(success)), actions_mean=float(np.mean(actions)),
                ended=float(np.mean(ended)), episodes=len(trajectories))


def save_trajectories(path: str | Path, trajectories: list[dict], held_out: list[dict]) -> Path:
    """Atomically, as tensors (so ``torch.load(weights_only=True)`` reads them back)."""

    as_tensors = lambda t: {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in t.items()}  # noqa: E731
    return save_checkpoint(path, dict(trajectories=[as_tensors(t) for t in trajectories],
                                      held_out=[as_tensors(t) for t in held_out]))


def load_trajectories(path: str | Path) -> tuple[list[dict], list[dict]]:
    """(trajectories, held-out trajectories) saved by `save_trajectories`."""
    data = load_checkpoint(path, require=("trajectories", "held_out"))
    as_numpy = lambda t: {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in t.items()}  # noqa: E731
    return [as_numpy(t) for t in data["trajectories"]], [as_numpy(t) for t in data["held_out"]]

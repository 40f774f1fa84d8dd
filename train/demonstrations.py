"""Recorded episodes of a scripted explorer, to warm-start the learner before PPO.

The simulator alone is cheap (hundreds of steps per second per core); the networks are what costs on a
CPU.  So the trainer can first record episodes of a scripted explorer (``tandem3d_ms.baselines.explorers``, the
trainer's contour expert by default), with no network in the loop, and use them twice:

* every prefix of an episode's readings is a labelled cloud of the kind the env really produces (reachable
  surface, the finger's contact geometry, the sensor noise), to pre-train the discriminator on;
* every step is an (explorer input, action) pair, to pre-train the explorer's actor by behaviour cloning,
  and, once the discriminator is trained, the step's discounted return under the paper's reward (1 when
  the discriminator would have ended the episode), to pre-train its critic.

A demonstration is a dict of numpy arrays: ``seed`` (its episode seed), ``label`` (object id), ``readings`` (R, 6, in arrival order),
``reading_steps`` (R,: the step, from 1, that produced each reading), and per step t < T: ``tip_pos``,
``tip_axis`` (T, 3: the finger before the move), ``counts`` (T,: readings before the move) and
``actions`` (T,).
"""
from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import numpy as np
import torch

from tandem3d_ms.baselines.explorers import EXPLORERS, InitialContact, last_is_novel
from tandem3d_ms.env.ray_backend import ray_map
from tandem3d_ms.env.wrappers import make_cpu_env
from tandem3d_ms.learner.checkpoint import load_checkpoint, save_checkpoint
from tandem3d_ms.learner.models import COUNTER_FEATURES, Discriminator, explorer_counters, explorer_points
from tandem3d_ms.learner.recognition import readings_batch


def _record(job: tuple) -> list[dict]:
    seeds, steps, explorer_name, explorer_kwargs, initial_contact, env_kwargs = job
    torch.set_num_threads(1)
    env = make_cpu_env(max_episode_steps=steps + 1, **env_kwargs)
    demos = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        explorer = EXPLORERS[explorer_name](seed=int(seed), **explorer_kwargs)  # an episode depends on its seed alone
        if initial_contact:
            explorer = InitialContact(explorer)
        tip_pos, tip_axis, counts, actions, reading_steps = [], [], [], [], []
        for t in range(steps):
            action = explorer.act(obs)
            tip_pos.append(obs["tip_pos"].copy())
            tip_axis.append(obs["tip_axis"].copy())
            counts.append(int(obs["num_readings"]))
            actions.append(action)
            obs, _, _, _, info = env.step(action)
            if obs["new_reading"]:
                reading_steps.append(t + 1)
        count = int(obs["num_readings"])
        if count > len(obs["readings"]):
            raise ValueError(f"steps={steps} gave {count} readings; the env keeps {len(obs['readings'])}: "
                             "record shorter episodes or raise max_readings")
        demos.append(dict(seed=int(seed), label=int(info["object_id"]),
                          readings=np.array(obs["readings"][:count], np.float32),
                          reading_steps=np.array(reading_steps, np.int64), tip_pos=np.array(tip_pos, np.float32),
                          tip_axis=np.array(tip_axis, np.float32), counts=np.array(counts, np.int64),
                          actions=np.array(actions, np.int64)))
    env.close()
    return demos


def record_demonstrations(episodes: int, steps: int = 100, num_workers: int = 2, explorer: str = "edge-follower",
                          explorer_kwargs: dict | None = None, seed: int = 0, initial_contact: bool = False,
                          backend: str = "process", address: str | None = None, **env_kwargs) -> list[dict]:
    """`episodes` episodes of `steps` moves of a scripted explorer (a name of
    ``tandem3d_ms.baselines.explorers.EXPLORERS``, built with `explorer_kwargs`), over `num_workers` processes (``backend="ray"``: Ray tasks, at `address`).
    Episode k has seed `seed` + k (the env's reset and the explorer's randomness), whatever the number of
    workers.  With `initial_contact` the finger first goes down at the centre to its first reading
    (``explorers.InitialContact``).
    """
    for name, value in dict(episodes=episodes, steps=steps, num_workers=num_workers).items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name}={value!r}; expected a positive integer")
    if explorer not in EXPLORERS:
        raise ValueError(f"explorer={explorer!r}; expected one of {sorted(EXPLORERS)}")
    seeds = np.arange(seed, seed + episodes)
    jobs = [(list(part), steps, explorer, dict(explorer_kwargs or {}), bool(initial_contact), env_kwargs)
            for part in np.array_split(seeds, min(num_workers, episodes))]
    if backend == "ray":
        return [demo for demos in ray_map(_record, jobs, num_workers, address) for demo in demos]
    if len(jobs) == 1:
        return _record(jobs[0])
    with mp.get_context("forkserver").Pool(len(jobs)) as pool:
        return [demo for demos in pool.map(_record, jobs) for demo in demos]


def _random_yaw(rng: np.random.Generator) -> np.ndarray:
    c, s = np.cos(yaw := rng.uniform(0, 2 * np.pi)), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], np.float32)


def cloud_batch(demos: list[dict], rng: np.random.Generator, batch: int, max_points: int,
                max_prefix: int = 40) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random prefixes (1 to max_prefix readings) of random demonstrations, turned by a random yaw about the
    workspace centre (the env's object yaw is uniform, so this is a cloud the env could give):
    (clouds (B, P, 6), mask (B, P), labels (B,)), the most recent max_points readings of each prefix."""
    usable = [d for d in demos if len(d["readings"])]
    clouds = np.zeros((batch, max_points, 6), np.float32)
    mask = np.zeros((batch, max_points), bool)
    labels = np.zeros(batch, np.int64)
    for b in range(batch):
        demo = usable[rng.integers(len(usable))]
        end = int(min(len(demo["readings"]), rng.integers(1, max_prefix + 1)))
        cloud = demo["readings"][max(0, end - max_points):end]
        turn = _random_yaw(rng)
        clouds[b, :len(cloud), :3], clouds[b, :len(cloud), 3:] = cloud[:, :3] @ turn.T, cloud[:, 3:] @ turn.T
        mask[b, :len(cloud)] = True
        labels[b] = demo["label"]
    return torch.from_numpy(clouds), torch.from_numpy(mask), torch.from_numpy(labels)


def step_inputs(demo: dict, t: int, max_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the explorer saw before move t of a demonstration: the most recent readings (P <= max_points, 6),
    their ages in steps (P,) and the finger (6,: tip position, axis)."""
    count = int(demo["counts"][t])
    first = max(0, count - max_points)
    # Before move t the env has made t moves; a reading that came after move k has step k.
    ages = t - demo["reading_steps"][first:count]
    return demo["readings"][first:count], ages, np.concatenate([demo["tip_pos"][t], demo["tip_axis"][t]])


def step_batch(demos: list[dict], rng: np.random.Generator, batch: int, max_points: int, recency: bool = False,
               guesses: bool = False, counters: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random demonstration steps: (explorer points (B, P + 1, 7, or 8 with `recency`, plus
    ``models.COUNTER_FEATURES`` with `counters`), mask, actions (B,), returns (B,)).

    With `guesses` (the All-in-one network's 12 moves + one guess per object), a step at or after the one at
    which `label_returns` found the discriminator sure (``end``) is labelled with the guess 12 + label.

    Returns are the ``returns`` arrays `label_returns` wrote (NaN where not yet labelled).
    """
    readings = np.zeros((batch, max_points, 6), np.float32)
    mask = np.zeros((batch, max_points), bool)
    ages = np.zeros((batch, max_points), np.float32)
    tip = np.zeros((batch, 6), np.float32)
    actions = np.zeros(batch, np.int64)
    returns = np.full(batch, np.nan, np.float32)
    counts = np.zeros((batch, COUNTER_FEATURES), np.float32)
    for b in range(batch):
        demo = demos[rng.integers(len(demos))]
        t = int(rng.integers(len(demo["actions"])))
        cloud, cloud_ages, tip[b] = step_inputs(demo, t, max_points)
        if counters:  # over every reading so far (a demonstration never outgrows the env's buffer)
            count = int(demo["counts"][t])
            counts[b] = explorer_counters(demo["readings"][:count], int(cloud_ages[-1]) if count else None)
        readings[b, :len(cloud)], ages[b, :len(cloud)], mask[b, :len(cloud)] = cloud, cloud_ages, True
        actions[b] = demo["actions"][t]
        if guesses and 0 < demo.get("end", 0) <= t:
            actions[b] = 12 + demo["label"]
        if "returns" in demo:
            returns[b] = demo["returns"][t]
    points, point_mask = explorer_points(torch.from_numpy(readings), torch.from_numpy(mask),
                                         torch.from_numpy(tip[:, :3]), torch.from_numpy(tip[:, 3:]),
                                         torch.from_numpy(ages) if recency else None,
                                         torch.from_numpy(counts) if counters else None)
    width = 1 + max(1, int(mask.sum(1).max()))
    return points[:, :width], point_mask[:, :width], torch.from_numpy(actions), torch.from_numpy(returns)


@torch.no_grad()
def prefix_beliefs(discriminator: Discriminator, demo: dict, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """The discriminator's (prediction, confidence) after each reading of a demonstration: (R,), (R,)."""
    n = len(demo["readings"])
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    # Prefix k is the episode's buffer after k readings: the same readings with count k.
    clouds, mask = readings_batch(np.broadcast_to(demo["readings"], (n, *demo["readings"].shape)),
                                  np.arange(1, n + 1), max_points)
    _, prediction, confidence = discriminator.predict(clouds, mask)
    return prediction.numpy(), confidence.numpy()


def end_step(discriminator: Discriminator, demo: dict, threshold: float, max_points: int) -> tuple[int | None, bool]:
    """The step (from 1) at which the recognition episode would have ended, or None, and whether its
    prediction was right."""
    prediction, confidence = prefix_beliefs(discriminator, demo, max_points)
    above = np.flatnonzero(confidence > threshold)
    if len(above) == 0:
        return None, False
    return int(demo["reading_steps"][above[0]]), bool(prediction[above[0]] == demo["label"])


def novel_readings(readings: np.ndarray, radius: float) -> np.ndarray:
    """(R,) bool: whether each reading lies at least `radius` from every earlier one."""
    return np.array([last_is_novel(readings[:k], radius) for k in range(1, len(readings) + 1)], dtype=bool)


def label_returns(discriminator: Discriminator, demos: list[dict], threshold: float, gamma: float,
                  max_points: int, touch_reward: float = 0.0, novelty_radius: float = 0.01) -> float:
    """Write each demonstration's per-step discounted return into ``demo["returns"]``: the paper's reward
    (1 at the step the discriminator would end the episode) plus `touch_reward` per step whose reading is
    novel (`novel_readings`) up to the end.  Steps after the end, and episodes that do not end, get NaN
    (no target); ``demo["end"]`` is that step (0: none).  Returns the share of demonstrations that end."""
    ended = 0
    for demo in demos:
        steps = len(demo["actions"])
        returns = np.full(steps, np.nan, np.float32)
        end, _ = end_step(discriminator, demo, threshold, max_points)
        demo["end"] = 0 if end is None else end
        if end is not None:
            ended += 1
            rewards = np.zeros(end)
            novel = novel_readings(demo["readings"], novelty_radius)
            touched = demo["reading_steps"][novel & (demo["reading_steps"] <= end)]
            rewards[touched - 1] += touch_reward
            rewards[end - 1] += 1.0
            running = 0.0
            for t in reversed(range(end)):
                running = rewards[t] + gamma * running
                returns[t] = running
        demo["returns"] = returns
    return ended / max(1, len(demos))


def save_demonstrations(path: Path, demos: list[dict]) -> Path:
    """Atomically, as tensors (so ``torch.load(weights_only=True)`` reads them back)."""
    return save_checkpoint(path, dict(demonstrations=[
        {key: torch.from_numpy(value) if isinstance(value, np.ndarray) else value for key, value in demo.items()}
        for demo in demos]))


def load_demonstrations(path: Path) -> list[dict]:
    data = load_checkpoint(path, require=("demonstrations",))
    return [{key: value.numpy() if isinstance(value, torch.Tensor) else value for key, value in demo.items()}
            for demo in data["demonstrations"]]

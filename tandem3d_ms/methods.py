"""The methods of the paper's Table I, each an explorer + discriminator pair selectable by name, and one loop
that evaluates any of them.

=============  ====================================  ============================================
method         explorer                              discriminator
=============  ====================================  ============================================
random-walk    uniformly random moves                learned, trained on its own episodes
not-go-back    random move to an unvisited pose      learned, trained on its own episodes
info-gain      entropy heuristic (H(p) - H(p_c))     learned, trained on its own episodes
edge-follower  horizontal contour following          learned, trained without contact noise
edge-icp       horizontal contour following          ICP (``tandem3d_ms.icp``)
ppo-icp        the TANDEM3D explorer                 ICP
all-in-one     one network, 12 moves + 10 guesses    (the same network: a guess ends the episode)
tandem3d       the TANDEM3D explorer                 the co-trained TANDEM3D discriminator
=============  ====================================  ============================================

Weights live in ``assets/checkpoints/<method>_<noise>.pt`` (PPO-ICP reads TANDEM3D's explorer, Edge-ICP
needs none).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from tandem3d_ms.recognition import DEFAULT_THRESHOLD, MAX_POINTS, explorer_batch, make_recognition_envs

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "assets" / "checkpoints"


@dataclass(frozen=True)
class Method:
    name: str
    explorer: str
    """a scripted explorer of ``tandem3d_ms.explorers.EXPLORERS``, or "network" (a checkpoint's explorer)"""
    discriminator: str
    """"network" (a checkpoint's discriminator), "icp", or "none" (all-in-one: the explorer guesses)"""
    weights: str | None
    """the method whose checkpoint holds the weights (None: no weights)"""
    paper: dict | None = None
    """the paper's Table I numbers: {noise: (actions mean, std, points mean, std, success rate)}"""


def _paper(low, high):
    return dict(low=low, high=high)


METHODS = {m.name: m for m in [
    Method("random-walk", "random", "network", "random-walk"),
    Method("not-go-back", "not-go-back", "network", "not-go-back",
           _paper((360.6, 315.9, 4.666, 2.847, 0.68), (294.2, 289.9, 4.677, 2.579, 0.52))),
    Method("info-gain", "info-gain", "network", "info-gain",
           _paper((678.2, 318.1, 2.486, 1.725, 0.29), (536.7, 336.2, 2.988, 1.875, 0.23))),
    Method("edge-follower", "edge-follower", "network", "edge-follower",
           _paper((57.80, 133.4, 12.21, 27.10, 0.89), (59.22, 142.2, 10.43, 20.56, 0.83))),
    Method("edge-icp", "edge-follower", "icp", None,
           _paper((85.30, 126.7, 20.92, 16.75, 0.26), (93.77, 162.2, 19.84, 14.52, 0.26))),
    Method("ppo-icp", "network", "icp", "tandem3d",
           _paper((117.4, 141.8, 16.95, 11.09, 0.13), (109.0, 126.4, 16.29, 9.550, 0.14))),
    Method("all-in-one", "network", "none", "all-in-one",
           _paper((118.3, 268.8, 6.613, 2.277, 0.13), (94.65, 162.9, 6.669, 2.114, 0.12))),
    Method("tandem3d", "network", "network", "tandem3d",
           _paper((45.73, 96.88, 9.416, 9.831, 0.98), (43.02, 71.08, 9.806, 10.61, 0.93))),
]}


def _shown(path: Path) -> str:
    """A checkpoint's path as results record it: relative to the project for a shipped one (no machine paths)."""
    try:
        return str(Path(path).resolve().relative_to(CHECKPOINT_DIR.parent.parent))
    except ValueError:
        return str(path)


def checkpoint_path(method: str, noise: str, checkpoint_dir: str | Path | None = None) -> Path | None:
    weights = METHODS[method].weights
    return None if weights is None else Path(checkpoint_dir or CHECKPOINT_DIR) / f"{weights}_{noise}.pt"


class NetworkPolicy:
    """A checkpoint's explorer over a batch of envs (moves sampled from its policy, or its argmax)."""

    def __init__(self, explorer, max_points: int, seed: int = 0, greedy: bool = False):
        self.explorer, self.max_points, self.greedy = explorer.eval(), max_points, greedy
        self.generator = torch.Generator().manual_seed(seed)

    def act(self, obs: dict) -> np.ndarray:
        points, mask = explorer_batch(obs, self.max_points, recency=self.explorer.recency,
                                      counters=self.explorer.counters)
        with torch.no_grad():
            logits, _ = self.explorer(points, mask)
        if self.greedy:
            return logits.argmax(-1).numpy()
        return torch.multinomial(logits.softmax(-1), 1, generator=self.generator)[:, 0].numpy()

    def episode_done(self, index: int) -> None:
        pass


class ScriptedPolicy:
    """One scripted explorer per env (they keep per-episode state), reset when its episode ends."""

    def __init__(self, name: str, num_envs: int, seed: int = 0, **kwargs):
        from tandem3d_ms.explorers import EXPLORERS

        if name not in EXPLORERS:
            raise ValueError(f"explorer={name!r}; expected one of {sorted(EXPLORERS)}")
        self.explorers = [EXPLORERS[name](seed=seed * 1000 + i, **kwargs) for i in range(num_envs)]

    def act(self, obs: dict) -> np.ndarray:
        return np.array([e.act({k: v[i] for k, v in obs.items()}) for i, e in enumerate(self.explorers)])

    def episode_done(self, index: int) -> None:
        self.explorers[index].reset()


def run_episodes(envs, policy, episodes: int, seed: int, progress: bool = True) -> list[dict]:
    """Run `episodes` recognition episodes over a vector env (env i first reset with seed + i); one dict per
    episode: object_id, prediction, success, terminated (by the method's own decision), actions, points."""
    obs, _ = envs.reset(seed=[seed + i for i in range(envs.num_envs)])
    results: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, unit="episode", dynamic_ncols=True)
    while len(results) < episodes:
        obs, _, terminated, truncated, info = envs.step(policy.act(obs))
        for i in np.flatnonzero(np.logical_or(terminated, truncated)):
            final = info["final_info"]
            results.append(dict(object_id=int(final["object_id"][i]), prediction=int(final["prediction"][i]),
                                success=bool(final["success"][i]), terminated=bool(terminated[i]),
                                actions=int(final["count_steps"][i]), points=int(final["num_readings"][i])))
            policy.episode_done(i)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.3f}")
    if bar is not None:
        bar.close()
    return results[:episodes]


def evaluate_method(method: str, noise: str = "low", episodes: int = 1000, seed: int = 0,
                    num_envs: int | None = None, checkpoint: str | Path | None = None,
                    checkpoint_dir: str | Path | None = None, threshold: float | None = None,
                    object_dir: str | None = None, max_episode_steps: int = 2000, greedy: bool = False,
                    progress: bool = True, **noise_kwargs) -> dict:
    """Table I numbers of one method under one noise (``evaluate.summarise``'s dict, plus the method)."""
    from tandem3d_ms.checkpoint import load_checkpoint
    from tandem3d_ms.evaluate import discriminator_of, load_agent, summarise

    if method not in METHODS:
        raise ValueError(f"method={method!r}; expected one of {list(METHODS)}")
    spec = METHODS[method]
    num_envs = num_envs or max(1, min(os.cpu_count() or 1, episodes))
    path = Path(checkpoint) if checkpoint is not None else checkpoint_path(method, noise, checkpoint_dir)
    explorer = discriminator = None
    data, max_points = {}, MAX_POINTS
    if path is not None:
        if not path.is_file():
            raise FileNotFoundError(f"{method} under {noise} noise needs {path}; train it as docs/results.md "
                                    "describes, or pass --checkpoint-dir")
        if spec.explorer == "network":
            explorer, discriminator, data = load_agent(path, all_in_one=spec.discriminator == "none")
        else:  # a scripted explorer: the checkpoint's discriminator only
            data = load_checkpoint(path, require=("discriminator",))
            discriminator = discriminator_of(data, path)
        max_points = int(data.get("max_points", MAX_POINTS))
    threshold = float(data.get("threshold", DEFAULT_THRESHOLD)) if threshold is None else threshold
    env_kwargs = dict(noise=noise, object_dir=object_dir, max_episode_steps=max_episode_steps, **noise_kwargs)
    envs = make_recognition_envs(num_envs, threshold, max_points, recogniser=spec.discriminator, **env_kwargs)
    if spec.discriminator == "network":
        envs.call("set_discriminator_state", discriminator.state_dict())
    if spec.explorer == "network":
        policy = NetworkPolicy(explorer, max_points, seed=seed, greedy=greedy)
    elif spec.explorer == "info-gain":
        policy = ScriptedPolicy("info-gain", num_envs, seed, discriminator=discriminator.eval(), max_points=max_points)
    else:
        policy = ScriptedPolicy(spec.explorer, num_envs, seed)
    try:
        results = run_episodes(envs, policy, episodes, seed, progress)
    finally:
        envs.close()
    summary = summarise(results)
    summary.update(method=method, checkpoint=None if path is None else _shown(path), noise=noise, seed=seed,
                   num_envs=num_envs, threshold=threshold, greedy=greedy, **{k: float(v) for k, v in noise_kwargs.items()})
    return summary

"""How often ICP names the right object from the edge-follower's clouds, by where ICP starts from.

usage: python benchmarks/icp_alignment.py --episodes 60 --steps 30 50 100

Plays edge-follower episodes (validation-half seeds from 2^31 + 500,000, none of which evaluation plays),
takes the readings after each of `steps` moves, and registers them to every object as Edge-ICP does
(``tandem3d_ms.baselines.icp``: 36 yaws, 1,000 points an object), once from the heights as read (x-y centroids
aligned: the object stands on the table) and once with the centroids aligned in z too.  Prints, for each,
how often the true object has the least error (top-1), the true object's mean rank (0 best), and which
objects have the least error how often.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import tyro

import tandem3d_ms  # noqa: F401  (registers the env)
from tandem3d_ms.baselines.explorers import EXPLORERS
from tandem3d_ms.baselines.icp import ICPDiscriminator
from tandem3d_ms.env.seeds import TRAIN_SEEDS
from tandem3d_ms.env.wrappers import make_cpu_env


@dataclass
class Args:
    episodes: int = 60
    steps: list[int] = field(default_factory=lambda: [30, 50, 100])
    """moves after which the readings are registered"""
    noise: str = "low"


def main(args: Args) -> None:
    if args.episodes < 1 or not args.steps or min(args.steps) < 1:
        raise SystemExit(f"--episodes {args.episodes} --steps {args.steps}: expected positive numbers")
    env = make_cpu_env(noise=args.noise)
    meshes = [asset.surface for asset in env.unwrapped.object_assets]
    modes = {"heights as read": ICPDiscriminator(meshes),
             "centroids aligned": ICPDiscriminator(meshes, keep_heights=False)}
    ranks = {(mode, s): [] for mode in modes for s in args.steps}
    best = {key: Counter() for key in ranks}
    points = {s: [] for s in args.steps}
    for episode in range(args.episodes):
        seed = TRAIN_SEEDS.start + 500_000 + episode
        obs, info = env.reset(seed=seed)
        explorer = EXPLORERS["edge-follower"](seed=seed)
        label = int(np.asarray(info["object_id"]).item())
        for step in range(1, max(args.steps) + 1):
            obs, *_ = env.step(explorer.act(obs))
            if step not in args.steps:
                continue
            count = int(obs["num_readings"])
            points[step].append(count)
            if count == 0:  # nothing to register: no object is named (counted as wrong, not ranked)
                continue
            cloud = np.asarray(obs["readings"])[:count, :3]
            for mode, icp in modes.items():
                errors = icp.errors(cloud)
                ranks[mode, step].append(int((errors < errors[label]).sum()))
                best[mode, step][int(np.argmin(errors))] += 1
    names = [asset.name for asset in env.unwrapped.object_assets]
    env.close()
    print(f"{args.episodes} edge-follower episodes, noise {args.noise}")
    print("| moves | points | ICP starts from | top-1 | mean rank | least error most often |")
    print("|---|---|---|---|---|---|")
    for step in args.steps:
        for mode in modes:
            r = np.array(ranks[mode, step])
            common = ", ".join(f"{names[k]} {n}" for k, n in best[mode, step].most_common(3))
            print(f"| {step} | {np.mean(points[step]):.1f} | {mode} | {(r == 0).sum() / args.episodes:.3f} | "
                  f"{r.mean():.2f} | {common} |")
    print("(top-1 over every episode, one without readings counting as wrong; mean rank over those with readings)")


if __name__ == "__main__":  # the env's CoACD and worker processes: keep the entry point guarded
    main(tyro.cli(Args))

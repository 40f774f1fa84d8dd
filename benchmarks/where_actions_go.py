"""Where a method's actions go: the descent to the first reading, the moves per later reading, and how long
the discriminator is right before it is sure enough to stop.

usage: python benchmarks/where_actions_go.py --method tandem3d --noise high --episodes 150
       python benchmarks/where_actions_go.py --noise high --episodes 100 --contour-expert --slide-steps 1

Runs the method's recognition episodes (seeds seed .. seed + episodes - 1, the same episodes as
``tandem3d eval``) in this process and prints, over the episodes:

* the step of the first reading (the finger starts 0.30 m above the object's centre);
* the moves per reading after the first;
* the step from which the prediction is right and stays right to the end;
* for confidence thresholds below the episode's own, the step the confidence first passes each and how often
  the prediction is right there: how far the discriminator is calibrated, and what a lower threshold would
  buy (the episodes here still stop at the method's own threshold).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import tyro


@dataclass
class Args:
    method: str = "tandem3d"
    """a method of ``tandem3d_ms.experiments.methods.METHODS`` with a learned discriminator"""
    noise: str = "high"
    checkpoint: Optional[str] = None
    """default: the shipped checkpoint of the method and noise"""
    episodes: int = 150
    seed: int = 0
    thresholds: tuple[float, ...] = (0.5, 0.8, 0.9, 0.95, 0.98)
    contour_expert: bool = False
    """move with the trainer's contour expert (``explorers.ContourExplorer``) instead of the method's explorer,
    the method's discriminator deciding as before"""
    slide_steps: int = 2
    """with --contour-expert: its slide between top probes"""
    readings_per_level: int = 8
    """with --contour-expert: side readings before it goes a level lower"""
    back_off: bool = True
    """with --contour-expert: lift off a top, or back off a side, after every reading (``--no-back-off``: the
    trainer's ``--no-expert-back-off``)"""


def trace_episode(runner, seed: int, expert: dict | None = None) -> tuple[int, list[tuple[int, int, int, float]]]:
    """(object id, [(step, readings, prediction, confidence) after each step]) of one episode; `expert`: the
    contour expert's keyword arguments, to move with it instead of the runner's explorer."""
    from tandem3d_ms.baselines.explorers import ContourExplorer

    obs, _ = runner.env.reset(seed=seed)
    act = runner.explorer(seed) if expert is None else ContourExplorer(seed=seed, **expert).act
    trace = []
    while True:
        obs, _, terminated, truncated, info = runner.env.step(act(obs))
        trace.append((int(info["count_steps"]), int(obs["num_readings"]), int(info["prediction"]),
                      float(info["confidence"])))
        if terminated or truncated:
            return int(info["object_id"]), trace


def main(args: Args) -> None:
    from tandem3d_ms.experiments.methods import EpisodeRunner, method_spec

    spec, _ = method_spec(args.method, args.noise, checkpoint=args.checkpoint)
    runner = EpisodeRunner(spec)
    expert = dict(slide_steps=args.slide_steps, readings_per_level=args.readings_per_level,
                  back_off=args.back_off) if args.contour_expert else None
    episodes = [trace_episode(runner, args.seed + i, expert) for i in range(args.episodes)]

    ends = np.array([trace[-1][0] for _, trace in episodes])
    first = np.array([next((s[0] for s in trace if s[1] > 0), np.nan) for _, trace in episodes])
    per_reading = np.array([(trace[-1][0] - f) / (trace[-1][1] - 1) for (_, trace), f in zip(episodes, first)
                            if trace[-1][1] > 1])
    right_from = []
    for object_id, trace in episodes:
        k = len(trace)
        while k > 0 and trace[k - 1][2] == object_id:
            k -= 1
        right_from.append(trace[k][0] if k < len(trace) else np.nan)  # NaN: wrong at the end
    mover = f"the contour expert {expert} with {args.method}'s discriminator" if expert else args.method
    print(f"{mover}, {args.noise} noise, {args.episodes} episodes from seed {args.seed}")
    print(f"  actions:                      mean {ends.mean():.1f}, median {np.median(ends):.1f}")
    print(f"  first reading at step:        mean {np.nanmean(first):.1f}, median {np.nanmedian(first):.1f}")
    print(f"  moves per later reading:      mean {per_reading.mean():.2f}, median {np.median(per_reading):.2f}")
    print(f"  right, and stays, from step:  mean {np.nanmean(right_from):.1f}, median {np.nanmedian(right_from):.1f}"
          f" ({np.isnan(right_from).sum()} episodes wrong at the end)")
    print("  confidence first above | at step (mean, median) | right there")
    for threshold in args.thresholds:
        passing = [(next((s for s in trace if s[3] > threshold), trace[-1]), object_id) for object_id, trace in episodes]
        steps = np.array([s[0] for s, _ in passing])
        right = np.mean([s[2] == object_id for s, object_id in passing])
        print(f"  {threshold:>22} | {steps.mean():>10.1f}, {np.median(steps):>6.1f} | {right:.3f}")


if __name__ == "__main__":
    main(tyro.cli(Args))

"""Stop rules with a second discriminator as a gate, replayed on the same episodes: does a discriminator
trained on noisier clouds veto the confident wrong stops that localisation noise causes?

usage: python benchmarks/stop_rules.py --gates runs/gate_low/export.pt --localization-mean 0.01 \
           --episodes 150 --validation 200000 --steps 500

The checkpoint's explorer moves greedily with its recovery, as ``tandem3d eval`` moves it, for `steps` steps
of each episode with nothing stopping it; after every change of the cloud the checkpoint's discriminator
and each gate's read it.  The explorer never reads a discriminator, so its moves do not depend on when an
episode would stop, and every rule below is replayed on the same trajectories: an episode stops at the
first reading where its rule holds and succeeds if the checkpoint's discriminator then names the object
(an episode its rule never stops within `steps` counts as a failure, as "not stopped").
Rules: the paper's (confidence > threshold, and "alone t": > t); the gate alone; "veto c": the paper's,
and the gate names the same object with confidence >= c; "either": either sure and both agree; "mean t":
both name the same object and their mean confidence (the two-member ensemble's) passes t.  With more
than one gate, each is replayed on its own.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import tyro


@dataclass
class Args:
    gates: tuple[str, ...]
    """checkpoints whose discriminators are the gates"""
    checkpoint: Optional[str] = None
    """the explorer and its discriminator (default: the shipped TANDEM3D checkpoint of --noise)"""
    noise: str = "low"
    localization_mean: Optional[float] = None
    contact_prob: Optional[float] = None
    episodes: int = 150
    seed: int = 1_000_000
    """first evaluation seed (ignored with --validation)"""
    validation: Optional[int] = None
    """play validation episodes VALIDATION .. of --run-seed (training seeds) instead of evaluation seeds"""
    run_seed: int = 0
    steps: int = 500
    """steps of each episode (the cap of what the rules can stop)"""
    vetoes: tuple[float, ...] = (0.0, 0.5, 0.8, 0.9)
    means: tuple[float, ...] = (0.9, 0.93, 0.95, 0.97, 0.98)
    """thresholds of the ensemble's mean confidence ("mean t"), and of the checkpoint's own ("alone t")"""
    out: Optional[Path] = None
    """write the rules' results here as JSON (refused if it exists)"""


def record(runner, gates, seed: int, steps: int, max_points: int) -> dict:
    """One episode's beliefs: [step, prediction, confidence, then each gate's prediction and confidence]
    after every change of the cloud."""
    import torch

    from tandem3d_ms.learner.recognition import readings_batch

    env = runner.env  # its threshold at 1.0 (``main``): nothing stops the episode before `steps`
    obs, _ = env.reset(seed=seed)
    act, count, beliefs, info = runner.explorer(seed), -1, [], {}
    for step in range(1, steps + 1):
        obs, _, _, truncated, info = env.step(act(obs))
        if int(obs["num_readings"]) != count or bool(obs["new_reading"]):
            count = int(obs["num_readings"])
            row = [step, int(info["prediction"]), float(info["confidence"])]
            if count:
                readings, mask = readings_batch(obs["readings"][None], np.array([count]), max_points)
                with torch.inference_mode():
                    for gate in gates:
                        _, prediction, confidence = gate.predict(readings, mask)
                        row += [int(prediction[0]), float(confidence[0])]
            else:
                row += [0, 0.0] * len(gates)
            beliefs.append(row)
        if truncated:
            break
    return dict(object_id=int(info["object_id"]), beliefs=beliefs, steps=step)


def replay(episodes: list[dict], rule) -> dict:
    outcomes = []
    for episode in episodes:
        stop = next((b for b in episode["beliefs"] if rule(b)), None)
        outcomes.append((0, episode["steps"], 1) if stop is None else (int(stop[1] == episode["object_id"]), stop[0], 0))
    a = np.array(outcomes, dtype=float)
    return dict(success_rate=a[:, 0].mean(), actions_mean=a[:, 1].mean(), not_stopped=a[:, 2].mean())


def rules(threshold: float, gate: int, vetoes, means=()) -> dict:
    """Stop rules on a belief row, reading gate number `gate`'s prediction and confidence."""
    p, c = 3 + 2 * gate, 4 + 2 * gate
    out = {"paper's": lambda b: b[2] > threshold, "gate alone": lambda b: b[c] > threshold}
    for v in vetoes:
        out[f"veto {v:g}"] = lambda b, v=v: b[2] > threshold and b[p] == b[1] and b[c] >= v
    out["either"] = lambda b: (b[2] > threshold or b[c] > threshold) and b[p] == b[1]
    for t in means:
        out[f"alone {t:g}"] = lambda b, t=t: b[2] > t
        out[f"mean {t:g}"] = lambda b, t=t: (b[2] + b[c]) / 2 > t and b[p] == b[1]
    return out


def main(args: Args) -> dict:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from compare_checkpoints import first_seed

    from tandem3d_ms.experiments.methods import EpisodeRunner, method_spec
    from tandem3d_ms.learner.checkpoint import discriminator_of, load_checkpoint

    if args.out is not None and args.out.exists():
        raise SystemExit(f"--out={args.out} exists; expected a new file (nothing saved is overwritten)")
    if args.steps < 1:
        raise SystemExit(f"--steps={args.steps}; expected a positive integer")
    first = first_seed(args.episodes, args.seed, args.validation, args.run_seed)
    gates = [discriminator_of(load_checkpoint(path, require=("discriminator",)), path) for path in args.gates]
    noise = {k: v for k, v in dict(localization_mean=args.localization_mean, contact_prob=args.contact_prob).items()
             if v is not None}
    spec, path = method_spec("tandem3d", args.noise, checkpoint=args.checkpoint, max_episode_steps=args.steps, **noise)
    runner = EpisodeRunner(spec)
    runner.env.threshold = 1.0  # confidence never passes it; the rules below apply spec.threshold themselves
    episodes = [record(runner, gates, first + i, args.steps, spec.max_points) for i in range(args.episodes)]
    results = {}
    print(f"{path}, {args.noise} noise {noise or ''}, {args.episodes} episodes from seed {first}, {args.steps} steps")
    for g, gate_path in enumerate(args.gates):
        print(f"  gate: {gate_path}")
        results[gate_path] = {}
        for name, rule in rules(spec.threshold, g, args.vetoes, args.means).items():
            row = results[gate_path][name] = replay(episodes, rule)
            print(f"    {name:<12} success {row['success_rate']:.3f}, #actions {row['actions_mean']:6.1f}, "
                  f"not stopped {row['not_stopped']:.3f}")
    summary = dict(checkpoint=str(path), noise=args.noise, **noise, episodes=args.episodes, first_seed=first,
                   steps=args.steps, rules=results)
    if args.out is not None:
        from tandem3d_ms.env.objects import atomic_write_bytes

        atomic_write_bytes(args.out, json.dumps(summary, indent=1).encode())
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))

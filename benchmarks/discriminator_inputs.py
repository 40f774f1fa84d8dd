"""What a discriminator reads, and how it holds up under localisation noise: its normals, or its positions
alone, scored as the stopper of recorded episodes under low noise and under 10 mm localisation noise.

Localisation noise moves a reading along the finger and re-derives its normal there, so 10 mm of it turns
a normal by up to about 45 degrees while it moves the point by 10 mm: a flat face read under it has the
normals of a curved one.  Each variant starts from the checkpoint's discriminator and is fine-tuned for the
same steps on the same batches (prefixes of one set of the explorer's trajectories, turned by a random
yaw); it is scored every `eval_every` steps as the stopper of the held-out trajectories of each file of
`held_out` (``train.trajectories.stopping_summary``: no simulator, the explorer's moves being those of the
recording).  Variants:

* ``normals``: the discriminator as it is (the control: what fine-tuning alone does);
* ``positions``: the normals zeroed on the way in, in training and in scoring;
* ``normals-displaced`` / ``positions-displaced``: the same, `displace_share` of each batch's clouds (half
  by default) displaced as localisation noise of a mean drawn in [`displace_from`, `displace`] moves
  readings (``noise.displace_readings``), as the recipes' ``noise_fine_tune`` phase displaces them.

`--schedule cosine` decays the learning rate over the steps as the final trajectories phase can
(``phases.scheduled_lr``); `--shares` also scores WiSE-FT mixes of the start and the fine-tuned weights (1:
the fine-tuned ones); `--hold-last N` holds the training set's last N trajectories out and scores them too
(for a file without held-out trajectories, such as a run's final_trajectories.pt).

usage: python benchmarks/discriminator_inputs.py runs/dn/train_clean.pt --held-out runs/dn/train_clean.pt \
           runs/dn/held_loc10.pt --out runs/dn/inputs.json
       python benchmarks/discriminator_inputs.py runs/high/final_trajectories.pt --hold-last 300 \
           --held-out runs/dn/high_train.pt --checkpoint runs/high/best.pt --variants normals --steps 12000 \
           --schedule cosine --eval-every 3000 --shares 0.5 1
(trajectories: ``tandem3d trajectories``; the positional files' trajectories are the training set)
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import tyro

from tandem3d_ms.env.noise import displace_readings
from tandem3d_ms.experiments.evaluate import write_json
from tandem3d_ms.learner.checkpoint import CheckpointError, load_checkpoint, load_state, save_checkpoint
from tandem3d_ms.learner.models import Discriminator
from tandem3d_ms.train.phases import scheduled_lr, set_lr, wise_mix
from tandem3d_ms.train.recipes import SCHEDULES
from tandem3d_ms.train.trajectories import all_prefixes, load_trajectories, prefix_batch, stopping_summary

SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "tandem3d_low.pt"
VARIANTS = ("normals", "positions", "normals-displaced", "positions-displaced")


@dataclass
class Args:
    trajectories: tyro.conf.Positional[tuple[Path, ...]]
    """``tandem3d trajectories`` outputs whose trajectories together are the training set"""
    held_out: tuple[Path, ...]
    """files whose held-out trajectories each variant is scored on"""
    checkpoint: Path = SHIPPED
    variants: tuple[str, ...] = VARIANTS
    steps: int = 3000
    learning_rate: float = 1e-4
    schedule: str = "constant"
    """the learning rate over the steps: constant, or cosine down to 0 at the last step"""
    shares: tuple[float, ...] = (1.0,)
    """WiSE-FT shares scored at each evaluation (1: the fine-tuned weights; others keyed FILE@SHARE)"""
    hold_last: int = 0
    """hold the training set's last N trajectories out, scored as TRAINING[-N:]"""
    batch: int = 64
    eval_every: int = 1000
    displace: float = 0.012
    """the displaced clouds' localisation mean is drawn uniformly from `displace_from` up to this (metres)"""
    displace_from: float = 0.0
    displace_share: float = 0.5
    """share of each batch's clouds displaced (the ``-displaced`` variants)"""
    threshold: float = 0.98
    max_points: int = 64
    seed: int = 0
    out: Optional[Path] = None
    """write the scores here as JSON (refused if it exists)"""
    save_dir: Optional[Path] = None
    """write each variant's last networks here as VARIANT.pt: the checkpoint with its discriminator replaced
    (``positions`` variants excepted: a checkpoint's discriminator reads normals), for ``tandem3d eval`` and
    ``compare_checkpoints.py`` (refused if a file exists)"""


class PositionsOnly(Discriminator):
    """A discriminator that reads its readings' positions alone (their normals zeroed)."""

    def forward(self, readings: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        readings = torch.cat([readings[..., :3], torch.zeros_like(readings[..., 3:])], dim=-1)
        return super().forward(readings, mask)


def displaced(clouds: torch.Tensor, mask: torch.Tensor, rng: np.random.Generator, share: float,
              least: float, most: float) -> torch.Tensor:
    """`share` of the clouds, each moved as localisation noise of a mean drawn uniformly in [least, most]."""
    clouds = clouds.clone()
    for b in np.flatnonzero(rng.random(len(clouds)) < share):
        rows = mask[b].numpy()
        readings = clouds[b, rows].numpy().astype(np.float64)
        moved = displace_readings(rng, readings, rng.uniform(least, most))
        clouds[b, rows] = torch.from_numpy(moved.astype(np.float32))
    return clouds


def scores(discriminator, held_out: dict, threshold: float, max_points: int, shares=(1.0,), start=None) -> dict:
    """Each held-out set stopped by `discriminator`, and by its WiSE-FT mixes with `start` at `shares`."""
    out = {}
    for share in shares:
        mixed = discriminator
        if share != 1.0:
            mixed = copy.deepcopy(discriminator)
            wise_mix(mixed, start, discriminator.state_dict(), share)
        for name, trajectories in held_out.items():
            out[name if share == 1.0 else f"{name}@{share:g}"] = stopping_summary(mixed, trajectories, threshold,
                                                                                  max_points)
    return out


def main(args: Args) -> dict:
    for name in args.variants:
        if name not in VARIANTS:
            raise SystemExit(f"--variants {name!r}; expected some of {', '.join(VARIANTS)}")
    if args.out is not None and args.out.exists():
        raise SystemExit(f"--out {args.out} exists; give a new path (nothing is overwritten)")
    for step_name, value in dict(steps=args.steps, batch=args.batch, eval_every=args.eval_every).items():
        if value < 1:
            raise SystemExit(f"--{step_name.replace('_', '-')} {value}; expected a positive integer")
    if not 0.0 <= args.displace_from <= args.displace < 0.05:
        raise SystemExit(f"--displace-from {args.displace_from} --displace {args.displace}; expected metres with "
                         f"0 <= displace-from <= displace < 0.05")
    if args.schedule not in SCHEDULES:
        raise SystemExit(f"--schedule {args.schedule!r}; expected one of {', '.join(SCHEDULES)}")
    if not args.shares or any(not 0.0 <= share <= 1.0 for share in args.shares):
        raise SystemExit(f"--shares {args.shares}; expected one or more shares in [0, 1]")
    if args.hold_last < 0:
        raise SystemExit(f"--hold-last {args.hold_last}; expected a count >= 0")
    if not 0.0 <= args.displace_share <= 1.0:
        raise SystemExit(f"--displace-share {args.displace_share}; expected a share in [0, 1]")
    if args.save_dir is not None:
        for name in args.variants:
            if (args.save_dir / f"{name}.pt").exists():
                raise SystemExit(f"--save-dir {args.save_dir} holds {name}.pt; give a new folder (nothing is "
                                 "overwritten)")
    try:
        loaded = {path: load_trajectories(path) for path in {*args.trajectories, *args.held_out}}  # each file once
        trajectories = [t for path in args.trajectories for t in loaded[path][0]]
        held_out = {str(path): loaded[path][1] for path in args.held_out}
        if args.hold_last:
            if args.hold_last >= len(trajectories):
                raise SystemExit(f"--hold-last {args.hold_last}; expected fewer than the {len(trajectories)} "
                                 "training trajectories")
            trajectories, held = trajectories[:-args.hold_last], trajectories[-args.hold_last:]
            held_out[f"{Path(args.trajectories[-1]).stem}[-{args.hold_last}:]"] = held
        data = load_checkpoint(args.checkpoint, require=("discriminator",))
    except CheckpointError as error:
        raise SystemExit(str(error)) from None
    for path, held in held_out.items():
        if not held:
            raise SystemExit(f"--held-out {path} holds no held-out trajectories")
    prefixes = all_prefixes(trajectories)
    torch.set_num_threads(2)
    results = dict(checkpoint=str(args.checkpoint), trajectories=[str(p) for p in args.trajectories],
                   prefixes=len(prefixes),
                   steps=args.steps, learning_rate=args.learning_rate, schedule=args.schedule,
                   shares=list(args.shares), hold_last=args.hold_last, batch=args.batch, displace=args.displace,
                   displace_from=args.displace_from, displace_share=args.displace_share,
                   threshold=args.threshold, variants={})
    for name in args.variants:
        positions = name.startswith("positions")
        displace_share = args.displace_share if name.endswith("displaced") else 0.0
        discriminator = (PositionsOnly if positions else Discriminator)()
        load_state(discriminator, copy.deepcopy(data["discriminator"]), "discriminator", args.checkpoint)
        start_weights = copy.deepcopy(discriminator.state_dict())
        optimizer = torch.optim.Adam(discriminator.parameters(), lr=args.learning_rate)
        rng = np.random.default_rng(args.seed)  # every variant sees the same prefixes and yaws
        rows, losses, start = [], [], time.perf_counter()
        for step in range(args.steps + 1):
            if step % args.eval_every == 0 or step == args.steps:
                row = dict(step=step, loss=float(np.mean(losses)) if losses else None,
                           **scores(discriminator, held_out, args.threshold, args.max_points, args.shares,
                                     start_weights))
                rows.append(row)
                losses = []
                print(f"{name} {step}: " + "; ".join(f"{Path(k).name.replace('.pt', '')} success "
                                                    f"{v['success_rate']:.3f}, #actions {v['actions_mean']:.1f}"
                                                    for k, v in row.items() if isinstance(v, dict))
                      + f" ({time.perf_counter() - start:.0f} s)", flush=True)
            if step == args.steps:
                break
            discriminator.train()
            set_lr(optimizer, scheduled_lr(args.learning_rate, args.schedule, step + 1, args.steps))
            clouds, mask, labels = prefix_batch(trajectories, prefixes[rng.integers(len(prefixes), size=args.batch)],
                                                args.max_points, rng)
            if displace_share:
                clouds = displaced(clouds, mask, rng, displace_share, args.displace_from, args.displace)
            loss = torch.nn.functional.cross_entropy(discriminator(clouds, mask), labels)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
        results["variants"][name] = dict(rows=rows, wall_s=round(time.perf_counter() - start, 1))
        if args.save_dir is not None and not positions:
            args.save_dir.mkdir(parents=True, exist_ok=True)
            payload = {k: v for k, v in data.items() if k not in ("format", "version")}
            payload["discriminator"] = {k: v.detach().clone() for k, v in discriminator.state_dict().items()}
            payload["discriminator_fine_tune"] = dict(benchmark="discriminator_inputs", variant=name, steps=args.steps,
                                                      learning_rate=args.learning_rate, schedule=args.schedule,
                                                      displace_share=displace_share, displace=args.displace,
                                                      displace_from=args.displace_from,
                                                      trajectories=[str(p) for p in args.trajectories])
            save_checkpoint(args.save_dir / f"{name}.pt", payload)
    if args.out is not None:
        write_json(results, args.out)
    return results


if __name__ == "__main__":
    main(tyro.cli(Args))

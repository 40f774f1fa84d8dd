"""Co-training throughput with touches on: PPO from the shipped low-noise checkpoint (so the explorer
touches), a few iterations in a scratch folder, and where the time goes.

Prints each iteration's env steps/s and the shares (and seconds an iteration) of env steps (pipes included),
explorer inference, the PPO update and the discriminator (validation is off here), and the loop's rate: env
steps over wall time from the second iteration on (the first includes the workers' start-up).  The
discriminator's steps run beside the rollout, so its share is what the loop waits for them after the
rollout, and sending its weights; the rollout's seconds include the cores they take.
usage: python benchmarks/train_throughput.py [--iterations 6] [--num-envs 2] [--device cpu] [--bf16]
(objects: $TANDEM3D_OBJECT_DIR, else the packaged meshes)
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import tempfile
from pathlib import Path

from tandem3d_ms.train.pipeline import run
from tandem3d_ms.train.recipes import preset

SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "tandem3d_low.pt"
PARTS = ("env", "inference", "update", "discriminator")

if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--num-steps", type=int, default=256)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--bf16", action="store_true",
                        help="the update and discriminator steps under bfloat16 autocast")
    cli = parser.parse_args()
    low = preset("low")
    off = dict(demonstrations=dataclasses.replace(low.demonstrations, episodes=0),
               warm_start=dataclasses.replace(low.warm_start, steps=0),
               behaviour_cloning=dataclasses.replace(low.behaviour_cloning, steps=0),
               dagger=dataclasses.replace(low.dagger, rounds=0),
               trajectories=dataclasses.replace(low.trajectories, episodes=0))
    ppo = dataclasses.replace(low.ppo, total_timesteps=cli.iterations * cli.num_envs * cli.num_steps,
                              num_steps=cli.num_steps, validation_episodes=0, critic_warmup_iterations=0,
                              checkpoint_every=10**6, bf16=cli.bf16)
    recipe = dataclasses.replace(low, name="throughput", num_envs=cli.num_envs, ppo=ppo, **off)
    with tempfile.TemporaryDirectory() as folder:
        run(recipe, Path(folder), device=cli.device, tensorboard=False, init=SHIPPED)
        with open(Path(folder) / "progress.csv") as f:
            rows = [r for r in csv.DictReader(f) if r["phase"] == "ppo"]
    rows = rows[1:]  # the first iteration includes worker start-up
    for row in rows:
        print({k: row[k] for k in ("iteration", "steps_per_s", "success_rate", "episode_length")})
    rates = [float(r["steps_per_s"]) for r in rows]
    rate = len(rates) / sum(1.0 / r for r in rates) if rates else float("nan")  # env steps over wall time
    totals = {k: sum(float(r[f"time_{k}"]) for r in rows) for k in PARTS}
    whole = sum(totals.values())
    print(f"\n{cli.num_envs} workers, {cli.num_steps} steps each per iteration, device {cli.device}: "
          f"{rate:.0f} env steps/s with touches on{', bf16 learner' if cli.bf16 else ''} "
          f"(iterations 2-{cli.iterations}: {min(rates, default=0):.0f}-{max(rates, default=0):.0f})")
    for key in PARTS:
        print(f"  {key:<14} {totals[key] / whole:6.1%}  {totals[key] / max(1, len(rows)):6.2f} s an iteration")

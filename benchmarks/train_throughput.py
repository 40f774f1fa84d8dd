"""Training-loop throughput: env steps/s with network inference and updates, and the share spent in the sim.

Runs a few PPO co-training iterations in a scratch folder and prints each iteration's numbers.
usage: python benchmarks/train_throughput.py [--iterations 6] [--num-envs 2]   (objects: $TANDEM3D_OBJECT_DIR)
"""
from __future__ import annotations

import argparse
import csv
import json
import tempfile
from pathlib import Path

from tandem3d_ms.train.ppo import Args, train

if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--num-steps", type=int, default=128)
    cli = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        args = Args(out=Path(folder), num_envs=cli.num_envs, num_steps=cli.num_steps, warm_start_steps=0,
                    synthetic_fraction=0.0, total_timesteps=cli.iterations * cli.num_envs * cli.num_steps,
                    tensorboard=False, checkpoint_every=10**9)
        train(args)
        with open(Path(folder) / "progress.csv") as f:
            rows = list(csv.DictReader(f))
    for row in rows[1:]:  # the first iteration includes worker start-up
        print(json.dumps({k: row[k] for k in ("iteration", "steps_per_s", "sim_fraction")}))
    rate = sum(float(r["steps_per_s"]) for r in rows[1:]) / max(len(rows) - 1, 1)
    sim = sum(float(r["sim_fraction"]) for r in rows[1:]) / max(len(rows) - 1, 1)
    print(f"\n{cli.num_envs} workers: {rate:.0f} env steps/s including inference and updates; "
          f"{sim:.0%} of the time in env steps, {1 - sim:.0%} in the networks (inference and updates)")

"""TactileRecognize-v0 throughput, measured beside the paper's PyBullet loop in the same run.

Workloads (single process unless said):
  random-walk    the workload of pybullet_ref.py: tip starts 0.30 m above the centre, uniform random actions
  touch-seeking  an explorer that stays on the object (most moves touch)
  reset          env.reset() time
  2 workers      AsyncVectorEnv with 2 processes, random actions
Prints one JSON line per measurement and a summary with the ratio ours / PyBullet.

usage: python benchmarks/env_throughput.py [--object 025_mug] [--steps 20000] [--repeats 5] [--pybullet-ref PATH]
The object folder is $TANDEM3D_OBJECT_DIR; PATH defaults to $TANDEM3D_PYBULLET_REF.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def run_ours(object_id: str, steps: int, explorer_name: str, seed: int = 0) -> dict:
    import tandem3d_ms  # noqa: F401
    from tandem3d_ms.baselines.explorers import EXPLORERS
    from tandem3d_ms.env.wrappers import make_cpu_env

    env = make_cpu_env(object_ids=[object_id], max_episode_steps=10**9)
    explorer = EXPLORERS[explorer_name](seed=seed)
    obs, _ = env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, _, _, info = env.step(explorer.act(obs))
    seconds = time.perf_counter() - start
    env.close()
    return dict(sim="tandem3d_ms", workload=explorer_name, steps=steps, seconds=round(seconds, 3),
                steps_per_s=round(steps / seconds, 1), touches=int(info["count_blocked"]),
                touch_fraction=round(int(info["count_blocked"]) / steps, 3),
                physx_queries_per_step=round(int(info["count_physx_queries"]) / steps, 2))


def run_resets(count: int = 200) -> dict:
    import tandem3d_ms  # noqa: F401
    from tandem3d_ms.env.wrappers import make_cpu_env

    start = time.perf_counter()
    env = make_cpu_env()
    make_seconds = time.perf_counter() - start
    start = time.perf_counter()
    for seed in range(count):
        env.reset(seed=seed)
    seconds = time.perf_counter() - start
    env.close()
    return dict(sim="tandem3d_ms", workload="reset", resets=count, reset_ms=round(seconds / count * 1000, 3),
                make_s=round(make_seconds, 2))


def run_vector(workers: int, steps: int) -> dict:
    from tandem3d_ms.env.vector import make_vec_env

    envs = make_vec_env(workers, max_episode_steps=10**9)
    envs.reset(seed=list(range(workers)))
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps // workers):
        envs.step(rng.integers(12, size=workers))
    seconds = time.perf_counter() - start
    envs.close()
    total = steps // workers * workers
    return dict(sim="tandem3d_ms", workload=f"random-walk x{workers} workers", steps=total,
                steps_per_s=round(total / seconds, 1))


def run_pybullet(ref: Path, mesh: Path, steps: int) -> dict:
    out = subprocess.run([sys.executable, str(ref), str(mesh), "--steps", str(steps)], check=True,
                         capture_output=True, text=True).stdout
    return json.loads([line for line in out.splitlines() if line.startswith("{")][-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--object", default="025_mug")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--pybullet-ref", default=os.environ.get("TANDEM3D_PYBULLET_REF"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    object_dir = os.environ.get("TANDEM3D_OBJECT_DIR")
    rows, ratios = [], []
    if args.pybullet_ref and object_dir:
        # Alternate the two loops and take medians: this machine's speed drifts between runs.
        mesh = Path(object_dir) / args.object / "collision.obj"
        pairs = [(run_pybullet(Path(args.pybullet_ref), mesh, args.steps), run_ours(args.object, args.steps, "random"))
                 for _ in range(args.repeats)]
        ratios = [ours["steps_per_s"] / ref["steps_per_s"] for ref, ours in pairs]
        median = int(np.argsort(ratios)[len(ratios) // 2])
        rows += list(pairs[median])
    else:
        rows.append(run_ours(args.object, args.steps, "random"))
    rows.append(run_ours(args.object, args.steps, "touch-seeking"))
    rows.append(run_resets())
    rows.append(dict(sim="tandem3d_ms", workload="peak memory (this process)",
                     max_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)))
    rows.append(run_vector(1, args.steps))
    rows.append(run_vector(2, args.steps))
    for row in rows:
        print(json.dumps(row))
    if ratios:
        ours = next(r for r in rows if r.get("workload") == "random")
        print(f"\nrandom-walk on {args.object}: ours {ours['steps_per_s']:.0f} steps/s, PyBullet "
              f"{rows[0]['steps_per_s']:.0f} steps/s (median pair of {len(ratios)}), ratio ours / PyBullet = "
              f"{ours['steps_per_s'] / rows[0]['steps_per_s']:.2f} (all: {', '.join(f'{r:.2f}' for r in ratios)})")


if __name__ == "__main__":
    main()

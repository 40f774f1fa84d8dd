"""Soak test of TactileRecognize-v0: memory over a long run, and readings and finger against the exact surface.

1. Random walk, one process, a reset every 2,000 steps (10^6 steps by default): resident memory after the
   first 2,000 steps and at the end, and their ratio (flat means within 5 %).
2. Touch-seeking explorer (10^5 steps by default, noise-free, episodes of 2,000 steps over the objects):
   the distance of every true reading to the episode object's exact surface (trimesh), and the depth of the
   finger in the object: 64 points of its sensing surface at every resting pose, signed distance > 0 inside
   (0 when no point is inside), and the moves that touched the object and were blocked without a reading.

``--collision convex`` runs both on the objects' convex parts (CoACD, decomposed once and cached;
``tandem3d prepare-assets`` does it ahead of time); ``--random-steps 0`` skips the random walk.

Prints one JSON line per part.
usage: python benchmarks/soak.py [--random-steps 1000000] [--touch-steps 100000] [--episode 2000]
                                 [--collision mesh|convex]
(objects: $TANDEM3D_OBJECT_DIR, else the packaged meshes)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

CHUNK = 4096  # finger points per trimesh query


def resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def random_walk(steps: int, episode: int, collision: str = "mesh") -> dict:
    from tandem3d_ms.env.wrappers import make_cpu_env

    env = make_cpu_env(max_episode_steps=10**9, collision=collision)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    first = None
    for step in range(steps):
        if step % episode == 0:
            env.reset(seed=2**31 + step // episode)
        env.step(int(rng.integers(12)))
        if step + 1 == episode:
            first = resident_mb()
    end = resident_mb()
    env.close()
    return dict(part="random walk", collision=collision, steps=steps, reset_every=episode,
                rss_mb_after_first_episode=round(first, 1),
                rss_mb_end=round(end, 1), ratio=round(end / first, 4), seconds=round(time.perf_counter() - start, 1))


def touch_seeking(steps: int, episode: int, collision: str = "mesh") -> dict:
    from tandem3d_ms.agents.disco_finger import FINGER
    from tandem3d_ms.baselines.explorers import TouchSeekingExplorer
    from tandem3d_ms.env.wrappers import make_cpu_env

    env = make_cpu_env(noise="none", max_episode_steps=10**9, collision=collision)
    base = env.unwrapped
    finger_points, _ = FINGER.sample_sensing_surface(np.random.default_rng(0), 64)
    reading_errors, depths, blocked_without_reading = [], [], 0
    start = time.perf_counter()
    for index in range(steps // episode):
        explorer = TouchSeekingExplorer(seed=index)
        obs, info = env.reset(seed=2**31 + index)
        rests, readings = [], []
        for _ in range(episode):
            obs, _, _, _, info = env.step(explorer.act(obs))
            rests.append(base.finger_pos + finger_points @ base.finger_rot.T)
            blocked_without_reading += bool(info["blocked"] and info["touched_object"] and not obs["new_reading"])
            if obs["new_reading"]:  # the newest of the kept readings (oldest first)
                readings.append(np.asarray(info["true_readings"])[int(obs["num_readings"]) - 1, :3])
        query = base.surface_query()
        if readings:
            reading_errors.append(np.abs(query.signed_distance(base.object_frame(np.array(readings)))))
        local = base.object_frame(np.concatenate(rests))
        depth = np.full(len(local), -np.inf)  # the depth of points outside is not needed: -inf
        surface = base.object_assets[base.object_id].surface
        for first in range(0, len(local), CHUNK):  # trimesh's queries over 10^5 points at once take > 20 GB
            part = slice(first, first + CHUNK)
            inside = surface.contains(local[part])
            if inside.any():
                depth[part][inside] = query.signed_distance(local[part][inside])
        depths.append(depth.reshape(episode, -1).max(1))
        worst = 1e3 * max((float(e.max()) for e in reading_errors), default=0.0)
        print(f"touch-seeking: episode {index + 1}/{steps // episode} ({base.object_name}), {len(readings)} readings, "
              f"worst reading so far {worst:.2f} mm off, {resident_mb():.0f} MB, {time.perf_counter() - start:.0f} s",
              file=sys.stderr, flush=True)
    env.close()
    errors, depth = np.concatenate(reading_errors), np.concatenate(depths)
    return dict(part="touch-seeking", collision=collision, steps=steps // episode * episode, readings=len(errors),
                reading_error_mm_max=round(1e3 * float(errors.max()), 3),
                reading_error_mm_p99=round(1e3 * float(np.quantile(errors, 0.99)), 3),
                readings_over_3mm=int((errors > 3e-3).sum()),
                finger_depth_mm_max=round(1e3 * float(max(depth.max(), 0.0)), 3),
                poses_deeper_than_1mm=int((depth > 1e-3).sum()),
                blocked_touches_without_reading=blocked_without_reading, seconds=round(time.perf_counter() - start, 1))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--random-steps", type=int, default=10**6)
    parser.add_argument("--touch-steps", type=int, default=10**5)
    parser.add_argument("--episode", type=int, default=2000)
    parser.add_argument("--collision", default="mesh", help="mesh (the exact triangle mesh) or convex (CoACD parts)")
    args = parser.parse_args()
    for name in ("touch_steps", "episode"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)}; expected a positive number of steps")
    if args.random_steps < 0:
        parser.error(f"--random-steps={args.random_steps}; expected 0 (skip the random walk) or more steps")
    if args.collision not in ("mesh", "convex"):
        parser.error(f"--collision={args.collision!r}; expected 'mesh' or 'convex'")
    import tandem3d_ms  # noqa: F401  (registers the env)

    print(json.dumps(touch_seeking(args.touch_steps, args.episode, args.collision)), flush=True)
    if args.random_steps:
        print(json.dumps(random_walk(args.random_steps, args.episode, args.collision)), flush=True)

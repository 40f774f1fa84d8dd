"""The ``tandem3d`` command: ``tandem3d prepare-assets``, ``tandem3d demo``, ... (``tandem3d --help``)."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import tyro


@dataclass
class PrepareAssets:
    """Find the object meshes and decompose them with CoACD (once; later runs reuse the cache)."""

    object_dir: Optional[str] = None
    """folder of <id>/collision.obj meshes (default: $TANDEM3D_OBJECT_DIR, else ManiSkill's YCB assets)"""
    object_set: str = "ycb10"
    """object set defined in assets/objects/<name>.json"""


@dataclass
class Demo:
    """Run TactileRecognize-v0 with a scripted explorer: a summary table, a JSON, a video and a PNG."""

    episodes: int = 10
    """episodes in the summary"""
    steps: int = 200
    """steps per episode (the env itself truncates at 2,000)"""
    explorer: Literal["touch-seeking", "random"] = "touch-seeking"
    noise: Literal["none", "low", "high"] = "low"
    seed: int = 0
    out: Path = Path("results/demo")
    """output folder: summary.json, videos/*.mp4, readings_*.png"""
    video_steps: int = 150
    """steps of the recorded episode (0: no video)"""
    object_dir: Optional[str] = None
    object_set: str = "ycb10"


def prepare_assets(args: PrepareAssets) -> list:
    from tandem3d_ms.objects import load_object_set, resolve_objects

    start = time.perf_counter()
    assets = resolve_objects(load_object_set(args.object_set), args.object_dir)
    for asset in assets:
        print(f"  {asset.class_id:2d} {asset.name:22s} {len(asset.surface.faces):6d} triangles  "
              f"height {asset.height:.3f} m")
    print(f"assets ready in {time.perf_counter() - start:.1f} s")
    return assets


def _make_env(args: Demo, **kwargs):
    import gymnasium as gym

    import tandem3d_ms  # noqa: F401  (registers the env)
    from tandem3d_ms.objects import load_object_set

    env = gym.make("TactileRecognize-v0", object_ids=load_object_set(args.object_set), object_dir=args.object_dir,
                   noise=args.noise, **kwargs)
    return env


def demo(args: Demo) -> dict:
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
    from mani_skill.utils.wrappers.record import RecordEpisode

    from tandem3d_ms.explorers import EXPLORERS
    from tandem3d_ms.viz import save_readings_png

    prepare_assets(PrepareAssets(args.object_dir, args.object_set))
    args.out.mkdir(parents=True, exist_ok=True)
    env = CPUGymWrapper(_make_env(args))
    explorer = EXPLORERS[args.explorer](seed=args.seed)
    rows = []
    start = time.perf_counter()
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed + episode)
        explorer.reset()
        for _ in range(args.steps):
            obs, _, _, truncated, info = env.step(explorer.act(obs))
            if truncated:
                break
        rows.append(dict(episode=episode, object=info["object_name"], actions=int(info["count_steps"]),
                         readings=int(info["num_readings"]), fake_readings=int(info["count_fake_readings"]),
                         blocked=int(info["count_blocked"]), out_of_bounds=int(info["count_out_of_bounds"])))
    seconds = time.perf_counter() - start
    env.close()
    print(f"\n{args.explorer} explorer, noise={args.noise}, {args.episodes} episodes of {args.steps} steps "
          f"({sum(r['actions'] for r in rows) / seconds:.0f} steps/s)")
    print(f"{'ep':>3} {'object':22s} {'actions':>7} {'readings':>8} {'fake':>4} {'blocked':>7}")
    for r in rows:
        print(f"{r['episode']:3d} {r['object']:22s} {r['actions']:7d} {r['readings']:8d} {r['fake_readings']:4d} "
              f"{r['blocked']:7d}")
    summary = dict(explorer=args.explorer, noise=args.noise, seed=args.seed, steps=args.steps, episodes=rows,
                   readings_mean=float(np.mean([r["readings"] for r in rows])), seconds=seconds)
    if args.video_steps > 0:
        env = RecordEpisode(_make_env(args, render_mode="rgb_array"), str(args.out / "videos"),
                            save_trajectory=False, save_video=True, video_fps=20, max_steps_per_video=args.video_steps)
        env = CPUGymWrapper(env)
        obs, info = env.reset(seed=args.seed)
        explorer.reset()
        for _ in range(args.video_steps):
            obs, _, _, _, info = env.step(explorer.act(obs))
        base = env.unwrapped
        count = int(obs["num_readings"])
        png = save_readings_png(args.out / f"readings_{base.object_name}.png", obs["readings"][:count],
                                base.object_assets[base.object_id].surface, info["object_pose"],
                                title=f"{base.object_name}: {count} readings after {args.video_steps} steps")
        env.close()
        videos = sorted(str(p) for p in (args.out / "videos").glob("*.mp4"))
        summary.update(video=videos[-1] if videos else None, png=str(png))
        print(f"video: {summary['video']}\nreadings: {png}")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"summary: {args.out / 'summary.json'}")
    return summary


def main() -> None:
    commands = {
        "prepare-assets": (PrepareAssets, prepare_assets),
        "demo": (Demo, demo),
    }
    args = tyro.extras.subcommand_cli_from_dict({name: cls for name, (cls, _) in commands.items()},
                                                 prog="tandem3d")
    for _, (cls, run) in commands.items():
        if type(args) is cls:
            run(args)
            return


if __name__ == "__main__":  # CoACD starts processes: keep the entry point guarded
    main()

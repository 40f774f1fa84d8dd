"""The ``tandem3d`` command: ``prepare-assets``, ``demo``, ``train``, ``eval``, ``render``, ``export``, ``table``,
``noise-sweep`` (``tandem3d --help``)."""
from __future__ import annotations

import json
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import tyro

from tandem3d_ms.baselines.explorers import EXPLORERS
from tandem3d_ms.env.noise import CONTACT_SWEEP, LOCALIZATION_SWEEP
from tandem3d_ms.env.objects import atomic_path, atomic_write_bytes, load_object_set, resolve_objects
from tandem3d_ms.env.seeds import check_eval_seeds, check_training_seeds
from tandem3d_ms.env.vector import check_backend_flags
from tandem3d_ms.env.wrappers import FastCPUGymWrapper, FlatObservations
from tandem3d_ms.experiments.evaluate import evaluate, print_summary, write_json
from tandem3d_ms.experiments.methods import EpisodeRunner, JournalError, checkpoint_path, episode_spec
from tandem3d_ms.experiments.table import make_table, noise_sweep
from tandem3d_ms.experiments.viz import save_readings_png
from tandem3d_ms.learner.checkpoint import CheckpointError, export_weights, load_checkpoint
from tandem3d_ms.train.pipeline import Train, main as train
from tandem3d_ms.train.trajectories import record_trajectories, save_trajectories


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
    explorer: Literal["touch-seeking", "edge-follower", "random"] = "touch-seeking"
    noise: Literal["none", "low", "high"] = "low"
    seed: int = 0
    out: Path = Path("results/demo")
    """output folder: summary.json, videos/*.mp4, readings_*.png"""
    video_steps: int = 150
    """steps of the recorded episode (0: no video)"""
    object_dir: Optional[str] = None
    object_set: str = "ycb10"


def prepare_assets(args: PrepareAssets) -> list:
    start = time.perf_counter()
    assets = resolve_objects(load_object_set(args.object_set), args.object_dir)
    for asset in assets:
        print(f"  {asset.class_id:2d} {asset.name:22s} {len(asset.surface.faces):6d} triangles  "
              f"height {asset.height:.3f} m")
    print(f"assets ready in {time.perf_counter() - start:.1f} s")
    return assets


def _make_env(args: Demo, **kwargs):
    import gymnasium as gym

    env = gym.make("TactileRecognize-v0", object_ids=load_object_set(args.object_set), object_dir=args.object_dir,
                   noise=args.noise, **kwargs)
    return env


def demo(args: Demo) -> dict:
    from mani_skill.utils.wrappers.record import RecordEpisode

    prepare_assets(PrepareAssets(args.object_dir, args.object_set))
    args.out.mkdir(parents=True, exist_ok=True)
    env = FlatObservations(FastCPUGymWrapper(_make_env(args)))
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
        rows.append(dict(episode=episode, object=env.unwrapped.object_name, actions=int(info["count_steps"]),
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
        env = FlatObservations(FastCPUGymWrapper(env))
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
    atomic_write_bytes(args.out / "summary.json", json.dumps(summary, indent=2).encode())
    print(f"summary: {args.out / 'summary.json'}")
    return summary


@dataclass
class Eval:
    """Evaluate a checkpoint: the paper's Table I row, per-object accuracy and confusion matrix."""

    checkpoint: Optional[Path] = None
    """default: the shipped TANDEM3D checkpoint for --noise (low-noise for "none")"""
    noise: Literal["none", "low", "high"] = "low"
    episodes: int = 1000
    seed: int = 0
    json: Optional[Path] = None
    """write the summary here"""
    plots: Optional[Path] = None
    """write pictures into this folder: success within k actions and k readings, the discriminator's
    reliability, the confusion matrix"""
    num_envs: Optional[int] = None
    """worker processes (default: one per core)"""
    contact_prob: Optional[float] = None
    """override the preset's contact noise (probability per step)"""
    localization_mean: Optional[float] = None
    """override the preset's localisation noise (metres)"""
    greedy: Optional[bool] = None
    """the explorer's most likely move (True) or one sampled from its policy (False); default: what the
    checkpoint records (``tandem3d export --greedy``), else sampled"""
    recovery_after: Optional[int] = None
    """steps without a new reading after which the finger goes back up, over the centre and down to the
    object (``explorers.recovery_action``); 0: never; default: what the checkpoint records
    (``tandem3d export --recovery-after``), else never"""
    max_episode_steps: int = 2000
    object_dir: Optional[str] = None
    backend: Literal["process", "ray"] = "process"
    """where episodes run: worker processes here, or Ray tasks (pip install 'tandem3d-ms[ray]')"""
    address: Optional[str] = None
    """with --backend ray: a running Ray cluster to join ('auto', or ray://host:10001); default: a local Ray"""


@dataclass
class Render:
    """Videos of a checkpoint's episodes (readings as markers, prediction and confidence on the frame)
    and a PNG of each episode's readings and normals at termination."""

    checkpoint: Optional[Path] = None
    """default: the shipped TANDEM3D checkpoint for --noise (low-noise for "none")"""
    episodes: int = 2
    out: Path = Path("results/render")
    noise: Literal["none", "low", "high"] = "low"
    seed: int = 0
    max_steps: int = 300
    """frames per video at most"""
    object_dir: Optional[str] = None


def _noise_overrides(args) -> dict:
    """The --contact-prob / --localization-mean a command was given (the preset's values otherwise)."""
    return {k: v for k, v in (("contact_prob", args.contact_prob), ("localization_mean", args.localization_mean))
            if v is not None}


def _shipped(checkpoint: Path | None, noise: str) -> Path:
    """`checkpoint`, or the shipped TANDEM3D checkpoint for `noise`."""
    return checkpoint or checkpoint_path("tandem3d", noise if noise != "none" else "low")


def run_eval(args: Eval) -> dict:
    extra = _noise_overrides(args)
    summary = evaluate(_shipped(args.checkpoint, args.noise), noise=args.noise, episodes=args.episodes, seed=args.seed,
                       num_envs=args.num_envs, object_dir=args.object_dir, greedy=args.greedy,
                       recovery_after=args.recovery_after, max_episode_steps=args.max_episode_steps,
                       backend=args.backend, address=args.address, plots=args.plots, **extra)
    print_summary(summary)
    for path in summary.get("plots", []):
        print(f"wrote {path}")
    if args.json is not None:
        print(f"wrote {write_json(summary, args.json)}")
    return summary


def render(args: Render) -> list[Path]:
    import cv2
    import imageio.v3 as iio

    checkpoint = _shipped(args.checkpoint, args.noise)
    data = load_checkpoint(checkpoint, require=("explorer", "discriminator"))
    # The evaluation's episode runner, in this process: episode i is the one `tandem3d eval` runs with the
    # same seed (the env and the explorer seeded with seed + i).
    runner = EpisodeRunner(episode_spec("tandem3d", checkpoint, data, noise=args.noise, object_dir=args.object_dir,
                                        render_mode="rgb_array", max_episode_steps=2000))
    env, base = runner.env, runner.env.unwrapped
    args.out.mkdir(parents=True, exist_ok=True)
    written = []
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed + episode)
        act = runner.explorer(args.seed + episode)
        def frame(step: int, verdict: str = "") -> np.ndarray:
            """The rendered scene with the truth, the current guess and the step written on it."""
            image = np.ascontiguousarray(env.render())
            guess = base.object_names[info["prediction"]]
            for line, text in enumerate([f"true: {base.object_name}",
                                         f"prediction: {guess} ({info['confidence']:.2f}){verdict}",
                                         f"step {step}, readings {int(obs['num_readings'])}"]):
                cv2.putText(image, text, (8, 22 + 22 * line), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (20, 20, 20), 2)
                cv2.putText(image, text, (8, 22 + 22 * line), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1)
            return image

        frames, ended = [], False
        for step in range(args.max_steps):
            frames.append(frame(step))
            obs, _, terminated, truncated, info = env.step(act(obs))
            ended = terminated or truncated  # not cut short by --max-steps
            if ended:
                break
        frames.append(frame(int(info["count_steps"]), (", correct" if info["success"] else ", wrong") if ended else ""))
        name = f"episode_{episode:03d}_{base.object_name}"
        video = args.out / f"{name}.mp4"
        with atomic_path(video) as tmp:
            iio.imwrite(tmp, np.stack(frames), fps=10)
        count = min(int(obs["num_readings"]), obs["readings"].shape[0])
        verdict = "correct" if info.get("success") else "wrong"
        png = save_readings_png(args.out / f"{name}.png", obs["readings"][:count], base.object_assets[base.object_id].surface,
                                info["object_pose"], title=f"{base.object_name}: predicted {base.object_names[info['prediction']]} "
                                f"({info['confidence']:.2f}, {verdict}), {count} readings")
        written += [video, png]
        print(f"{video}  {png}")
    env.close()
    return written


@dataclass
class Export:
    """Strip a training checkpoint to what evaluation needs (networks and the run's record)."""

    source: tyro.conf.Positional[Path]
    """a checkpoint (e.g. runs/low/export.pt)"""
    target: tyro.conf.Positional[Path]
    """where to write the weights-only checkpoint"""
    discriminator_only: bool = False
    """drop the explorer (for the baselines whose explorer is scripted)"""
    greedy: Optional[bool] = None
    """record how evaluation picks the explorer's moves: its most likely move (True) or one sampled from its
    policy (False); default: keep the source's"""
    recovery_after: Optional[int] = None
    """record after how many steps without a new reading evaluation sends the finger back to the object
    (``explorers.recovery_action``); 0: never; default: keep the source's"""
    recovery_unstick: Optional[bool] = None
    """record that the recovery also backs off after a move that touched at once and steps away from the object
    on its way up (``explorers.recovery_action``); default: keep the source's"""
    recovery_new_point: Optional[bool] = None
    """record that the recovery counts its steps from the newest new point (a reading 1 cm from every earlier
    one) rather than the newest reading (``explorers.recovery_action``); default: keep the source's"""


def export(args: Export) -> Path:
    path = export_weights(args.source, args.target, discriminator_only=args.discriminator_only, greedy=args.greedy,
                          recovery_after=args.recovery_after, recovery_unstick=args.recovery_unstick,
                          recovery_new_point=args.recovery_new_point)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    return path


@dataclass
class Trajectories:
    """Record a checkpoint's explorer, moving as evaluation moves it, in episodes no discriminator ends
    (``tandem3d_ms.train.trajectories``), to study or score discriminators on (the trainer records its own)."""

    out: Path = Path("runs/trajectories.pt")
    checkpoint: Optional[Path] = None
    """default: the shipped TANDEM3D checkpoint of --noise"""
    noise: Literal["none", "low", "high"] = "low"
    episodes: int = 2500
    steps: int = 100
    """moves per trajectory"""
    seed: int = 3 * 2**30
    """episode i has seed seed + i: training seeds, in [2^31, 2^32) (evaluation's are below 2^31)"""
    held_out_episodes: int = 400
    """trajectories kept apart, to score a discriminator as the stopper on (0: none)"""
    held_out_steps: int = 200
    held_out_seed: Optional[int] = None
    """default: right after the training trajectories' seeds"""
    num_envs: Optional[int] = None
    """worker processes (default: one per core)"""
    contact_prob: Optional[float] = None
    localization_mean: Optional[float] = None
    object_dir: Optional[str] = None


def record(args: Trajectories) -> Path:
    import os
    import sys

    held_out_seed = args.seed + args.episodes if args.held_out_seed is None else args.held_out_seed
    try:
        check_training_seeds("seed", args.seed, args.episodes)
        check_training_seeds("held-out-seed", held_out_seed, args.held_out_episodes)
    except ValueError as error:
        print(f"tandem3d trajectories: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    checkpoint = _shipped(args.checkpoint, args.noise)
    workers = args.num_envs or os.cpu_count() or 1
    extra = _noise_overrides(args)
    trajectories = record_trajectories(checkpoint, args.episodes, args.steps, args.seed, workers, args.noise,
                                       progress=True, object_dir=args.object_dir, **extra)
    held_out = record_trajectories(checkpoint, args.held_out_episodes, args.held_out_steps, held_out_seed, workers,
                                   args.noise, progress=True, object_dir=args.object_dir,
                                   **extra) if args.held_out_episodes > 0 else []
    path = save_trajectories(args.out, trajectories, held_out)
    print(f"wrote {path}: {len(trajectories)} trajectories of {args.steps} steps from seed {args.seed}, "
          f"{len(held_out)} held out of {args.held_out_steps} steps from seed {held_out_seed}")
    return path


MethodName = Literal["random-walk", "not-go-back", "info-gain", "edge-follower", "edge-icp", "ppo-icp", "all-in-one",
                     "tandem3d"]


@dataclass
class Table:
    """The paper's Table I: every method under both noise conditions, resumable cell by cell; writes
    <out>/table1.md and <out>/table1.json."""

    episodes: int = 1000
    methods: tuple[MethodName, ...] = typing.get_args(MethodName)
    """methods to evaluate (names of ``tandem3d_ms.experiments.methods.METHODS``)"""
    noises: tuple[Literal["low", "high"], ...] = ("low", "high")
    seed: int = 0
    out: Path = Path("results")
    """where cells, table and plots go (the committed ones are in docs/results: pass --out docs/results to add to them)"""
    num_envs: Optional[int] = None
    """worker processes (default: one per core)"""
    checkpoint_dir: Optional[Path] = None
    """where <method>_<noise>.pt are (default: the shipped assets/checkpoints)"""
    max_episode_steps: int = 2000
    object_dir: Optional[str] = None
    backend: Literal["process", "ray"] = "process"
    """where episodes run: worker processes here, or Ray tasks (pip install 'tandem3d-ms[ray]')"""
    address: Optional[str] = None
    """with --backend ray: a running Ray cluster to join ('auto', or ray://host:10001); default: a local Ray"""
    initial_contact: bool = False
    """random-walk, not-go-back and info-gain first go down at the centre to their first reading, as the
    paper's setup makes initial contact (their cells are then other cells: the spec says so)"""


@dataclass
class NoiseSweep:
    """The paper's Fig. 4: TANDEM3D and Edge-follower trained under low noise, tested with contact noise up
    to 2.4 % and localisation noise up to 10 mm; writes <out>/noise_sweep.png and .json (resumable)."""

    episodes: int = 200
    seed: int = 0
    out: Path = Path("results")
    """where cells, table and plots go (the committed ones are in docs/results: pass --out docs/results to add to them)"""
    contact: tuple[float, ...] = CONTACT_SWEEP
    """contact noise levels (probability per step; localisation noise stays at the low preset's)"""
    localization: tuple[float, ...] = LOCALIZATION_SWEEP
    """localisation noise levels (metres; contact noise stays at the low preset's)"""
    num_envs: Optional[int] = None
    checkpoint_dir: Optional[Path] = None
    max_episode_steps: int = 2000
    object_dir: Optional[str] = None
    backend: Literal["process", "ray"] = "process"
    """where episodes run: worker processes here, or Ray tasks (pip install 'tandem3d-ms[ray]')"""
    address: Optional[str] = None
    """with --backend ray: a running Ray cluster to join ('auto', or ray://host:10001); default: a local Ray"""


def table(args: Table) -> dict:
    return make_table(list(args.methods), list(args.noises), args.episodes, args.seed, args.out,
                      num_envs=args.num_envs, checkpoint_dir=args.checkpoint_dir,
                      max_episode_steps=args.max_episode_steps, object_dir=args.object_dir, backend=args.backend,
                      address=args.address, initial_contact=args.initial_contact)


def run_noise_sweep(args: NoiseSweep) -> dict:
    return noise_sweep(args.episodes, args.seed, out=args.out, contact=args.contact, localization=args.localization,
                       num_envs=args.num_envs,
                       checkpoint_dir=args.checkpoint_dir, max_episode_steps=args.max_episode_steps,
                       object_dir=args.object_dir, backend=args.backend, address=args.address)


def main() -> None:
    import sys

    if len(sys.argv) > 1 and sys.argv[1] == "train":  # --recipe picks the defaults the other flags override
        train(sys.argv[2:])
        return
    commands = {
        "prepare-assets": (PrepareAssets, prepare_assets),
        "demo": (Demo, demo),
        "train": (Train, train),
        "eval": (Eval, run_eval),
        "render": (Render, render),
        "export": (Export, export),
        "trajectories": (Trajectories, record),
        "table": (Table, table),
        "noise-sweep": (NoiseSweep, run_noise_sweep),
    }
    args = tyro.extras.subcommand_cli_from_dict({name: cls for name, (cls, _) in commands.items()},
                                                 prog="tandem3d")
    if isinstance(args, (Eval, Render, Table, NoiseSweep)):  # evaluation plays seeds of its own half only

        try:
            check_eval_seeds(args.seed, args.episodes)
        except ValueError as error:
            print(f"tandem3d: {error}", file=sys.stderr)
            raise SystemExit(2) from None
    if hasattr(args, "backend"):
        try:
            check_backend_flags(args.backend, args.address)
        except ValueError as error:
            print(f"tandem3d: {error}", file=sys.stderr)
            raise SystemExit(2) from None

    for _, (cls, run) in commands.items():
        if type(args) is cls:
            try:
                run(args)
            except (CheckpointError, JournalError) as error:  # a bad file: one line, not a traceback
                print(f"tandem3d: {error}", file=sys.stderr)
                raise SystemExit(2) from None
            return


if __name__ == "__main__":  # CoACD starts processes: keep the entry point guarded
    main()

"""Evaluate an explorer + discriminator checkpoint: the paper's Table I row, per-object accuracy, confusion.

Episodes run in worker processes (one per core by default); env i is reset with seed ``seed + i`` and
later episodes take their seeds from the env's own seeded generator, so a (seed, num_envs) pair always
gives the same episodes.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from tandem3d_ms.checkpoint import load_checkpoint, load_state
from tandem3d_ms.models import Discriminator, Explorer
from tandem3d_ms.objects import YCB10
from tandem3d_ms.recognition import DEFAULT_THRESHOLD, MAX_POINTS, explorer_batch, make_recognition_envs


def load_agent(checkpoint: str | Path) -> tuple[Explorer, Discriminator, dict]:
    data = load_checkpoint(checkpoint, require=("explorer", "discriminator"))
    explorer, discriminator = Explorer(), Discriminator()
    load_state(explorer, data["explorer"], "explorer", checkpoint)
    load_state(discriminator, data["discriminator"], "discriminator", checkpoint)
    return explorer.eval(), discriminator.eval(), data


def summarise(episodes: list[dict], object_names=YCB10) -> dict:
    k = len(object_names)
    actions = np.array([e["actions"] for e in episodes], dtype=float)
    points = np.array([e["points"] for e in episodes], dtype=float)
    confusion = np.zeros((k, k), dtype=int)
    for e in episodes:
        confusion[e["object_id"], e["prediction"]] += 1
    per_object = {name: {"episodes": int(confusion[i].sum()),
                         "accuracy": float(confusion[i, i] / confusion[i].sum()) if confusion[i].sum() else None}
                  for i, name in enumerate(object_names)}
    return dict(episodes=len(episodes), success_rate=float(np.mean([e["success"] for e in episodes])),
                actions_mean=float(actions.mean()), actions_std=float(actions.std()),
                points_mean=float(points.mean()), points_std=float(points.std()),
                terminated_by_confidence=float(np.mean([e["terminated"] for e in episodes])),
                per_object=per_object, confusion=confusion.tolist(), objects=list(object_names))


def evaluate(checkpoint: str | Path, noise: str = "low", episodes: int = 1000, seed: int = 0,
             num_envs: int | None = None, threshold: float | None = None, object_dir: str | None = None,
             max_episode_steps: int = 2000, greedy: bool = False, progress: bool = True, **noise_kwargs) -> dict:
    explorer, discriminator, data = load_agent(checkpoint)
    threshold = float(data.get("threshold", DEFAULT_THRESHOLD)) if threshold is None else threshold
    max_points = int(data.get("max_points", MAX_POINTS))
    num_envs = num_envs or max(1, min(os.cpu_count() or 1, episodes))
    state = discriminator.state_dict()
    envs = make_recognition_envs(num_envs, threshold, max_points, noise=noise, object_dir=object_dir,
                                 max_episode_steps=max_episode_steps, **noise_kwargs)
    envs.call("set_discriminator_state", state)
    generator = torch.Generator().manual_seed(seed)
    obs, _ = envs.reset(seed=[seed + i for i in range(num_envs)])
    results: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, unit="episode", dynamic_ncols=True)
    while len(results) < episodes:
        points, mask = explorer_batch(obs, max_points)
        with torch.no_grad():
            logits, _ = explorer(points, mask)
        action = logits.argmax(-1) if greedy else torch.distributions.Categorical(logits=logits).sample()
        obs, _, terminated, truncated, info = envs.step(action.numpy())
        for i in np.flatnonzero(np.logical_or(terminated, truncated)):
            final = info["final_info"]
            results.append(dict(object_id=int(final["object_id"][i]), prediction=int(final["prediction"][i]),
                                success=bool(final["success"][i]), terminated=bool(terminated[i]),
                                actions=int(final["count_steps"][i]), points=int(final["num_readings"][i])))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{np.mean([r['success'] for r in results]):.3f}")
    if bar is not None:
        bar.close()
    envs.close()
    summary = summarise(results[:episodes])
    summary.update(checkpoint=str(checkpoint), noise=noise, seed=seed, num_envs=num_envs, threshold=threshold,
                   greedy=greedy, **{k: float(v) for k, v in noise_kwargs.items()})
    return summary


def table_row(summary: dict) -> str:
    return (f"#actions {summary['actions_mean']:.2f} +- {summary['actions_std']:.2f} | "
            f"#points {summary['points_mean']:.3f} +- {summary['points_std']:.3f} | "
            f"success rate {summary['success_rate']:.3f} ({summary['episodes']} episodes, noise {summary['noise']})")


def print_summary(summary: dict) -> None:
    print(table_row(summary))
    print(f"{'object':22s} {'episodes':>8} {'accuracy':>8}")
    for name, row in summary["per_object"].items():
        accuracy = "-" if row["accuracy"] is None else f"{row['accuracy']:.3f}"
        print(f"{name:22s} {row['episodes']:8d} {accuracy:>8}")
    print("confusion (rows: object, columns: prediction)")
    for name, row in zip(summary["objects"], summary["confusion"]):
        print(f"{name[:12]:12s} " + " ".join(f"{c:4d}" for c in row))


def write_json(summary: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2))
    return path

"""Evaluate an explorer + discriminator checkpoint: the paper's Table I row, per-object accuracy, confusion.

Episodes run in worker processes (one per core by default); episode i is reset with seed ``seed + i``
and its explorer's randomness is seeded with it too, so a seed gives the same episodes with any number of
workers.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tandem3d_ms.checkpoint import CheckpointError, load_checkpoint, load_state
from tandem3d_ms.models import NUM_OBJECTS, Discriminator, Explorer
from tandem3d_ms.objects import YCB10, atomic_write_bytes


def load_agent(checkpoint: str | Path, all_in_one: bool = False) -> tuple[Explorer, Discriminator | None, dict]:
    """A checkpoint's explorer and discriminator (an all-in-one checkpoint has no discriminator: None)."""
    data = load_checkpoint(checkpoint, require=("explorer",) if all_in_one else ("explorer", "discriminator"))
    num_actions = int(data.get("num_actions", 12))
    if all_in_one and num_actions <= 12:
        raise CheckpointError(f"{checkpoint}: an explorer with {num_actions} actions; expected an all-in-one "
                              "checkpoint (12 moves plus one guess per object)")
    if not all_in_one and num_actions != 12:
        raise CheckpointError(f"{checkpoint} holds an all-in-one explorer ({num_actions} actions: 12 moves plus one "
                              "guess per object); expected a TANDEM3D checkpoint (12 moves and a discriminator); "
                              "evaluate it with `tandem3d table --methods all-in-one`")
    explorer = Explorer(num_actions=num_actions, recency=bool(data.get("explorer_recency", False)),
                        counters=bool(data.get("explorer_counters", False)))
    load_state(explorer, data["explorer"], "explorer", checkpoint)
    discriminator = None if all_in_one else discriminator_of(data, checkpoint)
    return explorer.eval(), discriminator, data


def discriminator_of(data: dict, checkpoint: str | Path) -> Discriminator:
    """The discriminator in a loaded checkpoint's dict (`checkpoint` names the file in errors)."""
    discriminator = Discriminator(num_objects=len(data.get("object_ids") or ()) or NUM_OBJECTS)
    load_state(discriminator, data["discriminator"], "discriminator", checkpoint)
    return discriminator.eval()


def summarise(episodes: list[dict], object_names=YCB10) -> dict:
    k = len(object_names)
    actions = np.array([e["actions"] for e in episodes], dtype=float)
    points = np.array([e["points"] for e in episodes], dtype=float)
    confusion = np.zeros((k, k), dtype=int)
    for e in episodes:
        if e["prediction"] >= 0:  # an all-in-one episode that never guessed has none
            confusion[e["object_id"], e["prediction"]] += 1
    counts = np.bincount([e["object_id"] for e in episodes], minlength=k)
    per_object = {name: {"episodes": int(counts[i]),
                         "accuracy": float(confusion[i, i] / counts[i]) if counts[i] else None}
                  for i, name in enumerate(object_names)}
    return dict(episodes=len(episodes), success_rate=float(np.mean([e["success"] for e in episodes])),
                actions_mean=float(actions.mean()), actions_std=float(actions.std()),
                points_mean=float(points.mean()), points_std=float(points.std()),
                terminated_by_confidence=float(np.mean([e["terminated"] for e in episodes])),
                per_object=per_object, confusion=confusion.tolist(), objects=list(object_names))


def evaluate(checkpoint: str | Path, noise: str = "low", episodes: int = 1000, seed: int = 0,
             num_envs: int | None = None, threshold: float | None = None, object_dir: str | None = None,
             max_episode_steps: int = 2000, greedy: bool | None = None, recovery_after: int | None = None,
             progress: bool = True, backend: str = "process", address: str | None = None,
             plots: str | Path | None = None, **noise_kwargs) -> dict:
    """A TANDEM3D checkpoint (explorer + discriminator) over `episodes` recognition episodes; with `plots`,
    ``viz.save_eval_plots`` writes its pictures into that folder."""
    from tandem3d_ms.methods import evaluate_method

    return evaluate_method("tandem3d", noise, episodes, seed, num_envs, checkpoint=checkpoint, threshold=threshold,
                           object_dir=object_dir, max_episode_steps=max_episode_steps, greedy=greedy,
                           recovery_after=recovery_after, progress=progress, backend=backend, address=address,
                           plots=plots, **noise_kwargs)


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
    """Atomically: a reader never sees a half-written file."""
    path = Path(path)
    atomic_write_bytes(path, json.dumps(summary, indent=2).encode())
    return path

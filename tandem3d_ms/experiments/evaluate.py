"""Evaluate an explorer + discriminator checkpoint: the paper's Table I row, per-object accuracy, confusion.

Episodes run in worker processes (one per core by default); episode i is reset with seed ``seed + i``
and its explorer's randomness is seeded with it too, so a seed gives the same episodes with any number of
workers.
"""
from __future__ import annotations

import json
from pathlib import Path

from tandem3d_ms.env.objects import atomic_write_bytes
from tandem3d_ms.experiments.methods import evaluate_method


def evaluate(checkpoint: str | Path, noise: str = "low", episodes: int = 1000, seed: int = 0,
             num_envs: int | None = None, threshold: float | None = None, object_dir: str | None = None,
             max_episode_steps: int = 2000, greedy: bool | None = None, recovery_after: int | None = None,
             progress: bool = True, backend: str = "process", address: str | None = None,
             plots: str | Path | None = None, **noise_kwargs) -> dict:
    """A TANDEM3D checkpoint (explorer + discriminator) over `episodes` recognition episodes; with `plots`,
    ``viz.save_eval_plots`` writes its pictures into that folder."""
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

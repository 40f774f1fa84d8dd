"""Success rate of a training run against env steps and against wall time, from its progress.csv.

usage: python benchmarks/training_curves.py RUN_DIR [RUN_DIR ...] --out docs/results/training_curves.png
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read(run: Path) -> dict[str, np.ndarray]:
    with open(run / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    columns = {}
    for key in ("global_step", "wall_time", "success_rate", "episode_length", "disc_accuracy"):
        columns[key] = np.array([float(r[key]) if r.get(key) not in (None, "", "nan") else np.nan for r in rows])
    return columns


def smooth(values: np.ndarray, window: int = 10) -> np.ndarray:
    out = np.full_like(values, np.nan)
    for i in range(len(values)):
        chunk = values[max(0, i - window + 1):i + 1]
        chunk = chunk[np.isfinite(chunk)]
        out[i] = chunk.mean() if len(chunk) else np.nan
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/results/training_curves.png"))
    parser.add_argument("--window", type=int, default=10, help="iterations in the moving average")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4), dpi=110)
    for run in args.runs:
        c = read(run)
        label = run.name
        axes[0].plot(c["global_step"], smooth(c["success_rate"], args.window), label=label)
        axes[1].plot(c["wall_time"] / 3600, smooth(c["success_rate"], args.window), label=label)
        axes[2].plot(c["global_step"], smooth(c["disc_accuracy"], args.window), label=label)
    for ax, xlabel, ylabel in zip(axes, ["env steps", "wall time [h]", "env steps"],
                                  ["training success rate", "training success rate", "discriminator batch accuracy"]):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Success rate of a training run against env steps and against wall time, from its progress.csv; with
--ppo, the PPO phase's curves against env steps: training success and episode length, validation success
and #actions, entropy, approx_kl and KL to the start policy, explained variance, share of rotation moves.

usage: python benchmarks/training_curves.py RUN_DIR [RUN_DIR ...] --out docs/results/training_curves.png [--ppo]
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


PPO_PANELS = [("success_rate", "training success rate"), ("episode_length", "training episode length"),
              ("val_success_rate", "validation success rate"), ("val_actions_mean", "validation #actions"),
              ("entropy", "policy entropy [nats]"), ("approx_kl", "approx_kl per update"),
              ("kl_to_start", "KL(start policy || policy)"), ("explained_variance", "explained variance"),
              ("rotation_share", "share of rotation moves")]


def read(run: Path, phase: str | None = None) -> dict[str, np.ndarray]:
    with open(run / "progress.csv") as f:
        rows = [r for r in csv.DictReader(f) if phase is None or r["phase"] == phase]
    columns = {}
    keys = ["global_step", "wall_time", "success_rate", "episode_length", "disc_accuracy"]
    keys += [k for k, _ in PPO_PANELS if k not in keys and rows and k in rows[0]]
    for key in keys:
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
    parser.add_argument("--ppo", action="store_true", help="the PPO phase's curves")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if args.ppo:
        fig, axes = plt.subplots(3, 3, figsize=(15, 11), dpi=100)
        for run in args.runs:
            c = read(run, "ppo")
            steps = c["global_step"] - c["global_step"][0] if len(c["global_step"]) else c["global_step"]
            for ax, (key, title) in zip(axes.flat, PPO_PANELS):
                values = c[key]
                shown = np.isfinite(values)
                window = 1 if key.startswith("val_") else args.window
                ax.plot(steps[shown], smooth(values[shown], window), marker="o" if window == 1 else None,
                        label=run.name)
                ax.set_title(title)
                ax.set_xlabel("PPO env steps")
                ax.grid(alpha=0.3)
        axes.flat[0].legend()
        fig.tight_layout()
        args.out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.out)
        print(f"wrote {args.out}")
        return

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

"""Evaluation throughput against the number of workers, for both backends, and the full Table I projected.

Runs the same episodes (seeds from --seed) with 1 and 2 workers (``--workers``) on the process backend and
on Ray (local, ``ray.init(num_cpus=N)``), prints steady-state env steps/s and episodes/s (``measure``), the
time to the first finished episode and the parallel efficiency (rate at N workers / (N x rate at 1)), then projects the 1,000-episode Table I's wall time on --cores cores
from the per-episode costs its cells measured (``docs/results/table1_cells/*.json``: wall time x workers /
episodes) and the measured efficiency.
usage: python benchmarks/scaling.py [--episodes 30] [--workers 1 2] [--cores 16] [--backends process ray]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from tandem3d_ms.experiments.methods import method_spec, run_episodes

CELLS = Path(__file__).resolve().parents[1] / "docs" / "results" / "table1_cells"


def measure(backend: str, workers: int, episodes: int, seed: int, method: str) -> dict:
    """Steady-state rates from the journal's completion times: the steps and episodes finished after the
    first one, over the time from the first completion to the last, so that starting workers and building
    their envs (`startup_s`: until the first episode is done) does not count as episode time."""
    spec, _ = method_spec(method, "low")
    with tempfile.TemporaryDirectory() as folder:
        journal = Path(folder) / "episodes.jsonl"
        run_episodes(spec, episodes, seed, workers, progress=False, backend=backend, journal=journal)
        entries = sorted((json.loads(line) for line in journal.read_text().splitlines()), key=lambda e: e["elapsed_s"])
    span = entries[-1]["elapsed_s"] - entries[0]["elapsed_s"]
    steps = sum(e["episode"]["actions"] for e in entries[1:])
    return dict(backend=backend, workers=workers, steps_per_s=steps / span, episodes_per_s=(len(entries) - 1) / span,
                startup_s=entries[0]["elapsed_s"])


def projected_table_hours(cores: int, efficiency: float) -> tuple[float, float]:
    """(core-hours of the whole table, wall hours on `cores` cores at `efficiency`) from the cells' costs."""
    core_s = 0.0
    for cell in sorted(CELLS.glob("*_*.json")):
        data = json.loads(cell.read_text())
        if "." in cell.stem or "wall_s" not in data:  # cells moved aside
            continue
        core_s += data["wall_s"] * data.get("num_envs", 1) / data["episodes"] * 1000
    return core_s / 3600, core_s / 3600 / (cores * efficiency)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", default=["process", "ray"])
    parser.add_argument("--method", default="tandem3d")
    parser.add_argument("--seed", type=int, default=1_000_000)
    parser.add_argument("--cores", type=int, default=16)
    cli = parser.parse_args()
    rows = []
    for backend in cli.backends:
        for workers in cli.workers:
            if backend == "ray":
                import ray

                ray.shutdown()  # a fresh local Ray with this many CPUs
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            rows.append(measure(backend, workers, cli.episodes, cli.seed, cli.method))
    print(f"{cli.method}, low noise, {cli.episodes} episodes from seed {cli.seed} (the same episodes in every row)")
    print(f"{'backend':8s} {'workers':>7s} {'steps/s':>9s} {'episodes/s':>10s} {'efficiency':>10s} {'startup':>8s}")
    efficiencies = []
    for row in rows:
        one = next(r for r in rows if r["backend"] == row["backend"] and r["workers"] == min(cli.workers))
        efficiency = row["steps_per_s"] / (row["workers"] / one["workers"] * one["steps_per_s"])
        if row["workers"] > min(cli.workers):
            efficiencies.append(efficiency)
        print(f"{row['backend']:8s} {row['workers']:7d} {row['steps_per_s']:9.1f} {row['episodes_per_s']:10.3f} "
              f"{efficiency:10.2f} {row['startup_s']:7.1f}s")
    efficiency = min(efficiencies) if efficiencies else 1.0
    core_hours, hours = projected_table_hours(cli.cores, efficiency)
    print(f"Table I (16 cells x 1,000 episodes): {core_hours:.1f} core-hours from the cells' measured costs; "
          f"on {cli.cores} cores at efficiency {efficiency:.2f}: {hours:.2f} h")

"""Two TANDEM3D checkpoints on the same episodes: success rate and mean #actions of each, and the paired
difference with 95 % bootstrap intervals (episodes resampled together, so both sides see the same draws).

usage: python benchmarks/compare_checkpoints.py A.pt B.pt --noise low --episodes 1000 --seed 1000000 \\
         [--localization-mean 0.01] [--contact-prob 0.024] [--journal-dir DIR] [--json OUT]
With --journal-dir an interrupted comparison continues where it stopped (one journal per checkpoint).

--validation FIRST plays validation episodes FIRST .. FIRST + episodes - 1 of run seed --run-seed instead
(training seeds, ``tandem3d_ms.env.seeds``): the comparison that chooses what to ship, which must never
look at the evaluation seeds that Table I and ``tandem3d eval`` report.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tandem3d_ms.env.seeds import check_episodes, check_eval_seeds, training_seeds
from tandem3d_ms.experiments.methods import method_spec, run_episodes


def bootstrap(values: np.ndarray, rng: np.random.Generator, draws: int = 10_000) -> tuple[float, float]:
    """95 % interval of the mean of `values` (episodes resampled with replacement)."""
    index = rng.integers(len(values), size=(draws, len(values)))
    means = values[index].mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def first_seed(episodes: int, seed: int, validation: int | None, run_seed: int) -> int:
    """The first episode seed: evaluation seed `seed`, or with `validation` that episode of run seed
    `run_seed`'s validation block; bad values are refused before any episode runs."""
    if validation is None:
        check_eval_seeds(seed, episodes)
        return seed
    check_episodes(episodes)
    return training_seeds("validation", run_seed, episodes, first=validation).start


def main() -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("checkpoints", nargs=2, type=Path)
    parser.add_argument("--noise", default="low", choices=["none", "low", "high"])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1_000_000)
    parser.add_argument("--validation", type=int, metavar="FIRST",
                        help="play validation episodes FIRST.. of --run-seed (training seeds) instead of --seed")
    parser.add_argument("--run-seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=2)
    parser.add_argument("--contact-prob", type=float)
    parser.add_argument("--localization-mean", type=float)
    parser.add_argument("--journal-dir", type=Path)
    parser.add_argument("--json", type=Path)
    cli = parser.parse_args()
    try:
        seed = first_seed(cli.episodes, cli.seed, cli.validation, cli.run_seed)
    except ValueError as error:
        parser.error(str(error))
    noise = {k: v for k, v in (("contact_prob", cli.contact_prob), ("localization_mean", cli.localization_mean))
             if v is not None}
    results = {}
    for path in cli.checkpoints:
        spec, _ = method_spec("tandem3d", cli.noise, checkpoint=path, **noise)
        journal = None
        if cli.journal_dir is not None:
            cli.journal_dir.mkdir(parents=True, exist_ok=True)
            journal = cli.journal_dir / f"{path.parent.name}_{path.stem}.episodes.jsonl"
        episodes, wall = run_episodes(spec, cli.episodes, seed, cli.num_envs, journal=journal)
        results[str(path)] = dict(episodes=episodes, wall_s=wall)
    rng = np.random.default_rng(0)
    a, b = (results[str(p)]["episodes"] for p in cli.checkpoints)
    assert [e["seed"] for e in a] == [e["seed"] for e in b]
    out = dict(noise=cli.noise, seed=seed, episodes=cli.episodes, **noise, checkpoints={})
    if cli.validation is not None:
        out.update(validation=cli.validation, run_seed=cli.run_seed)
    for path, episodes in zip(cli.checkpoints, (a, b)):
        success = np.array([e["success"] for e in episodes], float)
        actions = np.array([e["actions"] for e in episodes], float)
        out["checkpoints"][str(path)] = dict(success_rate=success.mean(), success_ci=bootstrap(success, rng),
                                             actions_mean=actions.mean(), actions_ci=bootstrap(actions, rng),
                                             points_mean=float(np.mean([e["points"] for e in episodes])),
                                             wall_s=round(results[str(path)]["wall_s"], 1))
    d_success = np.array([y["success"] - x["success"] for x, y in zip(a, b)], float)
    d_actions = np.array([y["actions"] - x["actions"] for x, y in zip(a, b)], float)
    out["b_minus_a"] = dict(success=d_success.mean(), success_ci=bootstrap(d_success, rng),
                            actions=d_actions.mean(), actions_ci=bootstrap(d_actions, rng),
                            actions_relative=d_actions.mean() / np.mean([x["actions"] for x in a]))
    for path, row in out["checkpoints"].items():
        print(f"{path}: success {row['success_rate']:.3f} [{row['success_ci'][0]:.3f}, {row['success_ci'][1]:.3f}], "
              f"#actions {row['actions_mean']:.1f} [{row['actions_ci'][0]:.1f}, {row['actions_ci'][1]:.1f}], "
              f"#points {row['points_mean']:.2f}")
    diff = out["b_minus_a"]
    print(f"B - A: success {diff['success']:+.3f} [{diff['success_ci'][0]:+.3f}, {diff['success_ci'][1]:+.3f}], "
          f"#actions {diff['actions']:+.1f} [{diff['actions_ci'][0]:+.1f}, {diff['actions_ci'][1]:+.1f}] "
          f"({diff['actions_relative']:+.1%})")
    if cli.json is not None:
        from tandem3d_ms.experiments.evaluate import write_json

        write_json(out, cli.json)
    return out


if __name__ == "__main__":  # worker processes: keep the entry point guarded
    main()

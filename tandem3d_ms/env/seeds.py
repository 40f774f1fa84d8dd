"""Episode seeds that cannot collide: evaluation plays seeds in [0, 2^31), training in [2^31, 2^32).

Every episode the trainer plays (demonstrations, DAgger and PPO rollouts, recorded trajectories, held-out
trajectories, validation) takes its seed from a block of its own: one per phase and run seed, so no two
phases, no two runs with different ``--seed`` and no training episode share an episode with ``tandem3d eval``.
"""
from __future__ import annotations

EVAL_SEEDS = range(0, 2**31)
TRAIN_SEEDS = range(2**31, 2**32)
PHASES = ("demonstrations", "dagger", "ppo", "trajectories", "held-out", "validation")
RUN_SEEDS = 64
"""run seeds (``--seed``) with blocks of their own"""
BLOCK = 2**22
"""episodes per phase and run seed"""
assert len(PHASES) * RUN_SEEDS * BLOCK <= len(TRAIN_SEEDS)


def check_run_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < RUN_SEEDS:
        raise ValueError(f"seed={seed!r}; expected a run seed in [0, {RUN_SEEDS})")
    return seed


def training_seeds(phase: str, run_seed: int, count: int, first: int = 0) -> range:
    """Seeds of episodes `first` .. `first + count - 1` of `phase` in the run with `run_seed`."""
    if phase not in PHASES:
        raise ValueError(f"phase={phase!r}; expected one of {PHASES}")
    check_run_seed(run_seed)
    if first < 0 or count < 0 or first + count > BLOCK:
        raise ValueError(f"episodes {first}..{first + count - 1} of {phase!r}; a phase has at most {BLOCK} episodes")
    start = TRAIN_SEEDS.start + (PHASES.index(phase) * RUN_SEEDS + run_seed) * BLOCK + first
    return range(start, start + count)


def check_episodes(episodes) -> None:
    """Refuse fewer than one episode (or a count that is not an integer)."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"--episodes={episodes!r}; expected a positive integer")


def check_eval_seeds(seed, episodes: int) -> None:
    """Refuse evaluation seeds `seed` .. `seed + episodes - 1` outside [0, 2^31) (the training half), and
    fewer than one episode."""
    check_episodes(episodes)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 or seed + episodes > EVAL_SEEDS.stop:
        raise ValueError(f"--seed={seed!r} with --episodes={episodes}; expected evaluation seeds in [0, 2^31): "
                         "seeds from 2^31 on are training's")


def check_training_seeds(name: str, first, count: int) -> None:
    """Refuse seeds `first` .. `first + count - 1` outside [2^31, 2^32) (the evaluation half); `name` is the flag."""
    if isinstance(first, bool) or not isinstance(first, int) or first < TRAIN_SEEDS.start \
            or first + count > TRAIN_SEEDS.stop:
        raise ValueError(f"--{name}={first!r} with {count} episodes; expected training seeds in [2^31, 2^32) "
                         "(evaluation plays the seeds below 2^31)")

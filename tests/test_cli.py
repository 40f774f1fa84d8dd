"""The command line refuses a user's mistakes with one line naming the value and exit status 2, before any
worker starts, from any working directory."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import import_benchmark
from tandem3d_ms.experiments.methods import CHECKPOINT_DIR

CLI = [sys.executable, "-c", "from tandem3d_ms.cli import main; main()"]

pytestmark = pytest.mark.slow


def run(*args, cwd):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("args, expected", [
    (["--episodes", "0"], "--episodes=0; expected a positive integer"),
    (["--seed", "-1"], "--seed=-1"),
    (["--checkpoint", "nothing.pt"], "needs nothing.pt, which does not exist; pass an existing --checkpoint"),
    (["--checkpoint", CHECKPOINT_DIR / "all-in-one_low.pt"], "holds an all-in-one explorer"),
])
def test_eval_refuses_bad_input_in_one_line(args, expected, tmp_path):
    done = run("eval", *args, cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-1500:]
    lines = [line for line in done.stderr.splitlines() if line.startswith("tandem3d")]
    assert len(lines) == 1 and expected in lines[0], done.stderr[-1500:]
    assert "Traceback" not in done.stderr


def test_eval_finds_the_shipped_checkpoint_outside_the_project(tmp_path):
    """The default checkpoint is the package's, not a path relative to the working directory."""
    done = run("eval", "--episodes", "1", "--num-envs", "1", "--max-episode-steps", "5", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-1500:]
    assert "1 episodes, noise low" in done.stdout


COMPARE = Path(__file__).resolve().parents[1] / "benchmarks" / "compare_checkpoints.py"


@pytest.mark.parametrize("args, expected", [
    (["--seed", str(2**31)], "--seed=2147483648 with --episodes=3; expected evaluation seeds in [0, 2^31)"),
    (["--validation", "0", "--episodes", "0"], "--episodes=0; expected a positive integer"),
    (["--validation", "-1"], "episodes -1..1 of 'validation'"),
    (["--validation", "0", "--run-seed", "64"], "seed=64; expected a run seed in [0, 64)"),
])
def test_compare_checkpoints_refuses_seeds_outside_the_half_it_plays(args, expected, tmp_path):
    """Choosing what to ship plays validation (training) seeds, reporting plays evaluation seeds; a seed in
    the wrong half is refused in one line before any checkpoint is read."""
    done = subprocess.run([sys.executable, COMPARE, "a.pt", "b.pt", "--episodes", "3", *args],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-1500:]
    lines = [line for line in done.stderr.splitlines() if "error:" in line]
    assert len(lines) == 1 and expected in lines[0], done.stderr[-1500:]


def test_compare_checkpoints_validation_episodes_are_the_run_seeds_validation_block():
    first_seed = import_benchmark("compare_checkpoints").first_seed
    from tandem3d_ms.env.seeds import TRAIN_SEEDS, training_seeds

    assert first_seed(10, 1_000_000, None, 0) == 1_000_000
    for run_seed, first in ((0, 200_000), (3, 0)):
        seed = first_seed(500, 1_000_000, first, run_seed)
        assert seed == training_seeds("validation", run_seed, 1, first=first).start
        assert seed in TRAIN_SEEDS and seed + 499 in TRAIN_SEEDS
    assert first_seed(500, 0, 200_000, 0) != first_seed(500, 0, 200_000, 1)

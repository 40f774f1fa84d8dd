"""The command line refuses a user's mistakes with one line naming the value and exit status 2, before any
worker starts, from any working directory."""
from __future__ import annotations

import subprocess
import sys

import pytest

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

"""The Ray backend: the same episodes as the worker-process backend, for the same seeds."""
from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import requires_objects

ray = pytest.importorskip("ray")  # in the [test] extra; `pip install tandem3d-ms[ray]` for users

pytestmark = pytest.mark.slow


@requires_objects
def test_ray_episodes_equal_the_process_backends(tmp_path):
    from test_methods import _tiny_checkpoints
    from tandem3d_ms.methods import EpisodeSpec, run_episodes

    _tiny_checkpoints(tmp_path)
    spec = EpisodeSpec("tandem3d", str(tmp_path / "tandem3d_low.pt"), 0.98, 16, False,
                       (("max_episode_steps", 30), ("noise", "low")))
    processes, _ = run_episodes(spec, 4, seed=11, num_workers=2, progress=False)
    try:
        on_ray, _ = run_episodes(spec, 4, seed=11, num_workers=2, progress=False, backend="ray",
                                 journal=tmp_path / "cell.episodes.jsonl")
        assert on_ray == processes and [e["seed"] for e in on_ray] == [11, 12, 13, 14]
        # A journal written on Ray continues on Ray: the 4 episodes are kept, 2 more are run.
        more, _ = run_episodes(spec, 6, seed=11, num_workers=2, progress=False, backend="ray",
                               journal=tmp_path / "cell.episodes.jsonl")
        assert more[:4] == processes and len((tmp_path / "cell.episodes.jsonl").read_text().splitlines()) == 6
    finally:
        ray.shutdown()


def test_bad_backend_settings_are_refused_in_one_line():
    from tandem3d_ms.methods import run_episodes

    with pytest.raises(ValueError, match="backend='dask'"):
        run_episodes(None, 1, 0, 1, backend="dask")
    result = subprocess.run([sys.executable, "-m", "tandem3d_ms.cli", "eval", "--episodes", "1", "--address", "auto"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--address auto needs --backend ray" in result.stderr
    assert result.stderr.strip().count("\n") == 0

"""The Ray backend: the same episodes as the worker-process backend, for the same seeds."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import requires_objects

ray = pytest.importorskip("ray")  # in the [test] extra; `pip install tandem3d-ms[ray]` for users

pytestmark = pytest.mark.slow


@requires_objects
def test_ray_episodes_equal_the_process_backends(tmp_path):
    from test_methods import _tiny_checkpoints
    from tandem3d_ms.experiments.methods import EpisodeSpec, run_episodes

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
    from tandem3d_ms.experiments.methods import run_episodes

    with pytest.raises(ValueError, match="backend='dask'"):
        run_episodes(None, 1, 0, 1, backend="dask")
    result = subprocess.run([sys.executable, "-m", "tandem3d_ms.cli", "eval", "--episodes", "1", "--address", "auto"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--address auto needs --backend ray" in result.stderr
    assert result.stderr.strip().count("\n") == 0


def _same(a, b, where="") -> None:
    """a == b for batched observations and infos: dicts, arrays (object arrays of dicts too), scalars."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            _same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert isinstance(b, np.ndarray) and a.shape == b.shape, where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    elif a is None:
        assert b is None, where
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)


@requires_objects
def test_ray_rollout_envs_step_as_the_worker_processes_do():
    """The trainer's rollout envs on Ray (one actor per env) give the observations, rewards, ends and infos,
    autoresets and their final observations included, of the worker-process envs for the same seeds."""
    import torch

    from tandem3d_ms.learner.models import Discriminator
    from tandem3d_ms.experiments.recognisers import make_recognition_envs

    torch.manual_seed(0)
    weights = Discriminator(10).state_dict()
    runs = []
    for backend in ("process", "ray"):
        envs = make_recognition_envs(2, seeded=True, num_objects=10, backend=backend, max_episode_steps=12,
                                     noise="low")
        try:
            assert envs.call("set_discriminator_state", weights) == (None, None)
            moves = np.random.default_rng(3)
            steps = [envs.reset(seed=[2**31 + 5, 2**31 + 6])]
            for _ in range(30):  # two truncations per env at least: 12-step episodes
                steps.append(envs.step(moves.integers(0, 12, size=2)))
        finally:
            envs.close()
        runs.append(steps)
    if ray.is_initialized():
        ray.shutdown()
    ends = 0
    for i, (a, b) in enumerate(zip(*runs)):
        assert len(a) == len(b)
        for j, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"step {i} part {j}")
        if len(a) == 5:
            ends += int(np.sum(a[2] | a[3]))
            assert "final_obs" not in a[4] or a[4]["_final_obs"].any()
    assert ends >= 4
    assert sum(int(s[4]["_final_obs"].sum()) for s in runs[1][1:] if "final_obs" in s[4]) == ends

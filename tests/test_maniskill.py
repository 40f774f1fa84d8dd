"""ManiSkill's own tools on the env: a RecordEpisode trajectory replays to the same readings, the way
ManiSkill's replay tool replays it, and that tool runs through ``python -m tandem3d_ms.env.replay_trajectory``."""
from __future__ import annotations

import pytest

import json
import subprocess
import sys

import gymnasium as gym
import h5py
import numpy as np
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
from mani_skill.utils.wrappers.record import RecordEpisode

from conftest import requires_objects
from tandem3d_ms.baselines.explorers import TouchSeekingExplorer
from tandem3d_ms.env.wrappers import FlatObservations

pytestmark = requires_objects
OBJECTS = ["025_mug", "006_mustard_bottle"]


def _record(out_dir) -> list[np.ndarray]:
    """Two 40-step episodes, the first seeded, the second not; the readings each ended with."""
    env = FlatObservations(CPUGymWrapper(RecordEpisode(
        gym.make("TactileRecognize-v0", object_ids=OBJECTS, noise="high"), str(out_dir),
        save_trajectory=True, save_video=False, trajectory_name="t")))
    readings = []
    for seed in (5, None):
        obs, _ = env.reset(seed=seed)
        explorer = TouchSeekingExplorer(seed=1)
        for _ in range(40):
            obs, *_ = env.step(explorer.act(obs))
        readings.append(obs["readings"][:int(obs["num_readings"])].copy())
    env.close()
    return readings


def test_a_recorded_trajectory_replays_to_the_same_readings(tmp_path):
    recorded = _record(tmp_path)
    episodes = json.loads((tmp_path / "t.json").read_text())["episodes"]
    assert [e["episode_seed"] for e in episodes][0] == 5 and episodes[1]["episode_seed"] != 5
    env = gym.make("TactileRecognize-v0", object_ids=OBJECTS, noise="high")
    with h5py.File(tmp_path / "t.h5") as trajectories:
        for episode, readings in zip(episodes, recorded):
            actions = trajectories[f"traj_{episode['episode_id']}"]["actions"][:]
            assert actions.dtype == np.float32  # as ManiSkill stores them
            assert any(len(r) for r in recorded)
            # By the seed the JSON records (the unseeded episode's too), then by the first env state.
            for use_first_state in (False, True):
                env.reset(seed=episode["episode_seed"] + (1 if use_first_state else 0))
                if use_first_state:
                    states = trajectories[f"traj_{episode['episode_id']}"]["env_states"]
                    first = {k: {kk: np.asarray(vv[0]) for kk, vv in v.items()} if isinstance(v, h5py.Group)
                             else np.asarray(v[0]) for k, v in states.items()}
                    env.unwrapped.set_state_dict(first)
                for action in actions:
                    obs, *_ = env.step(action)
                count = int(obs["extra"]["num_readings"][0, 0])
                np.testing.assert_array_equal(obs["extra"]["readings"][0, :count].numpy(), readings)
    env.close()


@pytest.mark.slow
def test_maniskills_replay_tool_runs_on_the_env(tmp_path):
    _record(tmp_path)
    done = subprocess.run([sys.executable, "-m", "tandem3d_ms.env.replay_trajectory", "--traj-path",
                           str(tmp_path / "t.h5"), "--use-env-states"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Replayed 2 episodes" in done.stdout

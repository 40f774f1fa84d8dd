"""Video through ManiSkill's RecordEpisode on the CPU renderer, and the readings picture."""
from __future__ import annotations

import pytest

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
from mani_skill.utils.wrappers.record import RecordEpisode

from conftest import make_env, requires_objects, touching_rollout
from tandem3d_ms.env.wrappers import FlatObservations
from tandem3d_ms.experiments.viz import save_readings_png

pytestmark = requires_objects


@pytest.mark.slow
def test_record_episode_writes_a_video_that_shows_readings(tmp_path):
    env = RecordEpisode(gym.make("TactileRecognize-v0", object_ids=["019_pitcher_base"], render_mode="rgb_array"),
                        str(tmp_path), save_trajectory=False, save_video=True, video_fps=10, max_steps_per_video=40)
    env = FlatObservations(CPUGymWrapper(env))
    rollout = touching_rollout(env, 0, 40)
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1
    frames = iio.imread(videos[0])
    assert frames.shape[0] >= 40 and frames.shape[1:] == (512, 512, 3)
    assert frames.std() > 20  # not blank
    assert int(rollout[-1][0]["num_readings"]) > 0
    # The reading markers (bright green) appear once readings exist.
    def green(img):
        img = np.asarray(img, dtype=int)
        return np.sum((img[..., 1] > 150) & (img[..., 0] < 110) & (img[..., 2] < 110))
    assert green(frames[-1]) > green(frames[0]) + 5


def test_readings_png_is_written_and_not_blank(tmp_path):
    env = make_env(object_ids=["006_mustard_bottle"])
    obs, info = touching_rollout(env, 1, 80)[-1]
    base = env.unwrapped
    n = int(obs["num_readings"])
    path = save_readings_png(tmp_path / "r.png", obs["readings"][:n], base.object_assets[0].surface,
                             info["object_pose"])
    env.close()
    image = iio.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300
    red = np.sum((image[..., 0] > 180) & (image[..., 1] < 120) & (image[..., 2] < 120))
    assert n > 0 and red > 20  # reading points drawn

"""An evaluation's pictures: success within a budget, the discriminator's reliability, the confusion matrix;
and the rendered video's last frame keeps its overlay."""
from __future__ import annotations

import pytest

import imageio.v3 as iio
import numpy as np

from conftest import requires_objects
from tandem3d_ms.experiments.methods import CHECKPOINT_DIR
from tandem3d_ms.experiments.viz import reliability_bins, success_within


def test_success_within_counts_only_episodes_right_within_the_budget():
    episodes = [dict(actions=10, points=2, success=True), dict(actions=30, points=5, success=True),
                dict(actions=20, points=3, success=False)]
    np.testing.assert_allclose(success_within(episodes, "actions", np.array([5, 10, 25, 30, 100])),
                               [0, 1 / 3, 1 / 3, 2 / 3, 2 / 3])
    np.testing.assert_allclose(success_within(episodes, "points", np.array([2, 4, 5])), [1 / 3, 1 / 3, 2 / 3])


def test_reliability_bins_give_each_bins_mean_confidence_and_accuracy():
    confidence = np.array([0.05, 0.15, 0.95, 0.99, 1.0, 0.91])
    right = np.array([False, True, True, True, False, True])
    mean, accuracy, count = reliability_bins(confidence, right)
    assert count.tolist() == [1, 1, 0, 0, 0, 0, 0, 0, 0, 4] and np.isnan(accuracy[2])
    np.testing.assert_allclose([mean[9], accuracy[9], accuracy[0], accuracy[1]], [0.9625, 0.75, 0.0, 1.0])


@pytest.mark.slow
@requires_objects
def test_eval_writes_its_plots_and_episodes_record_their_beliefs(tmp_path):
    from tandem3d_ms.experiments.evaluate import evaluate
    from tandem3d_ms.experiments.methods import EpisodeRunner, method_spec

    summary = evaluate(CHECKPOINT_DIR / "tandem3d_low.pt", episodes=3, seed=7, num_envs=1, progress=False,
                       plots=tmp_path / "plots")
    assert sorted(p.split("/")[-1] for p in summary["plots"]) == ["confusion.png", "reliability.png",
                                                                  "success_within.png"]
    for path in summary["plots"]:
        image = iio.imread(path)
        assert image.shape[0] > 300 and image[..., :3].std() > 10  # drawn, not blank
    spec, _ = method_spec("tandem3d", checkpoint=CHECKPOINT_DIR / "tandem3d_low.pt")
    episode = EpisodeRunner(spec).run(7)
    counts = [b[0] for b in episode["beliefs"]]
    assert counts == sorted(set(counts)) and len(counts) == min(episode["points"], 32)
    assert episode["terminated"] and episode["points"] <= 32  # so the last belief is the one that ended it
    last = episode["beliefs"][-1]
    assert last[1] >= 0.98 and last[2] == int(episode["success"])  # confidences are kept to 3 decimals


@pytest.mark.slow
@requires_objects
def test_the_videos_last_frame_keeps_its_overlay(tmp_path):
    from tandem3d_ms.cli import Render, render

    video, _ = render(Render(episodes=1, out=tmp_path, seed=7, max_steps=400))
    frames = iio.imread(video)

    def text_pixels(frame):  # the overlay's white letters, top left
        corner = np.asarray(frame[:80, :300], dtype=int)
        return int(np.sum(corner.min(axis=-1) > 235))

    assert text_pixels(frames[-1]) > 100 and abs(text_pixels(frames[-1]) - text_pixels(frames[-2])) < 400

"""The explorer's uncut trajectories: they hold any discriminator's recognition episode, a seed gives the
same one, and prefixes and stopping scores are read off them (the trainer's phase: test_training.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import requires_objects
from tandem3d_ms.learner.checkpoint import load_agent
from tandem3d_ms.train.demonstrations import end_step
from tandem3d_ms.train.trajectories import all_prefixes, prefix_batch, record_trajectories, stopping_summary

SHIPPED_HIGH = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "tandem3d_high.pt"


@pytest.mark.slow
@requires_objects
def test_a_trajectory_holds_the_episode_of_its_discriminator():
    from tandem3d_ms.experiments.methods import EpisodeRunner, method_spec

    trajectories = record_trajectories(SHIPPED_HIGH, episodes=3, steps=60, seed=0, num_workers=2, noise="high")
    assert [t["seed"] for t in trajectories] == [0, 1, 2]
    _, discriminator, data = load_agent(SHIPPED_HIGH)
    spec, _ = method_spec("tandem3d", "high", max_episode_steps=60)
    runner = EpisodeRunner(spec)
    for trajectory in trajectories:
        assert trajectory["steps"] == 60 and np.all(np.diff(trajectory["reading_steps"]) > 0)
        end, right = end_step(discriminator, trajectory, spec.threshold, int(data["max_points"]))
        episode = runner.run(trajectory["seed"])
        assert episode["object_id"] == trajectory["label"]
        if end is None:
            assert not episode["terminated"]
        else:  # the real episode stopped at the same step, with the same answer, the same readings
            assert (episode["actions"], episode["success"], episode["terminated"]) == (end, right, True)
            assert episode["points"] == int((trajectory["reading_steps"] <= end).sum())
    # A seed gives the same trajectory, with any number of workers.
    again = record_trajectories(SHIPPED_HIGH, episodes=2, steps=60, seed=1, num_workers=1, noise="high")
    for a, b in zip(again, trajectories[1:]):
        assert np.array_equal(a["readings"], b["readings"]) and np.array_equal(a["reading_steps"], b["reading_steps"])
    summary = stopping_summary(discriminator, trajectories, spec.threshold, int(data["max_points"]))
    assert summary["episodes"] == 3 and 0.0 <= summary["success_rate"] <= summary["ended"] <= 1.0


def test_prefix_batch_shows_the_most_recent_readings_of_each_prefix():
    rng = np.random.default_rng(0)
    trajectories = [dict(label=3, readings=rng.normal(size=(5, 6)).astype(np.float32)),
                    dict(label=7, readings=np.zeros((0, 6), np.float32)),
                    dict(label=1, readings=rng.normal(size=(2, 6)).astype(np.float32))]
    prefixes = all_prefixes(trajectories)
    assert prefixes.tolist() == [[0, 1], [0, 2], [0, 3], [0, 4], [0, 5], [2, 1], [2, 2]]
    clouds, mask, labels = prefix_batch(trajectories, prefixes, max_points=3)
    assert clouds.shape == (7, 3, 6) and labels.tolist() == [3] * 5 + [1] * 2
    assert mask.sum(1).tolist() == [1, 2, 3, 3, 3, 1, 2]
    assert torch.equal(clouds[4], torch.from_numpy(trajectories[0]["readings"][2:5]))
    # A random yaw turns positions and normals alike: heights and lengths stay.
    turned, _, _ = prefix_batch(trajectories, prefixes, max_points=3, rng=rng)
    assert torch.allclose(turned[..., 2], clouds[..., 2]) and torch.allclose(turned[..., 5], clouds[..., 5])
    assert torch.allclose(turned[..., 3:].norm(dim=-1), clouds[..., 3:].norm(dim=-1), atol=1e-6)
    assert not torch.allclose(turned, clouds)


def test_recording_refuses_bad_counts():
    with pytest.raises(ValueError, match="episodes=0"):
        record_trajectories(SHIPPED_HIGH, episodes=0)
    with pytest.raises(ValueError, match="steps=-5"):
        record_trajectories(SHIPPED_HIGH, episodes=2, steps=-5)

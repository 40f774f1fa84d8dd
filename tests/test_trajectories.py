"""The explorer's uncut trajectories: they hold any discriminator's recognition episode, a seed gives the
same one, and the trainer fine-tunes the discriminator on them (and resumes doing so)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import requires_objects
from tandem3d_ms.checkpoint import load_checkpoint
from tandem3d_ms.demonstrations import end_step
from tandem3d_ms.evaluate import load_agent
from tandem3d_ms.trajectories import all_prefixes, prefix_batch, record_trajectories, stopping_summary

SHIPPED_HIGH = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "tandem3d_high.pt"


@requires_objects
def test_a_trajectory_holds_the_episode_of_its_discriminator():
    from tandem3d_ms.methods import EpisodeRunner, method_spec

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


@requires_objects
def test_trainer_fine_tunes_the_discriminator_on_trajectories_and_resumes(tmp_path):
    from tandem3d_ms.train.ppo import Args, train

    out = tmp_path / "run"
    start = load_checkpoint(SHIPPED_HIGH, require=("explorer", "discriminator"))
    tiny = dict(out=out, noise="high", init=SHIPPED_HIGH, num_envs=2, total_timesteps=0, warm_start_steps=0,
                bc_steps=0, synthetic_fraction=0.0, counters=True, tensorboard=False, trajectory_episodes=2,
                trajectory_steps=40, trajectory_val_episodes=1, trajectory_eval_every=2)
    train(Args(**tiny, trajectory_disc_steps=2))
    first = load_checkpoint(out / "latest.pt", require=("explorer", "discriminator", "history"))
    assert all(torch.equal(first["explorer"][k], start["explorer"][k]) for k in start["explorer"])
    assert any(not torch.equal(first["discriminator"][k], start["discriminator"][k]) for k in start["discriminator"])
    saved = load_checkpoint(out / "trajectories.pt", require=("trajectories", "held_out"))
    assert [int(t["seed"]) for t in saved["trajectories"]] == [1_000_000, 1_000_001]
    assert [int(t["seed"]) for t in saved["held_out"]] == [1_000_002]
    (row,) = [r for r in json.loads(first["history"]) if r["phase"] == "trajectory"]
    assert row["iteration"] == 2 and row["episodes"] == 1 and 0.0 <= row["success_rate"] <= 1.0
    assert first["global_step"] == 3 * 40
    # Killed before the end (no latest.pt): it resumes from finetune.pt with the same trajectories.
    (out / "latest.pt").unlink()
    recorded = (out / "trajectories.pt").stat().st_mtime_ns
    train(Args(**tiny, trajectory_disc_steps=4, resume=True))
    done = load_checkpoint(out / "latest.pt", require=("discriminator", "history"))
    assert [r["iteration"] for r in json.loads(done["history"]) if r["phase"] == "trajectory"] == [2, 4]
    assert (out / "trajectories.pt").stat().st_mtime_ns == recorded and done["global_step"] == 3 * 40
    assert any(not torch.equal(done["discriminator"][k], first["discriminator"][k]) for k in start["discriminator"])
    with pytest.raises(ValueError, match="--trajectory-episodes=-1"):
        train(Args(out=tmp_path / "bad", trajectory_episodes=-1))
    # Trajectories from several files train together; a held-out seed that training uses is refused.
    from tandem3d_ms.trajectories import load_trajectories, save_trajectories

    trajectories, held_out = load_trajectories(out / "trajectories.pt")
    files = (save_trajectories(tmp_path / "a.pt", trajectories[:1], held_out),
             save_trajectories(tmp_path / "b.pt", trajectories[1:], []))
    from_files = dict(tiny, out=tmp_path / "from_files", trajectory_episodes=0, trajectories_from=files,
                      trajectory_disc_steps=2)
    train(Args(**from_files))
    assert [int(t["seed"]) for t in load_trajectories(tmp_path / "from_files" / "trajectories.pt")[0]] == \
        [1_000_000, 1_000_001]
    # --trajectory-interpolation: the same fine-tune, its weights then halfway back to where they started.
    train(Args(**dict(from_files, out=tmp_path / "half", trajectory_interpolation=0.5)))
    tuned = load_checkpoint(tmp_path / "from_files" / "latest.pt", require=("discriminator",))["discriminator"]
    half = load_checkpoint(tmp_path / "half" / "latest.pt", require=("discriminator", "history"))
    for key, value in half["discriminator"].items():
        if value.is_floating_point():
            assert torch.allclose(value, 0.5 * tuned[key] + 0.5 * start["discriminator"][key], atol=1e-6), key
    assert [r["phase"] for r in json.loads(half["history"]) if r["phase"].startswith("trajectory")] == \
        ["trajectory", "trajectory-interpolated"]
    with pytest.raises(ValueError, match="--trajectory-interpolation=1.5"):
        train(Args(out=tmp_path / "bad", trajectory_interpolation=1.5))
    leaky = save_trajectories(tmp_path / "leaky.pt", [], trajectories[:1])
    with pytest.raises(ValueError, match="share their seed"):
        train(Args(**dict(from_files, out=tmp_path / "leaky", trajectories_from=(*files, leaky))))

"""benchmarks/discriminator_inputs.py fine-tunes a checkpoint's discriminator on recorded trajectories and scores
it as the stopper of held-out ones: its WiSE-FT mixes are scored with the weights mixed, trajectories held back
from the training set are never trained on, and bad values are refused in one line."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from conftest import import_benchmark
from tandem3d_ms.learner.checkpoint import save_checkpoint
from tandem3d_ms.learner.models import Discriminator
from tandem3d_ms.train.trajectories import save_trajectories


@pytest.fixture(scope="module")
def inputs():
    return import_benchmark("discriminator_inputs")


def _trajectories(count: int, rng: np.random.Generator) -> list[dict]:
    out = []
    for _ in range(count):
        readings = int(rng.integers(3, 8))
        normals = rng.normal(size=(readings, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        points = rng.uniform(-0.05, 0.05, (readings, 3))
        out.append(dict(seed=0, label=int(rng.integers(10)), steps=20,
                        readings=np.concatenate([points, normals], 1).astype(np.float32),
                        reading_steps=np.arange(1, readings + 1, dtype=np.int64) * 2))
    return out


def test_a_wise_share_is_scored_with_the_start_and_fine_tuned_weights_mixed(inputs, monkeypatch):
    torch.manual_seed(0)
    tuned = Discriminator()
    start = {k: v + 0.1 if v.is_floating_point() else v for k, v in copy.deepcopy(tuned.state_dict()).items()}
    before = copy.deepcopy(tuned.state_dict())
    name = next(k for k, v in before.items() if v.is_floating_point())
    seen = lambda network, trajectories, threshold, max_points: dict(w=network.state_dict()[name].clone())  # noqa: E731
    monkeypatch.setattr(inputs, "stopping_summary", seen)
    out = inputs.scores(tuned, {"held": []}, 0.98, 64, shares=(0.5, 1.0), start=start)
    assert set(out) == {"held@0.5", "held"}
    assert torch.allclose(out["held@0.5"]["w"], (start[name] + before[name]) / 2)
    assert torch.equal(out["held"]["w"], before[name])
    assert all(torch.equal(v, before[k]) for k, v in tuned.state_dict().items())  # the fine-tuned weights stay


def test_held_back_trajectories_are_scored_and_never_trained_on(inputs, tmp_path):
    rng = np.random.default_rng(0)
    train, held = _trajectories(8, rng), _trajectories(3, rng)
    save_trajectories(tmp_path / "train.pt", train, [])
    save_trajectories(tmp_path / "held.pt", [], held)
    save_checkpoint(tmp_path / "c.pt", dict(discriminator=Discriminator().state_dict()))
    args = inputs.Args(trajectories=(tmp_path / "train.pt",), held_out=(tmp_path / "held.pt",),
                       checkpoint=tmp_path / "c.pt", variants=("normals",), steps=2, eval_every=2, batch=4,
                       schedule="cosine", shares=(0.5, 1.0), hold_last=3)
    results = inputs.main(args)
    assert results["prefixes"] == sum(len(t["readings"]) for t in train[:5])
    last = results["variants"]["normals"]["rows"][-1]
    assert last["train[-3:]"]["episodes"] == 3 and last[str(tmp_path / "held.pt")]["episodes"] == 3
    assert {"train[-3:]@0.5", f"{tmp_path / 'held.pt'}@0.5"} <= set(last)
    for change, says in [(dict(schedule="linear"), "--schedule 'linear'"), (dict(shares=(1.5,)), "--shares (1.5,)"),
                         (dict(hold_last=8), "--hold-last 8"), (dict(hold_last=-1), "--hold-last -1")]:
        with pytest.raises(SystemExit) as refused:
            inputs.main(dataclasses.replace(args, **change))
        assert says in str(refused.value) and "\n" not in str(refused.value), change


"""The learner: PointNet++ invariances, discriminator learning, GAE/PPO maths, the recognition wrapper,
checkpoints (the trainer itself: test_training.py)."""
from __future__ import annotations


import numpy as np
import pytest
import torch

from conftest import make_env, requires_objects
from tandem3d_ms.learner.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from tandem3d_ms.learner.models import GROUP_SIZE, Discriminator, Explorer, explorer_points, farthest_point_sample
from tandem3d_ms.learner.recognition import RecognitionWrapper
from tandem3d_ms.train.ppo import gae, ppo_loss


def _cloud(batch=3, n=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.cat([torch.rand(batch, n, 3, generator=g) * 0.2, torch.randn(batch, n, 3, generator=g)], -1)
    mask = torch.ones(batch, n, dtype=torch.bool)
    mask[1, n // 2:] = False
    return points, mask


def test_pointnet_is_permutation_and_padding_invariant():
    torch.manual_seed(0)
    discriminator, explorer = Discriminator().eval(), Explorer().eval()
    points, mask = _cloud()
    out = discriminator(points, mask)
    perm = torch.randperm(points.shape[1])
    np.testing.assert_allclose(discriminator(points[:, perm], mask[:, perm]).detach(), out.detach(), atol=1e-5)
    garbage = torch.randn(3, 9, 6) * 5  # padding rows hold anything
    padded = discriminator(torch.cat([points, garbage], 1), torch.cat([mask, torch.zeros(3, 9, dtype=torch.bool)], 1))
    np.testing.assert_allclose(padded.detach(), out.detach(), atol=1e-5)
    # Changing a masked-out row changes nothing; changing a real one does.
    changed = points.clone()
    changed[1, -1] += 1.0
    np.testing.assert_allclose(discriminator(changed, mask).detach(), out.detach(), atol=1e-6)
    changed[1, 0, :3] += 0.05
    assert (discriminator(changed, mask) - out).abs().max() > 1e-4
    # No readings: uniform.
    empty = torch.zeros(3, dtype=torch.bool)[:, None].expand(3, 24)
    np.testing.assert_allclose(discriminator(points, empty).softmax(-1).detach(), 0.1, atol=1e-6)
    # Explorer: 7-d points with the finger first; same invariances.
    ex_points, ex_mask = explorer_points(points, mask, torch.zeros(3, 3), torch.tensor([[0, 0, -1.0]] * 3))
    assert ex_points.shape == (3, 25, 7) and ex_mask[:, 0].all() and ex_points[:, 0, 6].eq(1).all()
    logits, value = explorer(ex_points, ex_mask)
    assert logits.shape == (3, 12) and value.shape == (3,)
    logits2, value2 = explorer(ex_points[:, [0, *range(24, 0, -1)]], ex_mask[:, [0, *range(24, 0, -1)]])
    np.testing.assert_allclose(logits2.detach(), logits.detach(), atol=1e-5)


def test_a_large_batch_encodes_each_cloud_as_it_would_alone():
    """A batch of GROUP_SIZE or more clouds is encoded in groups of like size; every cloud's output, and the
    gradient it sends back, is the one it gets encoded by itself, in the batch's order."""
    torch.manual_seed(0)
    discriminator = Discriminator().eval()
    g = torch.Generator().manual_seed(1)
    batch, width = 5 * GROUP_SIZE + 3, 40
    points = torch.cat([torch.rand(batch, width, 3, generator=g) * 0.2, torch.randn(batch, width, 3, generator=g)], -1)
    counts = torch.randint(0, width + 1, (batch,), generator=g)
    mask = torch.arange(width)[None] < counts[:, None]
    mask[7, [3, 9]] = False  # a cloud with holes in its mask
    points.requires_grad_(True)
    out = discriminator(points, mask)
    out.square().sum().backward()
    for i in (0, 7, int(counts.argmax()), int(counts.argmin()), batch - 1):
        single = points[i:i + 1].detach().clone().requires_grad_(True)
        alone = discriminator(single, mask[i:i + 1])
        alone.square().sum().backward()
        np.testing.assert_allclose(out[i].detach(), alone[0].detach(), atol=1e-5)
        np.testing.assert_allclose(points.grad[i], single.grad[0], atol=1e-5)
    assert (out[0] - out[1]).abs().max() > 1e-4  # different clouds, different outputs


def test_farthest_point_sampling_takes_the_ratio_of_valid_points():
    points, mask = _cloud(n=20)
    index, sample_mask = farthest_point_sample(points[..., :3], mask, 0.5)
    assert sample_mask.sum(1).tolist() == [10, 5, 10]
    for b in range(3):
        chosen = index[b][sample_mask[b]]
        assert len(set(chosen.tolist())) == len(chosen) and mask[b, chosen].all()


@pytest.mark.slow
@requires_objects
def test_discriminator_learns_synthetic_touches_far_above_chance():
    from tandem3d_ms.env.noise import make_noise
    from tandem3d_ms.env.objects import resolve_objects
    from tandem3d_ms.learner.synthetic import TouchSampler
    from tandem3d_ms.train.state import discriminator_step

    names = ["005_tomato_soup_can", "021_bleach_cleanser", "024_bowl"]
    sampler = TouchSampler([a.surface for a in resolve_objects(names)], pool=5000, seed=0)
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    model = Discriminator(num_objects=3)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    for _ in range(60):
        clouds, mask, labels = sampler.sample(rng, 32, make_noise("low"), max_points=24, min_points=12)
        discriminator_step(model, optimizer, torch.from_numpy(clouds), torch.from_numpy(mask), torch.from_numpy(labels))
    clouds, mask, labels = sampler.sample(rng, 300, make_noise("low"), max_points=24, min_points=12)
    with torch.no_grad():
        accuracy = (model(torch.from_numpy(clouds), torch.from_numpy(mask)).argmax(-1).numpy() == labels).mean()
    assert accuracy > 0.6, accuracy  # chance is 1/3


def test_gae_matches_a_hand_computed_case():
    rewards = torch.tensor([[1.0], [0.0], [2.0]])
    values = torch.tensor([[0.5], [1.0], [1.5]])
    dones = torch.tensor([[0.0], [0.0], [1.0]])  # done[t]: the episode ended before step t
    next_value, next_done = torch.tensor([3.0]), torch.tensor([0.0])
    gamma, lam = 0.9, 0.8
    # t=2: delta = 2 + 0.9*3 - 1.5 = 3.2;  A2 = 3.2
    # t=1: step 2 starts a new episode (done[2] = 1): delta = 0 - 1.0 = -1.0;  A1 = -1.0
    # t=0: delta = 1 + 0.9*1.0 - 0.5 = 1.4;  A0 = 1.4 + 0.9*0.8*(-1.0) = 0.68
    advantages, returns = gae(rewards, values, dones, next_value, next_done, gamma, lam)
    np.testing.assert_allclose(advantages[:, 0], [0.68, -1.0, 3.2], atol=1e-6)
    np.testing.assert_allclose(returns[:, 0], [1.18, 0.0, 4.7], atol=1e-6)


def test_ppo_loss_matches_a_hand_computed_case():
    new_logprob = torch.log(torch.tensor([0.6, 0.2]))
    old_logprob = torch.log(torch.tensor([0.4, 0.4]))  # ratios 1.5 and 0.5
    advantages = torch.tensor([1.0, -2.0])
    new_value, returns = torch.tensor([1.0, 0.0]), torch.tensor([2.0, 1.0])
    entropy = torch.tensor([1.0, 0.5])
    total, policy, value, ent = ppo_loss(new_logprob, old_logprob, advantages, new_value, returns, entropy,
                                         clip_coef=0.2, ent_coef=0.01, vf_coef=0.5)
    # sample 1: max(-1*1.5, -1*1.2) = -1.2; sample 2: max(2*0.5, 2*0.8) = 1.6 -> policy = 0.2
    assert policy.item() == pytest.approx(0.2)
    assert value.item() == pytest.approx(0.5)  # 0.5 * mean(1, 1)
    assert ent.item() == pytest.approx(0.75)
    assert total.item() == pytest.approx(0.2 - 0.01 * 0.75 + 0.5 * 0.5)


class CountingDiscriminator(torch.nn.Module):
    """Confidence 0.5 + 0.1 per reading, predicting object 3."""

    num_objects = 10

    def predict(self, readings, mask):
        confidence = torch.clamp(0.5 + 0.1 * mask.sum(1).float(), max=1.0)
        return None, torch.full_like(confidence, 3, dtype=torch.long), confidence


@requires_objects
@pytest.mark.parametrize("object_name, correct", [("006_mustard_bottle", True), ("003_cracker_box", False)])
def test_wrapper_ends_the_episode_exactly_at_the_threshold(object_name, correct):
    from tandem3d_ms.baselines.explorers import TouchSeekingExplorer

    env = RecognitionWrapper(make_env(object_ids=["003_cracker_box", "004_sugar_box", "005_tomato_soup_can",
                                                  "006_mustard_bottle", "025_mug"]),
                             CountingDiscriminator(), threshold=0.98)
    obs, info = env.reset(seed=0, options={"object_name": object_name})
    assert info["confidence"] == pytest.approx(0.1)  # no readings yet: uniform
    explorer = TouchSeekingExplorer(seed=0)
    for _ in range(400):
        obs, reward, terminated, truncated, info = env.step(explorer.act(obs))
        n = int(obs["num_readings"])
        assert info["confidence"] == pytest.approx(min(0.5 + 0.1 * n, 1.0) if n else 0.1)
        assert terminated == (n >= 5) and reward == (1.0 if n >= 5 else 0.0)
        if terminated:
            break
    assert terminated and info["success"] == correct and info["prediction"] == 3
    env.close()
    with pytest.raises(ValueError, match="threshold"):
        RecognitionWrapper(make_env(object_ids=["025_mug"]), CountingDiscriminator(), threshold=1.5)


def test_checkpoints_refuse_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(tmp_path / "junk.pt")
    good = save_checkpoint(tmp_path / "good.pt", {"discriminator": Discriminator().state_dict(),
                                                  "explorer": Explorer().state_dict()})
    data = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"model": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a tandem3d-ms checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    save_checkpoint(tmp_path / "wrong.pt", {"discriminator": Discriminator(num_objects=5).state_dict(),
                                            "explorer": Explorer().state_dict()})
    from tandem3d_ms.learner.checkpoint import load_agent
    with pytest.raises(CheckpointError, match="discriminator does not match"):
        load_agent(tmp_path / "wrong.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.pt", "good.pt", "junk.pt", "other.pt", "wrong.pt"]

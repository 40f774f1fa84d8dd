"""TANDEM3D's networks in plain PyTorch: a compact PointNet++ encoder, the discriminator and the explorer.

Clouds have variable length, so every function takes padded points ``(B, N, C)`` with a boolean mask
``(B, N)``; padded rows never reach a max-pool or a sample, so they cannot change any output.

PointNet++ (Qi et al., 2017) as in the paper: two set-abstraction modules (farthest-point sampling by a
ratio, ball-query grouping by a radius, a shared-MLP PointNet layer) and a global set abstraction to a
1,024-d feature.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from tandem3d_ms.env.readings import contour_counts

NUM_OBJECTS = 10
GROUP_SIZE = 16  # clouds a PointNet++ batch encodes together, grouped by size (``PointNet2.forward``)


def farthest_point_sample(xyz: torch.Tensor, mask: torch.Tensor, ratio: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (B, M) of ceil(ratio * n) farthest points of each cloud, and their mask (B, M).

    The first sample is the point farthest from the cloud's centroid (not "index 0"), so the chosen set
    does not depend on the order of the points.
    """
    valid = mask.cpu().numpy()
    count = valid.sum(1)
    wanted = np.where(count > 0, np.maximum(np.ceil(count * ratio), 1), 0).astype(np.int64)
    m = max(int(wanted.max()), 1)
    # The distances come from torch (its float32 norms), the centroid's as row 0 of one pairwise table; the
    # loop runs in numpy, whose m small steps cost a few microseconds each, against tens in torch.  Padded
    # columns hold -1, so a padded row never becomes the farthest and its distance never rises.
    with torch.no_grad():
        centroid = (xyz * mask[..., None]).sum(1) / mask.sum(1).clamp(min=1)[:, None]
        points = torch.cat([centroid[:, None], xyz], 1)
        distances = (points[:, :, None] - points[:, None, :]).norm(dim=-1).cpu().numpy()
    pairwise = np.where(valid[:, None, :], distances[:, 1:, 1:], np.float32(-1.0))
    rows = np.arange(len(valid))
    index = np.zeros((len(valid), m), dtype=np.int64)
    nearest = np.where(valid, np.float32(np.inf), np.float32(-1.0))
    current = np.where(valid, distances[:, 0, 1:], np.float32(-1.0)).argmax(1)
    for i in range(m):
        index[:, i] = current
        np.minimum(nearest, pairwise[rows, current], out=nearest)
        current = nearest.argmax(1)
    sample_mask = np.arange(m)[None] < wanted[:, None]
    return torch.from_numpy(index).to(xyz.device), torch.from_numpy(sample_mask).to(xyz.device)


def ball_group(xyz: torch.Tensor, mask: torch.Tensor, centres: torch.Tensor, radius: float,
               k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """For each centre (B, M, 3): indices (B, M, k) of its nearest points within `radius`, and their mask."""
    distance = torch.cdist(centres, xyz)  # (B, M, N)
    distance = distance.masked_fill(~mask[:, None, :], math.inf)
    k = min(k, xyz.shape[1])
    nearest, index = distance.topk(k, dim=-1, largest=False)
    return index, nearest <= radius


def gather(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), index (B, ...) -> (B, ..., C)."""
    batch = torch.arange(points.shape[0], device=points.device).view(-1, *([1] * (index.dim() - 1)))
    return points[batch, index]


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over `dim` of the rows where mask is True (0 where no row is)."""
    x = x.masked_fill(~mask.unsqueeze(-1), -math.inf)
    out = x.max(dim).values
    return torch.where(torch.isfinite(out), out, torch.zeros_like(out))


def trim(points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Drop the columns after the last one any cloud of the batch uses (at least one column is kept)."""
    used = mask.any(0).nonzero()
    width = int(used.max()) + 1 if len(used) else 1
    return points[:, :width], mask[:, :width]


def mlp(sizes: list[int], last_activation: bool = True) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """Sample centroids, group their neighbours, and encode each group with a shared MLP + max-pool."""

    def __init__(self, ratio: float, radius: float, in_features: int, sizes: list[int], k: int = 16):
        super().__init__()
        self.ratio, self.radius, self.k = ratio, radius, k
        self.pointnet = mlp([in_features + 3, *sizes])

    def forward(self, xyz, features, mask):
        index, centre_mask = farthest_point_sample(xyz, mask, self.ratio)
        centres = gather(xyz, index)
        group, group_mask = ball_group(xyz, mask, centres, self.radius, self.k)
        local = torch.cat([gather(xyz, group) - centres[:, :, None], gather(features, group)], dim=-1)
        encoded = masked_max(self.pointnet(local), group_mask & centre_mask[..., None], dim=2)
        return centres, encoded, centre_mask


class PointNet2(nn.Module):
    """Points (B, N, 3 + F) with mask (B, N) -> a 1,024-d feature per cloud."""

    def __init__(self, in_features: int, radii: tuple[float, float] = (0.05, 0.10), out_features: int = 1024,
                 scale: float = 10.0):
        super().__init__()
        # Positions are read in units of 1 / scale metres (10 cm): centimetre-sized inputs to unnormalised
        # MLPs train slowly.
        self.scale = scale
        self.sa1 = SetAbstraction(0.5, radii[0] * scale, in_features, [64, 64, 128])
        self.sa2 = SetAbstraction(0.25, radii[1] * scale, 128, [128, 128, 256])
        self.global_sa = mlp([256 + 3, 256, 512, out_features])
        self.out_features = out_features

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if len(points) < 2 * GROUP_SIZE:
            return self.encode(*trim(points, mask))
        # A training batch's clouds run from none to the cap, and every layer's cost follows the longest
        # cloud of its batch; clouds of like size are encoded together, each group trimmed to its own
        # longest (padding changes no output, so neither does the grouping).
        order = mask.sum(1).argsort(stable=True)
        groups = order.split(GROUP_SIZE)
        if len(groups) > 1 and len(groups[-1]) < GROUP_SIZE // 2:  # no small group at the end
            groups = (*groups[:-2], torch.cat(groups[-2:]))
        encoded = torch.cat([self.encode(*trim(points[g], mask[g])) for g in groups])
        return encoded[order.argsort()]

    def encode(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        xyz, features = points[..., :3] * self.scale, points[..., 3:]
        xyz, features, mask = self.sa1(xyz, features, mask)
        xyz, features, mask = self.sa2(xyz, features, mask)
        return masked_max(self.global_sa(torch.cat([xyz, features], dim=-1)), mask, dim=1)


class Discriminator(nn.Module):
    """Readings (B, N, 6: position, normal) -> logits over the objects; no readings -> uniform."""

    def __init__(self, num_objects: int = NUM_OBJECTS):
        super().__init__()
        self.encoder = PointNet2(in_features=3)
        self.head = mlp([1024, 512, 256, num_objects], last_activation=False)
        self.num_objects = num_objects

    def forward(self, readings: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        # Where the object stands in x-y is random and says nothing about which object it is: read the
        # cloud relative to its x-y centroid (height stays: it tells objects apart).
        centroid = (readings[..., :2] * mask[..., None]).sum(1) / mask.sum(1, keepdim=True).clamp(min=1)
        offset = torch.zeros_like(readings[:, :1])
        offset[..., :2] = centroid[:, None]
        logits = self.head(self.encoder(readings - offset, mask))
        return torch.where(mask.any(1, keepdim=True), logits, torch.zeros_like(logits))

    @torch.inference_mode()
    def predict(self, readings: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(probabilities (B, K), prediction (B,), confidence (B,))."""
        probs = self(readings, mask).softmax(-1)
        confidence, prediction = probs.max(-1)
        return probs, prediction, confidence


RECENCY_STEPS = 8.0  # a reading's recency is exp(-age / RECENCY_STEPS), age in steps (0: the last move's)


COUNTER_AGES = 20  # steps since the newest reading, one-hot up to this many (the last slot: this many or more)
COUNTER_FEATURES = COUNTER_AGES + 4 + 8 + 4


def explorer_counters(readings: np.ndarray, newest_age: int | None) -> np.ndarray:
    """(COUNTER_FEATURES,) counts about a cloud that a network over the cloud cannot compute exactly, and
    which the contour expert's moves (``explorers.ContourExplorer``) depend on: the steps since the newest
    reading (one-hot, and modulo 4), the number of side readings modulo 8, and the run of top readings at the
    end of the cloud (in threes, modulo 4).  `readings` (N, 6) are all the readings so far (oldest first);
    all zeros before the first."""
    out = np.zeros(COUNTER_FEATURES, np.float32)
    if len(readings) == 0 or newest_age is None:
        return out
    age = int(newest_age)
    out[min(age, COUNTER_AGES - 1)] = 1.0
    out[COUNTER_AGES + age % 4] = 1.0
    sides, tops = contour_counts(readings)
    out[COUNTER_AGES + 4 + sides % 8] = 1.0
    if tops:
        out[COUNTER_AGES + 12 + ((tops - 1) // 3) % 4] = 1.0
    return out


class Explorer(nn.Module):
    """Readings plus one point for the finger (tip, axis in the normal slot), with a flag bit (7-d points),
    through its own PointNet++ to an actor (12 logits) and a critic.

    With ``recency`` every point gets one more feature (8-d points): exp(-age / RECENCY_STEPS) for a reading
    and, for the finger, that of the newest reading (0 before any).  A cloud is a set, so without it the
    explorer cannot tell which reading just came, which a contour-following move depends on.

    With ``counters`` the finger point also carries `explorer_counters` (COUNTER_FEATURES more channels, zero
    on the readings), which go past the PointNet++ straight to the actor and critic: counts over a cloud are
    what a max-pooled set network gets wrong, and an expert that counts cannot be imitated without them.
    """

    def __init__(self, num_actions: int = 12, recency: bool = False, counters: bool = False):
        super().__init__()
        self.recency, self.counters = bool(recency), bool(counters)
        self.point_channels = 7 + self.recency
        extra = COUNTER_FEATURES if self.counters else 0
        self.channels = self.point_channels + extra
        self.encoder = PointNet2(in_features=4 + self.recency)
        self.actor = mlp([1024 + extra, 256, 128, num_actions], last_activation=False)
        self.critic = mlp([1024 + extra, 256, 128, 1], last_activation=False)
        nn.init.orthogonal_(self.actor[-1].weight, 0.01)  # near-uniform first policy (CleanRL)
        nn.init.zeros_(self.actor[-1].bias)

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if points.shape[-1] != self.channels:
            raise ValueError(f"explorer points with {points.shape[-1]} channels; this explorer reads {self.channels} "
                             f"(recency={self.recency}, counters={self.counters})")
        feature = self.encoder(points[..., :self.point_channels], mask)
        if self.counters:
            feature = torch.cat([feature, points[:, 0, self.point_channels:]], dim=-1)  # the finger's counters
        return self.actor(feature), self.critic(feature).squeeze(-1)


def explorer_points(readings: torch.Tensor, mask: torch.Tensor, tip_pos: torch.Tensor,
                    tip_axis: torch.Tensor, ages: torch.Tensor | None = None,
                    counters: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 6) readings + finger -> (B, N + 1, 7) explorer points (flag 1 marks the finger) and mask.

    With `ages` (B, N: steps since each reading) the points get one more feature, the recency of
    `Explorer`; with `counters` (B, COUNTER_FEATURES: `explorer_counters`) COUNTER_FEATURES more, set on the
    finger point and zero on the readings.
    """
    flags = torch.zeros(*readings.shape[:2], 1, dtype=readings.dtype, device=readings.device)
    finger = torch.cat([tip_pos, tip_axis, torch.ones_like(tip_pos[:, :1])], dim=-1)[:, None]
    points = torch.cat([finger, torch.cat([readings, flags], dim=-1)], dim=1)
    if ages is not None:
        recency = torch.exp(-ages.to(readings.dtype) / RECENCY_STEPS) * mask
        newest = recency.max(1, keepdim=True).values if recency.shape[1] else recency.new_zeros(len(recency), 1)
        points = torch.cat([points, torch.cat([newest, recency], dim=1)[..., None]], dim=-1)
    if counters is not None:
        extra = points.new_zeros(*points.shape[:2], counters.shape[-1])
        extra[:, 0] = counters.to(points.dtype)
        points = torch.cat([points, extra], dim=-1)
    return points, torch.cat([torch.ones_like(mask[:, :1]), mask], dim=1)

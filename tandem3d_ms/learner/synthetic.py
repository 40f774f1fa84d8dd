"""Synthetic touch clouds sampled from the object meshes, to warm-start the discriminator without the sim.

A cloud imitates a short exploration: up to ``max_points`` surface points (with outward normals) within a
random radius of a random first touch, on the parts of the surface a finger from above and the sides can
reach (not the bottom), with the object placed as the env places it (yaw uniform, a point of the object
over the workspace centre, height shift U(-2, 2) cm) and the sensor noise applied.
"""
from __future__ import annotations

import numpy as np
import trimesh

from tandem3d_ms.env.noise import NoiseModel


class TouchSampler:
    def __init__(self, meshes: list[trimesh.Trimesh], pool: int = 20_000, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.pools = []
        for mesh in meshes:
            points, faces = trimesh.sample.sample_surface(mesh, pool * 2, seed=int(rng.integers(2**31)))
            normals = mesh.face_normals[faces]
            reachable = (normals[:, 2] > -0.5) & (points[:, 2] > 0.004)
            self.pools.append((points[reachable][:pool], normals[reachable][:pool]))

    def sample(self, rng: np.random.Generator, batch: int, noise: NoiseModel, max_points: int = 32,
               min_points: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(clouds (B, max_points, 6), mask (B, max_points), labels (B,))."""
        clouds = np.zeros((batch, max_points, 6), dtype=np.float32)
        mask = np.zeros((batch, max_points), dtype=bool)
        labels = rng.integers(len(self.pools), size=batch)
        for b, label in enumerate(labels):
            points, normals = self.pools[label]
            first = points[rng.integers(len(points))]
            radius = rng.uniform(0.01, 0.15)
            near = np.flatnonzero(np.linalg.norm(points - first, axis=1) < radius)
            k = int(rng.integers(min_points, max_points + 1))
            chosen = rng.choice(near, size=min(k, len(near)), replace=False)
            p, n = points[chosen].copy(), normals[chosen].copy()
            if noise.localization_mean > 0:  # Rayleigh-distributed shift in the tangent plane
                sigma = noise.localization_mean / np.sqrt(np.pi / 2)
                shift = rng.normal(0, sigma, size=p.shape)
                p += shift - np.sum(shift * n, axis=1, keepdims=True) * n
            fake = rng.random(len(p)) < noise.contact_prob * 20  # fakes are rare per step, common per cloud
            if fake.any():  # a reading somewhere on a finger near the cloud
                p[fake] += rng.normal(0, 0.02, size=(fake.sum(), 3))
                v = rng.normal(size=(fake.sum(), 3))
                n[fake] = v / np.linalg.norm(v, axis=1, keepdims=True)
            # Place the object as the env does: uniform yaw, a surface point over the centre, height shift.
            yaw = rng.uniform(0, 2 * np.pi)
            c, s = np.cos(yaw), np.sin(yaw)
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            over_centre = points[rng.integers(len(points))]
            offset = -rot @ np.array([over_centre[0], over_centre[1], 0.0])
            offset[2] = rng.uniform(-0.02, 0.02)
            clouds[b, :len(p), :3] = p @ rot.T + offset
            clouds[b, :len(p), 3:] = n @ rot.T
            mask[b, :len(p)] = True
        return clouds, mask, labels

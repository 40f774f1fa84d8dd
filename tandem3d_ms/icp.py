"""The ICP discriminator of the paper's Edge-ICP and PPO-ICP baselines (Experiments C).

Each object is 1,000 evenly spaced surface points (trimesh).  A cloud of readings is registered to every
object with trimesh's ICP from 36 initial yaws in [0, 360) (each starting with the centroids aligned); an
object's error is the smallest final ICP cost over the yaws.  Objects whose error is below a threshold
match, the threshold decaying linearly with the episode's steps (5e-3, minus 5e-5 per step); the
probability is spread equally over the matches (uniform when none matches).
"""
from __future__ import annotations

import numpy as np
import trimesh


class ICPDiscriminator:
    def __init__(self, meshes: list[trimesh.Trimesh], points: int = 1000, yaws: int = 36, seed: int = 0,
                 threshold: float = 5e-3, decay: float = 5e-5, max_iterations: int = 20):
        self.clouds = []
        for mesh in meshes:
            cloud, _ = trimesh.sample.sample_surface_even(mesh, points, seed=seed)
            self.clouds.append(np.asarray(cloud, dtype=np.float64))
        self.yaws = np.linspace(0.0, 2 * np.pi, yaws, endpoint=False)
        self.threshold, self.decay, self.max_iterations = threshold, decay, max_iterations
        self.num_objects = len(self.clouds)

    def errors(self, positions: np.ndarray) -> np.ndarray:
        """(K,) the smallest ICP cost of the readings' positions (N, 3) against each object."""
        positions = np.asarray(positions, dtype=np.float64)
        errors = np.full(self.num_objects, np.inf)
        if len(positions) == 0:
            return errors
        centre = positions.mean(0)
        for k, cloud in enumerate(self.clouds):
            target_centre = cloud.mean(0)
            for yaw in self.yaws:
                c, s = np.cos(yaw), np.sin(yaw)
                initial = np.eye(4)
                initial[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
                initial[:3, 3] = target_centre - initial[:3, :3] @ centre
                _, _, cost = trimesh.registration.icp(positions, cloud, initial=initial,
                                                      max_iterations=self.max_iterations, scale=False,
                                                      reflection=False)
                errors[k] = min(errors[k], float(cost))
        return errors

    def probabilities(self, positions: np.ndarray, step: int) -> np.ndarray:
        """(K,) equal probability over the objects matching within the threshold at this step."""
        errors = self.errors(positions)
        matches = errors < max(self.threshold - self.decay * step, 0.0)
        if not matches.any():
            return np.full(self.num_objects, 1.0 / self.num_objects)
        return matches / matches.sum()

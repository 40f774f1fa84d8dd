"""Scripted explorers: policies that need no training, for demos, benchmarks and as baselines.

An explorer maps the env's observation dict (unbatched, as ``CPUGymWrapper`` returns it) to an action.
"""
from __future__ import annotations

import numpy as np

# Actions (see tandem3d_ms.tasks.ACTION_NAMES): 2 * axis for +, 2 * axis + 1 for -.
DOWN = 5


class RandomExplorer:
    """Uniformly random moves (the paper's Random-walk explorer)."""

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> int:
        return int(self.rng.integers(12))


class TouchSeekingExplorer:
    """Descends onto the object, then keeps returning to its last reading: most of its moves touch.

    Far from the last reading (or with none yet) it translates towards it (or down); near it, it makes a
    random move, so the finger wanders over the surface around its contacts.
    """

    def __init__(self, seed: int | None = None, near: float = 0.02):
        self.rng = np.random.default_rng(seed)
        self.near = near

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> int:
        count = int(obs["num_readings"])
        if count == 0:
            return DOWN if self.rng.random() < 0.8 else int(self.rng.integers(12))
        target = np.asarray(obs["readings"])[count - 1, :3]
        offset = target - np.asarray(obs["tip_pos"])
        if np.linalg.norm(offset) > self.near and self.rng.random() < 0.7:
            return self._towards(offset)
        if self.rng.random() < 0.5:  # press into the surface again, against its normal
            return self._towards(-np.asarray(obs["readings"])[count - 1, 3:])
        return int(self.rng.integers(12))

    @staticmethod
    def _towards(direction: np.ndarray) -> int:
        """The translation along the axis that best follows `direction`."""
        axis = int(np.argmax(np.abs(direction)))
        return 2 * axis + (0 if direction[axis] > 0 else 1)


EXPLORERS = {"random": RandomExplorer, "touch-seeking": TouchSeekingExplorer}

"""Counts over a cloud of readings that the contour expert (``baselines.explorers.ContourExplorer``) moves
by and that the explorer network is handed (``learner.models.explorer_counters``): a reading is on a side or
on top by its normal."""
from __future__ import annotations

import numpy as np

SIDE_NORMAL_Z = 0.7  # a reading whose normal has |z| below this is on a side, one with z at or above it on top


def contour_counts(readings: np.ndarray) -> tuple[int, int]:
    """(side readings, run of top readings at the end) among `readings` (N, 6, oldest first), as the contour
    expert counts them (``models.explorer_counters`` hands the same counts to the explorer network)."""
    normal_z = np.asarray(readings, dtype=np.float64)[:, 5]
    on_top = normal_z[::-1] >= SIDE_NORMAL_Z
    tops = len(on_top) if on_top.all() else int(np.argmin(on_top))
    return int((np.abs(normal_z) < SIDE_NORMAL_Z).sum()), tops

"""Tactile sensor noise of the paper (Experiments B, "Sensor Noise").

* Contact noise: with probability ``contact_prob`` per step (and only on a step without a real reading) the
  sensor reports a fake reading at an area-uniform random point of the finger's sensing surface.  The
  finger does not stop for it.
* Localisation noise: a real reading is displaced along the finger surface by a random distance whose mean
  is ``localization_mean`` (metres), in a uniformly random tangent direction; the normal is re-derived from
  the finger surface at the displaced point.  The distance is Rayleigh distributed: the magnitude of an
  isotropic Gaussian error in the tangent plane.

In both cases the reported normal is the one a real contact at that point of the finger would give: the
object's outward normal, i.e. opposite to the finger's outward normal there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tandem3d_ms.agents.disco_finger import FINGER, FingerGeometry


@dataclass(frozen=True)
class NoiseModel:
    contact_prob: float = 0.0  # probability per step of a fake reading (0.001 = 0.1 %)
    localization_mean: float = 0.0  # mean displacement of a real reading along the finger, metres

    def __post_init__(self):
        if not (0.0 <= self.contact_prob <= 1.0):
            raise ValueError(f"contact_prob={self.contact_prob!r}; expected a probability in [0, 1]")
        if not (0.0 <= self.localization_mean < 0.05):
            raise ValueError(f"localization_mean={self.localization_mean!r}; expected metres in [0, 0.05)")

    def fake_reading(self, rng: np.random.Generator, finger_pos: np.ndarray, finger_rot: np.ndarray,
                     geometry: FingerGeometry = FINGER) -> np.ndarray | None:
        """Finger pose: apex position and 3x3 rotation, workspace frame.  A fake reading (6,) in the workspace frame with probability contact_prob, else None."""
        if self.contact_prob == 0.0 or rng.random() >= self.contact_prob:
            return None
        point, normal = geometry.sample_sensing_surface(rng, 1)
        return np.concatenate([finger_pos + finger_rot @ point[0], -(finger_rot @ normal[0])])

    def displace(self, rng: np.random.Generator, reading: np.ndarray, finger_pos: np.ndarray,
                 finger_rot: np.ndarray, geometry: FingerGeometry = FINGER) -> np.ndarray:
        """The reading (6,) moved along the finger surface by the localisation noise."""
        if self.localization_mean == 0.0:
            return reading.copy()
        sigma = self.localization_mean / np.sqrt(np.pi / 2.0)  # Rayleigh mean = sigma * sqrt(pi / 2)
        distance = rng.rayleigh(sigma)
        local = finger_rot.T @ (reading[:3] - finger_pos)
        surface_point, normal = geometry.project(local[None])
        direction = rng.normal(size=(1, 3))  # projected onto the tangent plane by walk()
        moved, moved_normal = geometry.walk(surface_point, direction, np.array([distance]))
        return np.concatenate([finger_pos + finger_rot @ moved[0], -(finger_rot @ moved_normal[0])])


NOISE_PRESETS = {
    "none": NoiseModel(0.0, 0.0),
    "low": NoiseModel(0.00025, 0.0005),  # 0.025 % contact noise, 0.5 mm localisation noise
    "high": NoiseModel(0.001, 0.002),  # 0.1 % contact noise, 2 mm localisation noise (the real DISCO)
}


def make_noise(noise: str | NoiseModel | dict | None = "none", contact_prob: float | None = None,
               localization_mean: float | None = None) -> NoiseModel:
    """A preset name ('none', 'low', 'high'), a dict of fields or a NoiseModel; explicit values override."""
    if noise is None:
        noise = "none"
    if isinstance(noise, str):
        if noise not in NOISE_PRESETS:
            raise ValueError(f"noise={noise!r}; expected one of {sorted(NOISE_PRESETS)}, a dict or a NoiseModel")
        model = NOISE_PRESETS[noise]
    elif isinstance(noise, dict):
        model = NoiseModel(**noise)
    elif isinstance(noise, NoiseModel):
        model = noise
    else:
        raise ValueError(f"noise={noise!r}; expected one of {sorted(NOISE_PRESETS)}, a dict or a NoiseModel")
    return NoiseModel(model.contact_prob if contact_prob is None else contact_prob,
                      model.localization_mean if localization_mean is None else localization_mean)


def displace_readings(rng: np.random.Generator, readings: np.ndarray, localization_mean: np.ndarray,
                      geometry: FingerGeometry = FINGER, step: float = 1e-3) -> np.ndarray:
    """Readings (n, 6) that were taken, moved as localisation noise of mean `localization_mean` (n,) moves a
    reading: along the finger surface, the normal re-derived there (``NoiseModel.displace``).

    A stored reading does not keep the finger's pose, so the finger is taken upright (its axis along +z, as
    the explorer holds it unless it rotates): a reading whose object normal points up lies on the tip's
    hemisphere, where the normal fixes the contact; any other on the sensing cylinder, at a height drawn
    uniformly along it.  `step` is the walk's step (``FingerGeometry.walk``).
    """
    readings = np.asarray(readings, dtype=np.float64)
    mean = np.broadcast_to(np.asarray(localization_mean, dtype=np.float64), (len(readings),))
    if np.any(mean < 0):
        raise ValueError(f"localization_mean={mean.min()!r}; expected metres >= 0")
    point, normal = readings[:, :3], readings[:, 3:]
    finger_normal = -normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    on_tip = finger_normal[:, 2] < -1e-3
    side = finger_normal.copy()
    side[:, 2] = 0.0
    side /= np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)
    r = geometry.radius
    local = np.where(on_tip[:, None], np.array([0.0, 0.0, r]) + r * finger_normal, r * side)
    local[~on_tip, 2] = rng.uniform(r, geometry.sensing_top, int((~on_tip).sum()))
    apex = point - local
    distance = rng.rayleigh(np.maximum(mean, 1e-12) / np.sqrt(np.pi / 2.0))  # Rayleigh of that mean
    distance = np.where(mean > 0, distance, 0.0)
    moved, moved_normal = geometry.walk(local, rng.normal(size=(len(readings), 3)), distance, step=step)
    return np.concatenate([apex + moved, -moved_normal], axis=-1)


def check_noise_levels(levels) -> tuple[float, float, float] | None:
    """The env's `noise_levels` (share of episodes, highest contact probability, highest localisation mean in
    metres), or None; refused with a clear error when malformed."""
    if levels is None:
        return None
    try:
        share, contact, localization = (float(v) for v in levels)
    except (TypeError, ValueError):
        raise ValueError(f"noise_levels={levels!r}; expected (share, contact_prob, localization_mean)") from None
    NoiseModel(contact, localization)  # refuses levels out of range
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"noise_levels={levels!r}: share {share!r}; expected a share in [0, 1]")
    return share, contact, localization


# The paper's Fig. 4 sweep (``tandem3d noise-sweep``): from the low preset up to 2.4 % contact noise and to
# 10 mm localisation noise, one kind raised at a time.
CONTACT_SWEEP = (0.00025, 0.001, 0.006, 0.012, 0.024)
LOCALIZATION_SWEEP = (0.0005, 0.002, 0.004, 0.007, 0.010)

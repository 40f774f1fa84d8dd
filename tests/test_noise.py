"""Sensor noise: fake-reading rate, displacement magnitudes, and that noisy readings stay on the finger."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import make_env, requires_objects, touching_rollout
from tandem3d_ms.agents import FINGER
from tandem3d_ms.env.noise import NOISE_PRESETS, NoiseModel, displace_readings, make_noise


def test_presets_match_the_paper():
    assert make_noise("low") == NoiseModel(0.00025, 0.0005)
    assert make_noise("high") == NoiseModel(0.001, 0.002)
    assert make_noise("none") == NoiseModel(0.0, 0.0)
    assert make_noise("low", contact_prob=0.5).contact_prob == 0.5
    assert make_noise({"contact_prob": 0.1, "localization_mean": 0.003}) == NoiseModel(0.1, 0.003)
    with pytest.raises(ValueError, match="contact_prob"):
        NoiseModel(contact_prob=1.5)
    with pytest.raises(ValueError, match="noise"):
        make_noise("loud")
    assert set(NOISE_PRESETS) == {"none", "low", "high"}


def test_sensing_surface_samples_are_area_uniform_and_on_the_finger(rng):
    points, normals = FINGER.sample_sensing_surface(rng, 200_000)
    projected, projected_normals = FINGER.project(points)
    np.testing.assert_allclose(points, projected, atol=1e-12)
    np.testing.assert_allclose(normals, projected_normals, atol=1e-9)
    assert np.all(points[:, 2] >= -1e-12) and np.all(points[:, 2] <= FINGER.sensing_top + 1e-12)
    hemi, cyl = FINGER.sensing_area()
    on_hemisphere = np.mean(points[:, 2] < FINGER.radius - 1e-12)
    assert abs(on_hemisphere - hemi / (hemi + cyl)) < 0.005
    # Uniform on the cylinder: equal counts in equal height bands.
    z = points[points[:, 2] > FINGER.radius, 2]
    counts, _ = np.histogram(z, bins=7, range=(FINGER.radius, FINGER.sensing_top))
    assert counts.min() / counts.max() > 0.95


@pytest.mark.slow
@pytest.mark.parametrize("mean", [0.0005, 0.002, 0.01])
def test_localisation_noise_moves_readings_by_the_given_mean_along_the_finger(rng, mean):
    model = NoiseModel(0.0, mean)
    rot = Rotation.from_euler("xyz", [0.3, -0.5, 1.0]).as_matrix()
    pos = np.array([0.05, -0.02, 0.1])
    points, normals = FINGER.sample_sensing_surface(rng, 2000)
    shifts = []
    for p, n in zip(points, normals):
        true = np.concatenate([pos + rot @ p, -(rot @ n)])
        noisy = model.displace(rng, true, pos, rot)
        local = rot.T @ (noisy[:3] - pos)
        on_surface, finger_normal = FINGER.project(local)
        np.testing.assert_allclose(local, on_surface, atol=1e-9)  # still on the finger
        assert FINGER.is_sensing(local)
        np.testing.assert_allclose(noisy[3:], -(rot @ finger_normal), atol=1e-9)  # normal re-derived
        shifts.append(np.linalg.norm(noisy[:3] - true[:3]))
    shifts = np.array(shifts)
    # Straight-line distance: a hair below the along-surface distance, and clamping at the sensing edge.
    assert abs(shifts.mean() - mean) < 0.06 * mean, shifts.mean()
    assert shifts.std() > 0.3 * mean  # a distribution, not a constant


def test_stored_readings_are_displaced_along_an_upright_finger_by_the_given_mean(rng):
    n, mean = 4000, 0.004
    top = np.tile([0.1, 0.2, 0.05, 0.0, 0.0, 1.0], (n, 1))  # a reading on a face looking up: the tip touched it
    moved = displace_readings(rng, top, np.full(n, mean))
    centre = top[0, :3] + [0.0, 0.0, FINGER.radius]  # the tip hemisphere's centre
    np.testing.assert_allclose(np.linalg.norm(moved[:, :3] - centre, axis=1), FINGER.radius, atol=1e-9)
    np.testing.assert_allclose(moved[:, 3:], -(moved[:, :3] - centre) / FINGER.radius, atol=1e-9)  # re-derived
    along = FINGER.radius * np.arccos(np.clip(moved[:, 5], -1.0, 1.0))  # the arc walked on the hemisphere
    assert abs(along.mean() - mean) < 0.04 * mean, along.mean()
    assert along.std() > 0.3 * mean
    side = np.tile([0.1, 0.2, 0.05, 1.0, 0.0, 0.0], (n, 1))  # a side face: the sensing cylinder touched it
    moved = displace_readings(rng, side, np.full(n, mean))
    above = moved[:, 2] > side[0, 2] + 1e-9  # moved up from the contact: still on the cylinder
    assert 0.3 < above.mean() < 0.7
    axis = side[0, :2] + [FINGER.radius, 0.0]  # the finger's axis, behind the side face's normal
    np.testing.assert_allclose(np.linalg.norm(moved[above, :2] - axis, axis=1), FINGER.radius, atol=1e-6)
    np.testing.assert_array_equal(displace_readings(rng, top, np.zeros(n)), top)  # no noise, no move
    with pytest.raises(ValueError, match="localization_mean"):
        displace_readings(rng, top, np.full(n, -0.001))


def test_contact_noise_rate_matches_its_probability(rng):
    p = 0.01
    model = NoiseModel(p, 0.0)
    pos, rot = np.zeros(3), np.eye(3)
    n = 50_000
    fakes = [model.fake_reading(rng, pos, rot) for _ in range(n)]
    hits = [f for f in fakes if f is not None]
    assert abs(len(hits) - p * n) < 4 * np.sqrt(n * p * (1 - p))
    for f in hits[:100]:
        surface, normal = FINGER.project(f[:3][None])
        np.testing.assert_allclose(f[:3], surface[0], atol=1e-12)
        np.testing.assert_allclose(f[3:], -normal[0], atol=1e-9)
    assert NoiseModel(0.0, 0.0).fake_reading(rng, pos, rot) is None


@requires_objects
def test_env_fake_readings_follow_the_rate_and_lie_on_the_finger():
    p = 0.05
    env = make_env(contact_prob=p, object_ids=["025_mug"])
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    steps = fakes = 0
    for step in range(1500):
        obs, _, _, _, info = env.step(4 if step % 2 else 5)  # free space: no real contact
        steps += 1
        if info["fake_reading"]:
            fakes += 1
            reading = obs["readings"][min(int(obs["num_readings"]), 512) - 1]
            local = base.finger_rot.T @ (reading[:3] - base.finger_pos)
            np.testing.assert_allclose(local, FINGER.project(local[None])[0][0], atol=1e-5)
            assert np.all(np.isnan(info["true_readings"][min(int(obs["num_readings"]), 512) - 1]))
    env.close()
    assert abs(fakes - p * steps) < 4 * np.sqrt(steps * p * (1 - p))
    assert int(info["count_fake_readings"]) == fakes


@requires_objects
def test_env_localisation_noise_displaces_true_readings():
    env = make_env(noise="high", contact_prob=0.0)
    shifts = []
    for seed in range(12):
        obs, info = touching_rollout(env, seed, 100)[-1]
        n = min(int(obs["num_readings"]), 512)
        shifts.append(np.linalg.norm(obs["readings"][:n, :3] - info["true_readings"][:n, :3], axis=1))
    env.close()
    shifts = np.concatenate(shifts)
    assert len(shifts) > 100
    assert abs(shifts.mean() - 0.002) < 0.0003

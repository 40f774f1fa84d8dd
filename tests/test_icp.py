"""The ICP discriminator of the Edge-ICP / PPO-ICP baselines."""
from __future__ import annotations

import numpy as np
import trimesh

from conftest import requires_objects
from tandem3d_ms.baselines.icp import ICPDiscriminator
from tandem3d_ms.env.objects import YCB10, resolve_objects


@requires_objects
def test_icp_ranks_the_true_object_first_on_its_own_surface_at_a_random_yaw():
    meshes = [asset.surface for asset in resolve_objects(YCB10)]
    icp = ICPDiscriminator(meshes, yaws=12, max_iterations=15)
    rng = np.random.default_rng(0)
    for label in (1, 5, 8):  # sugar box, pitcher, mug
        points, _ = trimesh.sample.sample_surface(meshes[label], 40, seed=label)
        yaw = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        placed = points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [0.05, -0.03, 0.01]
        errors = icp.errors(placed)
        assert int(np.argmin(errors)) == label, f"{YCB10[label]}: errors {np.round(errors, 4)}"
        # At the step whose threshold has just fallen below the second-best error, the true object alone
        # matches; a step earlier more may.
        second = np.sort(errors)[1]
        step = int(np.ceil((icp.threshold - second) / icp.decay)) + 1
        assert icp.threshold - icp.decay * step > errors[label], np.round(errors, 4)
        probs = icp.match_probabilities(errors, step)
        assert probs[label] == 1.0 and np.isclose(probs.sum(), 1.0), np.round(errors, 4)
    assert np.allclose(icp.probabilities(np.zeros((0, 3)), step=0), 0.1)


def test_icp_from_the_heights_as_read_tells_a_short_object_from_a_tall_one_of_the_same_section():
    """Two upright cylinders of the same radius, 5 and 15 cm tall, and readings of the short one's top (the
    top face and its rim, where a finger coming down first touches) at the short one's height.  ICP starts
    from the heights as read: the short one fits, the tall one (no surface at that height but its side) does
    not.  With the centroids aligned in z as well, the tall one's top fits the readings as well as the short
    one's, and the two cannot be told apart."""
    short, tall = (trimesh.creation.cylinder(radius=0.04, height=h, sections=64) for h in (0.05, 0.15))
    for mesh in (short, tall):
        mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])  # base at z = 0, as the objects stand
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    rim = np.stack([0.04 * np.cos(angles), 0.04 * np.sin(angles), np.full(12, 0.05)], 1)
    face = np.stack([0.02 * np.cos(angles[::3]), 0.02 * np.sin(angles[::3]), np.full(4, 0.05)], 1)
    readings = np.concatenate([rim, face]) + [0.03, -0.02, 0.005]  # moved in x-y, and a table 5 mm higher
    kept = ICPDiscriminator([short, tall], yaws=4).errors(readings)
    centred = ICPDiscriminator([short, tall], yaws=4, keep_heights=False).errors(readings)
    assert kept[0] < 4e-3 and kept[1] > 3 * kept[0], kept
    assert abs(centred[1] - centred[0]) < 0.5 * (kept[1] - kept[0]), (kept, centred)


def test_icp_error_is_the_root_mean_square_distance_in_metres():
    """Readings 1 mm outside two opposite faces of a cube: no rigid move brings both sides closer, so the
    error is 1 mm (the threshold of 5 mm is read in the same unit)."""
    icp = ICPDiscriminator([trimesh.creation.box(extents=(0.1, 0.1, 0.1))], yaws=4)
    # The object as a symmetric 1 cm grid over the cube's faces, so the readings' centroid is the cube's.
    grid = np.stack(np.meshgrid(*[np.linspace(-0.05, 0.05, 11)] * 3, indexing="ij"), -1).reshape(-1, 3)
    icp.clouds = [grid[np.isclose(np.abs(grid), 0.05).any(1)]]
    faces = icp.clouds[0][np.isclose(np.abs(icp.clouds[0][:, 0]), 0.05)]
    readings = faces + np.sign(faces[:, :1]) * [1e-3, 0, 0]
    assert np.isclose(icp.errors(readings)[0], 1e-3, rtol=0.01), icp.errors(readings)
    assert icp.errors(faces)[0] < 1e-6  # on the object's own points: no error


@requires_objects
def test_the_search_matches_exactly_the_objects_whose_least_error_is_below_the_threshold():
    """``ICPSearch`` runs an object's yaws only until one is below the threshold; as the threshold falls
    (later steps, same cloud) it goes on.  Its matches must be those of the full minimum at every step."""
    meshes = [asset.surface for asset in resolve_objects(YCB10[:4])]
    icp = ICPDiscriminator(meshes, yaws=24, max_iterations=10)
    points, _ = trimesh.sample.sample_surface(meshes[1], 8, seed=3)
    points = points + [0.01, 0.02, 0.0]
    errors = np.array([min(icp.register(points, k, yaw) for yaw in icp.yaws) for k in range(4)])
    assert np.allclose(icp.errors(points), errors)
    search = icp.search(points)
    thresholds = sorted(set(np.round(np.concatenate([errors * 1.001, errors * 0.999, [5e-3, 0.0]]), 9)),
                        reverse=True)
    assert search.matches(thresholds[0]).all()
    assert (search.next_yaw < 24).any(), "every yaw ran although the first threshold matches every object"
    for threshold in thresholds:
        assert np.array_equal(search.matches(threshold), errors < threshold), (threshold, errors)
    search.run_all()
    assert np.allclose(search.best, errors)


@requires_objects
def test_the_yaws_run_side_by_side_give_trimeshs_errors_to_the_last_bit():
    """``register_yaws`` is trimesh's ICP for many yaws at once; the table's cells (and their journals) were
    run with one or the other, so the two must agree exactly, on clouds of every size and on every object."""
    meshes = [asset.surface for asset in resolve_objects(YCB10)]
    icp = ICPDiscriminator(meshes, yaws=12)
    rng = np.random.default_rng(0)
    for trial in range(12):
        source, target, count = rng.integers(10), int(rng.integers(10)), int(rng.integers(1, 80))
        points, _ = trimesh.sample.sample_surface(meshes[source], count, seed=trial)
        points = points + [rng.normal(0, 0.01), rng.normal(0, 0.01), rng.normal(0, 0.002)]
        reference = np.array([icp.register(points, target, yaw) for yaw in icp.yaws])
        side_by_side = icp.register_yaws(points, target, icp.yaws)
        assert np.array_equal(side_by_side, reference), (trial, count, side_by_side - reference)
        assert icp.register_yaws(points, target, icp.yaws[5:6])[0] == reference[5]

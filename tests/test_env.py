"""TactileRecognize-v0: registration, actions, contact geometry, placement, determinism, errors."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
import trimesh
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
from scipy.spatial.transform import Rotation

from conftest import make_env, requires_objects, touching_rollout
from tandem3d_ms.agents import FINGER
from tandem3d_ms.experiments.viz import object_mesh_in_workspace
from tandem3d_ms.tasks.tactile_recognize import (ROTATION_STEP, TOUCH_SEPARATION, TRANSLATION_STEP,
                                                 WORKSPACE_HIGH)

pytestmark = requires_objects


def placed_mesh(env, info):
    base = env.unwrapped
    return object_mesh_in_workspace(base.object_assets[int(info["object_id"])].surface, info["object_pose"])


def test_both_ids_make_the_env_with_discrete_actions():
    for env_id in ("TactileRecognize-v0", "tandem3d_ms:TactileRecognize-v0"):
        env = gym.make(env_id, object_ids=["025_mug"])
        assert env.unwrapped.single_action_space == gym.spaces.Discrete(12)
        obs, info = env.reset(seed=0)
        assert obs["extra"]["readings"].shape == (1, 512, 6) and env.unwrapped.object_name == "025_mug"
        env.close()


def test_observations_follow_maniskills_layout_and_info_values_are_tensors():
    """ManiSkill's conventions: the agent / extra hooks, "state" as one vector, every info value a batched
    tensor, success and fail named, step(None) as no move."""
    env = gym.make("TactileRecognize-v0", object_ids=["025_mug"])
    obs, info = env.reset(seed=0)
    assert set(obs) == {"agent", "extra"}
    assert set(obs["agent"]) == {"tip_pos", "tip_axis", "finger_pose"}
    assert set(obs["extra"]) == {"readings", "num_readings", "new_reading", "reading_steps", "steps"}
    for _ in range(30):
        obs, _, terminated, _, info = env.step(5)  # down onto the mug
    assert all(isinstance(v, torch.Tensor) and v.shape[0] == 1 for part in obs.values() for v in part.values())
    assert all(isinstance(v, torch.Tensor) and v.shape[:1] == (1,) for v in info.values()), \
        {k: type(v) for k, v in info.items()}
    assert not info["success"].any() and not info["fail"].any() and not terminated.any()
    assert int(obs["extra"]["num_readings"][0, 0]) > 0
    base = env.unwrapped
    pose, counts, readings = base.finger_pose(), dict(base.counts), base.num_readings
    obs, _, _, _, info = env.step(None)  # no move: the finger stays, no reading, no move counted
    np.testing.assert_allclose(obs["agent"]["finger_pose"][0].numpy(), pose, atol=1e-6)
    assert base.counts == counts and base.num_readings == readings and not bool(obs["extra"]["new_reading"])
    assert not any(bool(info[k]) for k in base.MOVE_FLAGS)
    env.close()
    flat = CPUGymWrapper(gym.make("TactileRecognize-v0", object_ids=["025_mug"], obs_mode="state"))
    vector, _ = flat.reset(seed=0)
    assert vector.shape == (3 + 3 + 7 + 512 * 6 + 1 + 1 + 512 + 1,) and flat.observation_space.contains(vector)
    flat.close()


def test_episodes_truncate_at_2000_steps(env):
    env.reset(seed=0)
    for step in range(1, 2001):
        _, _, terminated, truncated, _ = env.step(4 if step % 2 else 5)  # up and down in free space
        assert not terminated
        assert truncated == (step == 2000)


def test_observation_and_info_layout(env):
    """The flat dict the project's code reads (FlatObservations over CPUGymWrapper)."""
    obs, info = env.reset(seed=3)
    assert set(obs) == {"readings", "num_readings", "tip_pos", "tip_axis", "finger_pose", "new_reading",
                        "reading_steps", "steps"}
    assert obs["readings"].shape == (512, 6) and int(obs["num_readings"]) == 0
    np.testing.assert_allclose(obs["tip_pos"], [0, 0, 0.30], atol=1e-6)
    np.testing.assert_allclose(obs["tip_axis"], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(obs["finger_pose"], [0, 0, 0.30, 1, 0, 0, 0], atol=1e-6)
    assert env.observation_space.contains(obs)
    assert info["object_pose"].shape == (7,) and info["true_readings"].shape == (512, 6)
    for flag in ("blocked", "out_of_bounds", "touched_object", "touched_mount", "touched_table", "fake_reading"):
        assert flag in info


@pytest.mark.parametrize("action", range(12))
def test_each_action_moves_the_apex_as_specified(env, action):
    env.reset(seed=0)
    base = env.unwrapped
    pos0, rot0 = base.finger_pos.copy(), base.finger_rot.copy()
    obs, _, _, _, info = env.step(action)
    assert not info["blocked"] and not info["out_of_bounds"]
    axis, sign = action % 6 // 2, 1 if action % 2 == 0 else -1
    if action < 6:
        expected = pos0.copy()
        expected[axis] += sign * TRANSLATION_STEP
        np.testing.assert_allclose(obs["tip_pos"], expected, atol=1e-6)
        np.testing.assert_allclose(base.finger_rot, rot0, atol=1e-9)
    else:
        np.testing.assert_allclose(obs["tip_pos"], pos0, atol=1e-6)  # rotations are about the apex
        rotvec = np.zeros(3)
        rotvec[axis] = sign * ROTATION_STEP
        expected = Rotation.from_rotvec(rotvec).as_matrix() @ rot0  # about the workspace axis
        np.testing.assert_allclose(base.finger_rot, expected, atol=1e-9)
    # PhysX holds the finger where the env says it is.
    link_pose = base.agent.finger_link.pose
    np.testing.assert_allclose(link_pose.p[0].numpy(), obs["tip_pos"], atol=1e-5)
    q = link_pose.q[0].numpy()
    np.testing.assert_allclose(Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), base.finger_rot, atol=1e-5)


def test_a_misspelled_reset_option_is_refused(env):
    with pytest.raises(ValueError, match="reset option 'object' is unknown.*'object_name'"):
        env.reset(seed=0, options={"object": "025_mug"})
    env.reset(seed=0, options={"object_name": "025_mug"})
    assert env.unwrapped.object_name == "025_mug"


@pytest.mark.parametrize("bad", [12, -1, 3.0, "1", True, np.array([1, 2]), np.array([0.5]),
                                 np.zeros((1, 1, 1), dtype=int)])
def test_bad_actions_raise_value_error_naming_the_value(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_valid_action_forms_are_accepted(env):
    env.reset(seed=0)
    for action in (1, np.int64(0), np.array(2), np.array([3]), np.array([4.0], np.float32), torch.tensor([5])):
        env.step(action)


def test_move_out_of_the_workspace_is_refused(env):
    obs, _ = env.reset(seed=0)
    for _ in range(5):  # 0.30 -> 0.35 m, the top of the box
        obs, _, _, _, info = env.step(4)
        assert not info["out_of_bounds"]
    np.testing.assert_allclose(obs["tip_pos"][2], WORKSPACE_HIGH[2], atol=1e-6)
    obs2, _, _, _, info = env.step(4)
    assert info["out_of_bounds"] and not info["blocked"]
    np.testing.assert_allclose(obs2["tip_pos"], obs["tip_pos"])
    assert int(info["count_out_of_bounds"]) == 1


@pytest.mark.slow
def test_readings_lie_on_the_object_surface_with_its_normal(env):
    """Noise-free readings: within 2 mm of the mesh, normal along the mesh's local outward normal."""
    distances, face_angles, gradient_angles, count = [], [], [], 0
    for seed in range(24):
        _, info = touching_rollout(env, seed, 120)[-1]
        n = int(info["num_readings"])
        if n == 0:
            continue
        readings = info["true_readings"][:n].astype(np.float64)
        mesh = placed_mesh(env, info)
        closest, distance, triangle = trimesh.proximity.closest_point(mesh, readings[:, :3])
        distances.append(distance)
        cos = np.sum(mesh.face_normals[triangle] * readings[:, 3:], axis=1)
        face_angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
        # Off the surface, the outward direction is unambiguous: from the surface to the reading.
        outside = (distance > 3e-4) & ~mesh.contains(readings[:, :3])
        away = readings[outside, :3] - closest[outside]
        cos = np.sum(away / np.linalg.norm(away, axis=1, keepdims=True) * readings[outside, 3:], axis=1)
        gradient_angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
        np.testing.assert_allclose(np.linalg.norm(readings[:, 3:], axis=1), 1.0, atol=1e-5)
        count += n
    distances, face_angles, gradient_angles = map(np.concatenate, (distances, face_angles, gradient_angles))
    assert count > 200 and len(gradient_angles) > 100
    assert distances.max() < 2e-3, f"a reading {distances.max() * 1000:.2f} mm off the surface"
    # Face normals of a scanned mesh are noisy and undefined on rims and edges: a loose bound on the tail.
    assert np.median(face_angles) < 10.0 and np.percentile(face_angles, 90) < 35.0
    assert np.median(gradient_angles) < 5.0 and gradient_angles.max() < 60.0  # never flipped


@pytest.mark.slow
def test_finger_never_penetrates(env):
    """After every step the finger's capsule is outside the mesh, by more than the touch distance."""
    axis_heights = np.linspace(FINGER.axis_low, FINGER.axis_high, 40)
    checked = 0
    for seed in range(6):
        obs, info = env.reset(seed=100 + seed)
        mesh = placed_mesh(env, info)
        from tandem3d_ms.baselines.explorers import TouchSeekingExplorer
        explorer = TouchSeekingExplorer(seed=seed)
        base = env.unwrapped
        for _ in range(100):
            obs, _, _, _, info = env.step(explorer.act(obs))
            axis = base.finger_pos + (base.finger_rot @ np.stack([0 * axis_heights, 0 * axis_heights,
                                                                   axis_heights])).T
            assert not mesh.contains(axis).any()
            clearance = trimesh.proximity.closest_point(mesh, axis)[1].min() - FINGER.radius
            assert clearance > 0.5 * TOUCH_SEPARATION
            lowest = (base.finger_pos + base.finger_rot @ [0, 0, FINGER.radius])[2] - FINGER.radius
            assert lowest > base.table_shift  # above the table
            checked += 1
    assert checked == 600


def test_the_tip_separation_physx_reports_is_its_distance_to_the_mesh(env):
    """Over the sugar box top, with the tip pointing down from the surface to 4 mm above it, the least
    separation PhysX reports is the hemisphere's distance to the mesh, and 1 mm inside it is a touch.  PhysX's capsule alone missed
    the triangles under its cap at some of these points (5 mm apart reported with the tip 0.04 mm in,
    which let the finger through the lid); the finger's extra sphere shape is what makes it exact."""
    _, info = env.reset(seed=3, options={"object_name": "004_sugar_box"})
    base = env.unwrapped
    mesh = placed_mesh(env, info)
    pose = info["object_pose"]
    to_world = Rotation.from_quat(pose[[4, 5, 6, 3]])
    # A grid over the top, and the point where the finger went through (object frame).
    xy = [(-0.0136, -0.0013)] + [(x, y) for x in np.linspace(-0.03, 0.03, 7) for y in np.linspace(-0.012, 0.012, 3)]
    errors, flat = [], 0
    for x, y in xy:
        top = to_world.apply([x, y, 0.2]) + pose[:3]
        hits, _, faces = mesh.ray.intersects_location([top], [[0, 0, -1.0]])
        highest = np.argmax(hits[:, 2])
        if mesh.face_normals[faces[highest], 2] < 0.98:
            continue  # a crease of the scan: "above the surface" is not along the vertical there
        flat += 1
        for height in (-1e-3, 0.0, 0.5e-3, 2e-3, 4e-3):
            apex = hits[highest] + [0, 0, height]
            separation, _ = base._query(apex, np.eye(3))
            if height < 0:  # a sub-step into the lid: PhysX's depth is rough there, but it is a touch
                assert separation <= TOUCH_SEPARATION, (x, y, separation)
                continue
            centre = apex + [0, 0, FINGER.radius]
            expected = trimesh.proximity.closest_point(mesh, centre[None])[1][0] - FINGER.radius
            errors.append(abs(separation - expected))
    assert flat > 15
    assert max(errors) < 3e-4, f"PhysX's separation is off by up to {max(errors) * 1000:.2f} mm"


@pytest.mark.slow
def test_placement_covers_the_workspace_centre(env):
    yaws, heights, xs = [], [], []
    for seed in range(150):
        _, info = env.reset(seed=seed)
        pose = info["object_pose"]
        assert np.all(np.abs(pose[:2]) <= WORKSPACE_HIGH[:2] + 1e-9)
        assert abs(pose[2] - env.unwrapped.table_shift) < 1e-6 and abs(pose[2]) <= 0.02 + 1e-9
        rot = Rotation.from_quat(pose[[4, 5, 6, 3]])
        np.testing.assert_allclose(rot.apply([0, 0, 1]), [0, 0, 1], atol=1e-6)  # upright
        mesh = placed_mesh(env, info)
        hit = mesh.ray.intersects_any([[0, 0, 1.0]], [[0, 0, -1.0]])[0]
        if not hit:  # PhysX and trimesh may disagree on a ray that grazes an edge
            line = [[0, 0, z] for z in np.linspace(*mesh.bounds[:, 2], 50)]
            assert trimesh.proximity.closest_point(mesh, line)[1].min() < 1e-3
        yaws.append(rot.as_euler("xyz")[2])
        heights.append(pose[2])
        xs.append(pose[0])
    assert np.std(yaws) > 1.4 and np.ptp(heights) > 0.03 and np.ptp(xs) > 0.05
    counts = np.bincount([env.reset(seed=s)[1]["object_id"] for s in range(200)], minlength=10)
    assert counts.min() > 5  # every object is drawn


def test_reset_options_choose_the_object(env):
    _, info = env.reset(seed=0, options={"object_name": "019_pitcher_base"})
    assert env.unwrapped.object_name == "019_pitcher_base" and int(info["object_id"]) == 5
    _, info = env.reset(seed=0, options={"object_id": 3})
    assert env.unwrapped.object_name == "006_mustard_bottle" and int(info["object_id"]) == 3
    with pytest.raises(ValueError, match="object_name"):
        env.reset(seed=0, options={"object_name": "999_nothing"})
    with pytest.raises(ValueError, match="object_id"):
        env.reset(seed=0, options={"object_id": 10})


def _trajectory(env, seed, steps=150):
    rollout = touching_rollout(env, seed, steps)
    return (np.stack([o["finger_pose"] for o, _ in rollout]), rollout[-1][0]["readings"].copy(),
            rollout[-1][1]["object_pose"].copy())


def test_a_seed_reproduces_an_episode_exactly():
    env = make_env(noise="high", contact_prob=0.02)
    first = _trajectory(env, 7)
    other = _trajectory(env, 8)
    again = _trajectory(env, 7)
    env.close()
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[2], other[2])


def test_unseeded_resets_give_new_episodes_and_a_seed_replays_them(env):
    def poses(first_seed):
        env.reset(seed=first_seed)
        return [env.reset()[1]["object_pose"].copy() for _ in range(12)]

    a, b = poses(5), poses(5)
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
    assert len({tuple(np.round(p, 6)) for p in a}) == 12  # every autoreset is a new episode
    ids = {int(env.reset()[1]["object_id"]) for _ in range(40)}
    assert len(ids) >= 6


def _fast_and_dense_rollouts() -> list:
    """Touch-seeking rollouts of 20 seeds with both path checks, in one fresh process."""
    import tandem3d_ms  # noqa: F401  (registers the env in this process)

    fast, dense = make_env(path_check="fast"), make_env(path_check="dense")
    out = []
    for seed in range(20):
        a, b = touching_rollout(fast, seed, 160), touching_rollout(dense, seed, 160)
        out.append([(np.asarray(o["finger_pose"]), bool(i["blocked"]), np.asarray(o["readings"]),
                     int(i["count_physx_queries"])) for o, i in (step for pair in zip(a, b) for step in pair)])
    fast.close()
    dense.close()
    return out


@pytest.mark.slow
def test_fast_path_check_equals_dense_substepping():
    """Skipping provably free sub-poses changes nothing: same poses, contacts and readings on >= 3,000 moves.
    (Run in a fresh process: PhysX's contact points can depend on what the process simulated before.)"""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        episodes = pool.submit(_fast_and_dense_rollouts).result()
    moves = touches = 0
    for steps in episodes:
        fast, dense = steps[0::2], steps[1::2]
        for (pose_a, blocked_a, _, _), (pose_b, blocked_b, _, _) in zip(fast, dense):
            np.testing.assert_array_equal(pose_a, pose_b)
            assert blocked_a == blocked_b
            touches += int(blocked_a)
            moves += 1
        np.testing.assert_array_equal(fast[-1][2], dense[-1][2])
        assert fast[-1][3] < dense[-1][3]
    assert moves >= 3000 and touches > 300


def _touch_seeking_rollouts(near_queries: bool) -> list:
    """Touch-seeking rollouts of 20 seeds, in one fresh process; without near queries every query reports
    contacts out to FINGER_CONTACT_OFFSET."""
    import tandem3d_ms  # noqa: F401
    from tandem3d_ms.tasks import tactile_recognize

    if not near_queries:
        tactile_recognize.NEAR_CONTACT_OFFSET = tactile_recognize.FINGER_CONTACT_OFFSET
    env = make_env()
    out = []
    for seed in range(20):
        out.append([(np.asarray(o["finger_pose"]), bool(i["blocked"]), np.asarray(o["readings"]))
                    for o, i in touching_rollout(env, seed, 160)])
    env.close()
    return out


@pytest.mark.slow
def test_near_queries_change_no_move_and_no_reading():
    """Queries close to a surface report contacts only out to NEAR_CONTACT_OFFSET (cheaper): the same poses,
    touches and readings as queries that report them out to FINGER_CONTACT_OFFSET, on >= 3,000 moves."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        near = pool.submit(_touch_seeking_rollouts, True).result()
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        far = pool.submit(_touch_seeking_rollouts, False).result()
    moves = touches = 0
    for a, b in zip(near, far):
        for (pose_a, blocked_a, readings_a), (pose_b, blocked_b, readings_b) in zip(a, b):
            np.testing.assert_array_equal(pose_a, pose_b)
            assert blocked_a == blocked_b
            np.testing.assert_array_equal(readings_a, readings_b)
            touches += int(blocked_a)
            moves += 1
    assert moves >= 3000 and touches > 300


def _rollouts_after(contour_episodes: int) -> list:
    """In one fresh process: `contour_episodes` noise-free contour episodes in another env (closed after),
    then touch-seeking rollouts of 10 seeds in a new env; their poses and readings."""
    import tandem3d_ms  # noqa: F401
    from tandem3d_ms.baselines.explorers import ContourExplorer

    if contour_episodes:
        other = make_env(noise="none")
        for seed in range(contour_episodes):
            explorer = ContourExplorer(seed=seed)
            obs, _ = other.reset(seed=2**31 + seed)
            for _ in range(150):
                obs, *_ = other.step(explorer.act(obs))
        other.close()
    env = make_env()
    out = [[(np.asarray(o["finger_pose"]), np.asarray(o["readings"])) for o, _ in touching_rollout(env, seed, 160)]
           for seed in range(10)]
    env.close()
    return out


@pytest.mark.slow
def test_readings_do_not_depend_on_what_ran_before_in_the_process():
    """The same moves give the same readings in a fresh process and after other episodes in that process."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    runs = []
    for before in (0, 3):
        with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
            runs.append(pool.submit(_rollouts_after, before).result())
    readings = 0
    for a, b in zip(*runs):
        for (pose_a, readings_a), (pose_b, readings_b) in zip(a, b):
            np.testing.assert_array_equal(pose_a, pose_b)
            np.testing.assert_array_equal(readings_a, readings_b)
        readings += int(np.any(a[-1][1] != 0, axis=1).sum())
    assert readings > 100


def _rollouts_after_a_freed_env(free_one_first: bool) -> list:
    """In one fresh process: (optionally) an env made, reset and freed, then touch-seeking rollouts of 20
    seeds in a new env; their poses."""
    import gc

    import tandem3d_ms  # noqa: F401

    if free_one_first:
        other = make_env(noise="none")
        other.reset(seed=2)
        other.close()
        del other
        gc.collect()
    env = make_env()
    out = [[np.asarray(o["finger_pose"]) for o, _ in touching_rollout(env, seed, 160)] for seed in range(20)]
    env.close()
    return out


@pytest.mark.slow
def test_a_freed_env_does_not_change_the_moves_of_the_next_one():
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    runs = []
    for free_one_first in (False, True):
        with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
            runs.append(pool.submit(_rollouts_after_a_freed_env, free_one_first).result())
    for a, b in zip(*runs):
        for pose_a, pose_b in zip(a, b):
            np.testing.assert_array_equal(pose_a, pose_b)


def test_missing_assets_name_the_download_command_and_variable(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="download_asset ycb.*TANDEM3D_OBJECT_DIR"):
        gym.make("TactileRecognize-v0", object_ids=["025_mug"], object_dir=str(tmp_path))
    with pytest.raises(FileNotFoundError, match="TANDEM3D_OBJECT_DIR"):
        gym.make("TactileRecognize-v0", object_dir=str(tmp_path / "nowhere"))
    monkeypatch.delenv("TANDEM3D_OBJECT_DIR", raising=False)
    monkeypatch.setenv("MS_ASSET_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="download_asset ycb"):  # not among the packaged YCB10
        gym.make("TactileRecognize-v0", object_ids=["011_banana"])


def test_bad_kwargs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="noise"):
        gym.make("TactileRecognize-v0", noise="medium")
    tall = tmp_path / "pole"  # a 1 m pole: the finger would start inside it
    tall.mkdir()
    trimesh.creation.cylinder(radius=0.02, height=1.0).apply_translation([0, 0, 0.5]).export(tall / "collision.obj")
    with pytest.raises(ValueError, match="'pole' is 1.000 m tall.*at most 0.270 m"):
        gym.make("TactileRecognize-v0", object_ids=["pole"], object_dir=str(tmp_path))
    with pytest.raises(ValueError, match="num_envs"):
        gym.make("TactileRecognize-v0", num_envs=4)
    with pytest.raises(ValueError, match="collision"):
        gym.make("TactileRecognize-v0", collision="voxels")
    with pytest.raises(ValueError, match="robot_uids='panda'; expected 'disco_finger'"):
        gym.make("TactileRecognize-v0", robot_uids="panda")


def test_mount_and_table_block_without_a_reading(env):
    """Touches of the non-sensing mount and of the table stop the finger but give no reading."""
    base = env.unwrapped
    env.reset(seed=0, options={"object_name": "024_bowl"})
    # Table: go down at a corner of the workspace, away from the object.
    for action in [0] * 14 + [2] * 14:
        env.step(action)
    assert np.linalg.norm(base.object_pose[:2] - base.finger_pos[:2]) > 0.12
    for _ in range(40):
        obs, _, _, _, info = env.step(5)
        if info["blocked"]:
            break
    assert info["touched_table"] and not info["touched_object"] and int(obs["num_readings"]) == 0
    assert base.finger_pos[2] - base.table_shift < 0.0025  # stopped within a sub-step of the table
    # Mount: lay the finger horizontal and lower it; where its upper end lands on the object first,
    # the touch is on the mount.
    mount_hits = readings = 0
    for seed in range(40):
        obs, info = env.reset(seed=seed)
        for _ in range(6):  # pitch to horizontal (90 deg) about the apex, well above every object
            obs, _, _, _, info = env.step(8)
        for _ in range(25):  # descend: the mount end, 11 cm from the apex, may come down on the object
            obs, _, _, _, info = env.step(5)
            if info["blocked"]:
                break
        if info["touched_mount"]:
            mount_hits += 1
            readings += int(obs["new_reading"])
    assert mount_hits > 0 and readings == 0


@requires_objects
def test_a_finger_already_inside_the_object_is_let_out(env, monkeypatch):
    """PhysX can under-report a surface on the way in; a finger left inside must not be blocked for good:
    a move that takes it no deeper goes on (here: up, out of the sugar box's top)."""
    heights = {}
    for escape in (False, True):
        obs, info = env.reset(seed=0, options={"object_name": "004_sugar_box"})
        base = env.unwrapped
        if not escape:
            monkeypatch.setattr(base, "_escape", lambda *args: None)
        top = base.table_shift + base.object_assets[base.object_id].height
        base.finger_pos = np.array([0.0, 0.0, top - 0.03])  # 3 cm into the box
        base.agent.teleport(base.finger_pos, base.finger_rot)
        base._separation_bound = 0.0
        obs, _, _, _, info = env.step(4)  # up
        heights[escape] = float(obs["tip_pos"][2]) - (top - 0.03)
        monkeypatch.undo()
    assert heights[False] == pytest.approx(0.0, abs=1e-6)  # without the escape: stuck where it is
    assert heights[True] > 0.005


@requires_objects
def test_a_deep_contact_made_up_by_physx_does_not_hold_the_finger(env, monkeypatch):
    """Beside the potted meat can, under its lid's rim, PhysX reports a 33 mm deep contact whose point lies
    26 mm outside the can, when it reports contacts out to FINGER_CONTACT_OFFSET: it blocked every move away
    (the finger pressed there for the rest of the episode).  Contacts whose point lies outside the true
    surface are ignored; the finger backs off.  A near query (out to NEAR_CONTACT_OFFSET) does not see it."""
    from tandem3d_ms.tasks import tactile_recognize

    moved, blocked = {}, {}
    for case in ("far, trusting PhysX", "far", "near"):
        env.reset(seed=10, options={"object_name": "010_potted_meat_can"})
        base = env.unwrapped
        if case.startswith("far"):
            monkeypatch.setattr(tactile_recognize, "NEAR_CONTACT_OFFSET", tactile_recognize.FINGER_CONTACT_OFFSET)
        if case == "far, trusting PhysX":
            monkeypatch.setattr(base, "_phantom", lambda *args: False)
        base.finger_pos = np.array([-0.038, -0.027, 0.063])  # where a contour-following episode came to press
        base.agent.teleport(base.finger_pos, base.finger_rot)
        base._separation_bound = 0.0
        start = base.finger_pos.copy()
        _, _, _, _, info = env.step(1)  # -x: away from the can's side
        moved[case], blocked[case] = base.finger_pos - start, info["blocked"]
        monkeypatch.undo()
    assert np.allclose(moved["far, trusting PhysX"], 0.0) and blocked["far, trusting PhysX"]  # stuck
    for case in ("far", "near"):
        np.testing.assert_allclose(moved[case], [-TRANSLATION_STEP, 0, 0], atol=1e-9)
        assert not blocked[case]


@requires_objects
def test_the_table_is_the_floor_of_the_workspace(env):
    """On a lowered table the tip goes below z = 0: down to the table at a corner (a touch, not out of
    bounds), and into the bowl to its bottom (a reading, where a floor at z = 0 left the finger going down
    for the rest of the episode)."""
    seeds = [s for s in range(60) if env.reset(seed=s, options={"object_name": "024_bowl"}) and
             env.unwrapped.table_shift < -0.012][:3]
    assert seeds
    base = env.unwrapped
    for seed in seeds:
        env.reset(seed=seed, options={"object_name": "024_bowl"})
        for _ in range(40):  # straight down at the centre, over the bowl
            obs, _, _, _, info = env.step(5)
            assert not info["out_of_bounds"]
            if obs["new_reading"]:
                break
        assert obs["new_reading"] and info["touched_object"]
        env.reset(seed=seed, options={"object_name": "024_bowl"})
        for action in [0] * 14 + [2] * 14:  # a corner, away from the bowl
            env.step(action)
        for _ in range(40):
            obs, _, _, _, info = env.step(5)
            assert not info["out_of_bounds"]
            if info["blocked"]:
                break
        assert info["touched_table"] and int(obs["num_readings"]) == 0
        assert base.finger_pos[2] < 0.0 and 0.0 <= base.finger_pos[2] - base.table_shift < 0.0025


@pytest.mark.parametrize("noise", ["none", "low", "high", "training levels"])
def test_a_saved_state_replays_the_same_readings_poses_and_steps(noise):
    """get_state_dict / set_state_dict (and the flat get_state / set_state) bring an episode back: the same
    moves then give the same readings, poses and step counts, noise and its randomness included, also
    after a reset to another seed and object in between; under every noise preset, and with the training
    noise levels (an episode's own raised level)."""
    from tandem3d_ms.baselines.explorers import TouchSeekingExplorer

    env = make_env(noise="low", noise_levels=(1.0, 0.024, 0.01)) if noise == "training levels" else \
        make_env(noise=noise)
    base = env.unwrapped
    explorer = TouchSeekingExplorer(seed=5)
    obs, _ = env.reset(seed=5, options={"object_name": "006_mustard_bottle"})
    for _ in range(30):
        obs, *_ = env.step(explorer.act(obs))
    saved, flat = base.get_state_dict(), base.get_state()
    moves = []

    def play(obs, choose):
        out = []
        for i in range(25):
            obs, _, _, _, info = env.step(choose(obs, i))
            out.append((obs["readings"][:int(obs["num_readings"])].copy(), obs["finger_pose"].copy(),
                        int(obs["steps"]), bool(info["fake_reading"]), int(info["object_id"])))
        return out

    first = play(obs, lambda o, i: moves.append(explorer.act(o)) or moves[-1])
    assert first[-1][2] == 55 and len(first[-1][0]) > len(first[0][0])  # it touched on the way
    for restore in (lambda: base.set_state_dict(saved), lambda: base.set_state(flat)):
        env.reset(seed=99, options={"object_name": "025_mug"})  # another episode in between
        restore()
        assert base.object_name == "006_mustard_bottle" and base.counts["steps"] == 30
        again = play(None, lambda o, i: moves[i])
        for a, b in zip(first, again):
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])
            assert a[2:] == b[2:]
    with pytest.raises(ValueError, match="expected a TactileRecognize-v0 state with 'task'"):
        base.set_state_dict({"articulations": saved["articulations"]})
    env.close()

"""Scripted-explorer demonstrations for the learner's warm start, and the edge-follower they come from."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import make_env, requires_objects
from tandem3d_ms.baselines.explorers import ContourExplorer, EdgeFollowerExplorer, InfoGainExplorer, lattice_targets
from tandem3d_ms.learner.models import COUNTER_AGES, COUNTER_FEATURES, RECENCY_STEPS, explorer_counters, explorer_points
from tandem3d_ms.learner.recognition import explorer_batch
from tandem3d_ms.train.demonstrations import (cloud_batch, label_returns, load_demonstrations, record_demonstrations,
                                        save_demonstrations, step_batch, step_inputs)


@requires_objects
@pytest.mark.parametrize("explorer_class", [EdgeFollowerExplorer, ContourExplorer])
def test_edge_followers_circle_the_object_in_their_height_band(env, explorer_class):
    for seed, name in enumerate(["005_tomato_soup_can", "010_potted_meat_can"]):
        explorer = explorer_class(seed=seed, readings_per_level=1000)  # one level only
        obs, _ = env.reset(seed=seed, options={"object_name": name})
        heights = []
        for _ in range(120):
            obs, _, _, _, info = env.step(explorer.act(obs))
            count = int(obs["num_readings"])
            if obs["new_reading"] and abs(obs["readings"][count - 1, 5]) < 0.7:
                heights.append(float(obs["tip_pos"][2]))
        count = int(obs["num_readings"])
        readings = obs["readings"][:count]
        side = readings[np.abs(readings[:, 5]) < 0.7]
        assert len(side) >= 8, f"{name}: {len(side)} side readings"
        # Around the object: the side normals point in at least three quadrants of directions.
        quadrants = {int(np.floor((np.arctan2(n[1], n[0]) + np.pi) / (np.pi / 2))) % 4 for n in side[:, 3:]}
        assert len(quadrants) >= 3, f"{name}: side normals cover quadrants {quadrants}"
        # At the contour's height: the finger's apex stayed in one 1 cm band while it touched the sides.
        assert np.ptp(heights) <= 0.011, f"{name}: apex heights {np.round(heights, 3)}"


@requires_objects
def test_the_contour_expert_is_a_function_of_the_observation(env):
    """What DAgger needs: the same observation gives the same move, whatever came before."""
    expert, fresh = ContourExplorer(), ContourExplorer()
    obs, _ = env.reset(seed=3)
    seen = 0
    for _ in range(80):
        action = expert.expert_action(obs)
        assert fresh.expert_action(obs) == action
        seen += int(obs["num_readings"]) > 0
        obs, _, _, _, _ = env.step(action)
    assert seen > 40 and int(obs["num_readings"]) >= 8


@requires_objects
def test_demonstrations_are_seeded_and_consistent(tmp_path):
    first = record_demonstrations(2, steps=40, num_workers=1, seed=3, noise="low")
    second = record_demonstrations(2, steps=40, num_workers=1, seed=3, noise="low")
    for a, b in zip(first, second):
        assert a["label"] == b["label"] and np.array_equal(a["actions"], b["actions"])
        assert np.array_equal(a["readings"], b["readings"])
    for demo in first:
        assert len(demo["actions"]) == len(demo["counts"]) == len(demo["tip_pos"]) == 40
        assert len(demo["reading_steps"]) == len(demo["readings"]) == demo["counts"][-1] + (
            demo["reading_steps"][-1:] == 40).sum()
        assert np.all(np.diff(demo["counts"]) >= 0)
    path = save_demonstrations(tmp_path / "demos.pt", first)
    loaded = load_demonstrations(path)
    assert all(np.array_equal(a["readings"], b["readings"]) for a, b in zip(first, loaded))
    # Batches: prefixes keep the labels and are turned about z only (heights and |normals| kept).
    rng = np.random.default_rng(0)
    clouds, mask, labels = cloud_batch(first, rng, 16, max_points=8)
    assert clouds.shape == (16, 8, 6) and set(labels.tolist()) <= {d["label"] for d in first}
    heights = {round(float(z), 4) for d in first for z in d["readings"][:, 2]}
    assert all(round(float(z), 4) in heights for z in clouds[..., 2][mask])
    assert torch.allclose(clouds[..., 3:][mask].norm(dim=-1), torch.ones(int(mask.sum())), atol=1e-4)
    points, point_mask, actions, returns = step_batch(first, rng, 8, max_points=8)
    assert points.shape[0] == 8 and points.shape[2] == 7 and point_mask[:, 0].all() and (points[:, 0, 6] == 1).all()
    assert torch.isnan(returns).all()  # not labelled yet


class CountingDiscriminator:
    """Confidence = readings / 4: the episode ends at the fourth reading, always predicting object 2."""
    num_objects = 10

    def predict(self, readings, mask):
        confidence = mask.sum(1).float() / 4
        return None, torch.full((len(mask),), 2), confidence


def test_returns_are_the_papers_reward_discounted_from_the_end():
    readings = np.zeros((6, 6), np.float32)
    readings[:, 0] = [0.0, 0.02, 0.025, 0.05, 0.07, 0.09]  # the third is within 1 cm of the second: not novel
    demo = dict(label=2, readings=readings, reading_steps=np.array([2, 3, 5, 7, 8, 9]),
                actions=np.zeros(10, np.int64))
    never = dict(label=2, readings=np.zeros((3, 6), np.float32), reading_steps=np.array([1, 2, 3]),
                 actions=np.zeros(10, np.int64))
    ended = label_returns(CountingDiscriminator(), [demo, never], threshold=0.98, gamma=0.5, max_points=8,
                          touch_reward=0.1)
    assert ended == 0.5
    # Ends after step 7 (the fourth reading): reward 1 + 0.1 at step 7, 0.1 at steps 2 and 3 (5 is not novel).
    rewards = np.array([0, 0.1, 0.1, 0, 0, 0, 1.1])
    expected = [sum(rewards[s] * 0.5 ** (s - t) for s in range(t, 7)) for t in range(7)]
    assert np.allclose(demo["returns"][:7], expected) and np.isnan(demo["returns"][7:]).all()
    assert np.isnan(never["returns"]).all()


def test_the_recorder_refuses_an_unknown_explorer_and_bad_counts():
    import pytest

    with pytest.raises(ValueError, match="explorer='wander'"):
        record_demonstrations(1, explorer="wander")
    with pytest.raises(ValueError, match="steps=0"):
        record_demonstrations(1, steps=0)


@pytest.mark.slow
@requires_objects
def test_demonstrations_move_as_the_expert_they_are_asked_for():
    """Demonstrations of the sliding expert (what the trainer's --no-expert-back-off records) replay as its
    moves (no random moves here), which are not the backing-off expert's."""
    # Two workers, so that the recording runs in worker processes: recorded in this process (one worker), it
    # made test_env's fast/dense path comparison, run later in the same process, see one reading differ
    # (same poses and touches, another contact point), which that test does not see otherwise.
    demo = record_demonstrations(2, steps=60, num_workers=2, seed=2, noise="none", explorer="contour",
                                 explorer_kwargs=dict(epsilon=0.0, back_off=False))[0]
    sliding, backing = ContourExplorer(back_off=False), ContourExplorer()
    agree = {True: 0, False: 0}
    for t in range(60):
        count = int(demo["counts"][t])
        readings = np.zeros((64, 6), np.float32)
        readings[:count] = demo["readings"][:count]
        steps = np.zeros(64, np.int64)
        steps[:count] = demo["reading_steps"][:count]
        obs = dict(readings=readings, num_readings=np.int32(count), tip_pos=demo["tip_pos"][t],
                   reading_steps=steps, steps=np.int32(t))
        agree[True] += backing.expert_action(obs) == demo["actions"][t]
        agree[False] += sliding.expert_action(obs) == demo["actions"][t]
    assert agree[False] == 60 and agree[True] < 60, agree


@requires_objects
def test_not_go_back_never_revisits_a_pose_while_a_fresh_one_is_reachable(env):
    from scipy.spatial.transform import Rotation

    from tandem3d_ms.baselines.explorers import NotGoBackExplorer, lattice_targets, moved_poses, pose_key

    explorer = NotGoBackExplorer(seed=0)
    obs, _ = env.reset(seed=4)
    fresh_choices = 0
    for _ in range(150):
        visited_before = set(explorer.visited)
        action = explorer.act(obs)
        targets = lattice_targets(obs["finger_pose"])
        here = pose_key(obs["finger_pose"])
        unexplored = [t for t in targets if t not in visited_before | {here}]
        if unexplored:
            assert targets[action] in unexplored
            fresh_choices += 1
        obs, _, _, _, _ = env.step(action)
    assert fresh_choices > 100
    # In free space the targets are what the moves reach: from the start, as lattice keys; from a tilted,
    # turned pose, every move as positions and rotations (a rotation composed on the wrong side, or about
    # the finger's own axes, would reach another pose), and Info-gain's assumed reading is the apex there
    # with the normal against the tip axis.
    obs, _ = env.reset(seed=4)
    start = lattice_targets(obs["finger_pose"])
    for action in (0, 6, 9):
        moved, _, _, _, info = env.step(action)
        assert not info["blocked"]
        assert pose_key(moved["finger_pose"]) == start[action]
        obs, _ = env.reset(seed=4)

    def tilted():
        obs, _ = env.reset(seed=4)
        for action in (8, 10, 10, 6):
            obs, _, _, _, _ = env.step(action)
        return obs

    start = tilted()
    positions, rotations = moved_poses(start["finger_pose"])
    hypotheses = InfoGainExplorer().hypotheses(start, list(range(12)))
    for action in range(12):
        moved, _, _, _, info = env.step(action)
        assert not info["blocked"]
        np.testing.assert_allclose(positions[action], moved["finger_pose"][:3], atol=1e-5)
        w, x, y, z = moved["finger_pose"][3:7]
        np.testing.assert_allclose(rotations[action], Rotation.from_quat([x, y, z, w]).as_matrix(), atol=1e-5)
        np.testing.assert_allclose(hypotheses[action, :3], moved["finger_pose"][:3], atol=1e-5)
        np.testing.assert_allclose(hypotheses[action, 3:], -np.asarray(moved["tip_axis"]), atol=1e-5)
        tilted()


@pytest.mark.slow
@requires_objects
def test_recency_inputs_from_demonstrations_equal_the_envs():
    """The explorer's 8-d input (with each reading's recency) is the same whether built from a recorded
    demonstration (behaviour cloning) or from the env's observation (rollouts and evaluation)."""
    demo = record_demonstrations(1, steps=60, num_workers=1, seed=5, noise="low")[0]
    env = make_env(noise="low", max_episode_steps=100)
    obs, _ = env.reset(seed=5)  # episode k of record_demonstrations(seed=5) has seed 5 + k
    compared = 0
    for t, action in enumerate(demo["actions"]):
        cloud, ages, tip = step_inputs(demo, t, max_points=8)
        if len(cloud):
            expected, expected_mask = explorer_points(
                torch.from_numpy(cloud[None]), torch.ones(1, len(cloud), dtype=torch.bool),
                torch.from_numpy(tip[None, :3]), torch.from_numpy(tip[None, 3:]), torch.from_numpy(ages[None]))
            points, mask = explorer_batch({k: np.asarray(v)[None] for k, v in obs.items()}, 8, recency=True)
            assert points.shape[-1] == 8 and torch.equal(mask, expected_mask)
            torch.testing.assert_close(points, expected)
            # The newest reading's recency is exp(-steps since it came / RECENCY_STEPS), and the finger's too.
            since = int(obs["steps"]) - int(obs["reading_steps"][int(obs["num_readings"]) - 1])
            assert np.isclose(float(points[0, -1, 7]), np.exp(-since / RECENCY_STEPS), atol=1e-6)
            assert np.isclose(float(points[0, 0, 7]), np.exp(-since / RECENCY_STEPS), atol=1e-6)
            compared += 1
        obs, _, _, _, _ = env.step(int(action))
        if obs["new_reading"]:
            assert int(obs["reading_steps"][int(obs["num_readings"]) - 1]) == int(obs["steps"]) == t + 1
    env.close()
    assert compared >= 20


def test_counters_count_what_the_contour_expert_counts():
    side, top = [0, 0, 0.05, 1.0, 0, 0], [0, 0, 0.08, 0, 0, 1.0]
    readings = np.array([side, side, side, top, top, top, top], np.float32)
    counters = explorer_counters(readings, newest_age=6)
    hot = np.flatnonzero(counters)
    assert list(hot) == [6, COUNTER_AGES + 2, COUNTER_AGES + 4 + 3, COUNTER_AGES + 12 + 1]  # age, age % 4, sides % 8, (tops - 1) // 3
    assert explorer_counters(readings, newest_age=50)[COUNTER_AGES - 1] == 1.0  # ages past the one-hot: its last slot
    assert not explorer_counters(readings[:0], None).any()
    assert np.flatnonzero(explorer_counters(readings[:3], 0))[-1] == COUNTER_AGES + 4 + 3  # no top run: no slot


@requires_objects
def test_counter_inputs_from_demonstrations_equal_the_envs():
    """With counters, behaviour cloning (step_batch over a demonstration) and the env's observation
    (explorer_batch) give the finger point the same counts, and they follow the env's step count."""
    demo = record_demonstrations(1, steps=80, num_workers=1, seed=5, noise="low")[0]
    env = make_env(noise="low", max_episode_steps=100)
    obs, _ = env.reset(seed=5)
    from_env = []
    for action in demo["actions"]:
        points, _ = explorer_batch({k: np.asarray(v)[None] for k, v in obs.items()}, 8, recency=True, counters=True)
        assert points.shape[-1] == 8 + COUNTER_FEATURES and not points[0, 1:, 8:].any()  # on the finger only
        count = int(obs["num_readings"])
        if count:
            since = int(obs["steps"]) - int(obs["reading_steps"][count - 1])
            assert points[0, 0, 8 + min(since, COUNTER_AGES - 1)] == 1.0
        from_env.append(points[0, 0, 8:])
        obs, _, _, _, _ = env.step(int(action))
    env.close()
    rng, replay = np.random.default_rng(0), np.random.default_rng(0)
    points, _, _, _ = step_batch([demo], rng, 64, 8, recency=True, counters=True)
    for b in range(64):
        replay.integers(1)
        t = int(replay.integers(len(demo["actions"])))
        torch.testing.assert_close(points[b, 0, 8:], from_env[t])
    assert sum(bool(c.any()) for c in from_env) > 40


class ScoreDiscriminator(torch.nn.Module):
    """Object 0's logit grows with a single reading's x + y / 2 + z / 4: the further along it, the surer."""

    def forward(self, readings, mask):
        score = ((readings[..., 0] + readings[..., 1] / 2 + readings[..., 2] / 4) * mask).sum(1)
        logits = torch.zeros(len(readings), 10)
        logits[:, 0] = 50 * score
        return logits


def test_info_gain_picks_the_move_whose_assumed_reading_lowers_entropy_most():
    explorer = InfoGainExplorer(ScoreDiscriminator(), seed=0)
    pose = np.array([0.0, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0])
    obs = dict(finger_pose=pose, readings=np.zeros((4, 6), np.float32), num_readings=0)
    gains = explorer.gains(obs, list(range(12)))
    # +x is best, then +y, then +z; the turns keep the apex where it is; -z, -y, -x are worse.
    assert int(np.argmax(gains)) == 0 and np.argsort(-gains)[:3].tolist() == [0, 2, 4]
    assert gains[0] > gains[6] and np.allclose(gains[6:], gains[6]) and gains[5] < gains[6]
    assert explorer.act(obs) == 0
    explorer.visited.add(lattice_targets(pose)[0])  # +x leads to a visited pose: the next best is +y
    assert explorer.act(obs) == 2


def test_all_in_one_labels_guess_the_object_from_the_step_the_discriminator_is_sure():
    demo = dict(label=3, readings=np.zeros((6, 6), np.float32), reading_steps=np.arange(1, 7),
                tip_pos=np.zeros((10, 3), np.float32), tip_axis=np.tile([0, 0, -1.0], (10, 1)).astype(np.float32),
                counts=np.minimum(np.arange(10), 6), actions=np.full(10, 5))
    label_returns(CountingDiscriminator(), [demo], threshold=0.98, gamma=0.9, max_points=8)
    assert demo["end"] == 4  # the fourth reading came after move 4
    rng = np.random.default_rng(0)
    _, _, actions, _ = step_batch([demo], rng, 200, max_points=8, guesses=True)
    rng = np.random.default_rng(0)
    steps = [int(rng.integers(len(demo["actions"]))) for _ in range(200) if rng.integers(1) == 0]
    expected = [15 if t >= 4 else 5 for t in steps]
    assert actions.tolist() == expected and {5, 15} <= set(expected)


def _lost_obs(tip, age, count=1):
    """An observation `age` steps after the newest of `count` readings, with the finger's apex at `tip`."""
    return dict(num_readings=count, steps=10 + age, reading_steps=np.array([10] * count + [0] * 3),
                tip_pos=np.asarray(tip, dtype=np.float32))


def test_the_recovery_waits_for_its_steps_then_goes_up_over_and_down_the_centre_column():
    from tandem3d_ms.baselines.explorers import DOWN, START_HEIGHT, UP, recovery_action

    assert recovery_action(_lost_obs([0.05, 0.0, 0.1], 19), lost_after=20) is None
    assert recovery_action(_lost_obs([0.05, 0.0, 0.1], 50, count=0), lost_after=20) is None  # nothing to lose
    assert recovery_action(_lost_obs([0.05, 0.0, 0.1], 20), lost_after=20) == UP
    assert recovery_action(_lost_obs([0.05, -0.02, START_HEIGHT], 20), lost_after=20) == 1  # -x, towards 0
    assert recovery_action(_lost_obs([0.0, -0.05, START_HEIGHT], 20), lost_after=20) == 2  # +y
    assert recovery_action(_lost_obs([0.004, 0.005, 0.1], 20), lost_after=20) == DOWN


def _side_obs(reading_steps: list[int], steps: int, normal=(1.0, 0.0, 0.0), tip=(0.04, 0.01, 0.05)) -> dict:
    """Two readings (the newest last) 1 cm apart with `normal` (default: on a wall facing +x, the finger
    1 cm out from it), at the steps `reading_steps`, `steps` steps into the episode."""
    readings = np.zeros((8, 6), np.float32)
    readings[:2, :3] = [[0.03, 0.0, 0.05], [0.03, 0.01, 0.05]]
    readings[:2, 3:] = normal
    return dict(readings=readings, num_readings=np.int32(2), tip_pos=np.asarray(tip, np.float32),
                reading_steps=np.array(reading_steps + [0] * 6), steps=np.int32(steps))


def test_the_unsticking_recovery_backs_off_a_repeated_touch_and_steps_away_on_its_way_up():
    from tandem3d_ms.baselines.explorers import START_HEIGHT, UP, recovery_action

    # A touch one step after the one before: back off (-y off a side facing -y, up off a top), at once.
    assert recovery_action(_side_obs([11, 12], 12, [0, -1, 0]), lost_after=20, unstick=True) == 3
    assert recovery_action(_side_obs([11, 12], 12, [0, 0, 1]), lost_after=20, unstick=True) == UP
    assert recovery_action(_side_obs([11, 12], 12, [0, -1, 0]), lost_after=20) is None  # not asked to
    assert recovery_action(_side_obs([10, 12], 12, [0, -1, 0]), lost_after=20, unstick=True) is None  # not repeated
    assert recovery_action(_side_obs([11, 12], 13, [0, -1, 0]), lost_after=20, unstick=True) is None  # backed off
    # Lost: up, and every 4th move away (+x) from the readings' centre, until the start height.
    moves = [recovery_action(_side_obs([10, 12], 32 + k, [0, -1, 0]), lost_after=20, unstick=True) for k in range(8)]
    assert moves == [UP, UP, UP, 0, UP, UP, UP, 0]
    assert recovery_action(_side_obs([10, 12], 35, [0, -1, 0], tip=(0.05, 0.0, START_HEIGHT)), 20, unstick=True) == 1


@requires_objects
@pytest.mark.parametrize("object_id", [0, 3])
def test_a_finger_that_lost_the_object_is_brought_back_to_a_touch_on_its_surface(env, object_id):
    """Touch the top, wander off (up and 8 cm sideways) until lost, then follow the recovery alone: it must
    come back to a reading that lies on the object."""
    import trimesh

    from tandem3d_ms.baselines.explorers import DOWN, UP, recovery_action
    from tandem3d_ms.experiments.viz import object_mesh_in_workspace

    obs, info = env.reset(seed=7, options=dict(object_id=object_id))
    for _ in range(60):
        obs, _, _, _, info = env.step(DOWN)
        if obs["new_reading"]:
            break
    assert obs["new_reading"], "the descent at the centre did not touch the object"
    for move in [UP] * 4 + [0] * 8:  # 4 cm up and 8 cm along +x, where nothing is touched
        assert recovery_action(obs, lost_after=12) is None
        obs, _, _, _, info = env.step(move)
        assert not obs["new_reading"]
    count = int(obs["num_readings"])
    for _ in range(80):
        move = recovery_action(obs, lost_after=12)
        assert move is not None
        obs, _, _, _, info = env.step(move)
        if int(obs["num_readings"]) > count:
            break
    assert int(obs["num_readings"]) == count + 1, "the recovery did not get back to the object in 80 moves"
    mesh = object_mesh_in_workspace(env.unwrapped.object_assets[int(info["object_id"])].surface, info["object_pose"])
    reading = np.asarray(obs["readings"])[count]
    _, distance, _ = trimesh.proximity.closest_point(mesh, reading[None, :3])
    assert distance[0] < 2e-3


def test_the_contour_expert_backs_off_only_where_it_has_to():
    backing, sliding = ContourExplorer(), ContourExplorer(back_off=False)
    # Just touched, two steps after the reading before: backing off (+x) or straight along the wall (+y).
    assert backing.expert_action(_side_obs([10, 12], 12)) == 0
    assert sliding.expert_action(_side_obs([10, 12], 12)) == 2
    # Then the press against the wall (-x) comes one move sooner without the back-off.
    assert backing.expert_action(_side_obs([10, 12], 14)) == 1
    assert sliding.expert_action(_side_obs([10, 12], 13)) == 1
    # A reading one step after the one before: the slide touched at once, so it backs off first too.
    assert sliding.expert_action(_side_obs([11, 12], 12)) == 0
    assert sliding.expert_action(_side_obs([11, 12], 13)) == 2
    two = ContourExplorer(back_off=False, tangent_steps=2)
    assert [two.expert_action(_side_obs([10, 12], s)) for s in (12, 13, 14)] == [2, 2, 1]
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="tangent_steps"):
            ContourExplorer(tangent_steps=bad)


@requires_objects
def test_the_sliding_contour_expert_reads_more_per_move_and_never_sticks(env):
    counts = {}
    for back_off in (True, False):
        expert = ContourExplorer(back_off=back_off)
        obs, _ = env.reset(seed=0, options={"object_name": "005_tomato_soup_can"})
        for _ in range(100):
            obs, _, _, _, _ = env.step(expert.act(obs))
        count = int(obs["num_readings"])
        counts[back_off] = count
        gaps = np.diff(np.asarray(obs["reading_steps"])[:count])
        # A reading right after another (a slide that touched at once) is followed by a back-off, so two such
        # gaps never come in a row: the finger does not stay pressed on one spot.
        assert not np.any((gaps[1:] == 1) & (gaps[:-1] == 1)), gaps
        positions = np.asarray(obs["readings"])[:count, :3]
        assert len(np.unique(np.round(positions, 3), axis=0)) >= 0.8 * count
    assert counts[False] >= 1.25 * counts[True], counts


def test_the_sliding_contour_expert_slides_off_a_top_without_lifting():
    obs = _side_obs([10, 12], 12)
    obs["readings"][:2, 3:] = [0.0, 0.0, 1.0]  # two top readings
    backing, sliding = ContourExplorer(), ContourExplorer(back_off=False)
    assert [backing.expert_action(dict(obs, steps=np.int32(s))) for s in (12, 13, 14, 15)] == [4, 0, 0, 5]
    assert [sliding.expert_action(dict(obs, steps=np.int32(s))) for s in (12, 13, 14)] == [0, 0, 5]


@requires_objects
def test_demonstrations_with_the_initial_contact_go_down_until_the_first_reading():
    """The baselines' recipes record Not-go-back and Info-gain with the paper's initial contact: every move
    before the first reading is straight down, and the first reading comes from it; without it they do not."""
    from tandem3d_ms.baselines.explorers import DOWN

    seeds = 2**31 + 11  # a training seed
    with_contact = record_demonstrations(2, steps=80, num_workers=2, seed=seeds, noise="none",
                                         explorer="not-go-back", initial_contact=True)
    without = record_demonstrations(2, steps=80, num_workers=2, seed=seeds, noise="none", explorer="not-go-back")
    for demo in with_contact:
        assert len(demo["reading_steps"]) > 0, "the descent at the centre never touched"
        first = int(demo["reading_steps"][0])  # the reading came after move first - 1
        assert (demo["actions"][:first] == DOWN).all() and first > 1
        assert not (demo["actions"][first:first + 20] == DOWN).all()  # then the explorer moves as it likes
    for demo in without:
        assert not (demo["actions"][:5] == DOWN).all()

"""Scripted explorers: policies that need no training, for demos, benchmarks and as baselines.

An explorer maps the env's observation dict (unbatched and flat, as ``wrappers.make_cpu_env`` gives it) to
an action.
"""
from __future__ import annotations

import numpy as np

from tandem3d_ms.agents.disco_finger import START_QPOS
from tandem3d_ms.env.readings import SIDE_NORMAL_Z, contour_counts

# Actions (see tandem3d_ms.tasks.ACTION_NAMES): 2 * axis for +, 2 * axis + 1 for -.
DOWN = 5


def _towards(direction: np.ndarray) -> int:
    """The translation along the axis that best follows `direction`."""
    axis = int(np.argmax(np.abs(direction)))
    return 2 * axis + (0 if direction[axis] > 0 else 1)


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
            return _towards(offset)
        if self.rng.random() < 0.5:  # press into the surface again, against its normal
            return _towards(-np.asarray(obs["readings"])[count - 1, 3:])
        return int(self.rng.integers(12))


EXPLORERS = {"random": RandomExplorer, "touch-seeking": TouchSeekingExplorer}


def _horizontal_action(direction: np.ndarray) -> int:
    """The x or y translation that best follows the horizontal part of `direction`."""
    return _towards(np.array([direction[0], direction[1], 0.0]))


def _turn(direction: np.ndarray, quarter_turns: int) -> np.ndarray:
    """`direction` turned about the workspace z axis by quarter_turns * 90 degrees."""
    angle = quarter_turns * np.pi / 2
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * direction[0] - s * direction[1], s * direction[0] + c * direction[1], 0.0])


UP = 4


class EdgeFollowerExplorer:
    """Horizontal contour following (the paper's Edge-follower), with the finger pointing down.

    A touch leaves the finger about 1 mm from the surface, so every move after a touch first backs off
    1 cm along the contact normal.  The explorer descends to the first touch; from a touch on top it slides
    off the top in a random horizontal direction (lift, slide, probe down: a touch means still on top),
    goes down to `drop` below that first touch and presses back towards the object.  Then, around the
    object counter-clockwise seen from above: back off, `tangent_steps` steps along the surface tangent,
    press against the last normal until a touch; two presses that meet nothing turn the press direction by
    90 degrees (round a convex corner).  Every `readings_per_level` contour readings it goes down another
    `drop`, until the table stops it.  With probability `epsilon` a move is uniformly random instead
    (demonstrations that visit more states).
    """

    def __init__(self, seed: int | None = None, drop: float = 0.02, tangent_steps: int = 1,
                 readings_per_level: int = 8, epsilon: float = 0.0):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon={epsilon!r}; expected a probability in [0, 1]")
        self.rng = np.random.default_rng(seed)
        self.drop, self.tangent_steps = drop, tangent_steps
        self.readings_per_level, self.epsilon = readings_per_level, epsilon
        self.reset()

    def reset(self) -> None:
        self.phase = "descend"
        self.plan: list[int] = []  # moves queued before the next decision
        self.last_tip = None
        self.last_count = 0
        self.slide = np.zeros(3)  # horizontal direction off the top
        self.press = np.zeros(3)  # horizontal direction towards the object
        self.level = 0.0  # apex height of the contour
        self.misses = 0
        self.pressed = False  # the last move was a press
        self.level_readings = 0

    def act(self, obs: dict) -> int:
        count, tip = int(obs["num_readings"]), np.asarray(obs["tip_pos"], dtype=float)
        touched = count > self.last_count
        reading = np.asarray(obs["readings"])[count - 1] if count else None
        moved = self.last_tip is None or np.linalg.norm(tip - self.last_tip) > 1e-4
        action = self._next(tip, touched, reading, moved)
        self.pressed = self.phase == "press" and not self.plan and action == _horizontal_action(self.press)
        if self.epsilon and self.rng.random() < self.epsilon:
            action = int(self.rng.integers(12))
        self.last_tip, self.last_count = tip, count
        return action

    def _random_direction(self) -> np.ndarray:
        return _turn(np.array([1.0, 0.0, 0.0]), int(self.rng.integers(4)))

    def _contour_step(self, reading: np.ndarray) -> int:
        """After a contour touch: back off, step along the tangent, then press against the normal."""
        normal = np.array([reading[3], reading[4], 0.0])
        normal /= max(np.linalg.norm(normal), 1e-9)
        self.press, self.misses, self.phase = -normal, 0, "press"
        self.level_readings += 1
        if self.level_readings >= self.readings_per_level and self.level - self.drop > 0.0:
            self.level_readings, self.level = 0, self.level - self.drop
            self.plan = [_horizontal_action(normal)] + [DOWN] * int(round(self.drop / 0.01))
        else:
            self.plan = [_horizontal_action(normal)] + [_horizontal_action(_turn(normal, 1))] * self.tangent_steps
        return self.plan.pop(0)

    def _next(self, tip, touched, reading, moved) -> int:
        if self.phase == "press" and touched and abs(reading[5]) < 0.9:
            return self._contour_step(reading)
        if self.plan:
            return self.plan.pop(0)
        if self.phase == "descend":
            if not touched:
                return DOWN if moved else _horizontal_action(self._random_direction())
            if abs(reading[5]) < 0.7:  # a side: follow the contour at this height
                self.level = tip[2]
                return self._contour_step(reading)
            self.level, self.slide, self.phase = reading[2] - self.drop, self._random_direction(), "slide"
            self.plan = [_horizontal_action(self.slide), DOWN]
            return UP
        if self.phase == "slide":  # the probe down after lift and slide
            if touched or not moved:
                self.plan = [_horizontal_action(self.slide), DOWN]
                return UP
            self.phase = "down"
        if self.phase == "down":
            if tip[2] > self.level and moved and not touched:
                return DOWN
            if touched and abs(reading[5]) >= 0.7:  # still over the top: slide on
                self.phase, self.plan = "slide", [_horizontal_action(self.slide), DOWN]
                return UP
            self.press, self.misses, self.phase = -self.slide, 0, "press"
            return _horizontal_action(self.press)
        # press: a touch on top (or a blocked press) lifts; a press into nothing tries again, then turns
        if self.pressed and (touched or not moved):
            self.plan = [_horizontal_action(-self.press)]
            return UP
        if not self.pressed:
            return _horizontal_action(self.press)
        self.misses += 1
        if self.misses >= 6:  # lost in the air: find the object again from above
            self.misses, self.phase = 0, "descend"
            return DOWN
        if self.misses % 2 == 0:
            self.press = _turn(self.press, 1)
        return _horizontal_action(self.press)


EXPLORERS["edge-follower"] = EdgeFollowerExplorer


def _lattice_key(position: np.ndarray, rotation: np.ndarray) -> tuple:
    """A finger pose rounded to the action lattice (1 cm, and rotation matrices to 0.05).

    Some rotations of the 15-degree lattice have an entry exactly on a rounding boundary (+-0.125), where
    float error decides, so such a pose reached by two paths can get two keys and a heuristic takes it for
    unvisited; it is 0.5 % of the poses of a random walk.  A key without boundaries would change which moves
    Not-go-back and Info-gain make, and with them their journalled Table I episodes, so it stays."""
    return tuple(np.round(np.asarray(position) / 0.01).astype(int)) + tuple(np.round(rotation.ravel() / 0.05).astype(int))


def _pose_rotation(finger_pose: np.ndarray):
    """The scipy Rotation of a finger pose (apex position + quaternion w, x, y, z)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = finger_pose[3:7]
    return Rotation.from_quat([x, y, z, w])


def pose_key(finger_pose: np.ndarray) -> tuple:
    """The lattice key of a finger pose (apex position + quaternion w, x, y, z)."""
    return _lattice_key(np.asarray(finger_pose[:3], dtype=float), _pose_rotation(finger_pose).as_matrix())


def _turn_matrices() -> np.ndarray:
    """(6, 3, 3) the rotations of actions 6-11: 15 degrees about +x, -x, +y, -y, +z, -z."""
    from scipy.spatial.transform import Rotation

    turns = np.zeros((6, 3))
    for k in range(6):
        turns[k, k // 2] = (1.0 if k % 2 == 0 else -1.0) * np.deg2rad(15.0)
    return Rotation.from_rotvec(turns).as_matrix()


_TURNS = _turn_matrices()


def moved_poses(finger_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(12, 3) apex positions and (12, 3, 3) rotation matrices that the 12 actions aim at from
    `finger_pose` (apex position + quaternion w, x, y, z), ignoring obstacles: translations by 1 cm along
    +x, -x, +y, -y, +z, -z, then rotations by 15 degrees about the workspace axes through the apex.
    All 12 at once in numpy: the heuristics ask for every target on every step, and one scipy Rotation
    per target cost more than the simulation."""
    position = np.asarray(finger_pose[:3], dtype=float)
    rotation = _pose_rotation(finger_pose).as_matrix()
    positions = np.repeat(position[None], 12, axis=0)
    positions[np.arange(6), np.arange(6) // 2] += np.where(np.arange(6) % 2 == 0, 0.01, -0.01)
    rotations = np.concatenate([np.repeat(rotation[None], 6, axis=0), _TURNS @ rotation])
    return positions, rotations


def lattice_targets(finger_pose: np.ndarray) -> list[tuple]:
    """The lattice pose each of the 12 actions aims at from `finger_pose` (`moved_poses`, as lattice keys)."""
    positions, rotations = moved_poses(finger_pose)
    return [_lattice_key(position, rotation) for position, rotation in zip(positions, rotations)]


class NotGoBackExplorer:
    """A uniformly random move among those aiming at a finger pose not visited yet this episode (the paper's
    Not-go-back); any random move when every target has been visited."""

    def __init__(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        self.visited: set[tuple] = set()

    def reset(self) -> None:
        self.visited = set()

    def act(self, obs: dict) -> int:
        pose = np.asarray(obs["finger_pose"], dtype=float)
        self.visited.add(pose_key(pose))
        fresh = [a for a, target in enumerate(lattice_targets(pose)) if target not in self.visited]
        return int(self.rng.choice(fresh)) if fresh else int(self.rng.integers(12))


EXPLORERS["not-go-back"] = NotGoBackExplorer


class InitialContact:
    """`explorer` after an initial contact: the finger first goes straight down at the workspace centre
    until its first reading (the paper's setup places the object so that "the robot can make initial
    contact" there), or until a move down no longer lowers it; then `explorer` moves it."""

    def __init__(self, explorer):
        self.explorer = explorer
        self._last_z: float | None = None
        self._descending = True

    def reset(self) -> None:
        self.explorer.reset()
        self._last_z, self._descending = None, True

    def act(self, obs: dict) -> int:
        z = float(np.asarray(obs["tip_pos"])[2])
        stuck = self._last_z is not None and z > self._last_z - 1e-4
        self._descending = self._descending and int(obs["num_readings"]) == 0 and not stuck
        self._last_z = z
        return DOWN if self._descending else self.explorer.act(obs)


def _entropy(probs: np.ndarray) -> np.ndarray:
    return -(probs * np.log(np.clip(probs, 1e-12, None))).sum(-1)


class InfoGainExplorer:
    """The paper's Info-gain heuristic: among the moves to a finger pose not visited yet, the one whose
    assumed outcome, a reading at the apex of the fingertip hemisphere after the move (normal against the
    finger's axis), would lower the discriminator's entropy most: argmax H(p) - H(p_c).  A random move when
    every target has been visited.  `discriminator` is a ``models.Discriminator`` (or anything with its
    forward: readings (B, N, 6) and mask -> logits)."""

    def __init__(self, discriminator=None, seed: int | None = None, max_points: int = 64):
        self.discriminator = discriminator
        self.rng = np.random.default_rng(seed)
        self.max_points = max_points
        self.visited: set[tuple] = set()

    def reset(self) -> None:
        self.visited = set()

    def set_discriminator(self, discriminator) -> None:
        self.discriminator = discriminator

    def hypotheses(self, obs: dict, actions: list[int]) -> np.ndarray:
        """(len(actions), 6) the reading each move is assumed to give: apex after the move, normal -axis."""
        positions, rotations = moved_poses(np.asarray(obs["finger_pose"], dtype=float))
        actions = np.asarray(actions, dtype=int)
        # The reading's normal points against the finger's tip axis, which is the finger's -z.
        return np.concatenate([positions[actions], rotations[actions, :, 2]], axis=1)

    def gains(self, obs: dict, actions: list[int]) -> np.ndarray:
        """(len(actions),) H(p) - H(p_c) for each move's assumed reading."""
        import torch

        count = int(obs["num_readings"])
        readings = np.asarray(obs["readings"], dtype=np.float32)[max(0, count - self.max_points + 1):count]
        clouds = np.zeros((len(actions) + 1, len(readings) + 1, 6), np.float32)
        mask = np.zeros(clouds.shape[:2], bool)
        clouds[:, :len(readings)], mask[:, :len(readings)] = readings, True
        clouds[1:, -1], mask[1:, -1] = self.hypotheses(obs, actions), True  # row 0: the cloud as it is
        with torch.no_grad():
            probs = self.discriminator(torch.from_numpy(clouds), torch.from_numpy(mask)).softmax(-1).numpy()
        return _entropy(probs[0]) - _entropy(probs[1:])

    def act(self, obs: dict) -> int:
        pose = np.asarray(obs["finger_pose"], dtype=float)
        self.visited.add(pose_key(pose))
        fresh = [a for a, target in enumerate(lattice_targets(pose)) if target not in self.visited]
        if not fresh:
            return int(self.rng.integers(12))
        gains = self.gains(obs, fresh)
        best = np.flatnonzero(gains >= gains.max() - 1e-9)
        return int(fresh[int(self.rng.choice(best))])


EXPLORERS["info-gain"] = InfoGainExplorer


def touched_at_once(obs: dict) -> bool:
    """Whether the newest reading came one step after the one before it: the move that gave it touched at
    once and went (almost) nowhere, so the finger is to back off before anything else."""
    count, steps = int(obs["num_readings"]), np.asarray(obs["reading_steps"])
    return count >= 2 and int(steps[count - 1]) - int(steps[count - 2]) == 1


class ContourExplorer:
    """Edge-following as a function of the observation alone (no memory), so a network that reads the same
    observation, with each reading's recency (``models.Explorer(recency=True)``), can imitate it exactly and
    be corrected on the states it visits itself (DAgger).

    The newest reading and the steps since it came decide the move:

    * none yet: down;
    * on top (normal up): lift, slide `slide_steps` along a horizontal direction (turned by 90 degrees every
      3 top readings in a row, in case a slide is blocked), probe down; once a probe misses, go down to
      `drop` below that top reading and press back towards the object;
    * on a side: back off along the normal, `tangent_steps` steps along the tangent (counter-clockwise seen
      from above), then press against the normal, turning the press by 90 degrees every 2 misses; every
      `readings_per_level`-th side reading it goes `drop` lower instead of along the tangent;
    * lost (`lost_after` presses without a touch): back towards the readings' centre, rising every 4th move,
      then down.

    With ``back_off=False`` it skips the lift off a top and the back-off from a side, sliding on from where the
    touch left it (1-2 mm from the surface), except after a reading that came one step after the one before
    it; one move fewer per reading.

    With probability `epsilon` a move is a uniformly random translation instead (demonstrations that visit
    more states).
    """

    def __init__(self, seed: int | None = None, drop: float = 0.02, slide_steps: int = 2, readings_per_level: int = 8,
                 lost_after: int = 8, epsilon: float = 0.0, tangent_steps: int = 1, back_off: bool = True):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon={epsilon!r}; expected a probability in [0, 1]")
        self.rng = np.random.default_rng(seed)
        self.drop, self.slide_steps, self.readings_per_level = drop, slide_steps, readings_per_level
        if isinstance(tangent_steps, bool) or not isinstance(tangent_steps, (int, np.integer)) or tangent_steps < 1:
            raise ValueError(f"tangent_steps={tangent_steps!r}; expected a positive integer")
        self.lost_after, self.epsilon, self.tangent_steps = lost_after, epsilon, int(tangent_steps)
        self.back_off = bool(back_off)

    def reset(self) -> None:
        pass

    def act(self, obs: dict) -> int:
        action = self.expert_action(obs)
        if self.epsilon and self.rng.random() < self.epsilon:
            action = int(self.rng.integers(6))  # a random translation: the expert keeps the finger upright
        return action

    def expert_action(self, obs: dict) -> int:
        """The move for this observation (deterministic)."""
        count = int(obs["num_readings"])
        if count == 0:
            return DOWN
        readings = np.asarray(obs["readings"], dtype=float)[:count]
        reading, tip = readings[-1], np.asarray(obs["tip_pos"], dtype=float)
        age = int(obs["steps"]) - int(np.asarray(obs["reading_steps"])[count - 1])
        sides, tops = contour_counts(readings)
        # A touch leaves the finger 1-2 mm from the surface, which a move along it mostly keeps (a convex
        # surface recedes): it needs no backing off first, unless that move touched at once.
        back = self.back_off or touched_at_once(obs)
        if reading[5] >= SIDE_NORMAL_Z:
            return self._off_the_top(readings, reading, tip, age, tops, back)
        normal = reading[3:5] / max(float(np.linalg.norm(reading[3:5])), 1e-9)
        normal = np.array([normal[0], normal[1], 0.0]) if np.linalg.norm(reading[3:5]) > 1e-6 else np.array([1.0, 0, 0])
        if back and age == 0:
            return _horizontal_action(normal)  # back off
        age -= int(back)
        down_steps = int(round(self.drop / 0.01)) if sides % self.readings_per_level == 0 else 0
        if down_steps:  # this level is done: down instead of along the tangent
            if age < down_steps:
                return DOWN
            presses = age - down_steps
        else:
            if age < self.tangent_steps:
                return _horizontal_action(_turn(normal, 1))
            presses = age - self.tangent_steps
        if presses >= self.lost_after:
            return self._back_to_the_object(readings, tip, presses - self.lost_after)
        return _horizontal_action(_turn(-normal, presses // 2))

    def _off_the_top(self, readings, reading, tip, age, tops, back: bool) -> int:
        slide = _turn(np.array([1.0, 0.0, 0.0]), (tops - 1) // 3)
        if back and age == 0:
            return UP
        age += 1 - int(back)  # the schedule below counts from the lift
        if age <= self.slide_steps:
            return _horizontal_action(slide)
        if age == self.slide_steps + 1:
            return DOWN  # probe: a touch means still on top
        lost = age - (self.slide_steps + 2 + int(round(self.drop / 0.01)) + self.lost_after)
        if lost >= 0:
            return self._back_to_the_object(readings, tip, lost)
        if tip[2] > reading[2] - self.drop + 0.005:
            return DOWN
        return _horizontal_action(-slide)

    @staticmethod
    def _back_to_the_object(readings, tip, step: int) -> int:
        """Towards the readings' centre, every 4th move up: a move blocked without a reading (the mount, or
        the table) is left by rising until the way over the object is free, and then down onto its top."""
        if step % 4 == 3:
            return UP
        offset = readings[:, :3].mean(0) - tip
        offset[2] = 0.0
        return _horizontal_action(offset) if np.linalg.norm(offset) > 0.01 else DOWN


EXPLORERS["contour"] = ContourExplorer


# The finger starts over the workspace centre, and every object covers the centre column
# (``TactileRecognize-v0._place_object``): going down it from the start height always reaches the object.
START_HEIGHT = float(START_QPOS[2])


def last_is_novel(readings: np.ndarray, radius: float) -> bool:
    """Whether the last of `readings` (R >= 1, position first) lies at least `radius` from every earlier one."""
    positions = np.asarray(readings, dtype=np.float64)[:, :3]
    return len(positions) == 1 or bool(np.linalg.norm(positions[:-1] - positions[-1], axis=1).min() >= radius)


def newest_point_step(obs: dict, radius: float) -> int:
    """The step of the newest reading that lies at least `radius` from every reading before it (a new point
    of the surface, not a press on a spot already read); the first reading always is one."""
    count = int(obs["num_readings"])
    readings = np.asarray(obs["readings"])[:count]
    newest = next(i for i in range(count - 1, -1, -1) if last_is_novel(readings[:i + 1], radius))
    return int(np.asarray(obs["reading_steps"])[newest])


NEW_POINT_RADIUS = 0.01  # a reading this far from every earlier one is a new point of the surface


def recovery_action(obs: dict, lost_after: int, unstick: bool = False, new_point: bool = False) -> int | None:
    """The move back to the object once `lost_after` steps have passed without a new reading (with
    `new_point`: without a new point, a reading at least ``NEW_POINT_RADIUS`` from every earlier one), else
    None.

    A network explorer reads a reading's age through features that saturate (``models.explorer_counters``
    counts up to ``COUNTER_AGES`` steps, the recency decays to nothing), so from then on its input barely
    changes between steps and a greedy explorer repeats a cycle of moves for the rest of the episode; the
    usual cause is a fake reading (contact noise) before the first real touch, which leaves the finger
    searching around a point where there is nothing.  The way back: up to the start height, over to the
    centre column, then down it until the next reading (the object covers the centre column), after which
    the explorer has a real reading to work from again.

    With `unstick`, two more moves are taken whatever the explorer would do, both for a finger pressed where
    it cannot go:

    * a reading one step after the one before it (a move that touched at once, e.g. pressing again on the
      spot it just touched) is followed by backing off (up from a top, along the normal from a side), as the
      expert does; without it a network explorer that misses that move can press on one spot for hundreds
      of steps, a reading each, and the recovery never starts;
    * every 4th move of the way up steps horizontally away from the readings' centre instead: a finger
      whose mount rests against a wall beside it (1-2 mm away counts as a touch) is blocked going up along
      it, and would press up there for the rest of the episode.
    """
    count = int(obs["num_readings"])
    if count == 0:
        return None
    age = int(obs["steps"]) - int(np.asarray(obs["reading_steps"])[count - 1])
    if unstick and age == 0 and touched_at_once(obs):
        normal = np.asarray(obs["readings"], dtype=float)[count - 1, 3:]
        return UP if normal[2] >= SIDE_NORMAL_Z else _horizontal_action(normal)
    if new_point:  # pressing one spot again and again gives readings but nothing new: that is lost too
        age = int(obs["steps"]) - newest_point_step(obs, NEW_POINT_RADIUS)
    if age < lost_after:
        return None
    tip = np.asarray(obs["tip_pos"], dtype=float)
    if np.linalg.norm(tip[:2]) <= 0.01:
        return DOWN
    if tip[2] < START_HEIGHT - 0.005:  # up first, so that the way over the object is free
        if unstick and (age - lost_after) % 4 == 3:
            away = tip[:2] - np.asarray(obs["readings"], dtype=float)[:count, :2].mean(0)
            if np.linalg.norm(away) > 1e-6:
                return _horizontal_action(away)
        return UP
    return _horizontal_action(-tip)

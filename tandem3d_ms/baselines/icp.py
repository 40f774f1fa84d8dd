"""The ICP discriminator of the paper's Edge-ICP and PPO-ICP baselines (Experiments C).

Each object is 1,000 evenly spaced surface points (trimesh).  A cloud of readings is registered to every
object with trimesh's ICP from 36 initial yaws in [0, 360), each starting with the x-y centroids aligned
and the readings at the heights they were read at: the object stands upright on the table, its base at
z = 0 up to the table's +-2 cm, so only its yaw and x-y position are unknown (aligning the centroids in z
as well would throw away the height of a ring of readings, which tells the objects apart); an object's
error is the smallest root-mean-square distance (metres) after ICP over the yaws (ICP runs
until its mean squared error improves by less than `tolerance`, in square metres, or for
`max_iterations`; `register_yaws` runs trimesh's algorithm for many yaws at once, step for step, with the
object's k-d tree built once).  Objects whose error is below a threshold
match, the threshold decaying linearly with the episode's steps (5e-3, minus 5e-5 per step); the
probability is spread equally over the matches (uniform when none matches).
"""
from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from tandem3d_ms.learner.recognition import DEFAULT_THRESHOLD, MAX_POINTS, RecognitionWrapper


def even_surface_points(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> np.ndarray:
    """`count` evenly spaced surface points: trimesh's rejection sampling returns fewer than asked for, so ask
    for more until there are enough, then keep `count` of them."""
    asked = count
    while True:
        cloud, _ = trimesh.sample.sample_surface_even(mesh, asked, seed=seed)
        if len(cloud) >= count:
            keep = np.random.default_rng(seed).choice(len(cloud), count, replace=False)
            return np.asarray(cloud, dtype=np.float64)[np.sort(keep)]
        asked = int(asked * 1.5 * count / max(len(cloud), 1)) + 1


class ICPDiscriminator:
    def __init__(self, meshes: list[trimesh.Trimesh], points: int = 1000, yaws: int = 36, seed: int = 0,
                 threshold: float = 5e-3, decay: float = 5e-5, max_iterations: int = 20, tolerance: float = 1e-10,
                 keep_heights: bool = True):
        self.clouds = []
        for mesh in meshes:
            self.clouds.append(even_surface_points(mesh, points, seed))
        self.yaws = np.linspace(0.0, 2 * np.pi, yaws, endpoint=False)
        self.threshold, self.decay, self.max_iterations = threshold, decay, max_iterations
        # trimesh's default stopping tolerance (1e-5) is for unit-sized clouds: in square metres it is
        # (3 mm)^2, which stops ICP after a step or two on these objects.
        self.tolerance = tolerance
        self.keep_heights = keep_heights  # False: the centroids are aligned in z too
        self.num_objects = len(self.clouds)
        self._trees: dict[int, tuple[np.ndarray, cKDTree]] = {}  # each object's cloud and its k-d tree

    def errors(self, positions: np.ndarray) -> np.ndarray:
        """(K,) each object's error for the readings' positions (N, 3): the smallest root-mean-square distance
        (metres) after ICP over the initial yaws."""
        search = self.search(positions)
        search.run_all()
        return search.best

    def search(self, positions: np.ndarray) -> "ICPSearch":
        """The ICP runs of the readings' positions (N, 3) against every object and yaw, run as a threshold
        needs them (``ICPSearch.matches``)."""
        return ICPSearch(self, positions)

    def initial_transform(self, positions: np.ndarray, object_index: int, yaw: float) -> np.ndarray:
        """(4, 4) ICP's start from `yaw`: the x-y centroids aligned, the heights as read (or, without
        `keep_heights`, the centroids aligned in z too)."""
        cloud = self.clouds[object_index]
        c, s = np.cos(yaw), np.sin(yaw)
        initial = np.eye(4)
        initial[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        initial[:3, 3] = cloud.mean(0) - initial[:3, :3] @ positions.mean(0)
        if self.keep_heights:
            initial[2, 3] = 0.0
        return initial

    def register(self, positions: np.ndarray, object_index: int, yaw: float) -> float:
        """The root-mean-square distance (metres) of the positions (N, 3) to object `object_index`'s points
        after trimesh's ICP from `yaw` (the reference ``register_yaws`` reproduces)."""
        _, _, cost = trimesh.registration.icp(positions, self.clouds[object_index],
                                              initial=self.initial_transform(positions, object_index, yaw),
                                              threshold=self.tolerance, max_iterations=self.max_iterations,
                                              scale=False, reflection=False)
        # trimesh's cost is the mean squared distance to the matched object points (procrustes' weighted sum
        # of squared distances, the weights summing to 1), so its root is the root-mean-square distance in
        # metres, which the threshold is read in.
        return float(np.sqrt(cost))

    def register_yaws(self, positions: np.ndarray, object_index: int, yaws: np.ndarray) -> np.ndarray:
        """(Y,) ``register`` for each of `yaws`, the Y registrations run side by side with the object's k-d
        tree built once: each iteration finds every yaw's nearest object points in one query and makes one
        batched SVD; the rest is trimesh's Procrustes (no scale, no reflection) step for step, each array
        made as trimesh makes it, so that every sum runs in the same order and the errors are trimesh's to
        the last bit.  Each yaw stops where trimesh's loop would."""
        cloud, tree = self._tree(object_index)
        positions = np.asarray(positions, dtype=np.float64)
        n = len(positions)
        weight = (np.ones(n) / np.ones(n).sum()).reshape(-1, 1)  # procrustes' uniform weights
        starts = [self.initial_transform(positions, object_index, y) for y in yaws]
        moved = [np.ascontiguousarray(trimesh.transform_points(positions, start)) for start in starts]
        cost = np.full(len(yaws), np.inf)
        old_cost = np.full(len(yaws), np.inf)
        running = list(range(len(yaws)))  # the yaws whose loop has not stopped
        for _ in range(self.max_iterations):
            _, nearest = tree.query(np.concatenate([moved[y] for y in running]), 1)
            closest = np.split(cloud[nearest], len(running))
            centres, targets = [], []
            for y, b in zip(running, closest):
                a = moved[y]
                a_centre, b_centre = (a * weight).sum(axis=0), (b * weight).sum(axis=0)
                centres.append((a_centre, b_centre))
                targets.append(np.dot((b - b_centre).T, (a - a_centre) * weight))
            u, _, vh = np.linalg.svd(np.stack(targets))
            u, vh = [x.copy() for x in u], [x.copy() for x in vh]
            det = np.linalg.det(np.stack([np.dot(x, y) for x, y in zip(u, vh)]))
            still = []
            for i, (y, b) in enumerate(zip(running, closest)):
                (a_centre, b_centre), a = centres[i], moved[y]
                rotation = np.dot(np.dot(u[i], np.diag([1, 1, det[i]])), vh[i])
                matrix = np.eye(4)
                matrix[:3, :3], matrix[:3, 3] = rotation, b_centre - np.dot(rotation, a_centre)
                moved[y] = np.ascontiguousarray(trimesh.transform_points(a, matrix))
                cost[y] = (((b - moved[y]) ** 2) * weight).sum()
                if not old_cost[y] - cost[y] < self.tolerance:
                    old_cost[y] = cost[y]
                    still.append(y)
            running = still
            if not running:
                break
        return np.sqrt(cost)

    def _tree(self, object_index: int) -> tuple[np.ndarray, cKDTree]:
        cloud = self.clouds[object_index]
        if object_index not in self._trees or self._trees[object_index][0] is not cloud:
            self._trees[object_index] = (cloud, cKDTree(cloud))
        return self._trees[object_index]

    def probabilities(self, positions: np.ndarray, step: int) -> np.ndarray:
        """(K,) equal probability over the objects matching within the threshold at this step."""
        return self.match_probabilities(self.errors(positions), step)

    def threshold_at(self, step: int) -> float:
        """The match threshold at this step of the episode (0 once it has decayed away)."""
        return max(self.threshold - self.decay * step, 0.0)

    def match_probabilities(self, errors: np.ndarray, step: int) -> np.ndarray:
        """(K,) equal probability over the objects whose `errors` are within the threshold at this step."""
        return self.spread(errors < self.threshold_at(step))

    def spread(self, matches: np.ndarray) -> np.ndarray:
        """(K,) equal probability over the `matches` (K, bool); uniform when none matches."""
        if not matches.any():
            return np.full(self.num_objects, 1.0 / self.num_objects)
        return matches / matches.sum()


class ICPSearch:
    """One cloud's ICP runs, made only as far as a match threshold needs them: an object matches once any
    yaw's error is below the threshold, so its remaining yaws wait until a lower threshold (a later step of
    the episode, the same cloud) asks again; an object that does not match has had all its yaws run.  The
    matches are exactly those of the smallest error over all yaws (``ICPDiscriminator.errors``), at a
    fraction of the ICP runs while many objects match.  Yaws run `YAWS_AT_ONCE` at a time
    (``ICPDiscriminator.register_yaws``)."""

    YAWS_AT_ONCE = 9

    def __init__(self, icp: ICPDiscriminator, positions: np.ndarray):
        self.icp = icp
        self.positions = np.asarray(positions, dtype=np.float64)
        self.best = np.full(icp.num_objects, np.inf)  # the smallest error over the yaws run so far
        self.next_yaw = np.zeros(icp.num_objects, dtype=int)
        if len(self.positions) == 0:  # nothing to register: nothing ever matches
            self.next_yaw[:] = len(icp.yaws)

    def _run_until(self, k: int, threshold: float) -> None:
        while self.best[k] >= threshold and self.next_yaw[k] < len(self.icp.yaws):
            yaws = self.icp.yaws[self.next_yaw[k]:self.next_yaw[k] + self.YAWS_AT_ONCE]
            self.best[k] = min(self.best[k], self.icp.register_yaws(self.positions, k, yaws).min())
            self.next_yaw[k] += len(yaws)

    def matches(self, threshold: float) -> np.ndarray:
        """(K,) bool: the objects whose smallest error over all yaws is below `threshold`."""
        if threshold <= 0.0:  # errors are >= 0: nothing matches, and no ICP needs to run
            return np.zeros(self.icp.num_objects, dtype=bool)
        for k in range(self.icp.num_objects):
            self._run_until(k, threshold)
        return self.best < threshold

    def run_all(self) -> None:
        """Run every remaining yaw, so that `best` is each object's smallest error."""
        for k in range(self.icp.num_objects):
            self._run_until(k, -np.inf)


class ICPRecognitionWrapper(RecognitionWrapper):
    """`RecognitionWrapper` with the ICP discriminator over the env's own object meshes.  An object's ICP
    errors depend on the cloud only, so each new cloud gets one ``ICPSearch``, which keeps the ICP runs
    made so far; the matches depend on the step (the threshold decays), so the belief is renewed every
    step.  Past the step where the threshold reaches 0 nothing can match, and no ICP runs."""

    def __init__(self, env, threshold: float = DEFAULT_THRESHOLD, max_points: int = MAX_POINTS, **icp_kwargs):
        meshes = [asset.surface for asset in env.unwrapped.object_assets]
        super().__init__(env, ICPDiscriminator(meshes, **icp_kwargs), threshold, max_points)
        self._search = self.discriminator.search(np.zeros((0, 3)))

    def set_discriminator_state(self, state: dict) -> None:
        raise TypeError("the ICP discriminator has no weights to load")

    def _recognise(self, obs: dict) -> tuple[int, float]:
        count, step = int(obs["num_readings"]), int(obs["steps"])
        icp = self.discriminator
        if count != self._last_count:
            self._last_count = count
            self._search = icp.search(np.asarray(obs["readings"])[max(0, count - self.max_points):count, :3])
        probs = icp.spread(self._search.matches(icp.threshold_at(step)))
        return int(np.argmax(probs)), float(probs.max())

"""TactileRecognize-v0: a floating tactile finger touches an unseen, fixed object with small 6-DOF moves.

The TANDEM3D exploration environment (Xu et al., 2023) as a ManiSkill3 task on the PhysX CPU backend.
It gives the raw tactile episode: recognition, termination by confidence and rewards belong to the learner
(``tandem3d_ms.learner.recognition``).

**Actions** ``Discrete(12)``: 0 +x, 1 -x, 2 +y, 3 -y, 4 +z, 5 -z (1 cm along the workspace axes), 6 +roll,
7 -roll, 8 +pitch, 9 -pitch, 10 +yaw, 11 -yaw (15 degrees about the workspace x, y, z axes through the
tip apex).  A move is checked along its path on a lattice of sub-poses no finger point moves more than
1 mm between; it stops before the first sub-pose that touches (separation <= 1 mm) the object or the
table, so the finger never ends a step in contact.  A translation that would take the apex out of the
workspace box (x, y in [-0.15, 0.15], z in [0, 0.35]) is refused: the finger stays and ``info`` says so.

**Readings**: a touch of the sensing surface (hemisphere tip and 70 mm cylinder) gives one reading: the
point of the finger surface nearest the object and the object's outward unit normal, workspace frame.
Touches of the mount or the table block motion without a reading.  Noise per ``tandem3d_ms.env.noise``; for
training, ``noise_levels=(share, contact_prob, localization_mean)`` raises one kind of it in that share of
episodes to a level drawn up to the given one (``_episode_noise``).

**Observations** (``obs_mode="state_dict"``, ManiSkill's layout, batched tensors): ``agent`` holds the
finger (``tip_pos``, ``tip_axis``, ``finger_pose``), ``extra`` the touches (``readings`` (512, 6),
``num_readings``, ``new_reading``, ``reading_steps``, ``steps``); ``obs_mode="state"`` flattens them into
one vector.  ``tandem3d_ms.env.wrappers.FlatObservations`` gives the flat dict that the learner reads.
``step(None)`` makes no move.  Info values are tensors (``object_id``, ``object_pose``, ``true_readings``,
the move's flags, ``count_*``); ``success`` and ``fail`` stay False, as naming the object is the learner's.

**Randomisation** per episode: the object (uniform, or ``options={"object_name": ...}`` /
``{"object_id": ...}``), its yaw (uniform), its x-y position (uniform in the 30 x 30 cm workspace among
the positions where a downward ray at the workspace centre hits it) and the height of the table with the
object on it (U(-2, 2) cm).  The finger starts pointing down with its apex 0.30 m above the centre.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import trimesh
import sapien
import torch
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from tandem3d_ms.agents.disco_finger import FINGER, START_QPOS, DiscoFinger
from tandem3d_ms.env.noise import NoiseModel, check_noise_levels, make_noise
from tandem3d_ms.env.objects import YCB10, resolve_objects

ACTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z", "+roll", "-roll", "+pitch", "-pitch", "+yaw", "-yaw")
WORKSPACE_LOW = np.array([-0.15, -0.15, 0.0])  # z: the unshifted table top; the episode's floor: _in_workspace()
WORKSPACE_HIGH = np.array([0.15, 0.15, 0.35])
# The box's bounds as floats with the 1e-9 slack of _in_workspace().
_X_LOW, _Y_LOW, _X_HIGH, _Y_HIGH, _Z_HIGH = (float(WORKSPACE_LOW[0]) - 1e-9, float(WORKSPACE_LOW[1]) - 1e-9,
                                             float(WORKSPACE_HIGH[0]) + 1e-9, float(WORKSPACE_HIGH[1]) + 1e-9,
                                             float(WORKSPACE_HIGH[2]) + 1e-9)
TRANSLATION_STEP = 0.01
ROTATION_STEP = np.deg2rad(15.0)
TOUCH_SEPARATION = 1e-3  # a touch: PhysX separation at or below 1 mm
SUBSTEP_DISPLACEMENT = 1e-3  # no finger point moves more than this between checked sub-poses
FINGER_CONTACT_OFFSET = 0.02  # PhysX reports contacts (with their separation) within this distance
NEAR_CONTACT_OFFSET = 0.004  # the same, for a query within this distance of a surface: a third of the cost
OBJECT_CONTACT_OFFSET = 0.001
BACKFACE_SEPARATION = -SUBSTEP_DISPLACEMENT
PHANTOM_DISTANCE = 5e-3  # a deep contact whose point lies farther than this outside the true surface is ignored
CONVEX_READING_TOLERANCE = 4e-3  # collision="convex": a touch whose reading lies farther from the true surface is none
SEPARATION_MARGIN = 3e-3  # slack for PhysX separations: near mesh edges they run up to ~2.5 mm high
TABLE_SHIFT = 0.02  # the table (and the object on it) moves in height by U(-2, 2) cm
START_CLEARANCE = 0.01  # the finger starts at least this far above the tallest object on the highest table
MAX_OBJECT_HEIGHT = START_QPOS[2] - TABLE_SHIFT - START_CLEARANCE
RESET_OPTIONS = ("object_name", "object_id", "reconfigure", "env_idx")  # ours, then ManiSkill's
TABLE_HALF_SIZE = (0.4, 0.4, 0.05)
NUM_MARKERS = 128  # reading markers drawn in rendered frames (the most recent ones)
PARKED = np.array([0.0, 0.0, -10.0])  # where unused objects and markers wait, far from everything


class MoveLattice:
    """The checked sub-poses of the 12 moves: no finger point moves more than SUBSTEP_DISPLACEMENT between two."""

    def __init__(self):
        self.translation_substeps = int(np.ceil(TRANSLATION_STEP / SUBSTEP_DISPLACEMENT - 1e-9))
        # A rotation by t about the apex moves a point at distance d by the chord 2 d sin(t / 2).
        per_substep = 2.0 * np.arcsin(SUBSTEP_DISPLACEMENT / (2.0 * FINGER.reach))
        self.rotation_substeps = int(np.ceil(ROTATION_STEP / per_substep - 1e-9))
        nt, nr = self.translation_substeps, self.rotation_substeps
        self.offsets, self.rotations = [], []
        for move in range(6):
            axis, sign = move // 2, 1.0 if move % 2 == 0 else -1.0
            offsets = np.zeros((nt + 1, 3))
            offsets[:, axis] = sign * TRANSLATION_STEP * np.arange(nt + 1) / nt
            self.offsets.append(offsets)
            rotvecs = np.zeros((nr + 1, 3))
            rotvecs[:, axis] = sign * ROTATION_STEP * np.arange(nr + 1) / nr
            self.rotations.append(Rotation.from_rotvec(rotvecs).as_matrix())  # about workspace axes

    def count(self, move: int) -> int:
        return self.translation_substeps if move < 6 else self.rotation_substeps

    def displacement(self, move: int, j: int) -> float:
        """Largest distance any finger point moves over j sub-poses of a move."""
        if move < 6:
            return TRANSLATION_STEP * j / self.translation_substeps
        return 2.0 * FINGER.reach * math.sin(ROTATION_STEP * j / self.rotation_substeps / 2.0)

    def free_substeps(self, move: int, slack: float) -> int:
        """How many sub-poses ahead move every finger point by less than `slack` (at most all of them)."""
        if slack <= 0.0:
            return 0
        n = self.count(move)
        if move < 6:
            j = math.ceil(slack / (TRANSLATION_STEP / n)) - 1
        elif slack >= 2.0 * FINGER.reach:
            return n
        else:
            j = math.ceil(2.0 * math.asin(slack / (2.0 * FINGER.reach)) / (ROTATION_STEP / n)) - 1
        while j + 1 <= n and self.displacement(move, j + 1) < slack:  # guard against rounding
            j += 1
        while j > 0 and self.displacement(move, j) >= slack:
            j -= 1
        return min(max(j, 0), n)


def quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z, w >= 0) of a 3x3 rotation matrix (Shepperd's method)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def check_action(action: Any, names: tuple[str, ...] = ACTION_NAMES) -> int:
    """The action as an int in [0, len(names)), or a ValueError naming what was given.  A float array
    holding a whole number is taken (ManiSkill's trajectory files store actions as float32)."""
    n = len(names)
    value = action
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.floating):
        value = np.asarray(value)
    if isinstance(value, np.ndarray):
        if value.size != 1 or value.ndim > 1:
            raise ValueError(f"action {action!r} has shape {value.shape}; expected one integer in [0, {n})")
        whole_float = np.issubdtype(value.dtype, np.floating) and float(value.reshape(())).is_integer()
        if not (np.issubdtype(value.dtype, np.integer) or whole_float):
            raise ValueError(f"action {action!r} has dtype {value.dtype}; expected an integer in [0, {n})")
        value = int(value.reshape(()))
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"action {action!r} of type {type(action).__name__}; expected an integer in [0, {n})")
    if not 0 <= int(value) < n:
        raise ValueError(f"action {action!r} is out of range; expected an integer in [0, {n}): {names}")
    return int(value)


def _batched(values: dict) -> dict[str, torch.Tensor]:
    """ManiSkill's batch of one: each array or Python scalar as a tensor with a leading axis of 1."""
    return {k: torch.from_numpy(v[None]) if isinstance(v, np.ndarray) else torch.tensor([v])
            for k, v in values.items()}


@register_env("TactileRecognize-v0", max_episode_steps=2000)
class TactileRecognizeEnv(BaseEnv):
    SUPPORTED_ROBOTS = ["disco_finger"]
    SUPPORTED_OBS_MODES = ("state_dict", "state", "none")
    SUPPORTED_REWARD_MODES = ("none",)
    agent: DiscoFinger

    def __init__(self, *args, robot_uids="disco_finger", object_ids=YCB10, object_dir=None, noise="none",
                 contact_prob=None, localization_mean=None, max_readings=512, path_check="fast", collision="mesh",
                 noise_levels=None, **kwargs):
        if robot_uids != "disco_finger":
            raise ValueError(f"robot_uids={robot_uids!r}; expected 'disco_finger' (the task is built around the "
                             "DISCO finger's sensing surface)")
        if kwargs.setdefault("num_envs", 1) != 1:
            raise ValueError(f"num_envs={kwargs['num_envs']}; TactileRecognize-v0 runs one env per process on the "
                             "PhysX CPU backend (GPU PhysX reports no contact points): vectorise with "
                             "gymnasium's vector envs")
        sim_backend = kwargs.setdefault("sim_backend", "physx_cpu")
        if sim_backend not in ("physx_cpu", "cpu", "auto"):
            raise ValueError(f"sim_backend={sim_backend!r}; expected 'physx_cpu' (contact points need the CPU backend)")
        kwargs["sim_backend"] = "physx_cpu"
        kwargs.setdefault("render_backend", "gpu" if torch.cuda.is_available() else "cpu")
        kwargs.setdefault("obs_mode", "state_dict")
        kwargs.setdefault("reward_mode", "none")
        if path_check not in ("fast", "dense"):
            raise ValueError(f"path_check={path_check!r}; expected 'fast' or 'dense'")
        if collision not in ("mesh", "convex"):
            raise ValueError(f"collision={collision!r}; expected 'mesh' (exact triangle mesh) or 'convex'")
        self.collision = collision
        if int(max_readings) < 1:
            raise ValueError(f"max_readings={max_readings!r}; expected a positive integer")
        if isinstance(object_ids, str):  # one id, not its letters
            object_ids = (object_ids,)
        self.object_assets = resolve_objects(tuple(object_ids), object_dir)
        for asset in self.object_assets:
            asset.check(closed=asset.convex_file is None)  # ManiSkill's download: its visual mesh is the surface
            if asset.height > MAX_OBJECT_HEIGHT:
                raise ValueError(f"object {asset.name!r} is {asset.height:.3f} m tall; the finger starts at "
                                 f"{START_QPOS[2]:.2f} m over a table that rises up to {TABLE_SHIFT} m: expected "
                                 f"objects at most {MAX_OBJECT_HEIGHT:.3f} m tall (in metres, upright; scale the mesh)")
        self.object_names = tuple(a.name for a in self.object_assets)
        self.noise = self.base_noise = make_noise(noise, contact_prob, localization_mean)
        self.noise_levels = check_noise_levels(noise_levels)
        self.max_readings = int(max_readings)
        self.path_check = path_check
        self._lattice = MoveLattice()
        super().__init__(*args, robot_uids=robot_uids, **kwargs)
        # One discrete move per step, in place of the agent's (empty) controller action space.
        self.single_action_space = spaces.Discrete(len(ACTION_NAMES))
        self.action_space = spaces.MultiDiscrete([len(ACTION_NAMES)])
        self._orig_single_action_space = self.single_action_space

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        # No dynamics that matter are integrated: PhysX steps only to generate contacts for teleported poses,
        # so the solver gets one iteration (contacts come before it; every query teleports the finger anew).
        # PCM (persistent contact manifolds) is on for the triangle mesh, as the shipped checkpoints were
        # trained; with convex parts it is off: its manifolds let the finger slip past a rim it teleports
        # onto and end inside the part with no reading (2 of 30 presses on a cylinder's rim; 0 without).
        return SimConfig(sim_freq=100, control_freq=100,
                         scene_config=SceneConfig(gravity=np.zeros(3), enable_pcm=self.collision == "mesh",
                                                  solver_position_iterations=1, solver_velocity_iterations=0,
                                                  enable_friction_every_iteration=False))

    @property
    def _default_sensor_configs(self):
        return []

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.34, -0.34, 0.36], target=[0.0, 0.0, 0.12])
        return CameraConfig("render_camera", pose, 512, 512, 0.9, 0.01, 10)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_scene(self, options: dict):
        builder = self.scene.create_actor_builder()
        builder.add_box_collision(half_size=TABLE_HALF_SIZE)
        builder.add_box_visual(half_size=TABLE_HALF_SIZE,
                               material=sapien.render.RenderMaterial(base_color=[0.82, 0.78, 0.72, 1]))
        builder.initial_pose = sapien.Pose(p=[0, 0, -TABLE_HALF_SIZE[2]])
        self.table = builder.build_static(name="table")
        # Every object is loaded once and parked; a reset swaps objects by pose, never by reconfiguring.
        self.objects = []
        for i, asset in enumerate(self.object_assets):
            builder = self.scene.create_actor_builder()
            file_pose = sapien.Pose(p=asset.offset)
            scale = [asset.scale] * 3
            if self.collision == "mesh":
                builder.add_nonconvex_collision_from_file(asset.mesh_file, pose=file_pose, scale=scale)
            else:
                files, several_per_file = asset.convex_parts()
                for part in files:
                    if several_per_file:
                        builder.add_multiple_convex_collisions_from_file(part, pose=file_pose, scale=scale)
                    else:
                        builder.add_convex_collision_from_file(part, pose=file_pose, scale=scale)
            builder.add_visual_from_file(asset.visual_file, pose=file_pose, scale=scale)
            builder.initial_pose = sapien.Pose(p=PARKED + [0.5 * i, 0, 0])
            self.objects.append(builder.build_static(name=asset.name))
        self.markers = []
        if self.render_mode is not None:
            for i in range(NUM_MARKERS):
                self.markers.append(actors.build_sphere(
                    self.scene, radius=0.004, color=[0.1, 0.95, 0.2, 1], name=f"reading_marker_{i}",
                    body_type="kinematic", add_collision=False, initial_pose=sapien.Pose(p=PARKED)))

    def _after_reconfigure(self, options: dict):
        # PhysX reports a pair within the sum of both shapes' offsets; the finger's alone sets the range
        # (the separation bound used to skip sub-poses), small on the objects keeps meshes cheap.
        self.agent.set_contact_offset(FINGER_CONTACT_OFFSET)
        self._contact_offset = FINGER_CONTACT_OFFSET
        self._quat_of = (None, None)  # (rotation matrix, its quaternion): finger_pose()'s last answer
        for actor in [self.table, *self.objects]:
            for shape in actor._objs[0].find_component_by_type(sapien.physx.PhysxRigidStaticComponent).collision_shapes:
                shape.set_contact_offset(OBJECT_CONTACT_OFFSET)
        self._px = self.scene.px
        self._finger_entity = self.agent.finger_component.entity
        self._object_entities = [obj._objs[0] for obj in self.objects]
        self._surface_queries: dict[int, trimesh.proximity.ProximityQuery] = {}  # built on first need
        self._table_entity = self.table._objs[0]

    # ------------------------------------------------------------------ episodes
    def reset(self, seed=None, options=None):
        # An unseeded reset draws its episode's seed from the main generator (which the last seed set, so
        # seeded runs stay reproducible) and resets with it: the seed ManiSkill records (RecordEpisode's
        # episode_seed) is then the episode's own, and reset(seed=it) replays it.
        if seed is None:
            seed = int(np.asarray(self._batched_main_rng.randint(2**31)).reshape(-1)[0])
        return super().reset(seed=seed, options=options)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        # Every reset is seeded (``reset`` draws a seed for an unseeded one), so a seed reproduces its
        # episode and autoresets still differ; a Generator drawn from ManiSkill's episode RNG serves it.
        self._rng = np.random.default_rng(int(self._batched_episode_rng[0].randint(2**31)))
        self.object_id = self._choose_object(options)
        self.object_name = self.object_names[self.object_id]
        self.table_shift = float(self._rng.uniform(-TABLE_SHIFT, TABLE_SHIFT))
        self.table.set_pose(sapien.Pose(p=[0, 0, self.table_shift - TABLE_HALF_SIZE[2]]))
        for i, obj in enumerate(self.objects):
            if i != self.object_id:
                obj.set_pose(sapien.Pose(p=PARKED + [0.5 * i, 0, 0]))
        self.finger_pos = START_QPOS[:3].copy()
        self.finger_rot = np.eye(3)
        self.agent.teleport(self.finger_pos, self.finger_rot)
        self._px.step()  # scene queries see a moved articulation only after a step; the ray must miss the finger
        self.object_pose = self._place_object()
        for marker in self.markers:
            marker.set_pose(sapien.Pose(p=PARKED))
        self.counts = dict(steps=0, readings=0, true_readings=0, fake_readings=0, blocked=0, out_of_bounds=0,
                           physx_queries=0)
        self._separation_bound = self._query(self.finger_pos, self.finger_rot)[0]
        self._blocked_inside = False
        self.agent.teleport(self.finger_pos, self.finger_rot)
        self.readings = np.zeros((self.max_readings, 6), dtype=np.float32)
        self.true_readings = np.zeros((self.max_readings, 6), dtype=np.float32)
        self.reading_steps = np.zeros(self.max_readings, dtype=np.int32)
        self.num_readings = 0
        self.new_reading = False
        self.last_move = dict(blocked=False, out_of_bounds=False, touched_object=False, touched_mount=False,
                              touched_table=False, fake_reading=False)
        self.noise = self._episode_noise()

    def _episode_noise(self) -> NoiseModel:
        """The preset's noise, or with `noise_levels` (share, highest contact prob, highest localisation mean)
        in that share of episodes one kind of noise raised to a level drawn uniformly up to its highest."""
        if self.noise_levels is None:
            return self.base_noise
        share, contact, localization = self.noise_levels
        if self._rng.random() >= share:
            return self.base_noise
        base = self.base_noise
        if self._rng.random() < 0.5:
            return NoiseModel(float(self._rng.uniform(base.contact_prob, max(contact, base.contact_prob))),
                              base.localization_mean)
        return NoiseModel(base.contact_prob,
                          float(self._rng.uniform(base.localization_mean, max(localization, base.localization_mean))))

    def _choose_object(self, options: dict) -> int:
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"reset option {unknown[0]!r} is unknown; expected keys among {list(RESET_OPTIONS)}")
        if "object_name" in options:
            name = options["object_name"]
            if name not in self.object_names:
                raise ValueError(f"object_name={name!r}; expected one of {list(self.object_names)}")
            return self.object_names.index(name)
        if "object_id" in options:
            oid = options["object_id"]
            if isinstance(oid, bool) or not isinstance(oid, (int, np.integer)) or not 0 <= oid < len(self.objects):
                raise ValueError(f"object_id={oid!r}; expected an integer in [0, {len(self.objects)})")
            return int(oid)
        return int(self._rng.integers(len(self.objects)))

    def _place_object(self) -> np.ndarray:
        """Upright, uniform yaw, x-y uniform among positions where the object covers the workspace centre.

        Drawing the object point q that sits over the centre uniformly from the object's footprint and
        placing the object at -R(yaw) q is the same as drawing x-y uniformly and keeping positions where
        a downward ray at the centre hits the object; q is drawn from the bounding box and kept only
        when that ray (cast in PhysX, on the simulated geometry) hits, so the rule is checked, not assumed.
        """
        obj, asset = self.objects[self.object_id], self.object_assets[self.object_id]
        (lo, hi) = asset.surface.bounds[:, :2]
        for _ in range(10_000):
            yaw = self._rng.uniform(0.0, 2 * np.pi)
            rot = Rotation.from_euler("z", yaw)
            q = np.array([*self._rng.uniform(lo, hi), 0.0])
            xy = -rot.apply(q)[:2]
            if np.any(np.abs(xy) > WORKSPACE_HIGH[:2]):
                continue
            pos = np.array([xy[0], xy[1], self.table_shift])
            quat_wxyz = np.roll(rot.as_quat(), 1)
            obj.set_pose(sapien.Pose(p=pos, q=quat_wxyz))
            if self.centre_hit_entity(from_height=self.table_shift + asset.height + 0.01) \
                    is self._object_entities[self.object_id]:
                return np.concatenate([pos, quat_wxyz])
        raise RuntimeError(f"could not place {asset.name} over the workspace centre; is its mesh empty?")

    def centre_hit_entity(self, from_height: float):
        """The entity a downward ray at the workspace centre, cast from `from_height`, hits first."""
        hit = self._px.raycast(np.array([0.0, 0.0, from_height]), np.array([0.0, 0.0, -1.0]), 2.0)
        return None if hit is None else hit.component.entity

    # ------------------------------------------------------------------ stepping
    def _step_action(self, action):
        if action is None:  # ManiSkill's "no action": the finger stays and senses nothing new
            self.new_reading = False
            self.last_move = dict.fromkeys(self.MOVE_FLAGS, False)
            return None
        move = check_action(action)
        self._move(move)
        return torch.tensor([move])

    def step(self, action):
        if action is not None:
            check_action(action)  # before any wrapper state changes
        return super().step(action)

    def _subpose(self, move: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Apex position and rotation of the k-th of a move's sub-poses (k = 0 is the current pose)."""
        if move < 6:
            return self.finger_pos + self._lattice.offsets[move][k], self.finger_rot
        return self.finger_pos, self._lattice.rotations[move - 6][k] @ self.finger_rot

    def _in_workspace(self, position: np.ndarray) -> bool:
        """Whether `position` lies in the box (WORKSPACE_LOW to WORKSPACE_HIGH, 1e-9 slack).  Its floor is the
        table, which moves with the episode's table shift (a fixed floor at z = 0 kept the tip off the bottom
        of the bowl on a lowered table, and the finger went down for the rest of the episode): a move down is
        collision-checked a full step below the table top, so the table, not the box, stops it, as a touch
        (`touched_table`).  On scalars: a move's end is checked every step."""
        x, y, z = position
        return (_X_LOW <= x <= _X_HIGH and _Y_LOW <= y <= _Y_HIGH and
                self.table_shift - TRANSLATION_STEP - 1e-9 <= z <= _Z_HIGH)

    def _move(self, move: int) -> None:
        n = self._lattice.count(move)
        flags = dict(blocked=False, out_of_bounds=False, touched_object=False, touched_mount=False,
                     touched_table=False, fake_reading=False)
        reading = None
        end_pos, _ = self._subpose(move, n)
        if not self._in_workspace(end_pos):
            flags["out_of_bounds"] = True
            last_free, contact = 0, None
        else:
            last_free, contact = self._first_touch(move, n)
        touch_pose = None
        self._blocked_inside = contact is not None and contact[1] is None and last_free == 0
        if contact is not None:
            flags["blocked"] = True
            kind, point, normal = contact
            flags[f"touched_{kind}"] = True
            if kind == "object" and point is not None:  # a deep, under-reported touch gives no reading
                reading, touch_pose = np.concatenate([point, normal]), self._subpose(move, last_free + 1)
        self.finger_pos, self.finger_rot = self._subpose(move, last_free)
        self.agent.teleport(self.finger_pos, self.finger_rot)
        self._record(reading, touch_pose, flags)

    def _first_touch(self, move: int, n: int):
        """(index of the last touch-free sub-pose, contact at the next one or None) along a move.

        Equivalent to checking every sub-pose ("dense"): the separation of the last checked pose minus
        the displacement since then bounds the separation of every pose in between, so the poses that
        cannot touch are skipped.  With no contact reported, the separation is at least the contact offset.
        """
        lattice = self._lattice
        bound, checked, k = self._separation_bound, 0, 0
        while k < n:
            skip = 0 if self.path_check == "dense" else \
                lattice.free_substeps(move, bound - TOUCH_SEPARATION - SEPARATION_MARGIN)
            if k + skip >= n:  # every remaining pose is provably touch-free
                self._separation_bound = bound - lattice.displacement(move, n - checked)
                return n, None
            k += skip + 1
            pos, rot = self._subpose(move, k)
            separation, contact = self._query(pos, rot, near=bound < NEAR_CONTACT_OFFSET)
            if separation <= TOUCH_SEPARATION:
                if k == 1 and contact[1] is None:
                    escaped = self._escape(move, n, separation)
                    if escaped is not None:
                        return escaped
                # Rest at k - 1, which is touch-free; its separation is at least the older bound.
                older = bound - lattice.displacement(move, k - 1 - checked)
                self._separation_bound = max(older, separation - lattice.displacement(move, 1))
                return k - 1, contact
            bound, checked = separation, k
        self._separation_bound = bound
        return n, None

    def _escape(self, move: int, n: int, first_separation: float):
        """A move blocked at its first sub-pose by a penetration without a reading may start inside the
        object already (PhysX under-reported a surface on the way in, or reports one that is not there);
        then every move would be blocked and the finger stuck for good.  If the current pose is that deep
        already, or the last move was blocked the same way, the move goes on, sub-pose by sub-pose, as long
        as it gets no deeper, and stops before a touch or a deeper penetration.  Returns (last free sub-pose,
        contact) like `_first_touch`, or None when the finger is not stuck."""
        start_separation, start_contact = self._query(*self._subpose(move, 0))
        inside_already = start_contact is not None and start_contact[1] is None
        if not (inside_already or self._blocked_inside):
            return None
        depth = start_separation if inside_already else first_separation
        if first_separation < depth - 1e-4:
            return None  # this move goes deeper in
        inside = True
        for k in range(1, n + 1):
            separation, contact = self._query(*self._subpose(move, k))
            if inside and contact is not None and contact[1] is None and separation >= depth - 1e-4:
                depth = max(depth, separation)
                continue  # still inside, but no deeper: on its way out
            inside = inside and contact is not None
            if contact is not None:
                self._separation_bound = 0.0
                return k - 1, contact
        self._separation_bound = 0.0  # unknown: the next move checks from its first sub-pose
        return n, None

    def _phantom(self, other, position: np.ndarray) -> bool:
        """Whether a deep contact with the object is one PhysX made up: its point lies outside the object's
        true surface, far from it (measured: 26 mm out, beside the potted meat can under its lid's rim,
        reported 33 mm deep; such a contact blocks every move away from it and leaves the finger stuck for
        good).  The point of a real under-reported penetration lies inside the object or on its surface."""
        if other is not self._object_entities[self.object_id]:
            return False
        return self._surface_distance(position) < -PHANTOM_DISTANCE

    def object_frame(self, points: np.ndarray) -> np.ndarray:
        """Workspace points (..., 3) in the episode object's frame (that of its mesh file, scaled)."""
        pose = self.object_pose
        return Rotation.from_quat(pose[[4, 5, 6, 3]]).inv().apply(np.asarray(points) - pose[:3])

    def surface_query(self) -> trimesh.proximity.ProximityQuery:
        """trimesh's proximity queries on the episode object's exact surface (object frame), built once each."""
        query = self._surface_queries.get(self.object_id)
        if query is None:
            query = self._surface_queries[self.object_id] = trimesh.proximity.ProximityQuery(
                self.object_assets[self.object_id].surface)
        return query

    def _surface_distance(self, position: np.ndarray) -> float:
        """Signed distance of a workspace point to the episode object's exact surface (trimesh: > 0 inside)."""
        return float(self.surface_query().signed_distance(self.object_frame(position)[None])[0])

    @staticmethod
    def _finger_point(pos: np.ndarray, rot: np.ndarray, position) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reading of a contact at `position`: the finger-surface point nearest it and the object's outward
        normal there, which is the finger's inward normal (workspace frame), and that point in the finger's
        frame.  Derived from the finger's geometry, not PhysX's normal, whose sign convention differs between
        convex and triangle-mesh contacts."""
        surface_point, finger_normal = FINGER.project(rot.T @ (np.asarray(position, dtype=np.float64) - pos))
        return pos + rot @ surface_point, -(rot @ finger_normal), surface_point

    def _query(self, pos: np.ndarray, rot: np.ndarray, near: bool = False):
        """Place the finger and let PhysX report contacts: (least separation, touch contact or None).

        `near` (the last checked sub-pose lay within NEAR_CONTACT_OFFSET of a surface): PhysX reports contacts
        only that far out, which costs about a third; a larger separation reads as NEAR_CONTACT_OFFSET.  A
        near query that touches is asked again as a far one, whose contact points give the reading (the
        near manifold's points differ by up to a millimetre), so no move and no reading changes."""
        separation, contact = self._contacts(pos, rot, NEAR_CONTACT_OFFSET if near else FINGER_CONTACT_OFFSET)
        if separation <= TOUCH_SEPARATION and self._contact_offset != FINGER_CONTACT_OFFSET:
            return self._contacts(pos, rot, FINGER_CONTACT_OFFSET)
        return separation, contact

    def _finger_points(self) -> list:
        """The last step's contact points between the finger and anything, as (separation, position, other
        entity, sign, point), sorted by separation and then position: PhysX lists them in an order that
        follows where its objects lie in memory (an env freed before this one was made changes it), and
        `_contacts` keeps the first of equal separations, so the order must be the points' own."""
        points = []
        for contact in self._px.get_contacts():
            e0, e1 = contact.bodies[0].entity, contact.bodies[1].entity
            if e0 is self._finger_entity:
                other, sign = e1, 1.0  # PhysX normals point from bodies[1] to bodies[0]
            elif e1 is self._finger_entity:
                other, sign = e0, -1.0
            else:
                continue
            points += [(float(point.separation), tuple(float(x) for x in point.position), other, sign, point)
                       for point in contact.points]
        points.sort(key=lambda entry: entry[:2])
        return points

    def _contacts(self, pos: np.ndarray, rot: np.ndarray, offset: float):
        """`_query`'s one PhysX step with the finger's contact offset set to `offset`."""
        if offset != self._contact_offset:
            self.agent.set_contact_offset(offset)
            self._contact_offset = offset
        self.agent.teleport(pos, rot)
        self._px.step()
        self.counts["physx_queries"] += 1
        best, best_point, deep, deep_separation = offset, None, None, 0.0
        for separation, _, other, sign, point in self._finger_points():
            if separation <= BACKFACE_SEPARATION and self.collision == "convex" and \
                    other is self._object_entities[self.object_id]:
                # CoACD's parts overshoot the exact surface at rims (by 4-6 mm on an 8-sided cylinder),
                # where PhysX reports the finger deep in a part it has not reached on the object: the
                # exact surface decides.  Farther outside it than the tolerance: no contact; within it:
                # a touch, read below; deeper inside it: a penetration, as in mesh mode.
                distance = self._surface_distance(self._finger_point(pos, rot, point.position)[0])
                if distance < -CONVEX_READING_TOLERANCE:
                    continue
                if distance <= CONVEX_READING_TOLERANCE:
                    separation = TOUCH_SEPARATION
            if BACKFACE_SEPARATION < separation < best:
                best, best_point = separation, (other, point.position)
            elif separation <= BACKFACE_SEPARATION and deep is None:
                # Checked poses start at most one sub-step into contact, so a deeper penetration is
                # either a triangle seen from behind (the far side of a thin wall: mug, bowl), whose
                # normal points away from the finger's axis, or a surface PhysX under-reported on
                # the way in, whose normal points towards it: that one blocks, without a reading.
                position = np.asarray(point.position, dtype=np.float64)
                towards_axis = pos + rot @ FINGER.axis_point(rot.T @ (position - pos)) - position
                if sign * float(np.dot(point.normal, towards_axis)) > 0.0 and \
                        not self._phantom(other, position):
                    deep = other
                if deep is not None:
                    deep_separation = min(deep_separation, separation)
        if deep is not None and (best_point is None or best > TOUCH_SEPARATION):
            return min(best, deep_separation), ("table" if deep is self._table_entity else "object", None, None)
        if best > TOUCH_SEPARATION or best_point is None:
            return best, None
        other, position = best_point
        finger_point, normal, surface_point = self._finger_point(pos, rot, position)
        if other is self._table_entity:
            return best, ("table", finger_point, normal)
        if self.collision == "convex" and abs(self._surface_distance(finger_point)) > CONVEX_READING_TOLERANCE:
            # PhysX's convex contacts misjudge the separation at rims and edges (a touch reported 9 mm above
            # a cylinder's top): the exact surface decides; the next sub-poses are checked one by one.
            return TOUCH_SEPARATION + 1e-6, None
        kind = "object" if FINGER.is_sensing(surface_point) else "mount"
        return best, (kind, finger_point, normal)

    def _record(self, reading: np.ndarray | None, touch_pose: tuple | None, flags: dict) -> None:
        """Apply the sensor noise and store the step's reading, if any."""
        true_reading = reading
        if reading is not None:
            # Localisation noise acts on the finger as it was at the touch, not where it came to rest.
            reading = self.noise.displace(self._rng, reading, *touch_pose)
        else:
            reading = self.noise.fake_reading(self._rng, self.finger_pos, self.finger_rot)
            flags["fake_reading"] = reading is not None
        self.new_reading = reading is not None
        self.counts["steps"] += 1
        self.counts["blocked"] += int(flags["blocked"])
        self.counts["out_of_bounds"] += int(flags["out_of_bounds"])
        if reading is not None:
            # The buffers keep the most recent max_readings readings (oldest first).
            slot = min(self.num_readings, self.max_readings - 1)
            if self.num_readings >= self.max_readings:
                self.readings[:-1] = self.readings[1:]
                self.true_readings[:-1] = self.true_readings[1:]
                self.reading_steps[:-1] = self.reading_steps[1:]
            self.readings[slot] = reading
            self.reading_steps[slot] = self.counts["steps"]
            # A fake reading has no true counterpart: its row in true_readings is NaN.
            self.true_readings[slot] = np.nan if true_reading is None else true_reading
            if self.markers:
                marker = self.markers[self.num_readings % len(self.markers)]
                marker.set_pose(sapien.Pose(p=reading[:3]))
            self.num_readings += 1
            self.counts["readings"] += 1
            self.counts["true_readings"] += int(true_reading is not None)
            self.counts["fake_readings"] += int(true_reading is None)
        self.last_move = flags

    # ------------------------------------------------------------------ state (save and restore)
    COUNT_KEYS = ("steps", "readings", "true_readings", "fake_readings", "blocked", "out_of_bounds", "physx_queries")
    MOVE_FLAGS = ("blocked", "out_of_bounds", "touched_object", "touched_mount", "touched_table", "fake_reading")

    def _task_state(self) -> dict[str, np.ndarray]:
        """Everything an episode's future depends on beyond PhysX's own state (which holds only the finger:
        the table and objects are static and placed by this task): pose, object and table, readings,
        counters, the episode's noise and its random generator, each as a float64 row (exact for these)."""
        rng = self._rng.bit_generator.state
        words = lambda value, n: [(int(value) >> (32 * i)) & 0xFFFFFFFF for i in range(n)]  # noqa: E731
        return dict(
            finger_pos=self.finger_pos, finger_rot=self.finger_rot.ravel(), object_id=[self.object_id],
            table_shift=[self.table_shift], object_pose=self.object_pose, readings=self.readings.ravel(),
            true_readings=self.true_readings.ravel(), reading_steps=self.reading_steps,
            num_readings=[self.num_readings], new_reading=[self.new_reading],
            counts=[self.counts[k] for k in self.COUNT_KEYS], last_move=[self.last_move[k] for k in self.MOVE_FLAGS],
            separation_bound=[self._separation_bound], blocked_inside=[self._blocked_inside],
            noise=[self.noise.contact_prob, self.noise.localization_mean],
            rng=words(rng["state"]["state"], 4) + words(rng["state"]["inc"], 4) + [rng["has_uint32"], rng["uinteger"]],
            elapsed_steps=[int(self.elapsed_steps[0])])

    def get_state_dict(self):
        """ManiSkill's state (the finger's articulation) plus the task's (``_task_state``) under "task", so
        that ``set_state_dict`` brings an episode back to where it was, readings and randomness included."""
        state = super().get_state_dict()
        state["task"] = {k: torch.as_tensor(np.asarray(v, dtype=np.float64).reshape(1, -1))
                         for k, v in self._task_state().items()}
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor = None):
        if "task" not in state:
            raise ValueError(f"state has {sorted(state)}; expected a TactileRecognize-v0 state with 'task' "
                             "(from get_state_dict)")
        task = {k: np.asarray(torch.as_tensor(v).cpu(), dtype=np.float64).reshape(-1) for k, v in state["task"].items()}
        super().set_state_dict({k: v for k, v in state.items() if k != "task"}, env_idx)
        self.object_id = int(task["object_id"][0])
        self.object_name = self.object_names[self.object_id]
        self.table_shift = float(task["table_shift"][0])
        self.table.set_pose(sapien.Pose(p=[0, 0, self.table_shift - TABLE_HALF_SIZE[2]]))
        self.object_pose = task["object_pose"].copy()
        for i, obj in enumerate(self.objects):
            obj.set_pose(sapien.Pose(p=self.object_pose[:3], q=self.object_pose[3:]) if i == self.object_id
                         else sapien.Pose(p=PARKED + [0.5 * i, 0, 0]))
        self.finger_pos, self.finger_rot = task["finger_pos"].copy(), task["finger_rot"].reshape(3, 3).copy()
        self.agent.teleport(self.finger_pos, self.finger_rot)
        self.readings = task["readings"].reshape(self.max_readings, 6).astype(np.float32)
        self.true_readings = task["true_readings"].reshape(self.max_readings, 6).astype(np.float32)
        self.reading_steps = task["reading_steps"].astype(np.int32)
        self.num_readings, self.new_reading = int(task["num_readings"][0]), bool(task["new_reading"][0])
        self.counts = {k: int(v) for k, v in zip(self.COUNT_KEYS, task["counts"])}
        self.last_move = {k: bool(v) for k, v in zip(self.MOVE_FLAGS, task["last_move"])}
        self._separation_bound, self._blocked_inside = float(task["separation_bound"][0]), bool(task["blocked_inside"][0])
        self.noise = NoiseModel(float(task["noise"][0]), float(task["noise"][1]))
        words = [int(w) for w in task["rng"]]
        join = lambda ws: sum(w << (32 * i) for i, w in enumerate(ws))  # noqa: E731
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = dict(bit_generator="PCG64", state=dict(state=join(words[:4]), inc=join(words[4:8])),
                                             has_uint32=words[8], uinteger=words[9])
        self._elapsed_steps[:] = int(task["elapsed_steps"][0])
        if self.markers:  # the most recent readings, as stepping placed them
            for marker in self.markers:
                marker.set_pose(sapien.Pose(p=PARKED))
            kept = min(self.num_readings, self.max_readings)
            for k in range(max(0, kept - len(self.markers)), kept):
                number = self.num_readings - kept + k
                self.markers[number % len(self.markers)].set_pose(sapien.Pose(p=self.readings[k, :3]))
        self._px.step()  # scene queries see the moved finger only after a step

    def get_state(self):
        """The state dict flattened in its key order, in float64 (ManiSkill's flattening casts to float32,
        which would move the restored finger by a rounding error)."""
        leaves = []

        def walk(node):
            for value in node.values():
                walk(value) if isinstance(value, dict) else leaves.append(torch.as_tensor(value).reshape(1, -1).double())

        walk(self.get_state_dict())
        return torch.cat(leaves, dim=1)

    def set_state(self, state, env_idx: torch.Tensor = None):
        """The flat vector of ``get_state()`` back into a state dict: this task's layout, since ManiSkill's
        assumes movable actors, which this scene has none of."""
        flat = torch.as_tensor(state).reshape(1, -1)
        template, start, rebuilt = self.get_state_dict(), 0, {}

        def fill(node, into):
            nonlocal start
            for key, value in node.items():
                if isinstance(value, dict):
                    into[key] = {}
                    fill(value, into[key])
                else:
                    width = value.reshape(1, -1).shape[1]
                    into[key] = flat[:, start:start + width].reshape(value.shape).to(value.dtype)
                    start += width

        fill(template, rebuilt)
        if start != flat.shape[1]:
            raise ValueError(f"state has {flat.shape[1]} values; expected {start} (a get_state() of this env)")
        self.set_state_dict(rebuilt, env_idx)

    # ------------------------------------------------------------------ observations and info
    def tip_axis(self) -> np.ndarray:
        """Unit vector the finger points along (from the mount towards the tip)."""
        return -self.finger_rot[:, 2]

    def finger_pose(self) -> np.ndarray:
        """Apex position and orientation quaternion (w, x, y, z), workspace frame."""
        if self._quat_of[0] is not self.finger_rot:  # a translation keeps the rotation matrix object
            self._quat_of = (self.finger_rot, quat_wxyz(self.finger_rot))
        return np.concatenate([self.finger_pos, self._quat_of[1]])

    def evaluate(self):
        # The env alone never names the object, so it neither succeeds nor fails: recognition and its
        # success belong to the learner (``tandem3d_ms.learner.recognition`` sets info["success"] when it stops).
        return _batched(self._info_values())

    def _info_values(self) -> dict:
        """`evaluate()`'s values without the batch: Python scalars and numpy arrays, as ``CPUGymWrapper``
        unbatches them."""
        info = dict(
            success=False,
            fail=False,
            object_id=int(self.object_id),
            object_pose=self.object_pose.astype(np.float32),
            true_readings=self.true_readings.copy(),
            num_readings=int(self.num_readings),
        )
        info.update({k: bool(v) for k, v in self.last_move.items()})
        info.update({f"count_{k}": int(v) for k, v in self.counts.items()})
        return info

    def _get_obs_agent(self):
        """The finger: its apex, the axis it points along and its pose (apex, quaternion w, x, y, z)."""
        return _batched(self._agent_values())

    def _agent_values(self) -> dict[str, np.ndarray]:
        return dict(
            tip_pos=self.finger_pos.astype(np.float32),
            tip_axis=self.tip_axis().astype(np.float32),
            finger_pose=self.finger_pose().astype(np.float32),
        )

    def _get_obs_extra(self, info: dict):
        """The touches: the most recent readings (oldest first; rows past num_readings are zero), when each
        came (the step count, from 1, after its move), whether this step gave one, and the steps so far:
        how recent a reading is, which an unordered cloud cannot tell.  Under obs_mode="state" the
        readings are one row, so that ManiSkill can flatten the whole observation into one vector."""
        extra = _batched(self._extra_values())
        if self.obs_mode == "state":
            extra["readings"] = extra["readings"].reshape(1, -1)
        return extra

    def _extra_values(self) -> dict[str, np.ndarray]:
        return dict(
            readings=self.readings.copy(),
            num_readings=np.array([min(self.num_readings, self.max_readings)], np.int32),
            new_reading=np.array([self.new_reading], bool),
            reading_steps=self.reading_steps.copy(),
            steps=np.array([self.counts["steps"]], np.int32),
        )

    def step_unbatched(self, action) -> tuple[dict, dict]:
        """`step()` for obs_mode="state_dict" and reward_mode="none" (reward 0, never terminated), its
        observation and info as ``CPUGymWrapper`` unbatches them, without the batched tensors in between:
        ``BaseEnv.step``'s work for ``wrappers.FastCPUGymWrapper``."""
        if action is None:
            self._step_action(None)
        else:
            self._move(check_action(action))
        self._elapsed_steps += 1
        info = dict(elapsed_steps=int(self._elapsed_steps.numpy()[0]), **self._info_values())
        return dict(agent=self._agent_values(), extra=self._extra_values()), info

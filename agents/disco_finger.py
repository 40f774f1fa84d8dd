"""The DISCO-like floating tactile finger: its geometry and its ManiSkill agent.

The finger frame has its origin at the tip apex (the paper's action reference point) and +z running
from the tip towards the mount, so the identity orientation is "pointing down".  Along the axis:

    z in [0, r]              sensing hemisphere (centre at z = r)
    z in [r, r + 70 mm]      sensing cylinder
    z in [r + 70 mm, +30 mm] non-sensing mount, closed by the capsule's upper cap

One capsule (radius r = 12.5 mm, segment z in [r, r + 100 mm]) is the whole collision shape; which part
a contact is on is decided by its height along the axis.  The finger is moved by teleporting its six
joints (x, y, z, then intrinsic roll-pitch-yaw about the apex), never by PD dynamics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sapien
from scipy.spatial.transform import Rotation

from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers.passive_controller import PassiveControllerConfig
from mani_skill.agents.registration import register_agent

from tandem3d_ms.assets import ASSET_DIR


@dataclass(frozen=True)
class FingerGeometry:
    """Capsule-shaped finger, all lengths in metres, coordinates in the finger frame."""

    radius: float = 0.0125
    sensing_length: float = 0.070  # cylinder part that senses, above the hemisphere
    mount_length: float = 0.030  # cylinder part that does not sense

    @property
    def axis_low(self) -> float:
        """Lower end of the capsule's axis segment (the hemisphere's centre)."""
        return self.radius

    @property
    def axis_high(self) -> float:
        return self.radius + self.sensing_length + self.mount_length

    @property
    def sensing_top(self) -> float:
        """Height along the axis above which the surface does not sense."""
        return self.radius + self.sensing_length

    @property
    def reach(self) -> float:
        """Largest distance from the apex to any point of the finger (bounds rotational sweep)."""
        return self.axis_high + self.radius

    def axis_point(self, points: np.ndarray) -> np.ndarray:
        """Closest point on the axis segment to each point (..., 3)."""
        z = np.clip(points[..., 2], self.axis_low, self.axis_high)
        out = np.zeros_like(points)
        out[..., 2] = z
        return out

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface points and outward surface normals for points (..., 3) in the finger frame."""
        centre = self.axis_point(points)
        radial = points - centre
        norm = np.linalg.norm(radial, axis=-1, keepdims=True)
        # A point exactly on the axis has no nearest direction: pick +x, any is equally near.
        fallback = np.zeros_like(radial)
        fallback[..., 0] = 1.0
        normal = np.where(norm > 1e-12, radial / np.maximum(norm, 1e-12), fallback)
        return centre + self.radius * normal, normal

    def is_sensing(self, points: np.ndarray) -> np.ndarray:
        return points[..., 2] <= self.sensing_top + 1e-9

    def sensing_area(self) -> tuple[float, float]:
        """Areas of the sensing hemisphere and the sensing cylinder."""
        r = self.radius
        return 2 * np.pi * r * r, 2 * np.pi * r * self.sensing_length

    def sample_sensing_surface(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Area-uniform points on the sensing surface and their outward normals, (n, 3) each."""
        r = self.radius
        hemi, cyl = self.sensing_area()
        on_hemisphere = rng.random(n) < hemi / (hemi + cyl)
        phi = rng.uniform(0.0, 2 * np.pi, n)
        # Hemisphere: z_local = r - r * cos(polar), area-uniform when cos(polar) ~ U(0, 1).
        cos_polar = rng.random(n)
        sin_polar = np.sqrt(1.0 - cos_polar**2)
        hemi_normal = np.stack([sin_polar * np.cos(phi), sin_polar * np.sin(phi), -cos_polar], axis=-1)
        cyl_normal = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=-1)
        cyl_z = rng.uniform(r, self.sensing_top, n)
        normal = np.where(on_hemisphere[:, None], hemi_normal, cyl_normal)
        centre = np.zeros((n, 3))
        centre[:, 2] = np.where(on_hemisphere, r, cyl_z)
        return centre + r * normal, normal

    def walk(self, points: np.ndarray, directions: np.ndarray, distances: np.ndarray,
             step: float = 2.5e-4) -> tuple[np.ndarray, np.ndarray]:
        """Move surface points (n, 3) along the surface by `distances` (n,), starting in `directions`.

        Small steps in the tangent plane, each followed by a projection back onto the capsule: a
        discrete geodesic walk, exact on the cylinder and within 0.1 % on the hemisphere for the few
        millimetres of localisation noise.  Points stay on the sensing part (a real sensor reports a
        location on its sensing surface).
        """
        points = np.array(points, dtype=np.float64)
        _, normal = self.project(points)
        tangent = directions - np.sum(directions * normal, axis=-1, keepdims=True) * normal
        tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-12)
        remaining = np.asarray(distances, dtype=np.float64).copy()
        while np.any(remaining > 0):
            h = np.minimum(remaining, step)[:, None]
            moved, normal = self.project(points + h * tangent)
            moved[..., 2] = np.clip(moved[..., 2], 0.0, self.sensing_top)
            moved, normal = self.project(moved)
            tangent = tangent - np.sum(tangent * normal, axis=-1, keepdims=True) * normal
            tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-12)
            points = moved
            remaining = remaining - h[:, 0]
        return points, normal


FINGER = FingerGeometry()
START_QPOS = np.array([0.0, 0.0, 0.30, 0.0, 0.0, 0.0])


@register_agent()
class DiscoFinger(BaseAgent):
    """Floating DISCO-like finger: 6 teleported joints (apex x, y, z; intrinsic XYZ Euler about the apex)."""

    uid = "disco_finger"
    urdf_path = str(ASSET_DIR / "robots" / "disco_finger" / "disco_finger.urdf")
    fix_root_link = True
    disable_self_collisions = True
    geometry = FINGER
    dof_joint_names = ["x_axis_joint", "y_axis_joint", "z_axis_joint", "x_rot_joint", "y_rot_joint", "z_rot_joint"]
    keyframes = dict(pointing_down=Keyframe(pose=sapien.Pose(), qpos=START_QPOS))

    @property
    def _controller_configs(self):
        # Motion is teleportation; the only controller holds the joints passive (no drive forces).
        return dict(teleport=PassiveControllerConfig(self.dof_joint_names, damping=0.0, friction=0.0))

    def _after_init(self):
        self.finger_link = self.robot.links_map["finger"]
        self._articulation = self.robot._objs[0]  # CPU backend: one sapien articulation
        self.finger_component = self.finger_link._objs[0]
        self._euler_of = (None, None)  # (rotation matrix, its joint angles): teleport()'s last conversion
        for link in self.robot.links:
            link.disable_gravity = True

    def set_contact_offset(self, offset: float) -> None:
        """Distance within which PhysX reports (speculative) contacts for the finger."""
        for shape in self.finger_component.collision_shapes:
            shape.set_contact_offset(offset)

    def teleport(self, apex: np.ndarray, rotation: np.ndarray) -> None:
        """Place the apex at `apex` (workspace frame) with the finger frame rotated by the 3x3 `rotation`."""
        if self._euler_of[0] is not rotation:  # a translation keeps the rotation matrix object
            self._euler_of = (rotation, euler_xyz(rotation))
        qpos = np.empty(6, dtype=np.float32)
        qpos[:3] = apex
        qpos[3:] = self._euler_of[1]
        self._articulation.set_qpos(qpos)
        self._articulation.set_qvel(ZERO_QVEL)

    def apex_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Apex position and 3x3 rotation as PhysX has them."""
        qpos = np.asarray(self._articulation.get_qpos(), dtype=np.float64)
        return qpos[:3], Rotation.from_euler("XYZ", qpos[3:]).as_matrix()


ZERO_QVEL = np.zeros(6, dtype=np.float32)


def euler_xyz(rotation: np.ndarray) -> tuple[float, float, float]:
    """Joint angles (a, b, c) of the roll-pitch-yaw chain: rotation = Rx(a) Ry(b) Rz(c) (intrinsic XYZ).

    Written out because scipy's Rotation costs tens of microseconds per call on this hot path.
    """
    sin_b = min(1.0, max(-1.0, rotation[0, 2]))
    b = math.asin(sin_b)
    if abs(sin_b) < 1.0 - 1e-9:
        return math.atan2(-rotation[1, 2], rotation[2, 2]), b, math.atan2(-rotation[0, 1], rotation[0, 0])
    # Gimbal lock (finger horizontal along x): only a +- c is defined; put it all in a.
    return math.atan2(rotation[2, 1], rotation[1, 1]), b, 0.0

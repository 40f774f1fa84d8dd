"""Pictures of episodes: readings (points and normal arrows) over the object's mesh (cf. the paper's Fig. 5)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation


def object_mesh_in_workspace(mesh: trimesh.Trimesh, object_pose: np.ndarray) -> trimesh.Trimesh:
    """The canonical-frame mesh placed at object_pose (position + quaternion w, x, y, z)."""
    pose = np.asarray(object_pose, dtype=np.float64)
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_quat(pose[[4, 5, 6, 3]]).as_matrix()
    transform[:3, 3] = pose[:3]
    return mesh.copy().apply_transform(transform)


def save_readings_png(path: str | Path, readings: np.ndarray, mesh: trimesh.Trimesh, object_pose: np.ndarray,
                      title: str = "", arrow_length: float = 0.02, max_faces: int = 3000) -> Path:
    """Write a PNG of the readings (N, 6: position, normal; rows of NaN or beyond N are ignored)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    placed = object_mesh_in_workspace(mesh, object_pose)
    faces = placed.faces
    if len(faces) > max_faces:  # thin the drawn triangles, not the geometry
        faces = faces[np.linspace(0, len(faces) - 1, max_faces).astype(int)]
    readings = np.asarray(readings, dtype=np.float64)
    readings = readings[np.all(np.isfinite(readings), axis=1)]
    fig = plt.figure(figsize=(6, 6), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(placed.vertices[faces], facecolor=(0.75, 0.75, 0.8, 0.25),
                                         edgecolor=(0.5, 0.5, 0.55, 0.05), linewidth=0.1))
    if len(readings):
        p, n = readings[:, :3], readings[:, 3:]
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], color="tab:red", s=14, depthshade=False)
        ax.quiver(p[:, 0], p[:, 1], p[:, 2], n[:, 0], n[:, 1], n[:, 2], length=arrow_length, color="tab:blue",
                  linewidth=1.0)
    lo, hi = placed.bounds
    centre, half = (lo + hi) / 2, max(hi - lo) / 2 + arrow_length
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title or f"{len(readings)} readings")
    fig.tight_layout()
    from tandem3d_ms.objects import atomic_path

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path

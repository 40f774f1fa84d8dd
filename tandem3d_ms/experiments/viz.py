"""Pictures: an episode's readings (points and normal arrows) over the object's mesh (cf. the paper's Fig. 5),
and an evaluation's plots (success against the actions and readings spent, reliability, confusion)."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from tandem3d_ms.env.objects import atomic_path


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
    ax.set_title("\n".join(textwrap.wrap(title or f"{len(readings)} readings", 48)), fontsize=10)
    fig.tight_layout()

    with atomic_path(Path(path)) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path


def success_within(episodes: list[dict], key: str, budgets: np.ndarray) -> np.ndarray:
    """The share of `episodes` that ended right within each budget of `key` ("actions" or "points")."""
    spent = np.array([e[key] for e in episodes], dtype=float)
    right = np.array([bool(e["success"]) for e in episodes])
    return np.array([np.mean(right & (spent <= b)) for b in budgets]) if len(episodes) else np.zeros(len(budgets))


def reliability_bins(confidences: np.ndarray, right: np.ndarray, bins: int = 10
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean confidence, accuracy, count) per equal-width confidence bin over [0, 1]; NaN where empty."""
    confidences, right = np.asarray(confidences, float), np.asarray(right, bool)
    which = np.clip((confidences * bins).astype(int), 0, bins - 1)
    count = np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(which, confidences, minlength=bins) / count
        accuracy = np.bincount(which, right.astype(float), minlength=bins) / count
    return mean, accuracy, count


def save_eval_plots(episodes: list[dict], summary: dict, out_dir: str | Path) -> list[Path]:
    """Three PNGs of an evaluation (`episodes`: ``EpisodeRunner.run``'s dicts; `summary`: ``summarise``'s):
    the share of episodes already right within k actions and within k readings, the discriminator's
    reliability (its confidence after each reading against how often its guess was right then), and
    the confusion matrix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    label = f"{summary.get('method', '')} {summary.get('noise', '')} noise, {len(episodes)} episodes".strip()
    written = []

    def save(fig, name):
        path = out_dir / name
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp)
        plt.close(fig)
        written.append(path)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for ax, key, name in ((axes[0], "actions", "actions"), (axes[1], "points", "readings")):
        top = max([e[key] for e in episodes] + [1])
        budgets = np.unique(np.linspace(0, top, 200).astype(int))
        ax.step(budgets, success_within(episodes, key, budgets), where="post", color="tab:blue")
        if top > 200:  # a long tail (episodes to the 2,000-step cap): a log scale past 10
            ax.set_xscale("symlog", linthresh=10)
        ax.set_xlim(left=0)
        ax.set_xlabel(f"{name} spent (k)")
        ax.set_ylabel("share of episodes right within k")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
    fig.suptitle(label)
    save(fig, "success_within.png")

    beliefs = np.array([b for e in episodes for b in e.get("beliefs", [])], dtype=float).reshape(-1, 3)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=110)
    mean, accuracy, count = reliability_bins(beliefs[:, 1], beliefs[:, 2] > 0.5)
    ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", linewidth=1)
    centres = (np.arange(len(count)) + 0.5) / len(count)
    ax.bar(centres, np.nan_to_num(accuracy), width=0.9 / len(count), color="tab:blue", alpha=0.8)
    for x, a, n in zip(centres, accuracy, count):
        if n:
            ax.text(x, min(a, 0.93) + 0.02, str(n), ha="center", fontsize=7)
    ax.set_xlabel("confidence after a reading")
    ax.set_ylabel("share of those guesses that were right")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.05)
    ax.set_title(f"reliability: {len(beliefs)} readings\n{label}", fontsize=10)
    save(fig, "reliability.png")

    confusion = np.asarray(summary["confusion"])
    names = summary.get("objects", [str(i) for i in range(len(confusion))])
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    ax.imshow(confusion, cmap="Blues")
    for (i, j), n in np.ndenumerate(confusion):
        if n:
            ax.text(j, i, str(n), ha="center", va="center", fontsize=8,
                    color="white" if n > confusion.max() / 2 else "black")
    ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("prediction")
    ax.set_ylabel("object")
    ax.set_title(f"confusion: {label}", fontsize=10)
    save(fig, "confusion.png")
    return written

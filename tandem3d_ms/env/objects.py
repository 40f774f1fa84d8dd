"""Object sets and where their meshes come from.

Every object is used in one canonical frame: metres, +z up, standing upright, origin at the centre of the
bottom face of its axis-aligned bounding box (the object rests on z = 0).

Three sources, looked up in this order:

1. A folder given as ``object_dir=`` or by the ``TANDEM3D_OBJECT_DIR`` environment variable, laid out as
   ``<dir>/<object_id>/collision.obj`` (or ``textured.obj``), already in the canonical frame.
2. The package's own collision meshes of the YCB10 objects (``assets/objects/ycb10/<id>/collision.obj``,
   CC BY 4.0, attribution in its README), the offline default; they are the visual meshes too
   (untextured).  Used when every object asked for is among them.
3. ManiSkill's own YCB assets (``python -m mani_skill.utils.download_asset ycb``, under
   ``$MS_ASSET_DIR/data/assets/mani_skill2_ycb``): ``info_pick_v0.json`` plus
   ``models/<id>/{collision.ply, textured.obj}``.  Those meshes are re-centred into the canonical frame
   with the bounding box of the json.

The simulation collides with the exact triangle mesh by default (``collision="mesh"``: the objects are
static, which PhysX allows for triangle meshes).  ``collision="convex"`` uses convex parts instead, as
the paper did with V-HACD: ManiSkill's pre-decomposed ``collision.ply``, or for a plain folder a CoACD
decomposition made once and cached outside that folder (in ``$TANDEM3D_CACHE_DIR``, default
``~/.cache/tandem3d_ms``), keyed by the mesh's bytes and CoACD's parameters.  Convex parts are faster
but PhysX's contact generation rounds their edges (PCM margins): contacts there come out a few
millimetres inside the real surface, so the exact mesh is the default.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from tandem3d_ms.assets import ASSET_DIR

OBJECT_DIR_ENV = "TANDEM3D_OBJECT_DIR"
CACHE_DIR_ENV = "TANDEM3D_CACHE_DIR"
DOWNLOAD_COMMAND = "python -m mani_skill.utils.download_asset ycb"
PACKAGED_OBJECT_DIR = ASSET_DIR / "objects" / "ycb10"  # the YCB10 collision meshes, shipped

# CoACD settings: a concavity threshold of 0.02 keeps the convex parts within about 1 mm of the
# surface on the concave objects (mug handle, bowl, drill) at a few seconds to a minute per object.
COACD_PARAMS = dict(threshold=0.02, max_convex_hull=-1, preprocess_mode="auto", resolution=2000,
                    mcts_nodes=20, mcts_iterations=150, mcts_max_depth=3, merge=True, seed=0)


def load_object_set(name: str = "ycb10") -> tuple[str, ...]:
    """Object ids of a set defined in ``assets/objects/<name>.json``; list order is the class id."""
    path = ASSET_DIR / "objects" / f"{name}.json"
    if not path.is_file():
        known = sorted(p.stem for p in (ASSET_DIR / "objects").glob("*.json"))
        raise ValueError(f"object_set={name!r} is not defined; expected one of {known}")
    return tuple(json.loads(path.read_text())["objects"])


MAX_OBJECT_EXTENT = 1.0  # metres: larger meshes are taken to be in millimetres
MIN_OBJECT_EXTENT = 0.01
BASE_TOLERANCE = 0.002  # metres the lowest vertex may sit off z = 0
YCB10 = load_object_set("ycb10")


@dataclass
class ObjectAsset:
    """One object's meshes, all used in the canonical frame (file frame -> canonical: scale, then offset)."""

    name: str
    class_id: int
    mesh_file: str  # exact surface: the triangle mesh the simulation collides with (collision="mesh")
    visual_file: str
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0
    convex_file: str | None = None  # ManiSkill's pre-decomposed pieces (one file of several hulls)

    @cached_property
    def surface(self) -> trimesh.Trimesh:
        try:
            mesh = trimesh.load(self.mesh_file, force="mesh", process=False)
        except Exception as error:  # trimesh raises many kinds on a bad file
            raise ValueError(f"object {self.name!r}: cannot read a triangle mesh from {self.mesh_file} "
                             f"({type(error).__name__}: {error}); expected an .obj/.ply/.stl mesh") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"object {self.name!r}: {self.mesh_file} holds no triangles; expected a mesh")
        mesh.apply_scale(self.scale)
        mesh.apply_translation(self.offset)
        return mesh

    def check(self, closed: bool = True) -> None:
        """Refuse a mesh the env cannot use, naming the cause: wrong units, no closed surface (with
        `closed`), normals pointing inwards, a base off z = 0."""
        mesh, where = self.surface, f"object {self.name!r} ({self.mesh_file})"
        extent = float(mesh.extents.max())
        if extent > MAX_OBJECT_EXTENT:
            raise ValueError(f"{where} is {extent:.3g} units across: it looks like millimetres; expected metres "
                             f"(at most {MAX_OBJECT_EXTENT} m)")
        if extent < MIN_OBJECT_EXTENT:
            raise ValueError(f"{where} is {extent:.3g} m across: too small for the finger; expected at least "
                             f"{MIN_OBJECT_EXTENT} m")
        if closed and not mesh.is_watertight:
            raise ValueError(f"{where} is not watertight (holes or open edges); expected a closed surface, "
                             "which inside/outside tests and contact normals need")
        if closed and mesh.volume < 0:
            raise ValueError(f"{where} has its normals pointing inwards (negative volume); expected outward "
                             "normals: flip its faces")
        base = float(mesh.bounds[0, 2])
        if abs(base) > BASE_TOLERANCE:
            raise ValueError(f"{where} has its base at z = {base:.4f} m; expected it upright with its base at "
                             "z = 0 (translate the mesh)")

    @property
    def height(self) -> float:
        return float(self.surface.bounds[1, 2])

    def convex_parts(self) -> tuple[list[str], bool]:
        """(files, several hulls per file?) of the convex decomposition (collision="convex")."""
        if self.convex_file is not None:
            return [self.convex_file], True
        return decompose(Path(self.mesh_file)), False


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_DIR_ENV, Path.home() / ".cache" / "tandem3d_ms"))


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file beside it, so a crash never leaves a torn file."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(data)


@contextlib.contextmanager
def atomic_path(path: Path):
    """A temporary path beside `path`, with its suffix (for writers that go by it, such as video encoders),
    flushed to disk and moved onto `path` when the block ends without an error, removed otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as f:  # on disk before it replaces anything
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def decompose(mesh_file: Path, params: dict | None = None) -> list[str]:
    """Convex parts of a mesh by CoACD, cached by content; returns one .obj file per part."""
    import coacd

    params = dict(COACD_PARAMS if params is None else params)
    data = mesh_file.read_bytes()
    key = hashlib.sha256(data + json.dumps(params, sort_keys=True).encode()
                         + getattr(coacd, "__version__", "").encode()).hexdigest()[:24]
    folder = cache_dir() / "coacd" / f"{mesh_file.parent.name}-{key}"
    manifest = folder / "parts.json"
    if manifest.is_file():
        corrupt = f"the convex-decomposition cache {folder} is corrupt ({{}}); remove that folder to redo it"
        try:
            names = json.loads(manifest.read_text())["parts"]
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(corrupt.format(f"{manifest.name}: {type(error).__name__}")) from None
        files = [str(folder / n) for n in names]
        if all(Path(f).is_file() for f in files):
            for f in files:
                try:
                    part = trimesh.load(f, force="mesh", process=False)
                except Exception as error:  # trimesh raises many kinds on a bad file
                    raise ValueError(corrupt.format(f"{Path(f).name}: {type(error).__name__}")) from None
                if not isinstance(part, trimesh.Trimesh) or len(part.faces) < 4:
                    raise ValueError(corrupt.format(f"{Path(f).name} holds no convex part"))
            return files
    coacd.set_log_level("error")
    mesh = trimesh.load(mesh_file, force="mesh", process=False)
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), **params)
    names = []
    for i, (vertices, faces) in enumerate(parts):
        name = f"part_{i:03d}.obj"
        atomic_write_bytes(folder / name, trimesh.Trimesh(vertices, faces).export(file_type="obj").encode())
        names.append(name)
    # The manifest is written last, so a decomposition killed halfway is redone, never half-used.
    atomic_write_bytes(manifest, json.dumps({"source": str(mesh_file), "params": params, "parts": names}).encode())
    return [str(folder / n) for n in names]


def _missing(object_id: str, where: str) -> FileNotFoundError:
    return FileNotFoundError(
        f"no mesh for object {object_id!r} ({where}). Download ManiSkill's YCB assets with "
        f"`{DOWNLOAD_COMMAND}` (they go to $MS_ASSET_DIR, default ~/.maniskill), or point "
        f"{OBJECT_DIR_ENV} (or object_dir=) at a folder laid out as <dir>/<object_id>/collision.obj")


def _from_folder(root: Path, object_id: str, class_id: int) -> ObjectAsset:
    folder = root / object_id
    candidates = [folder / "collision.obj", folder / "textured.obj"]
    mesh_file = next((c for c in candidates if c.is_file()), None)
    if mesh_file is None:
        raise _missing(object_id, f"looked for {candidates[0]} and {candidates[1]}")
    visual = folder / "textured.obj"
    return ObjectAsset(object_id, class_id, str(mesh_file), str(visual if visual.is_file() else mesh_file))


def maniskill_ycb_dir() -> Path:
    """ManiSkill's YCB folder, read from $MS_ASSET_DIR now (ManiSkill reads it once, at import)."""
    return Path(os.environ.get("MS_ASSET_DIR", Path.home() / ".maniskill")) / "data" / "assets" / "mani_skill2_ycb"


def _from_maniskill(root: Path, object_id: str, class_id: int, info: dict) -> ObjectAsset:
    folder = root / "models" / object_id
    collision, visual = folder / "collision.ply", folder / "textured.obj"
    if object_id not in info or not collision.is_file() or not visual.is_file():
        raise _missing(object_id, f"looked in ManiSkill's YCB folder {root}")
    meta = info[object_id]
    scale = float(meta.get("scales", [1.0])[0])
    lo, hi = np.asarray(meta["bbox"]["min"]) * scale, np.asarray(meta["bbox"]["max"]) * scale
    offset = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    # The visual mesh is the exact surface; collision.ply holds convex pieces for collision="convex".
    return ObjectAsset(object_id, class_id, str(visual), str(visual), offset=offset, scale=scale,
                       convex_file=str(collision))


def resolve_objects(object_ids: tuple[str, ...] | list[str] = YCB10, object_dir: str | None = None) -> list[ObjectAsset]:
    """Find (and, for a plain folder, decompose) the meshes of `object_ids`; class id = list position."""
    if len(object_ids) == 0:
        raise ValueError("object_ids is empty; expected at least one object id such as '025_mug'")
    object_dir = object_dir or os.environ.get(OBJECT_DIR_ENV) or None
    if object_dir is not None:
        root = Path(object_dir).expanduser()
        if not root.is_dir():
            raise FileNotFoundError(f"object_dir={str(root)!r} (or ${OBJECT_DIR_ENV}) is not a folder; expected "
                                    f"<dir>/<object_id>/collision.obj, or unset it to use `{DOWNLOAD_COMMAND}`")
        return [_from_folder(root, oid, i) for i, oid in enumerate(object_ids)]
    if all((PACKAGED_OBJECT_DIR / oid / "collision.obj").is_file() for oid in object_ids):
        return [_from_folder(PACKAGED_OBJECT_DIR, oid, i) for i, oid in enumerate(object_ids)]
    root = maniskill_ycb_dir()
    info_file = root / "info_pick_v0.json"
    if not info_file.is_file():
        raise _missing(object_ids[0], f"{info_file} does not exist")
    info = json.loads(info_file.read_text())
    return [_from_maniskill(root, oid, i, info) for i, oid in enumerate(object_ids)]

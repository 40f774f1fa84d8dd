"""Object sources: ManiSkill's YCB layout, plain folders, CoACD decomposition and its cache."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import make_env, touching_rollout
from tandem3d_ms.env.objects import (OBJECT_DIR_ENV, PACKAGED_OBJECT_DIR, YCB10, decompose, load_object_set,
                                 resolve_objects)
from tandem3d_ms.experiments.viz import object_mesh_in_workspace
from tandem3d_ms.tasks.tactile_recognize import CONVEX_READING_TOLERANCE

# These tests build their fixtures from a folder of canonical meshes ($TANDEM3D_OBJECT_DIR, else the packaged ones).
FOLDER = Path(os.environ[OBJECT_DIR_ENV]) if os.environ.get(OBJECT_DIR_ENV) else PACKAGED_OBJECT_DIR
OBJECTS = ["004_sugar_box", "025_mug"]
MS_OBJECTS = [f"ms_{oid}" for oid in OBJECTS]  # ids the package does not ship: looked up in ManiSkill's folder
SHIFT = np.array([0.013, -0.021, -0.034])  # ManiSkill's files are not in our canonical frame


def _folder() -> Path:
    return FOLDER


@pytest.fixture(scope="module")
def maniskill_layout(tmp_path_factory):
    """$MS_ASSET_DIR as `download_asset ycb` lays it out, built from the canonical meshes shifted by SHIFT."""
    root = tmp_path_factory.mktemp("ms_assets")
    ycb = root / "data" / "assets" / "mani_skill2_ycb"
    info = {}
    for oid in OBJECTS:
        mesh = trimesh.load(_folder() / oid / "collision.obj", force="mesh", process=False)
        mesh.apply_translation(SHIFT)
        folder = ycb / "models" / f"ms_{oid}"
        folder.mkdir(parents=True)
        mesh.export(folder / "textured.obj")
        hulls = [trimesh.convex.convex_hull(mesh)]  # one convex piece is enough for the layout
        trimesh.util.concatenate(hulls).export(folder / "collision.ply")
        info[f"ms_{oid}"] = {"bbox": {"min": mesh.bounds[0].tolist(), "max": mesh.bounds[1].tolist()}, "scales": [1.0]}
    (ycb / "info_pick_v0.json").write_text(json.dumps(info))
    return root


def test_maniskill_layout_is_recentred_into_the_canonical_frame(maniskill_layout, monkeypatch):
    monkeypatch.delenv(OBJECT_DIR_ENV, raising=False)
    monkeypatch.setenv("MS_ASSET_DIR", str(maniskill_layout))
    assets = resolve_objects(MS_OBJECTS)
    for asset in assets:
        canonical = trimesh.load(_folder() / asset.name.removeprefix("ms_") / "collision.obj", force="mesh",
                                 process=False)
        lo, hi = asset.surface.bounds
        np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0.0, atol=1e-9)
        # The same mesh, back where it was up to the canonical files' own rounding (under a millimetre; SHIFT is centimetres).
        residual = asset.surface.vertices - canonical.vertices
        np.testing.assert_allclose(residual, residual[:1].repeat(len(residual), 0), atol=1e-9)
        assert np.linalg.norm(residual[0]) < 1e-3


@pytest.mark.slow
def test_maniskill_layout_env_gives_readings_on_the_surface(maniskill_layout, monkeypatch):
    monkeypatch.delenv(OBJECT_DIR_ENV, raising=False)
    monkeypatch.setenv("MS_ASSET_DIR", str(maniskill_layout))
    env = make_env(object_ids=MS_OBJECTS)
    base = env.unwrapped
    total = 0
    for seed in range(4):
        _, info = touching_rollout(env, seed, 100)[-1]
        n = int(info["num_readings"])
        mesh = object_mesh_in_workspace(base.object_assets[int(info["object_id"])].surface, info["object_pose"])
        assert abs(mesh.bounds[0, 2] - base.table_shift) < 1e-5  # resting on the table
        if n:
            assert trimesh.proximity.closest_point(mesh, info["true_readings"][:n, :3])[1].max() < 2e-3
        total += n
    env.close()
    assert total > 10


def test_the_packaged_meshes_are_the_offline_default(tmp_path, monkeypatch):
    """No folder given, no ManiSkill download: YCB10 comes from the package; another id names the way out."""
    monkeypatch.delenv(OBJECT_DIR_ENV, raising=False)
    monkeypatch.setenv("MS_ASSET_DIR", str(tmp_path))  # nothing downloaded there
    assets = resolve_objects(YCB10)
    assert [a.name for a in assets] == list(YCB10)
    for asset in assets:
        assert Path(asset.mesh_file) == PACKAGED_OBJECT_DIR / asset.name / "collision.obj"
        lo, hi = asset.surface.bounds  # the canonical frame (to a millimetre): on z = 0, centred in x and y
        assert abs(lo[2]) < 1e-3 and np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-3) and 0.05 < hi[2] < 0.3
    with pytest.raises(FileNotFoundError, match="no mesh for object '011_banana'.*download_asset ycb"):
        resolve_objects(["011_banana"])


def test_object_sets_are_defined_in_assets():
    assert load_object_set("ycb10") == YCB10 and len(YCB10) == 10
    assert YCB10.index("003_cracker_box") == 0 and YCB10.index("035_power_drill") == 9
    with pytest.raises(ValueError, match="object_set"):
        load_object_set("ycb11")


@pytest.mark.slow
def test_coacd_runs_once_and_is_cached_outside_the_source(tmp_path, monkeypatch):
    monkeypatch.setenv("TANDEM3D_CACHE_DIR", str(tmp_path / "cache"))
    source = tmp_path / "objects" / "004_sugar_box"
    source.mkdir(parents=True)
    (source / "collision.obj").write_bytes((_folder() / "004_sugar_box" / "collision.obj").read_bytes())
    files = decompose(source / "collision.obj")
    assert files and all(Path(f).is_file() and str(tmp_path / "cache") in f for f in files)
    assert sorted(p.name for p in source.iterdir()) == ["collision.obj"]  # nothing written beside the input
    stamp = [Path(f).stat().st_mtime_ns for f in files]
    assert decompose(source / "collision.obj") == files  # cache hit: same files, untouched
    assert [Path(f).stat().st_mtime_ns for f in files] == stamp
    # The parts cover the mesh: every surface point is within 2 mm of a part.
    mesh = trimesh.load(source / "collision.obj", force="mesh")
    parts = [trimesh.load(f, force="mesh") for f in files]
    points = mesh.sample(500, seed=0)
    distance = np.min([trimesh.proximity.closest_point(p, points)[1] for p in parts], axis=0)
    assert distance.max() < 2e-3
    # Other content or parameters: another cache entry.
    other = decompose(source / "collision.obj", params={"threshold": 0.1, "seed": 0})
    assert Path(other[0]).parent != Path(files[0]).parent


@pytest.mark.slow
def test_convex_collision_mode_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("TANDEM3D_CACHE_DIR", str(tmp_path / "cache"))
    env = make_env(object_ids=["004_sugar_box"], collision="convex")
    _, info = touching_rollout(env, 0, 80)[-1]
    env.close()
    assert int(info["num_readings"]) > 0


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    from tandem3d_ms.env.objects import atomic_path, atomic_write_bytes

    target = tmp_path / "cell.json"
    atomic_write_bytes(target, b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".json" and tmp.parent == tmp_path  # writers that go by the suffix still work
            tmp.write_bytes(b"half")
            raise RuntimeError("killed while writing")
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["cell.json"]
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new" and len(list(tmp_path.iterdir())) == 1


def _write(root: Path, name: str, mesh: trimesh.Trimesh | bytes) -> str:
    (root / name).mkdir(parents=True)
    data = mesh if isinstance(mesh, bytes) else mesh.export(file_type="obj").encode()
    (root / name / "collision.obj").write_bytes(data)
    return name


def _box(extents=(0.06, 0.06, 0.1)) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents)
    box.apply_translation([0, 0, extents[2] / 2])  # base at z = 0
    return box


def _open_top() -> trimesh.Trimesh:
    box = _box()
    keep = box.face_normals[:, 2] < 0.5  # drop the top's two triangles
    return trimesh.Trimesh(box.vertices, box.faces[keep], process=False)


def _inverted() -> trimesh.Trimesh:
    box = _box()
    return trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)


def _offset() -> trimesh.Trimesh:
    box = _box()
    box.apply_translation([0, 0, 0.03])
    return box


@pytest.mark.parametrize("mesh, expected", [
    (_box((60.0, 60.0, 100.0)), "looks like millimetres"),
    (_box((0.004, 0.004, 0.006)), "too small"),
    (_open_top(), "not watertight"),
    (_inverted(), "normals pointing inwards"),
    (_offset(), "base at z = 0.0300"),
    (_box((0.2, 0.2, 0.9)), "tall"),
    (b"", "cannot read a triangle mesh|holds no triangles"),
    (bytes(range(256)) * 8, "cannot read a triangle mesh|holds no triangles"),
])
def test_a_bad_mesh_is_refused_naming_the_cause(tmp_path, mesh, expected):
    import gymnasium as gym

    name = _write(tmp_path, "thing", mesh)
    with pytest.raises(ValueError, match=expected) as error:
        gym.make("TactileRecognize-v0", object_ids=[name], object_dir=str(tmp_path))
    assert "'thing'" in str(error.value)


def test_a_good_mesh_of_ones_own_passes_the_checks_and_one_id_is_one_object(tmp_path):
    import gymnasium as gym

    _write(tmp_path, "thing", _box())
    env = gym.make("TactileRecognize-v0", object_ids="thing", object_dir=str(tmp_path))  # a str: one id
    assert env.unwrapped.object_names == ("thing",)
    env.close()


@pytest.mark.slow
def test_a_corrupt_decomposition_cache_names_the_folder_to_remove(tmp_path, monkeypatch):
    monkeypatch.setenv("TANDEM3D_CACHE_DIR", str(tmp_path / "cache"))
    _write(tmp_path / "objects", "thing", _box())
    source = tmp_path / "objects" / "thing" / "collision.obj"
    files = decompose(source)
    Path(files[0]).write_bytes(b"v 0 0 0\n")  # a part cut short
    with pytest.raises(ValueError, match=r"cache .* is corrupt \(part_000.obj holds no convex part\); remove"):
        decompose(source)
    (Path(files[0]).parent / "parts.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"is corrupt \(parts.json: JSONDecodeError\); remove that folder"):
        decompose(source)


def _press_over_rims(env, radius: float, presses: int):
    """Straight-down presses just inside the rim (edge) of the episode's object, from above: each yields
    (reading or None, the finger tip's deepest penetration of the exact mesh on the way, the mesh's query)."""
    from tandem3d_ms.agents import FINGER
    from tandem3d_ms.experiments.viz import object_mesh_in_workspace

    base = env.unwrapped
    out = []
    for seed in range(presses):
        obs, info = env.reset(seed=seed)
        query = trimesh.proximity.ProximityQuery(object_mesh_in_workspace(base.object_assets[0].surface,
                                                                          info["object_pose"]))
        angle = np.random.default_rng(seed).uniform(0, 2 * np.pi)
        target = info["object_pose"][:2] + (radius - 0.004) * np.array([np.cos(angle), np.sin(angle)])
        for axis in (0, 1):
            while abs(obs["tip_pos"][axis] - target[axis]) > 0.005:
                obs, _, _, _, info = env.step(2 * axis + (0 if target[axis] > obs["tip_pos"][axis] else 1))
        deepest, reading = -1.0, None
        for _ in range(40):
            obs, _, _, _, info = env.step(5)
            centre = obs["tip_pos"] - FINGER.radius * obs["tip_axis"]  # the tip hemisphere's centre
            deepest = max(deepest, FINGER.radius + float(query.signed_distance(centre[None])[0]))
            if obs["new_reading"]:
                reading = obs["readings"][int(obs["num_readings"]) - 1]
                break
            if info["blocked"]:
                break
        out.append((reading, deepest, query))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["cylinder-8", "cylinder-64", "box", "sphere"])
def test_convex_readings_lie_on_the_true_surface_and_the_finger_does_not_sink(tmp_path, monkeypatch, shape):
    """Pressed straight down just inside a rim, where CoACD's parts overshoot the exact surface, every press
    ends in a reading within 4 mm of the true surface (never blocked without one), the tip never in it."""
    import gymnasium as gym  # noqa: F401

    monkeypatch.setenv("TANDEM3D_CACHE_DIR", str(tmp_path / "cache"))
    if shape == "box":
        mesh, radius = _box((0.05, 0.05, 0.1)), 0.025
    elif shape == "sphere":
        mesh, radius = trimesh.creation.icosphere(subdivisions=2, radius=0.03), 0.03
        mesh.apply_translation([0, 0, 0.03])
    else:
        radius = 0.02 if shape == "cylinder-8" else 0.04
        mesh = trimesh.creation.cylinder(radius=radius, height=0.1, sections=int(shape.split("-")[1]))
        mesh.apply_translation([0, 0, 0.05])
    _write(tmp_path / "objects", "thing", mesh)
    env = make_env(object_ids=["thing"], object_dir=str(tmp_path / "objects"), collision="convex")
    presses = _press_over_rims(env, radius, 15)
    env.close()
    for reading, deepest, query in presses:
        assert deepest < 0.003  # the tip never more than 3 mm into the true surface
        assert reading is not None  # every press reads (none blocked above the rim without a reading)
        assert abs(float(query.signed_distance(reading[None, :3])[0])) <= CONVEX_READING_TOLERANCE

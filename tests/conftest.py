"""Shared fixtures.  The object meshes come from $TANDEM3D_OBJECT_DIR (CI points it at the YCB folder),
else from the package's own YCB10 meshes."""
from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import tandem3d_ms  # noqa: F401  (registers the env)
from tandem3d_ms.env.objects import OBJECT_DIR_ENV, PACKAGED_OBJECT_DIR, YCB10, maniskill_ycb_dir


def _objects_available() -> bool:
    return (bool(os.environ.get(OBJECT_DIR_ENV)) or (maniskill_ycb_dir() / "info_pick_v0.json").is_file()
            or all((PACKAGED_OBJECT_DIR / oid / "collision.obj").is_file() for oid in YCB10))


requires_objects = pytest.mark.skipif(not _objects_available(), reason=(
    f"no object meshes: set {OBJECT_DIR_ENV} or run `python -m mani_skill.utils.download_asset ycb`"))


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def import_benchmark(name: str):
    """The module of ``benchmarks/<name>.py`` (benchmarks are scripts, not a package)."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(BENCHMARKS))


def make_env(**kwargs):
    from tandem3d_ms.env.wrappers import make_cpu_env

    return make_cpu_env(**kwargs)


@pytest.fixture(scope="session")
def env():
    """One noise-free env over the 10 objects, shared by the read-only tests."""
    e = make_env()
    yield e
    e.close()


def touching_rollout(env, seed: int, steps: int, explorer_seed: int | None = None, options=None):
    """Run the touch-seeking explorer; returns the per-step list of (obs, info)."""
    from tandem3d_ms.baselines.explorers import TouchSeekingExplorer

    explorer = TouchSeekingExplorer(seed=seed if explorer_seed is None else explorer_seed)
    obs, info = env.reset(seed=seed, options=options)
    out = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(explorer.act(obs))
        out.append((obs, info))
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


__all__ = ["requires_objects", "make_env", "touching_rollout", "YCB10"]

"""The package as a user installs it: a plain (non-editable) install finds its shipped checkpoints and assets."""
from __future__ import annotations

import pytest

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def test_a_non_editable_install_finds_the_shipped_checkpoints(tmp_path):
    isolation = [] if importlib.util.find_spec("setuptools") is None else ["--no-build-isolation"]  # offline if it can
    build = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", *isolation,
                            "--target", str(tmp_path / "site"), str(ROOT)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); import tandem3d_ms.experiments.methods as m; "
             "p = m.checkpoint_path('tandem3d', 'low'); print(m.__file__); print(p); print(p.is_file()); "
             "print(m._shown(p))")
    result = subprocess.run([sys.executable, "-I", "-c", probe, str(tmp_path / "site")], capture_output=True, text=True,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    module, path, exists, shown = result.stdout.split()
    assert module.startswith(str(tmp_path / "site")) and path.startswith(str(tmp_path / "site"))
    assert exists == "True" and shown == "assets/checkpoints/tandem3d_low.pt"

    # every file of the repository's assets/ is in the install, and every path the package looks up exists
    installed = tmp_path / "site" / "tandem3d_ms" / "assets"
    wanted = sorted(str(p.relative_to(ROOT / "assets")) for p in (ROOT / "assets").rglob("*")
                    if p.is_file() and "__pycache__" not in p.parts)
    missing = [name for name in wanted if not (installed / name).is_file()]
    assert not missing, missing
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); "
             "from tandem3d_ms.experiments import methods; from tandem3d_ms.env import objects; "
             "from tandem3d_ms.agents import disco_finger as f; "
             "paths = [methods.checkpoint_path(m, n) for m in methods.METHODS for n in ('low', 'high')]; "
             "paths += [objects.PACKAGED_OBJECT_DIR / i / 'collision.obj' for i in objects.YCB10]; "
             "paths += [objects.PACKAGED_OBJECT_DIR / 'README.md', objects.Path(f.DiscoFinger.urdf_path)]; "
             "print(' '.join(str(p) for p in paths if p is not None and not p.is_file()) or 'none')")
    result = subprocess.run([sys.executable, "-I", "-c", probe, str(tmp_path / "site")], capture_output=True, text=True,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "none", result.stdout

"""The package layout: top-level folders mapped to limrsf.* work from an editable install and from a wheel."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SUBPACKAGES = ["drivers", "calib", "fusion", "mesh", "eval", "mr_client", "datasets"]
PROBE = (
    "import limrsf, importlib; "
    + "; ".join(f"importlib.import_module('limrsf.{p}')" for p in SUBPACKAGES)
    + "; from limrsf.drivers.ouster_meta import os0_32_meta; m = os0_32_meta(); assert m.pixels_per_column == 32"
    + "; print(limrsf.__file__)"
)


def test_editable_install_imports_from_outside_the_repo(tmp_path):
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_built_wheel_imports_from_outside_the_repo(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path / "dist"), str(REPO)],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr
    wheel = next((tmp_path / "dist").glob("limrsf-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for p in SUBPACKAGES:
        assert f"limrsf/{p}/__init__.py" in names
    assert "limrsf/drivers/data/os0-32-u1-intrinsics.json" in names
    target = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(target)
    # Only the unpacked wheel on the path, not the repository or its editable hook.
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin", "PYTHONNOUSERSITE": "1"}
    r = subprocess.run([sys.executable, "-S", "-c", "import sys; sys.path.append(%r); " % _site_packages() + PROBE],
                       cwd=tmp_path, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert str(target) in r.stdout


def _site_packages() -> str:
    """The venv's site-packages (third-party dependencies), without processing its .pth editable hooks."""
    import numpy

    return str(Path(numpy.__file__).resolve().parents[1])

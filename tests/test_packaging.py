"""The package layout: top-level folders mapped to limrsf.* work from an editable install and from a wheel."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SUBPACKAGES = ["drivers", "calib", "fusion", "mesh", "eval", "mr_client", "datasets", "live", "audit"]
PROBE = (
    "import limrsf, importlib; "
    + "; ".join(f"importlib.import_module('limrsf.{p}')" for p in SUBPACKAGES)
    + "; from limrsf.drivers.ouster_meta import os0_32_meta; m = os0_32_meta(); assert m.pixels_per_column == 32"
    + "; print(limrsf.__file__)"
)


def test_editable_install_imports_from_outside_the_repo(tmp_path):
    r = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


@pytest.fixture(scope="module")
def built_wheel(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """The repository built as a wheel once (pip, quiet, as the Makefile installs): pip's output and the wheel."""
    dist = tmp_path_factory.mktemp("dist")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(REPO)],
        capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return r, next(dist.glob("limrsf-*.whl"))


def test_built_wheel_imports_from_outside_the_repo(tmp_path, built_wheel):
    wheel = built_wheel[1]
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


def test_build_is_quiet(built_wheel):
    """pyproject.toml as setuptools wants it: no deprecation or package-data warnings (a screen each) on a build."""
    r = built_wheel[0]
    assert "Warning" not in r.stderr and "warning" not in r.stderr, r.stderr


def _site_packages() -> str:
    """The venv's site-packages (third-party dependencies), without processing its .pth editable hooks."""
    import numpy

    return str(Path(numpy.__file__).resolve().parents[1])


# Stages depend only on stages to their left in the data flow (design.md): none of these imports the right side.
NOT_IMPORTED_BY = {"fusion": ("eval", "mesh", "mr_client", "datasets")}


def _imported_modules(folder: Path) -> set[str]:
    """Every module named by an import statement in the folder's files, lazy imports inside functions included."""
    import ast

    names: set[str] = set()
    for f in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"), str(f))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
    return names


def test_stages_do_not_import_stages_to_their_right(tmp_path):
    for stage, forbidden in NOT_IMPORTED_BY.items():
        bad = sorted(m for m in _imported_modules(REPO / stage) if m.split(".")[:2] in [["limrsf", f] for f in forbidden])
        assert not bad, f"{stage}/ imports {bad}"
        # At run time too (an import by a helper module of the package's own imports counts).
        probe = f"import sys, limrsf.{stage}; print(sorted(m for m in sys.modules if m.split('.')[:2] in {[['limrsf', f] for f in forbidden]!r}))"
        r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stdout.strip() == "[]", (stage, r.stdout, r.stderr)

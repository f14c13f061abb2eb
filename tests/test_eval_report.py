"""`limrsf eval report` (limrsf.eval.report) on a demo-like folder made from a simulated session: one
self-contained HTML file with every section, and metrics.json with the same numbers as the stage functions."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from limrsf.config import Config
from limrsf.eval.blindspot_eval import run_blindspots
from limrsf.mesh.io import read_mesh_ply, write_mesh_ply
from limrsf.ply import read_ply, write_ply


@pytest.fixture(scope="module")
def demo_dir(small_session, tmp_path_factory):
    """What `limrsf demo` leaves, made without running it: the session, a cloud sparse where the session is truly
    blind (colored.ply), and the truth scene as the mesh (blind from the truth, a density that follows it)."""
    d = tmp_path_factory.mktemp("demo")
    (d / "session").symlink_to(small_session)
    v, _, _ = read_ply(small_session / "gt" / "coverage_points.ply")
    keep = (v["blind"] == 0) | (np.random.default_rng(2).random(len(v["x"])) < 0.2)
    write_ply(d / "colored.ply", {k: v[k][keep] for k in ("x", "y", "z", "red", "green", "blue")})
    scene = read_mesh_ply(small_session / "gt" / "scene.ply")
    blind = scene.properties["blind"].astype(bool)
    density = np.where(blind, 2.0, 8.0) + np.random.default_rng(3).normal(0, 1.0, scene.n_vertices)
    (d / "mesh").mkdir()
    mesh = scene.with_properties(blind=blind, density=density.astype(np.float32))
    write_mesh_ply(d / "mesh" / "mesh_full.ply", mesh)
    write_mesh_ply(d / "mesh" / "mesh_simplified.ply", mesh)
    (d / "camera.json").write_text(json.dumps({"rms_px": 0.21, "views": 6, "K": [[1, 0], [0, 1]]}))
    return d


def test_report_is_one_self_contained_file_with_every_section(demo_dir, tmp_path):
    r = subprocess.run([sys.executable, "-m", "limrsf", "--quiet", "eval", "report", str(demo_dir), "--out",
                        str(tmp_path / "report.html"), "--views", "1"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "audit report" in r.stdout
    page = (tmp_path / "report.html").read_text()
    for title in ("Table 4.4.1", "Against the truth", "Sweeps", "Table 4.4.2", "Calibration", "Provenance"):
        assert title in page, title
    # Self-contained: images are data URIs, nothing is fetched.
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) >= 1 + 4 + 4 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r'(href|src)="(https?:)?//', page)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    want = run_blindspots(demo_dir / "colored.ply", demo_dir / "mesh" / "mesh_full.ply", Config(),
                          truth=demo_dir / "session")
    assert metrics["blindspots"] == json.loads(json.dumps(want.metrics.as_dict()))
    assert metrics["truth"]["detector"]["precision"] == want.truth_rows[0].score.precision
    whole = [v for v in metrics["views"] if v["section"] == "whole view" and v["mesh"] == "original"]
    assert len(whole) == 1 and whole[0]["ssim"] > 0.77  # the truth scene at its pose (as in test_eval_render)
    assert len({v["section"] for v in metrics["views"]}) >= 3  # the whole view and its largest objects
    assert {v["mesh"] for v in metrics["views"]} == {"original", "simplified"}
    assert metrics["calibration"]["camera.json"] == {"rms_px": 0.21, "views": 6}


def test_a_folder_without_outputs_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "limrsf", "eval", "report", str(tmp_path), "--out",
                        str(tmp_path / "r.html")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "needs colored.ply and mesh/mesh_full.ply" in r.stderr

"""`limrsf eval blindspots|images|render` as processes: the result's own summary and JSON keys, and every bad
input of the issue as one line on stderr with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from limrsf.camera import CameraModel, write_camera_yaml
from limrsf.config import Config
from limrsf.mesh.io import write_mesh_ply
from limrsf.mesh.types import Mesh
from limrsf.ply import write_ply
from limrsf.provenance import write_provenance


def limrsf(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limrsf", "--quiet", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def one_line_error(r: subprocess.CompletedProcess, *needles: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in r.stderr, (n, r.stderr)


def cloud_file(path: Path, xyz: np.ndarray) -> Path:
    write_ply(path, {k: xyz[:, i].astype(np.float32) for i, k in enumerate("xyz")})
    return path


def mesh_file(path: Path, vertices: np.ndarray, blind: np.ndarray | None, colors=None) -> Path:
    tri = np.arange(len(vertices) - len(vertices) % 3).reshape(-1, 3)
    write_mesh_ply(path, Mesh(vertices, tri, colors, {} if blind is None else {"blind": blind}))
    return path


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("evalcli")
    rng = np.random.default_rng(4)
    cloud_file(d / "cloud.ply", rng.uniform(0, 2, (3000, 3)))
    v = rng.uniform(0, 2, (30, 3))
    mesh_file(d / "mesh.ply", v, (v[:, 0] < 0.5).astype(np.uint8))
    return d


def test_blindspots_summary_and_json(case, tmp_path):
    r = limrsf("eval", "blindspots", "--cloud", case / "cloud.ply", "--mesh", case / "mesh.ply", "--radius", "0.2",
               "--percentile", "50", "--json", tmp_path / "b.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Eq. 11-15" in r.stdout and "TP " in r.stdout and "IoU" in r.stdout
    data = json.loads((tmp_path / "b.json").read_text())
    assert {"tp", "fp", "fn", "precision", "recall", "f1", "iou", "radius", "percentile", "mapping_radius",
            "threshold"} <= data.keys()
    assert (data["radius"], data["percentile"], data["mapping_radius"]) == (0.2, 50.0, 0.5)
    assert data["tp"] + data["fn"] == data["low_density_points"]
    assert f"TP {data['tp']:,}" in r.stdout


def test_blindspots_bad_input(case, tmp_path):
    cloud = case / "cloud.ply"
    v = np.random.default_rng(5).uniform(0, 2, (30, 3))
    far = mesh_file(tmp_path / "far.ply", v + [50, 0, 0], np.ones(30, np.uint8))
    one_line_error(limrsf("eval", "blindspots", "--cloud", cloud, "--mesh", far, cwd=tmp_path),
                   "do not overlap", "cloud box [", "far.ply box [")
    noblind = mesh_file(tmp_path / "noblind.ply", v, None)
    one_line_error(limrsf("eval", "blindspots", "--cloud", cloud, "--mesh", noblind, cwd=tmp_path),
                   "noblind.ply", "no 'blind' vertex property")
    empty = cloud_file(tmp_path / "empty.ply", np.zeros((0, 3)))
    one_line_error(limrsf("eval", "blindspots", "--cloud", empty, "--mesh", case / "mesh.ply", cwd=tmp_path),
                   "empty.ply", "the cloud has no points")
    pts = np.random.default_rng(6).uniform(0, 2, (100, 3))
    pts[7] = np.nan
    nan = cloud_file(tmp_path / "nan.ply", pts)
    one_line_error(limrsf("eval", "blindspots", "--cloud", nan, "--mesh", case / "mesh.ply", cwd=tmp_path),
                   "nan.ply", "1 of 100 points have NaN")


def fake_session(root: Path, seed: int) -> Path:
    (root / "gt").mkdir(parents=True)
    (root / "session.yaml").write_text(f"format: limrsf-session/1\nseed: {seed}\n")
    return root


def test_blindspots_truth_of_another_session(case, tmp_path):
    mine, other = fake_session(tmp_path / "mine", 1), fake_session(tmp_path / "other", 2)
    cloud = cloud_file(tmp_path / "c.ply", np.random.default_rng(4).uniform(0, 2, (500, 3)))
    write_provenance(cloud, Config(), [mine], stage="colorize")
    one_line_error(limrsf("eval", "blindspots", "--cloud", cloud, "--mesh", case / "mesh.ply", "--truth",
                          other / "gt", cwd=tmp_path), "is the truth of another session", str(other))


CAM = CameraModel(160, 120, 120.0, 120.0, 79.5, 59.5, "plumb_bob", (-0.1, 0.01, 0.0, 0.0, 0.0))


def test_render_then_images_with_the_mask(tmp_path):
    write_camera_yaml(tmp_path / "camera.yaml", CAM)
    v = np.array([[-1, -1, 3], [1, -1, 3], [1, 1, 3], [-1, -1, 3], [1, 1, 3], [-1, 1, 3]], float)
    mesh = mesh_file(tmp_path / "quad.ply", v, np.zeros(6, np.uint8), np.full((6, 3), [200, 120, 40], np.uint8))
    r = limrsf("eval", "render", mesh, "--camera", tmp_path / "camera.yaml", "--pose", "0 0 0 0 0 0 1",
               "--out", tmp_path / "view.png", "--mask-out", tmp_path / "mask.png", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "rendered at 160 x 120" in r.stdout
    view = cv2.imread(str(tmp_path / "view.png"))[..., ::-1]
    mask = cv2.imread(str(tmp_path / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert 0.2 < mask.mean() < 0.9 and (view[mask] == [200, 120, 40]).all() and (view[~mask] == 0).all()
    photo = view.copy()
    photo[~mask] = 90  # what the camera saw beyond the mesh: ignored under the mask
    cv2.imwrite(str(tmp_path / "photo.png"), photo[..., ::-1])
    r = limrsf("eval", "images", "--truth", tmp_path / "photo.png", "--test", tmp_path / "view.png", "--mask",
               tmp_path / "mask.png", "--json", tmp_path / "i.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "i.json").read_text())
    assert data["ssim"] == pytest.approx(1.0) and data["mse"] == 0.0 and data["psnr"] is None
    assert "SSIM 1.0000" in r.stdout
    r = limrsf("eval", "images", "--truth", tmp_path / "photo.png", "--test", tmp_path / "view.png",
               "--json", tmp_path / "j.json", cwd=tmp_path)
    assert json.loads((tmp_path / "j.json").read_text())["mse"] > 0.01
    one_line_error(limrsf("eval", "render", mesh, "--camera", tmp_path / "camera.yaml", "--pose", "0 0 0 1",
                          "--out", tmp_path / "v2.png", cwd=tmp_path), "expected seven")


def test_images_bad_input(tmp_path):
    img = np.random.default_rng(1).integers(0, 255, (40, 50, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), img)
    cv2.imwrite(str(tmp_path / "grey.png"), img[..., 0])
    (tmp_path / "text.png").write_text("hello\n")
    one_line_error(limrsf("eval", "images", "--truth", tmp_path / "rgb.png", "--test", tmp_path / "text.png",
                          cwd=tmp_path), "text.png", "not a readable image")
    one_line_error(limrsf("eval", "images", "--truth", tmp_path / "rgb.png", "--test", tmp_path / "grey.png",
                          cwd=tmp_path), "grey.png", "different channel counts")
    nan = img[..., 0].astype(np.float32) / 255
    nan[2, 2] = np.nan
    cv2.imwrite(str(tmp_path / "nan.tiff"), nan)
    one_line_error(limrsf("eval", "images", "--truth", tmp_path / "grey.png", "--test", tmp_path / "nan.tiff",
                          cwd=tmp_path), "nan.tiff", "NaN")
    cv2.imwrite(str(tmp_path / "small.png"), img[:20, :25])
    r = limrsf("eval", "images", "--truth", tmp_path / "rgb.png", "--test", tmp_path / "small.png", cwd=tmp_path)
    assert r.returncode == 0 and "limrsf: warning:" in r.stderr and "resized" in r.stderr, r.stderr

import cv2
import numpy as np
import pytest

from limrsf.camera import CameraModel, read_camera_yaml, write_camera_yaml
from limrsf.errors import LimrsfError

MODELS = [
    CameraModel(1440, 1080, 1030.0, 1028.0, 726.5, 535.0, "plumb_bob", (-0.12, 0.09, 0.0004, -0.0003, -0.02)),
    CameraModel(1440, 1080, 1030.0, 1028.0, 726.5, 535.0, "rational_polynomial", (0.2, -0.1, 0.001, 0.0005, 0.01, 0.3, -0.05, 0.02)),
    CameraModel(1440, 1080, 600.0, 600.0, 720.0, 540.0, "equidistant", (0.05, -0.01, 0.003, -0.0005)),
]


@pytest.mark.parametrize("cam", MODELS, ids=lambda c: c.distortion_model)
def test_projection_matches_opencv_and_inverts(cam: CameraModel):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-1, 1, 500), rng.uniform(-0.7, 0.7, 500), rng.uniform(1, 5, 500)])
    uv, front = cam.project(pts)
    assert front.all()
    if cam.distortion_model == "equidistant":
        ref, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.D)
    else:
        ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.D)
    assert np.max(np.abs(uv - ref.reshape(-1, 2))) < 1e-6
    xy = cam.undistort_points(uv)
    assert np.max(np.abs(xy - pts[:, :2] / pts[:, 2:3])) < 1e-9


def test_points_behind_are_flagged():
    uv, front = MODELS[0].project(np.array([[0.0, 0.0, -1.0], [0.1, 0.0, 2.0]]))
    assert front.tolist() == [False, True] and np.isnan(uv[0]).all()


def test_pixel_rays_are_unit_and_reproject():
    cam = CameraModel(64, 48, 50.0, 50.0, 31.5, 23.5, "plumb_bob", (-0.2, 0.05, 0.0, 0.0, 0.0))
    rays = cam.pixel_rays()
    assert np.allclose(np.linalg.norm(rays, axis=2), 1.0, atol=1e-6)
    uv, _ = cam.project(rays.reshape(-1, 3).astype(np.float64))
    v, u = np.mgrid[0:48, 0:64]
    assert np.max(np.abs(uv - np.column_stack([u.ravel(), v.ravel()]))) < 1e-4  # float32 rays


def test_interpolated_pixel_rays_stay_within_a_thousandth_of_a_pixel():
    cam = MODELS[0]
    uv, _ = cam.project(cam.pixel_rays(step=4).reshape(-1, 3).astype(np.float64))
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    assert np.max(np.abs(uv - np.column_stack([u.ravel(), v.ravel()]))) < 1e-3


def test_camera_yaml_round_trip_and_errors(tmp_path):
    p = tmp_path / "camera.yaml"
    write_camera_yaml(p, MODELS[1])
    assert read_camera_yaml(p) == MODELS[1]
    text = p.read_text()
    assert "camera_matrix" in text and "projection_matrix" in text and "rational_polynomial" in text
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 10\n")
    with pytest.raises(LimrsfError, match="lacks key"):
        read_camera_yaml(bad)

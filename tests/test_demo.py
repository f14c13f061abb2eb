"""`limrsf demo --quick`: the whole pipeline on the small room, calibrated as a user would calibrate it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from limrsf.camera import read_camera_yaml
from limrsf.config import Config
from limrsf.demo import run_demo
from limrsf.ply import read_ply
from limrsf.rig import read_extrinsics_yaml
from limrsf.transforms import rotation_angle_deg


def test_quick_demo_calibrates_and_colourises(tmp_path: Path):
    summary = run_demo(tmp_path, Config(), quick=True, seed=7, show_progress=False)
    assert list(summary) == ["sim", "drivers", "calib", "fusion", "outputs"]
    gt = tmp_path / "session" / "gt"
    K, K_true = read_camera_yaml(tmp_path / "camera.yaml").K, read_camera_yaml(gt / "camera.yaml").K
    assert abs(K[0, 0] / K_true[0, 0] - 1) < 0.003 and np.all(np.abs(K[:2, 2] - K_true[:2, 2]) < 1.5)
    # Six ChArUco images are few for intrinsics: their error carries into the extrinsic (0.05 deg here; the
    # default demo's 24 images give 0.03 deg).
    T, T_true = read_extrinsics_yaml(tmp_path / "extrinsics.yaml"), read_extrinsics_yaml(gt / "extrinsics.yaml")
    assert rotation_angle_deg(T, T_true) < 0.1 and np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.003
    cloud = read_ply(tmp_path / "colored.ply")[0]
    seen = cloud["view_count"] > 0  # three images of the small room's walk colour a fifth of the map
    assert len(cloud["x"]) > 50_000 and seen.sum() > 0.1 * len(cloud["x"])
    assert cloud["red"][seen].std() > 10 and cloud["red"][~seen].std() == 0  # textured where seen, untouched elsewhere

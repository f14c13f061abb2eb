"""`limrsf demo --quick`: the whole pipeline on the small room, calibrated as a user would calibrate it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from limrsf.camera import read_camera_yaml
from limrsf.config import Config
from limrsf.demo import run_demo
from limrsf.ply import read_ply
from limrsf.rig import read_extrinsics_yaml
from limrsf.transforms import rotation_angle_deg

# Measured on seed 103: P 0.84, R 0.64, F1 0.72 (Open3D's threads move it by about 0.01); the paper's density
# rule alone scores about 0.13 on this room (bench/bench_mesh.py --quick).
MESH_F1_MIN = 0.65


def test_quick_demo_calibrates_colourises_and_meshes(tmp_path: Path):
    summary = run_demo(tmp_path, Config(), size="quick", seed=103, show_progress=False)
    assert list(summary) == ["sim", "drivers", "calib", "fusion", "mesh", "serve", "eval", "outputs"]
    gt = tmp_path / "session" / "gt"
    K, K_true = read_camera_yaml(tmp_path / "camera.yaml").K, read_camera_yaml(gt / "camera.yaml").K
    # Six ChArUco images are few for intrinsics: the principal point is known to 1-2 px (the report's sigma).
    sd = json.loads((tmp_path / "camera.json").read_text())["std_dev"]
    err = {"fx": K[0, 0] - K_true[0, 0], "cx": K[0, 2] - K_true[0, 2], "cy": K[1, 2] - K_true[1, 2]}
    assert all(abs(e) < 3 * sd[k] for k, e in err.items()), (err, sd)
    assert abs(K[0, 0] / K_true[0, 0] - 1) < 0.002
    # Their error carries into the extrinsic, whose own sigma does not include it.
    T, T_true = read_extrinsics_yaml(tmp_path / "extrinsics.yaml"), read_extrinsics_yaml(gt / "extrinsics.yaml")
    assert rotation_angle_deg(T, T_true) < 0.15 and np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.003
    cloud = read_ply(tmp_path / "colored.ply")[0]
    seen = cloud["view_count"] > 0  # three images of the small room's walk colour a fifth of the map
    assert len(cloud["x"]) > 50_000 and seen.sum() > 0.1 * len(cloud["x"])
    assert cloud["red"][seen].std() > 10 and cloud["red"][~seen].std() == 0  # textured where seen, untouched elsewhere
    # The mesh step: fast mode's outputs, and its blind spots scored against the session's truth in its line.
    from limrsf.mesh.pipeline import OUTPUTS

    assert all((tmp_path / "mesh" / name).is_file() for name in OUTPUTS)
    f1 = re.search(r"blind spots vs truth P ([\d.]+) R ([\d.]+) F1 ([\d.]+)", summary["mesh"])
    assert f1, summary["mesh"]
    assert float(f1[3]) > MESH_F1_MIN, summary["mesh"]
    # The serve step: the simplified mesh as the fake Unity client decoded it, equal to the file.
    n = int(re.search(r"([\d,]+) vertices,", summary["serve"])[1].replace(",", ""))
    assert n == len(read_ply(tmp_path / "mesh" / "mesh_simplified.ply")[0]["x"]) > 1000, summary["serve"]
    # The eval step: the self-contained audit report and its numbers (tests/test_eval_report.py checks what is in it).
    assert (tmp_path / "report.html").stat().st_size > 100_000, summary["eval"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert {"blindspots", "truth", "sweeps"} <= set(metrics), summary["eval"]
    assert "equal to the file" in summary["serve"] and "ROS-TCP-Endpoint v0.7.0 (ros1" in summary["serve"]


def test_demo_session_is_reused_until_its_inputs_change(tmp_path: Path):
    from limrsf.demo import simulate_or_reuse
    from limrsf.errors import LimrsfError

    out = tmp_path / "session"
    text, reused = simulate_or_reuse(out, Config(), "quick", 104, show_progress=False)
    assert not reused and "LiDAR frames" in text
    stamp = (out / "lidar.pcap").stat().st_mtime_ns
    text, reused = simulate_or_reuse(out, Config(), "quick", 104, show_progress=False)
    assert reused and text.startswith("reused") and (out / "lidar.pcap").stat().st_mtime_ns == stamp
    (out / "camera" / "999999.png").write_bytes(b"")  # a stale file from before must not survive a re-simulation
    text, reused = simulate_or_reuse(out, Config(), "quick", 105, show_progress=False)  # another seed
    assert not reused and not (out / "camera" / "999999.png").exists()
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(LimrsfError, match="not a simulated session"):
        simulate_or_reuse(other, Config(), "quick", 104, show_progress=False)
    assert (other / "notes.txt").read_text() == "keep"

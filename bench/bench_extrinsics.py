"""Benchmark of LiDAR-camera extrinsics: accuracy over seeds and speed, against plain PnP in the same run.

For each seed a synthetic capture (board chessboard:11x8:0.1 held still for 5 LiDAR frames per pose, 1 cm range
noise, 0.3 px corner noise) is solved twice: the baseline (RANSAC PnP + LM on the board-rectangle corners, the
classic target-based pipeline) and limrsf's joint board-plane refinement. Speed: the whole calibration
(LiDAR board finding + solve) from 10 board poses, and `limrsf calib extrinsics --session` on a simulated session
(image detection included), target < 10 s.

    .venv/bin/python bench/bench_extrinsics.py [--seeds 20] [--views 12]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from limrsf.boards import parse_board
from limrsf.calib.extrinsics import solve_board_views
from limrsf.calib.extrinsics_session import board_views
from limrsf.camera import read_camera_yaml
from limrsf.config import Config
from limrsf.datasets.calib_capture import extrinsics_capture
from limrsf.datasets.camera_sim import blackfly_s_model
from limrsf.datasets.room import build_room
from limrsf.datasets.sim_room import calibration_rig_pose, rig_extrinsic
from limrsf.transforms import rotation_angle_deg


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--hold", type=int, default=5, help="LiDAR frames per board pose")
    ap.add_argument("--session-seeds", type=int, default=6, help="rendered small sessions calibrated end to end")
    args = ap.parse_args()
    cfg = Config()
    room = build_room(cfg.sim, small=True, seed=0)
    cam = blackfly_s_model(cfg.camera)
    T = rig_extrinsic(cfg)
    spec = parse_board("chessboard:11x8:0.1")
    rows = {"baseline PnP on board corners": [], "limrsf joint board planes": []}
    times = []
    for seed in range(args.seeds):
        cap = extrinsics_capture(room.scene, spec, cam, T, calibration_rig_pose(room, cfg), args.views, seed, cfg.lidar,
                                 distance_m=(1.2, 3.0), frames_per_view=args.hold)
        t0 = time.perf_counter()
        views = board_views(cap.view_captures(0.3, np.random.default_rng(1000 + seed)), cam, cap.meta, cfg.extrinsics).views
        res_joint = solve_board_views(cam, views, cfg.extrinsics)
        times.append(time.perf_counter() - t0)
        res_base = solve_board_views(cam, views, cfg.extrinsics, plane_refinement=False)
        for name, r in (("baseline PnP on board corners", res_base), ("limrsf joint board planes", res_joint)):
            rows[name].append((rotation_angle_deg(r.T_camera_lidar, T), np.linalg.norm(r.T_camera_lidar[:3, 3] - T[:3, 3]),
                               r.sigma_rotation_deg, r.sigma_translation_m))
    print(f"{args.seeds} seeds, {args.views} board poses each, {args.hold} LiDAR frames per pose, 0.3 px corner noise, 1 cm range noise\n")
    print("| method | rotation error deg (median / max) | translation error mm (median / max) | truth within 3 sigma |")
    print("|---|---:|---:|---:|")
    for name, vals in rows.items():
        a = np.array(vals)
        cover = np.mean((a[:, 0] <= 3 * a[:, 2]) & (a[:, 1] <= 3 * a[:, 3]))
        print(f"| {name} | {np.median(a[:, 0]):.4f} / {a[:, 0].max():.4f} | {1000 * np.median(a[:, 1]):.2f} / "
              f"{1000 * a[:, 1].max():.2f} | {100 * cover:.0f} % |")
    b, j = np.array(rows["baseline PnP on board corners"]), np.array(rows["limrsf joint board planes"])
    print(f"\nmax error ratio baseline / limrsf: rotation {b[:, 0].max() / j[:, 0].max():.1f}x, "
          f"translation {b[:, 1].max() / j[:, 1].max():.1f}x")
    print(f"calibration from {args.views} poses (LiDAR board finding x 5 frames + joint solve): "
          f"median {np.median(times):.2f} s, max {max(times):.2f} s")
    # The CLI on a rendered session: 6 + 6 board images with detection.
    with tempfile.TemporaryDirectory() as tmp:
        s = Path(tmp) / "s"
        subprocess.run([sys.executable, "-m", "limrsf", "--quiet", "sim", "room", "--small", "--out", str(s)], check=True,
                       capture_output=True)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "limrsf", "--quiet", "calib", "extrinsics", "--camera", str(s / "gt/camera.yaml"),
                        "--session", str(s), "--out", str(Path(tmp) / "e.yaml")], check=True, capture_output=True)
        dt = time.perf_counter() - t0
    print(f"`limrsf calib extrinsics --session` (12 rendered views, detection included): {dt:.1f} s "
          f"(target 10 s: {dt / 10:.2f} of it)")
    rendered_sessions(args.session_seeds)


def rendered_sessions(n_seeds: int) -> None:
    """End to end on rendered images: `sim room --small` sessions (6 ChArUco + 6 chessboard views, each held
    for 10 LiDAR frames), detection, LiDAR board finding and the joint solve, against the sessions' truth."""
    from limrsf.calib.extrinsics_session import calibrate_session
    from limrsf.datasets.sim_room import simulate_room
    from limrsf.rig import read_extrinsics_yaml

    cfg = Config()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, n_seeds + 1):
            s = Path(tmp) / f"s{seed}"
            simulate_room(s, cfg, seed=seed, small=True, show_progress=False)
            cam = read_camera_yaml(s / "gt" / "camera.yaml")
            res, sv = calibrate_session(s, cam, cfg)
            T_true = read_extrinsics_yaml(s / "gt" / "extrinsics.yaml")
            rows.append((rotation_angle_deg(res.T_camera_lidar, T_true), res.sigma_rotation_deg,
                         np.linalg.norm(res.T_camera_lidar[:3, 3] - T_true[:3, 3]), res.sigma_translation_m,
                         len(sv.views), len(sv.guided)))
    a = np.array(rows)
    print(f"\nrendered sessions, seeds 1-{n_seeds}: rotation error deg median {np.median(a[:, 0]):.4f} / max "
          f"{a[:, 0].max():.4f} (1-sigma median {np.median(a[:, 1]):.4f}); translation mm median "
          f"{1000 * np.median(a[:, 2]):.2f} / max {1000 * a[:, 2].max():.2f}; views used {a[:, 4].min():.0f}-"
          f"{a[:, 4].max():.0f} of 12 ({a[:, 5].sum():.0f} found by prediction); truth within 3 sigma "
          f"{100 * np.mean((a[:, 0] <= 3 * a[:, 1]) & (a[:, 2] <= 3 * a[:, 3])):.0f} %")


if __name__ == "__main__":
    main()

"""`limrsf demo`: every stage that exists, end to end, on a synthetic room. Later stages plug in here."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from limrsf.config import Config


def run_demo(out: Path, cfg: Config, quick: bool = False, seed: int = 0, show_progress: bool = True) -> dict[str, str]:
    """Run the pipeline into `out` (session in `out/session`); return a one-line summary per stage."""
    from limrsf.datasets.sim_room import simulate_room
    from limrsf.drivers.info import describe
    from limrsf.drivers.ouster import open_meta_for, read_frames
    from limrsf.drivers.scan_export import frame_to_ply
    from limrsf.drivers.time_sync import associate, camera_facing_columns, reference_stamps
    from limrsf.session import open_session

    out = Path(out)
    steps = 4
    summary: dict[str, str] = {}

    def step(k: int, text: str) -> None:
        if show_progress:
            print(f"[{k}/{steps}] {text}", flush=True)

    t = time.monotonic()
    step(1, f"sim room{' (small)' if quick else ''} -> {out / 'session'}")
    res = simulate_room(out / "session", cfg, seed=seed, small=quick, show_progress=show_progress)
    summary["sim"] = (
        f"{res.lidar_frames} LiDAR frames, {res.camera_frames} images, calibration views {res.calib_views}, "
        f"blind area {100 * res.blind_area_fraction:.1f}% ({time.monotonic() - t:.1f} s)"
    )

    t = time.monotonic()
    step(2, "drivers: read the session back, export a scan, pair LiDAR and camera frames")
    session = open_session(out / "session")
    info = describe(session.root)
    meta = open_meta_for(session.lidar_pcap)
    frames = list(read_frames(session.lidar_pcap, backend="numpy"))
    n_points = frame_to_ply(out / "scan_000.ply", frames[0])
    mid = np.array([r.device_stamp_ns + int(r.exposure_us * 500) for r in session.camera_records()])
    assoc = associate(reference_stamps(frames, camera_facing_columns(meta)), mid, int(0.5e9 / meta.rate_hz))
    rep = assoc.report()
    summary["drivers"] = (
        f"{info['frames']} frames of {info['sensor']} {info['lidar_mode']}, scan_000.ply {n_points} points, "
        f"{rep['paired']} LiDAR frames paired with a camera frame (|offset| <= {rep.get('offset_abs_max_ms', 0):.1f} ms) "
        f"({time.monotonic() - t:.1f} s)"
    )

    t = time.monotonic()
    step(3, "calib: intrinsics from the session's ChArUco images, then the LiDAR-camera extrinsic")
    camera_yaml, extrinsics_yaml, text = calibrate_demo_session(session, out, cfg, show_progress)
    summary["calib"] = f"{text} ({time.monotonic() - t:.1f} s)"

    t = time.monotonic()
    step(4, f"fusion: colourise the session with the calibration and its true poses -> {out / 'colored.ply'}")
    from dataclasses import replace

    from limrsf.fusion.pipeline import colorize_session

    # The simulated camera runs at 1 Hz (the real one at 30): pair each LiDAR frame with the nearest image.
    rate = cfg.sim.small_camera_rate_hz if quick else cfg.sim.camera_rate_hz
    fcfg = replace(cfg, fusion=replace(cfg.fusion, max_time_gap_ms=max(cfg.fusion.max_time_gap_ms, 500.0 / rate)))
    col, _ = colorize_session(session.root, camera_yaml, extrinsics_yaml, poses=session.ground_truth["trajectory"],
                              out=out / "colored.ply", cfg=fcfg, show_progress=show_progress)
    summary["fusion"] = (
        f"colored.ply {col.points} points, {100 * col.colored_points / max(col.points, 1):.0f}% coloured by "
        f"{col.camera_frames_used} images, {col.counts.occluded_points} occluded returns left uncoloured "
        f"({time.monotonic() - t:.1f} s)"
    )
    summary["outputs"] = str(out)
    return summary


def calibrate_demo_session(session, out: Path, cfg: Config, show_progress: bool) -> tuple[Path, Path, str]:
    """Calibrate a synthetic session as a user would (`calib intrinsics`, then `calib extrinsics --session`);
    return camera.yaml, extrinsics.yaml and a line comparing them with the session's truth."""
    from limrsf.boards import parse_board
    from limrsf.calib.extrinsics_session import run_extrinsics
    from limrsf.calib.intrinsics import calibrate_images, write_outputs
    from limrsf.camera import read_camera_yaml
    from limrsf.errors import LimrsfError
    from limrsf.rig import read_extrinsics_yaml
    from limrsf.session import read_frames_csv
    from limrsf.transforms import rotation_angle_deg

    boards = (session.info.get("calibration") or {}).get("boards") or []
    board = next((b for b in boards if b["spec"].startswith("charuco")), None)
    if board is None:
        raise LimrsfError("session has no ChArUco calibration images to calibrate the camera from", session.root)
    images = [r.path for r in read_frames_csv(session.path(board["folder"]) / "frames.csv")]
    intr = calibrate_images(images, parse_board(board["spec"]), cfg=cfg.calib, show_progress=show_progress)
    camera_yaml, extrinsics_yaml = out / "camera.yaml", out / "extrinsics.yaml"
    write_outputs(intr, camera_yaml, None, cfg.calib)
    ext = run_extrinsics(camera_yaml, extrinsics_yaml, cfg, session=session.root, show_progress=show_progress)
    gt = session.ground_truth
    K, K_true = intr.camera.K, read_camera_yaml(gt["camera"]).K
    T, T_true = read_extrinsics_yaml(extrinsics_yaml), read_extrinsics_yaml(gt["extrinsics"])
    text = (f"camera.yaml from {len(images)} images (rms {intr.rms_px:.3f} px; fx {100 * (K[0, 0] / K_true[0, 0] - 1):+.3f} %, "
            f"cx {K[0, 2] - K_true[0, 2]:+.2f} px, cy {K[1, 2] - K_true[1, 2]:+.2f} px off the truth), extrinsics.yaml "
            f"from {ext['views_used']} board views ({rotation_angle_deg(T, T_true):.4f} deg, "
            f"{1000 * np.linalg.norm(T[:3, 3] - T_true[:3, 3]):.2f} mm off the truth)")
    return camera_yaml, extrinsics_yaml, text

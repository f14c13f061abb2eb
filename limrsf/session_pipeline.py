"""The per-session stages after recording, each into an output folder OUT: what `limrsf demo` runs on its simulated
session and `limrsf audit` on every session it is given. One function per stage; each returns its summary line
and a few numbers (`metrics`, plain JSON values), and reads and writes files only, so a stage can run in another
process than the one before it.

    drivers  read the recording back, export OUT/scan_000.ply, pair LiDAR and camera frames
    calib    camera.yaml (+ camera.json) from the session's ChArUco images, then extrinsics.yaml (+ extrinsics.json)
    fusion   OUT/colored.ply (+ poses.tum) with the calibration and the truth's poses, or odometry without truth
    mesh     OUT/mesh/ (fast mode), its blind spots scored against the truth when the session has one
    serve    the simplified mesh sent to a fake Unity client on loopback, checked against the file
    eval     OUT/report.html and OUT/metrics.json (limrsf.eval.report)
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from limrsf.config import Config
from limrsf.errors import SessionError
from limrsf.fileio import write_text

STAGES = ("drivers", "calib", "fusion", "mesh", "serve", "eval")

StageResult = tuple[str, dict[str, Any]]  # (summary line, metrics)


def is_session_folder(path: str | Path) -> bool:
    """Whether `path` is a limrsf session folder (not a bag or a pcap)."""
    return (Path(path) / "session.yaml").is_file()


def has_truth(path: str | Path) -> bool:
    """Whether `path` is a (synthetic) session with ground truth: the poses and the blind-spot coverage."""
    if not is_session_folder(path):
        return False
    from limrsf.session import open_session

    gt = open_session(path).ground_truth
    return all(k in gt and gt[k].is_file() for k in ("trajectory", "coverage"))


def check_recording(path: str | Path, out: Path) -> StageResult:
    """drivers: read the recording at `path` back, write `out/scan_000.ply` (its first LiDAR frame) and, for a
    session folder, pair its LiDAR frames with the camera frames (camera-facing columns, within half a frame)."""
    from limrsf.drivers.info import describe
    from limrsf.drivers.scan_export import frame_to_ply

    if not is_session_folder(path):
        from limrsf.drivers.sources import open_source

        info = describe(path)
        with open_source(path) as source:
            first = next(iter(source.lidar_frames()), None)
            if first is None:
                raise SessionError("the recording has no LiDAR frames", path)
            n_points = frame_to_ply(out / "scan_000.ply", first)
        return (f"{info['frames']} LiDAR frames and {info.get('images', 0)} images ({info['kind']}), scan_000.ply "
                f"{n_points} points"), {"lidar_frames": int(info["frames"]), "scan_points": int(n_points)}
    from limrsf.drivers.ouster import open_meta_for, read_frames
    from limrsf.drivers.time_sync import associate, camera_facing_columns, reference_stamps
    from limrsf.session import open_session

    session = open_session(path)
    info = describe(session.root)
    meta = open_meta_for(session.lidar_pcap)
    frames = list(read_frames(session.lidar_pcap, backend="numpy"))
    if not frames:
        raise SessionError("the session's LiDAR capture holds no frames", session.lidar_pcap)
    n_points = frame_to_ply(out / "scan_000.ply", frames[0])
    mid = np.array([r.mid_exposure_ns for r in session.camera_records()])
    assoc = associate(reference_stamps(frames, camera_facing_columns(meta)), mid, int(0.5e9 / meta.rate_hz))
    rep = assoc.report()
    line = (f"{info['frames']} frames of {info['sensor']} {info['lidar_mode']}, scan_000.ply {n_points} points, "
            f"{rep['paired']} LiDAR frames paired with a camera frame (|offset| <= {rep.get('offset_abs_max_ms', 0):.1f} ms)")
    return line, {"lidar_frames": int(info["frames"]), "scan_points": int(n_points), "paired": int(rep["paired"])}


def calibrate_session(path: str | Path, out: Path, cfg: Config, show_progress: bool) -> tuple[Path, Path, StageResult]:
    """calib: calibrate a session as a user would (`calib intrinsics` on its ChArUco images, then `calib extrinsics
    --session`); camera.yaml, extrinsics.yaml and (line, metrics). The line compares them with the truth when the
    session has one (gt/camera.yaml and gt/extrinsics.yaml)."""
    from limrsf.boards import parse_board
    from limrsf.calib.extrinsics_session import run_extrinsics
    from limrsf.calib.intrinsics import calibrate_images, write_outputs
    from limrsf.camera import read_camera_yaml
    from limrsf.rig import read_extrinsics_yaml
    from limrsf.session import open_session, read_frames_csv
    from limrsf.transforms import rotation_angle_deg

    session = open_session(path)
    boards = (session.info.get("calibration") or {}).get("boards") or []
    board = next((b for b in boards if b["spec"].startswith("charuco")), None)
    if board is None:
        raise SessionError("session has no ChArUco calibration images to calibrate the camera from", session.root)
    images = [r.path for r in read_frames_csv(session.path(board["folder"]) / "frames.csv")]
    intr = calibrate_images(images, parse_board(board["spec"]), cfg=cfg.calib, show_progress=show_progress)
    camera_yaml, extrinsics_yaml = out / "camera.yaml", out / "extrinsics.yaml"
    write_outputs(intr, camera_yaml, out / "camera.json", cfg, board=parse_board(board["spec"]))
    ext = run_extrinsics(camera_yaml, extrinsics_yaml, cfg, session=session.root, show_progress=show_progress)
    write_text(out / "extrinsics.json", json.dumps(ext, indent=2, default=float) + "\n")
    metrics = {"intrinsics_rms_px": float(intr.rms_px), "intrinsics_images": len(images),
               "extrinsics_rms_px": float(ext["rms_px"]), "extrinsics_views": int(ext["views_used"]),
               "extrinsics_sigma_rotation_deg": float(ext["sigma_rotation_deg"])}
    text = f"camera.yaml from {len(images)} images (rms {intr.rms_px:.3f} px"
    gt = session.ground_truth
    if "camera" in gt and "extrinsics" in gt:
        K, K_true = intr.camera.K, read_camera_yaml(gt["camera"]).K
        T, T_true = read_extrinsics_yaml(extrinsics_yaml), read_extrinsics_yaml(gt["extrinsics"])
        rot, trans = rotation_angle_deg(T, T_true), float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
        metrics |= {"fx_error_pct": float(100 * (K[0, 0] / K_true[0, 0] - 1)), "extrinsics_error_deg": float(rot),
                    "extrinsics_error_mm": 1000 * trans}
        text += (f"; fx {100 * (K[0, 0] / K_true[0, 0] - 1):+.3f} %, cx {K[0, 2] - K_true[0, 2]:+.2f} px, cy "
                 f"{K[1, 2] - K_true[1, 2]:+.2f} px off the truth), extrinsics.yaml from {ext['views_used']} board "
                 f"views ({rot:.4f} deg, {1000 * trans:.2f} mm off the truth)")
    else:
        text += (f"), extrinsics.yaml from {ext['views_used']} board views (rms {ext['rms_px']:.3f} px, sigma "
                 f"{ext['sigma_rotation_deg']:.4f} deg)")
    return camera_yaml, extrinsics_yaml, (text, metrics)


def camera_rate_hz(path: str | Path) -> float | None:
    """The camera's frame rate of a recording (session folder or bag) from its frames' stamps (median interval),
    None when it has fewer than two."""
    from limrsf.drivers.sources import open_source

    with open_source(path) as source:
        stamps = np.sort(np.asarray(source.camera_mid_ns, np.int64))
    dt = np.diff(stamps)
    dt = dt[dt > 0]
    return float(1e9 / np.median(dt)) if len(dt) else None


def colorize(path: str | Path, camera_yaml: Path, extrinsics_yaml: Path, out: Path, cfg: Config,
             rate_hz: float | None, show_progress: bool) -> StageResult:
    """fusion: colourise the recording into `out/colored.ply` with the truth's poses when the session has them,
    kiss-icp odometry otherwise. `rate_hz`: the camera's frame rate; a slow one (a simulated camera runs at 0.5-1
    Hz, the real one at 30) widens the pairing gap to half its frame interval, so each LiDAR frame gets the nearest
    image."""
    from limrsf.fusion.pipeline import colorize_session

    fcfg = cfg
    if rate_hz:
        fcfg = replace(cfg, fusion=replace(cfg.fusion, max_time_gap_ms=max(cfg.fusion.max_time_gap_ms, 500.0 / rate_hz)))
    truth = has_truth(path)
    poses = None
    if truth:
        from limrsf.session import open_session

        poses = open_session(path).ground_truth["trajectory"]
    col, _ = colorize_session(path, camera_yaml, extrinsics_yaml, poses=poses, odometry=not truth,
                              out=out / "colored.ply", cfg=fcfg, show_progress=show_progress)
    line = (f"colored.ply {col.points} points, {100 * col.colored_points / max(col.points, 1):.0f}% coloured by "
            f"{col.camera_frames_used} images, {col.counts.occluded_points} occluded returns left uncoloured")
    return line, {"points": int(col.points), "colored_fraction": col.colored_points / max(col.points, 1),
                  "camera_frames_used": int(col.camera_frames_used), "poses": col.pose_source}


def mesh(cloud: Path, out: Path, truth: str | Path | None, cfg: Config, show_progress: bool) -> StageResult:
    """mesh: `limrsf mesh` in fast mode on `cloud` into `out` (normals towards the poses.tum that colourising wrote
    beside it); with `truth` (a session with gt/), its blind vertices scored against the truth."""
    from limrsf.mesh.pipeline import mesh_cloud

    res = mesh_cloud(cloud, out, cfg, show_progress=show_progress)
    c = res.counts
    metrics: dict[str, Any] = {"vertices": int(c["vertices_simplified"]), "vertices_full": int(c["vertices_full"]),
                               "blind_fraction": float(res.blind_fraction)}
    line = (f"mesh/mesh_simplified.glb {c['vertices_simplified']:,} vertices (from {c['vertices_full']:,}), blind "
            f"{100 * res.blind_fraction:.1f} % of the surface")
    if truth is not None:
        from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
        from limrsf.mesh.io import read_mesh_ply

        simplified = read_mesh_ply(res.files["mesh_simplified.ply"])
        s = score_blind_vertices(simplified.vertices, simplified.properties["blind"] > 0, read_blindspot_truth(truth))
        metrics |= {"truth_precision": float(s.precision), "truth_recall": float(s.recall), "truth_f1": float(s.f1)}
        line += f"; blind spots vs truth P {s.precision:.2f} R {s.recall:.2f} F1 {s.f1:.2f}"
    if res.warnings:
        line += f"; {len(res.warnings)} warning(s): {'; '.join(res.warnings)}"
    return line, metrics


def serve_check(mesh_ply: Path, cfg: Config) -> StageResult:
    """serve: `mesh_ply` served as `limrsf serve` would, on a free loopback port, received by the fake Unity client;
    one line with what arrived and whether it equals the file."""
    from limrsf.mr_client import loopback_check

    r = loopback_check(mesh_ply, cfg)
    same = r["triangles_equal"] and r["colors_equal"] and r["max_position_error_m"] <= 1e-6
    line = (f"{r['vertices']:,} vertices, {r['triangles']:,} triangles ({r['blind']:,} blind) received over "
            f"ROS-TCP-Endpoint {r['endpoint_version']} ({r['protocol']}, {r['bytes'] / 1e3:.0f} kB) in "
            f"{r['latency_ms']:.1f} ms; {'equal to the file' if same else 'DIFFERENT from the file'} (positions "
            f"within {r['max_position_error_m']:.0e} m) and {r['marker_points']:,} Marker points")
    return line, {"equal_to_file": bool(same), "bytes": int(r["bytes"])}


def evaluate(out: Path, session: str | Path | None, cfg: Config, views: int = 3) -> StageResult:
    """eval: the audit report of the output folder `out` (`out/report.html`, `out/metrics.json`); `session`: the
    recording when it is not `out/session`; `views`: camera frames rendered for Table 4.4.2 (3, the report's own
    default)."""
    from limrsf.eval.report import run_report

    rep = run_report(out, out / "report.html", cfg, views=views, session=session)
    m = json.loads(rep.metrics_json.read_text())
    metrics: dict[str, Any] = {"f1_density": m["blindspots"]["f1"]}
    if "truth" in m:
        metrics["truth_f1"] = m["truth"]["detector"]["f1"]
    ssim = [v["ssim"] for v in m.get("views", []) if v["section"] == "whole view" and v["mesh"] == "original"]
    if ssim:
        metrics["ssim_mean"] = float(np.mean(ssim))
    return "; ".join(rep.summary_lines()), metrics

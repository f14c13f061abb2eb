"""Extrinsic calibration from a session folder's calibration captures, and what a person checks it with.

The session's `calib/` holds board images (`calib/<board>/NNNNNN.png` with `frames.csv`) and the LiDAR stream
recorded meanwhile (`calib/lidar.pcap`). For each image the board's corners are detected; the LiDAR frames
within `hold_window_s` of the image (the board held still) are searched for the board, and their board returns
pooled. Views where either sensor misses the board are skipped and reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from limrsf.boards import parse_board
from limrsf.calib.extrinsics import BoardView, ExtrinsicResult, solve_board_views
from limrsf.calib.lidar_board import find_board_in_frame
from limrsf.calib.targets import detect_images
from limrsf.camera import CameraModel
from limrsf.config import Config
from limrsf.errors import LimrsfError
from limrsf.frames import LidarFrame
from limrsf.session import open_session, read_frames_csv
from limrsf.transforms import apply

HOLD_WINDOW_S = 0.3  # LiDAR frames this close to an image are taken to see the board where the image does


@dataclass
class SessionViews:
    views: list[BoardView]
    used: list[str] = field(default_factory=list)  # image files whose view went into the solve
    skipped: dict[str, str] = field(default_factory=dict)  # image file -> why it was left out
    lidar_frames_used: int = 0
    first: tuple[Path, list[LidarFrame]] | None = None  # an image and its LiDAR frames, for the overlay


def _frame_stamp(f: LidarFrame) -> int:
    ts = f.timestamps_ns[f.valid_columns]
    return int(ts[0] + (ts[-1] - ts[0]) // 2) if len(ts) else 0


def pooled_board_view(spec, ids: np.ndarray, uv: np.ndarray, frames: list[LidarFrame], meta) -> BoardView | None:
    """One view: detected corners plus the board returns of every LiDAR frame in which the board is found.

    None when no frame shows the board. The board held still over several frames gives several times the
    returns, which is what pins the plane (and so the rotation) down.
    """
    found = []
    for f in frames:
        try:
            found.append(find_board_in_frame(f, meta, spec))
        except LimrsfError:
            continue
    if not found:
        return None
    return BoardView(spec.corner_points(), np.asarray(ids), np.asarray(uv, float),
                     np.concatenate([b.points for b in found]), found[0].candidates())


def session_board_views(session_dir: str | Path, cam: CameraModel, cfg: Config, show_progress: bool = False) -> SessionViews:
    """Board views (image corners + pooled LiDAR board returns) of every calibration capture in a session."""
    from limrsf.drivers.ouster import open_meta_for, read_frames

    s = open_session(session_dir)
    calib = s.info.get("calibration") or {}
    boards = calib.get("boards") or []
    if not boards or "lidar" not in calib:
        raise LimrsfError("session has no calibration captures (session.yaml lacks calibration.boards / lidar)", s.root)
    pcap, meta_path = s.path(calib["lidar"]["pcap"]), s.path(calib["lidar"]["meta"])
    meta = open_meta_for(pcap, meta_path)
    frames = list(read_frames(pcap, meta_path))
    stamps = np.array([_frame_stamp(f) for f in frames], np.int64)
    out = SessionViews([])
    used_frames: set[int] = set()
    for b in boards:
        spec = parse_board(b["spec"])
        records = read_frames_csv(s.path(b["folder"]) / "frames.csv")
        dets = detect_images([r.path for r in records], spec, cfg.calib, show_progress=show_progress)
        if dets and tuple(dets[0].image_size) != cam.size:
            raise LimrsfError(f"images are {dets[0].image_size[0]}x{dets[0].image_size[1]}, the camera model is "
                              f"{cam.width}x{cam.height}", records[0].path)
        for rec, det in zip(records, dets):
            name = str(rec.path)
            if det.status == "NOT_FOUND" or len(det.ids) < cfg.calib.min_corners_per_view:
                out.skipped[name] = f"board not found in the image ({det.reason or det.status})"
                continue
            mid = rec.device_stamp_ns + int(round(rec.exposure_us * 500))
            near = np.flatnonzero(np.abs(stamps - mid) <= HOLD_WINDOW_S * 1e9)
            if not near.size:
                out.skipped[name] = "no LiDAR frame within the hold window of this image"
                continue
            view = pooled_board_view(spec, det.ids, det.corners_px, [frames[i] for i in near], meta)
            if view is None:
                out.skipped[name] = "board not found in the LiDAR frames of this image"
                continue
            used_frames.update(int(i) for i in near)
            out.views.append(view)
            out.used.append(name)
            if out.first is None:
                out.first = (rec.path, [frames[i] for i in near])
    out.lidar_frames_used = len(used_frames)
    if not out.views:
        raise LimrsfError("no calibration view where both the camera and the LiDAR see the board", s.root)
    return out


def calibrate_session(session_dir: str | Path, cam: CameraModel, cfg: Config,
                      show_progress: bool = False) -> tuple[ExtrinsicResult, SessionViews]:
    sv = session_board_views(session_dir, cam, cfg, show_progress)
    return solve_board_views(cam, sv.views, cfg.extrinsics), sv


# ---- outputs a person checks -------------------------------------------------------------------------------


def ros_snippets(T_camera_lidar: np.ndarray, camera_frame: str = "camera_optical_frame",
                 lidar_frame: str = "os_sensor") -> dict[str, str]:
    """The tf2 static publisher command and a URDF joint for T_camera_lidar (parent camera, child LiDAR)."""
    t = T_camera_lidar[:3, 3]
    q = Rotation.from_matrix(T_camera_lidar[:3, :3]).as_quat()
    rpy = Rotation.from_matrix(T_camera_lidar[:3, :3]).as_euler("xyz")  # URDF: fixed-axis roll, pitch, yaw
    tf2 = (f"ros2 run tf2_ros static_transform_publisher --x {t[0]:.6f} --y {t[1]:.6f} --z {t[2]:.6f} "
           f"--qx {q[0]:.9f} --qy {q[1]:.9f} --qz {q[2]:.9f} --qw {q[3]:.9f} "
           f"--frame-id {camera_frame} --child-frame-id {lidar_frame}")
    urdf = (f'<joint name="{camera_frame}_to_{lidar_frame}" type="fixed">\n'
            f'  <parent link="{camera_frame}"/>\n  <child link="{lidar_frame}"/>\n'
            f'  <origin xyz="{t[0]:.6f} {t[1]:.6f} {t[2]:.6f}" rpy="{rpy[0]:.9f} {rpy[1]:.9f} {rpy[2]:.9f}"/>\n'
            f'</joint>')
    return {"tf2_static_transform_publisher": tf2, "urdf_joint": urdf}


def overlay_image(image_rgb: np.ndarray, points_lidar: np.ndarray, T_camera_lidar: np.ndarray, cam: CameraModel,
                  max_range_m: float = 10.0, radius_px: int = 2) -> np.ndarray:
    """LiDAR points drawn into the image, coloured by range (near red, far blue): misalignment shows at edges."""
    p_cam = apply(T_camera_lidar, points_lidar)
    uv, front = cam.project(p_cam)
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    rng = np.linalg.norm(points_lidar, axis=1)[inside]
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_TURBO)[:, 0, ::-1]
    idx = np.clip((1.0 - rng / max_range_m) * 255, 0, 255).astype(int)
    out = (0.6 * image_rgb).astype(np.uint8)
    order = np.argsort(-rng)  # far first, so that nearer points are written last, on top
    pts = np.round(uv[inside][order]).astype(int)
    col = lut[idx[order]]
    for du in range(-radius_px, radius_px + 1):  # a small disc per point: a loop over offsets, not points
        for dv in range(-radius_px, radius_px + 1):
            if du * du + dv * dv <= radius_px * radius_px:
                u = np.clip(pts[:, 0] + du, 0, cam.width - 1)
                v = np.clip(pts[:, 1] + dv, 0, cam.height - 1)
                out[v, u] = col
    return out


def run_extrinsics(camera_yaml: str | Path, out: str | Path, cfg: Config, pairs_csv: str | Path | None = None,
                   session: str | Path | None = None, show_progress: bool = False) -> dict:
    """`limrsf calib extrinsics`: solve, write extrinsics.yaml and the overlay image; return the JSON report."""
    from limrsf.calib.extrinsics import read_pairs, solve_pairs
    from limrsf.camera import read_camera_yaml
    from limrsf.fileio import atomic_path
    from limrsf.rig import write_extrinsics_yaml
    from limrsf.session import read_image

    cam = read_camera_yaml(camera_yaml)
    out = Path(out)
    report: dict = {}
    if pairs_csv is not None:
        pairs = read_pairs(pairs_csv)
        res = solve_pairs(cam, pairs, cfg.extrinsics)
        report["source"] = str(pairs_csv)
    else:
        res, sv = calibrate_session(session, cam, cfg, show_progress)
        report.update(source=str(session), views_used=len(sv.views), views_skipped=sv.skipped,
                      lidar_frames_used=sv.lidar_frames_used)
        if sv.first is not None:
            image_path, lframes = sv.first
            ov = overlay_image(read_image(image_path), lframes[0].points(), res.T_camera_lidar, cam)
            ov_path = out.with_name(out.stem + "_overlay.png")
            ok, buf = cv2.imencode(".png", cv2.cvtColor(ov, cv2.COLOR_RGB2BGR))
            with atomic_path(ov_path) as tmp:
                tmp.write_bytes(buf.tobytes())
            report["overlay"] = str(ov_path)
    write_extrinsics_yaml(out, res.T_camera_lidar, res.rms_px, res.sigma_rotation_deg, res.sigma_translation_m,
                          res.n_correspondences)
    report.update(res.report())
    report.update(ros_snippets(res.T_camera_lidar))
    report["extrinsics"] = str(out)
    return report

"""Extrinsic calibration from a session folder's calibration captures, and what a person checks it with.

The session's `calib/` holds board images (`calib/<board>/NNNNNN.png` with `frames.csv`) and the LiDAR stream
recorded meanwhile (`calib/lidar.pcap`). For each image the board's corners are detected; the LiDAR frames
within `extrinsics.hold_window_s` of the image are searched for the board, and the returns of those frames whose
board plane agrees with the one of the frame nearest the image (the board held still) are pooled. Views where
either sensor misses the board are skipped and reported. A ROS bag of a calibration (the board moved and held
still in front of a streaming camera) gives its views through `calib.held_board`, then the same pooling.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from limrsf.board_capture import ViewCapture
from limrsf.boards import BoardSpec, parse_board
from limrsf.calib.board_edges import edges_of_board
from limrsf.calib.board_planes import BoardView, board_pose_in_camera, solve_board_views
from limrsf.calib.lidar_board import LidarBoard, ScanPattern, find_board_in_frame, find_board_near, incidence_deg
from limrsf.calib.pnp import ExtrinsicResult
from limrsf.calib.targets import detect_images
from limrsf.camera import CameraModel, check_image_size
from limrsf.config import Config, ExtrinsicsConfig
from limrsf.errors import CalibrationError, InputError, LimrsfError, SessionError, naming
from limrsf.frames import LidarFrame
from limrsf.session import open_session, read_frames_csv, read_image
from limrsf.transforms import apply, invert


@dataclass
class SessionViews:
    views: list[BoardView]
    used: list[str] = field(default_factory=list)  # image files whose view went into the solve
    skipped: dict[str, str] = field(default_factory=dict)  # image file -> why it was left out
    lidar_frames_used: int = 0  # summed over the views: frames whose board returns were pooled
    guided: list[str] = field(default_factory=list)  # image files whose LiDAR board was found by prediction
    first: tuple[str, list[LidarFrame]] | None = None  # an image's name and its LiDAR frames, for the overlay
    load_image: Callable[[str], np.ndarray] = read_image  # the RGB image of a name in `used` (a file, by default)
    pairs: dict[str, str] = field(default_factory=dict)  # a views folder: image file -> its point cloud file
    unpaired: list[str] = field(default_factory=list)  # ... and the files in it that paired with nothing


def frame_stamp(f: LidarFrame) -> int:
    """The middle of a LiDAR frame's valid columns, int64 ns (0 for a frame without any)."""
    ts = f.timestamps_ns[f.valid_columns]
    return int(ts[0] + (ts[-1] - ts[0]) // 2) if len(ts) else 0


def _same_plane(a: LidarBoard, b: LidarBoard, cfg: ExtrinsicsConfig) -> bool:
    """Whether board `b` lies where board `a` does: parallel, and its points on `a`'s plane."""
    angle = np.degrees(np.arccos(np.clip(abs(float(a.normal @ b.normal)), 0.0, 1.0)))
    offset = abs(float(np.mean(b.points @ a.normal + a.distance_m)))
    return angle <= cfg.hold_angle_tol_deg and offset <= cfg.hold_plane_tol_m


def _find_board(f: LidarFrame, meta, spec: BoardSpec, near: tuple[float, float] | None,
                guess: np.ndarray | None) -> LidarBoard:
    """The board in one frame: where `guess` (a T_lidar_board) predicts it, else in the whole frame, first among
    the candidates at the range and incidence the camera sees it at (`near`, `camera_sight`), then among all (a
    rig whose camera and LiDAR are further apart than `lidar_board.RANGE_GATE_M`)."""
    if guess is not None:
        return find_board_near(f.points(), spec, guess, pattern=ScanPattern.of_frame(f, meta))
    if near is not None:
        try:
            return find_board_in_frame(f, meta, spec, near_m=near[0], near_incidence_deg=near[1])
        except CalibrationError:
            pass
    return find_board_in_frame(f, meta, spec)


def pooled_board_view(spec: BoardSpec, ids: np.ndarray, uv: np.ndarray, frames: list[LidarFrame], meta,
                      cfg: ExtrinsicsConfig = ExtrinsicsConfig(), guess: np.ndarray | None = None,
                      near: tuple[float, float] | None = None) -> BoardView | None:
    """One view: detected corners plus the board returns of the LiDAR frames that saw the board held still.

    `frames` are ordered nearest the image first; the nearest frame that shows the board is the reference, and
    every other frame whose board agrees with it (`_same_plane`) adds its returns: the board held still over
    several frames gives several times the returns, which is what pins the plane (and so the rotation) down,
    while frames in which the board was still moving are left out. None when no frame shows the board.
    With `guess` (a predicted T_lidar_board) the board is looked for only where it is predicted; `near` is the
    camera's range (m) and incidence (degrees) of the board's centre (`camera_sight`, `_find_board`).
    """
    found, first = [], None
    for f in frames:
        try:
            found.append(_find_board(f, meta, spec, near, guess))
        except LimrsfError:
            continue
        first = first or f
    if not found:
        return None
    held = [b for b in found if _same_plane(found[0], b, cfg)]
    return BoardView(spec.corner_points(), np.asarray(ids), np.asarray(uv, float),
                     np.concatenate([b.points for b in held]), found[0].candidates(), len(held),
                     spec.outer_corners(), edges_of_board(first, meta, found[0].points))


def board_views(captures: list[ViewCapture], cam: CameraModel, meta, cfg: ExtrinsicsConfig,
                out: SessionViews | None = None) -> SessionViews:
    """Board views of image + LiDAR captures, in two passes.

    The board is searched for in the whole LiDAR frame first; where that fails (a board the range jumps do not
    separate from what is behind it), the extrinsic from the views found so far predicts where the board is,
    and it is looked for there.
    """
    out = out if out is not None else SessionViews([])
    pending = []
    for c in captures:
        view = pooled_board_view(c.spec, c.ids, c.uv, c.frames, meta, cfg, near=camera_sight(cam, c))
        if view is None:
            out.skipped[c.name] = "board not found in the LiDAR frames of this image"
            pending.append(c)
        else:
            _add(out, c, view)
    if pending and len(out.views) >= cfg.min_views:
        T_rough = solve_board_views(cam, out.views, cfg).T_camera_lidar
        for c in pending:
            T_cb = board_pose_in_camera(cam, c.spec.corner_points(), c.ids, c.uv)
            view = pooled_board_view(c.spec, c.ids, c.uv, c.frames, meta, cfg, invert(T_rough) @ T_cb)
            if view is not None:
                del out.skipped[c.name]
                out.guided.append(c.name)
                _add(out, c, view)
    return out


def camera_sight(cam: CameraModel, c: ViewCapture) -> tuple[float, float] | None:
    """Where the camera sees the board of a capture (its corners' PnP pose): the distance (m) to the board's
    centre and the incidence (degrees) there (`lidar_board.incidence_deg`), which the LiDAR's differ from by no
    more than the rig's baseline makes; None when the pose cannot be solved."""
    try:
        T_cb = board_pose_in_camera(cam, c.spec.corner_points(), c.ids, c.uv)
    except (CalibrationError, cv2.error):
        return None
    centre = apply(T_cb, c.spec.board_centre[None])[0]
    return float(np.linalg.norm(centre)), incidence_deg(T_cb[:3, 2], centre)


def _add(out: SessionViews, c: ViewCapture, view: BoardView) -> None:
    out.views.append(view)
    out.used.append(c.name)
    out.lidar_frames_used += view.n_frames
    if out.first is None:
        out.first = (c.name, c.frames)


def session_board_views(session_dir: str | Path, cam: CameraModel, cfg: Config, show_progress: bool = False,
                        camera_path: str | Path | None = None, board: BoardSpec | None = None) -> SessionViews:
    """Board views (image corners + pooled LiDAR board returns) of every calibration capture in a session, or of
    the captures of `board` only.

    `camera_path`, the file `cam` came from, is what an image-size mismatch is blamed on.
    """
    from limrsf.drivers.ouster import open_meta_for, read_frames

    s = open_session(session_dir)
    calib = s.info.get("calibration") or {}
    boards = calib.get("boards") or []
    if not boards or "lidar" not in calib:
        raise SessionError("session has no calibration captures (session.yaml lacks calibration.boards / lidar)",
                           s.root)
    if board is not None:
        with naming(s.root / "session.yaml"):
            listed = [parse_board(b["spec"]) for b in boards]
        if board not in listed:
            raise SessionError(f"no captures of board {board} in the session (it has {', '.join(map(str, listed))})",
                               s.root / "session.yaml")
        boards = [b for b, spec in zip(boards, listed) if spec == board]
    pcap, meta_path = s.path(calib["lidar"]["pcap"]), s.path(calib["lidar"]["meta"])
    meta = open_meta_for(pcap, meta_path)
    frames = list(read_frames(pcap, meta_path))
    stamps = np.array([frame_stamp(f) for f in frames], np.int64)
    out = SessionViews([])
    captures = []
    window_ns = cfg.extrinsics.hold_window_s * 1e9
    for b in boards:
        with naming(s.root / "session.yaml"):
            spec = parse_board(b["spec"])
        records = read_frames_csv(s.path(b["folder"]) / "frames.csv")
        dets = detect_images([r.path for r in records], spec, cfg.calib, show_progress=show_progress)
        if dets:
            check_image_size(cam, *dets[0].image_size, records[0].path, camera_path)
        for rec, det in zip(records, dets):
            name = str(rec.path)
            if not det.usable or len(det.ids) < cfg.calib.min_corners_per_view:
                out.skipped[name] = f"board not found in the image ({det.reason or det.status})"
                continue
            gap = np.abs(stamps - rec.mid_exposure_ns)
            near = np.flatnonzero(gap <= window_ns)
            if not near.size:
                out.skipped[name] = f"no LiDAR frame within {cfg.extrinsics.hold_window_s:g} s of this image"
                continue
            near = near[np.argsort(gap[near], kind="stable")]
            captures.append(ViewCapture(name, spec, np.asarray(det.ids), np.asarray(det.corners_px, float),
                                        [frames[i] for i in near]))
    with naming(s.root):  # the first pass's solve: views that disagree
        board_views(captures, cam, meta, cfg.extrinsics, out)
    if not out.views:
        raise CalibrationError("no calibration view where both the camera and the LiDAR see the board", s.root)
    return out


def calibrate_session(session_dir: str | Path, cam: CameraModel, cfg: Config, show_progress: bool = False,
                      camera_path: str | Path | None = None, board: BoardSpec | None = None,
                      lidar_topic: str | None = None, camera_topic: str | None = None,
                      ) -> tuple[ExtrinsicResult, SessionViews]:
    """T_camera_lidar from the calibration captures of a session folder, or from a ROS bag of board views.

    A bag lists no boards: `board` names its board (and picks one of a session's). `lidar_topic` and
    `camera_topic` pick a bag's topics. `camera_path` is blamed for an image-size mismatch.
    """
    from limrsf.drivers.info import detect_kind

    kind = detect_kind(Path(session_dir))
    if kind == "bag":
        from limrsf.calib.held_board import recording_board_views
        from limrsf.drivers.sources import BagSource

        if board is None:
            raise InputError("a bag lists no calibration board: name it with --board SPEC", session_dir)
        with BagSource(session_dir, lidar_topic, camera_topic) as source:
            sv = recording_board_views(source, board, cam, cfg, show_progress, camera_path)
    elif kind == "session":
        sv = session_board_views(session_dir, cam, cfg, show_progress, camera_path, board)
    else:
        raise InputError(f"expected a session folder or a ROS bag of board views, not a {kind} file", session_dir)
    with naming(session_dir):  # too few views, or views that disagree: the session's captures are at fault
        return solve_board_views(cam, sv.views, cfg.extrinsics), sv


def calibrate_views(views: str | Path, cam: CameraModel, cfg: Config, board: BoardSpec | None,
                    show_progress: bool = False, camera_path: str | Path | None = None,
                    lidar_topic: str | None = None, camera_topic: str | None = None,
                    ) -> tuple[ExtrinsicResult, SessionViews]:
    """T_camera_lidar from `--views`: a folder of board views (an image and a point cloud per pose,
    `calib.folder_views`) or a ROS bag of the board moved and held still (`calib.held_board`), opened through the
    source protocol (`drivers.sources.open_source`). `board` is required: neither names its board."""
    from limrsf.calib.folder_views import folder_board_views
    from limrsf.calib.held_board import recording_board_views
    from limrsf.drivers.sources import open_source

    if board is None:
        raise InputError("board views name no calibration board: give it with --board SPEC", views)
    with open_source(views, lidar_topic, camera_topic) as source:
        if source.kind == "views":
            sv = folder_board_views(source, board, cam, cfg, show_progress, camera_path)
        elif source.kind == "bag":
            sv = recording_board_views(source, board, cam, cfg, show_progress, camera_path)
        else:
            raise InputError(f"--views takes a folder of board views (images with point clouds) or a ROS bag, not a "
                             f"{source.kind}", views)
    with naming(views):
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


def _view_counts(res: ExtrinsicResult, sv: SessionViews) -> dict:
    """JSON keys of board views (design.md): `n_views` (images, or a folder's pairs), `n_views_used`,
    `rejected_views` (names) with `rejected_why` (name -> why), and a folder's `pairs` and `unpaired` files."""
    why = dict(sv.skipped)
    for k in res.rejected_views:
        why[sv.used[k]] = "its LiDAR board disagrees with the other views (another plane taken for the board?)"
    out = {"n_views": len(sv.used) + len(sv.skipped), "n_views_used": len(sv.views) - len(res.rejected_views),
           "rejected_views": list(why), "rejected_why": why}
    if sv.pairs:
        out.update(pairs=sv.pairs, unpaired=sv.unpaired)
    return out


WEAK_DIRECTION_WARN_M = 0.01  # a translation direction the views fix worse than this (1-sigma) is warned of


def weakest_direction(covariance: np.ndarray) -> dict:
    """JSON keys of the translation's weakest direction: `weakest_direction` (unit vector, camera frame, the
    largest-variance eigenvector of the translation block of the (6, 6) covariance, sign chosen so that its
    largest component is positive), its 1-sigma `sigma_weakest_m`, and `warnings` (when that exceeds
    WEAK_DIRECTION_WARN_M: board planes fix the translation only along the normals the views span)."""
    w, v = np.linalg.eigh(np.asarray(covariance)[3:, 3:])
    d = v[:, -1] * np.sign(v[np.argmax(np.abs(v[:, -1])), -1])
    sigma = float(np.sqrt(max(w[-1], 0.0)))
    out = {"weakest_direction": d.tolist(), "sigma_weakest_m": sigma, "warnings": []}
    if sigma > WEAK_DIRECTION_WARN_M:
        out["warnings"].append(
            f"the translation along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) (camera frame) is fixed to only "
            f"{100 * sigma:.1f} cm (1-sigma): the boards' normals span too few directions; add views with the "
            "board tilted the other ways (up, down, left, right)")
    return out


REFLECTIVITY_NOT_USED = ("not used: the board's print is not located in the LiDAR's reflectivity (not built; "
                         "our simulator shades each 0.1 m mesh triangle by the print at its centre, so it renders no "
                         "pattern that such a constraint could be tested on)")


def constraints_report(cam: CameraModel, views: list[BoardView], res: ExtrinsicResult, cfg: ExtrinsicsConfig) -> dict:
    """JSON keys of the constraints a board-view solve used and what each moved: `n_plane_views`,
    `n_plane_points`, `n_edge_crossings`, `edges` and `reflectivity_pattern` ("used" or "not used: why"); when
    edges were used, the planes-only solve is run too, and `edges_moved_rotation_deg`, `edges_moved_translation_mm`
    (planes + edges against planes only) and `sigma_weakest_planes_only_m` (against `sigma_weakest_m`) say what
    the edges changed."""
    from limrsf.transforms import rotation_angle_deg

    out = {"n_plane_views": 0 if res.planes is None else len(views) - len(res.rejected_views),
           "n_plane_points": 0 if res.planes is None else res.planes.n_points,
           "n_edge_crossings": res.n_edges, "reflectivity_pattern": REFLECTIVITY_NOT_USED}
    if res.n_edges:
        out["edges"] = "used"
        try:
            planes = solve_board_views(cam, views, cfg, use_edges=False)
        except CalibrationError as exc:  # ill-conditioned without the edges
            out["planes_only"] = f"not solvable: {exc.message}"
            return out
        out.update(edges_moved_rotation_deg=rotation_angle_deg(res.T_camera_lidar, planes.T_camera_lidar),
                   edges_moved_translation_mm=1000.0 * float(np.linalg.norm(res.T_camera_lidar[:3, 3]
                                                                          - planes.T_camera_lidar[:3, 3])),
                   sigma_weakest_planes_only_m=weakest_direction(planes.uncertainty.covariance)["sigma_weakest_m"])
    elif res.planes is None:
        out["edges"] = "not used: extrinsics.plane_refinement = false (edges are part of the joint refinement)"
    elif not cfg.use_edges:
        out["edges"] = "not used: extrinsics.use_edges = false"
    else:
        out["edges"] = ("not used: no LiDAR ring was seen leaving a board (clouds without rings, or every ring end "
                        "near a board corner, beside a dropout or an occluder)")
    return out


def _constraint_line(r: dict) -> str:
    """The summary line of `constraints_report`'s keys."""
    line = f"  constraints: planes {r['n_plane_views']} views / {r['n_plane_points']} returns; edges "
    if "planes_only" in r:
        line += f"{r['n_edge_crossings']} crossings (planes only {r['planes_only']})"
    elif r["edges"] == "used":
        line += (f"{r['n_edge_crossings']} crossings (moved the result {r['edges_moved_rotation_deg']:.4f} deg / "
                 f"{r['edges_moved_translation_mm']:.2f} mm; weakest 1-sigma {1000 * r['sigma_weakest_planes_only_m']:.2f}"
                 f" mm with planes only)")
    else:
        line += r["edges"]
    return line + "; reflectivity pattern " + r["reflectivity_pattern"].split(" (")[0]


class ExtrinsicsReport(dict):
    """The JSON report of `run_extrinsics` (flat keys, design.md), and its human summary."""

    def summary_lines(self) -> list[str]:
        t = self["translation_m"]
        lines = [f"{self['extrinsics']}: T_camera_lidar from {self['n_correspondences']} correspondences "
                 f"({self['method']}), rms {self['rms_px']:.3f} px",
                 f"  translation {t[0]:+.4f} {t[1]:+.4f} {t[2]:+.4f} m, 1-sigma {self['sigma_rotation_deg']:.4f} deg / "
                 f"{1000 * self['sigma_translation_m']:.2f} mm"]
        if "sigma_weakest_m" in self:
            d = self["weakest_direction"]
            lines.append(f"  weakest direction ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}): 1-sigma "
                         f"{1000 * self['sigma_weakest_m']:.2f} mm")
        if "edges" in self:
            lines.append(_constraint_line(self))
        lines += [f"  warning: {w}" for w in self.get("warnings", ())]
        if "views_used" in self:
            guided = len(self["views_found_by_prediction"])
            lines.append(f"  board views used {self['views_used']}"
                         + (f" ({guided} found in the LiDAR where predicted)" if guided else "")
                         + f", skipped {len(self['views_skipped'])}"
                         + (f"; overlay {self['overlay']}" if "overlay" in self else ""))
        if "pairs" in self:
            lone = self["unpaired"]
            lines.append(f"  views folder: {len(self['pairs'])} image/cloud pairs"
                         + (f"; unpaired: {', '.join(Path(n).name for n in lone[:6])}"
                            + (f" and {len(lone) - 6} more" if len(lone) > 6 else "") if lone else ""))
        for name, why in list(self.get("rejected_why", {}).items())[:4]:
            lines.append(f"  left out {Path(name).name}: {why}")
        return lines + ["  " + self["tf2_static_transform_publisher"]]


def run_extrinsics(camera_yaml: str | Path, out: str | Path, cfg: Config, pairs_csv: str | Path | None = None,
                   session: str | Path | None = None, show_progress: bool = False, board: str | None = None,
                   lidar_topic: str | None = None, camera_topic: str | None = None,
                   views: str | Path | None = None) -> ExtrinsicsReport:
    """`limrsf calib extrinsics`: solve, write extrinsics.yaml, the overlay image and the provenance; return the
    JSON report.

    `session` is a session folder or a ROS bag of board views; `views` a folder of board views (an image and a
    point cloud per pose) or a bag; `board` (a SPEC) names the board of a bag or a views folder, or picks one of a
    session's; `lidar_topic` / `camera_topic` pick a bag's topics.
    """
    from limrsf.provenance import write_provenance

    from limrsf.calib.pnp import read_pairs, solve_pairs
    from limrsf.camera import read_camera_yaml
    from limrsf.fileio import atomic_path
    from limrsf.rig import write_extrinsics_yaml

    cam = read_camera_yaml(camera_yaml)
    out = Path(out)
    report: dict = {}
    if pairs_csv is not None:
        pairs = read_pairs(pairs_csv)
        with naming(pairs_csv):  # too few, collinear or inconsistent pairs
            res = solve_pairs(cam, pairs, cfg.extrinsics)
        report["source"] = str(pairs_csv)
    else:
        spec = parse_board(board) if board is not None else None
        if views is not None:
            res, sv = calibrate_views(views, cam, cfg, spec, show_progress, camera_yaml, lidar_topic, camera_topic)
        else:
            res, sv = calibrate_session(session, cam, cfg, show_progress, camera_yaml, spec, lidar_topic, camera_topic)
        report.update(source=str(views if views is not None else session), views_used=len(sv.views),
                      views_skipped=sv.skipped, views_found_by_prediction=sv.guided,
                      lidar_frames_used=sv.lidar_frames_used, view_images=sv.used)
        report.update(_view_counts(res, sv))
        constraints = constraints_report(cam, sv.views, res, cfg.extrinsics)
        if sv.first is not None:
            image_name, lframes = sv.first
            ov = overlay_image(sv.load_image(image_name), lframes[0].points(), res.T_camera_lidar, cam)
            ov_path = out.with_name(out.stem + "_overlay.png")
            ok, buf = cv2.imencode(".png", cv2.cvtColor(ov, cv2.COLOR_RGB2BGR))
            with atomic_path(ov_path) as tmp:
                tmp.write_bytes(buf.tobytes())
            report["overlay"] = str(ov_path)
    write_extrinsics_yaml(out, res.T_camera_lidar, res.image.rms_px, res.uncertainty.sigma_rotation_deg,
                          res.uncertainty.sigma_translation_m, res.image.n_correspondences)
    counts = {k: report[k] for k in ("rejected_views", "rejected_why") if k in report}
    report.update(res.report())
    report.update(weakest_direction(res.uncertainty.covariance))
    if pairs_csv is None:
        report.update(constraints)
    report.update(counts)  # the views' names and reasons, not the solver's indices
    report.update(ros_snippets(res.T_camera_lidar))
    report["extrinsics"] = str(out)
    write_provenance(out, cfg, [camera_yaml, pairs_csv, session, views], stage="calib extrinsics",
                     outputs=[report["overlay"]] if "overlay" in report else ())
    return ExtrinsicsReport(report)

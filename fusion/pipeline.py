"""`limrsf colorize`: a session (folder or bag) + calibration + poses -> a colourised voxel map (binary PLY).

Per LiDAR frame: its points are put into the map frame with the pose at each column's stamp (deskew), it is
paired by time with the camera frame nearest its camera-facing columns (drivers.time_sync), and if paired,
its points are projected into that image with the camera's pose at mid-exposure, tested for occlusion,
sampled and weighed (`FrameColorizer`); then everything goes into the voxel map (`VoxelMap`).
Poses come from a trajectory file (TUM, or KITTI with one pose per LiDAR frame), from KISS-ICP odometry, or
from the ground truth of a synthetic session.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limrsf.camera import CameraModel, check_image_size, read_camera_yaml
from limrsf.config import KITTI_POSE_TIMES, Config, FusionConfig
from limrsf.drivers.sources import RecordedSource as FrameSource  # colourising needs camera stamps up front
from limrsf.drivers.sources import open_source
from limrsf.drivers.time_sync import Association, associate, camera_facing_columns, reference_stamps
from limrsf.errors import ConfigError, FusionError
from limrsf.frames import LidarFrame
from limrsf.fusion.colorize import FrameColorizer
from limrsf.fusion.deskew import frame_span_ns, grid_normals, to_map
from limrsf.fusion.voxel_map import VoxelMap
from limrsf.progress import Progress
from limrsf.rig import read_extrinsics_yaml
from limrsf.trajectory import Trajectory, pose_file_kind, read_kitti, read_tum
from limrsf.transforms import invert


# ---- sensor geometry -------------------------------------------------------------------------------------------

def lidar_spacing(frame: LidarFrame, cfg: FusionConfig, meta=None) -> tuple[float, float]:
    """(column, beam) angular spacing in radians: config, else the Ouster metadata, else the organised cloud.

    The bag reader organises unorganised clouds by beam (drivers.cloud_organise), so only a cloud that shows
    no beams reaches here as one row.
    """
    H, W = frame.shape
    col = np.radians(cfg.column_spacing_deg) if cfg.column_spacing_deg > 0 else 2 * np.pi / max(W, 1)
    if cfg.beam_spacing_deg > 0:
        return float(col), float(np.radians(cfg.beam_spacing_deg))
    if meta is not None and len(meta.altitude_rad) > 1:
        return float(col), float(np.median(np.abs(np.diff(np.sort(meta.altitude_rad)))))
    if H > 1:
        ret = frame.returns
        xyz = frame.xyz
        elev = np.arctan2(xyz[..., 2], np.hypot(xyz[..., 0], xyz[..., 1]))
        rows = np.array([np.median(elev[h][ret[h]]) if ret[h].any() else np.nan for h in range(H)])
        d = np.abs(np.diff(rows[np.isfinite(rows)]))
        if len(d):
            return float(col), float(np.median(d))
        raise FusionError(f"cannot tell the LiDAR's beam spacing: fewer than two of the frame's {H} beams have "
                          "returns: set fusion.beam_spacing_deg")
    raise FusionError("cannot tell the LiDAR's beam spacing from an unorganised cloud without beams (no ring, "
                      "channel or laser_id field, and its points' elevations form no beams): set "
                      "fusion.beam_spacing_deg")


def facing_columns(frame: LidarFrame, T_camera_lidar: np.ndarray, hfov_deg: float, meta=None) -> np.ndarray:
    """(W,) bool: columns looking into the camera's horizontal field of view (from metadata, else the cloud)."""
    if meta is not None and meta.columns == frame.shape[1]:
        return camera_facing_columns(meta, T_camera_lidar, hfov_deg)
    ret = frame.returns
    d = np.where(ret[..., None], frame.xyz, 0.0).sum(axis=0)  # (W, 3) mean direction of each column's returns
    d = d @ np.asarray(T_camera_lidar)[:3, :3].T
    az = np.arctan2(d[:, 0], d[:, 2])
    return ret.any(axis=0) & (d[:, 2] > 0) & (np.abs(az) <= np.radians(hfov_deg) / 2)


# ---- the per-frame loop ---------------------------------------------------------------------------------------

@dataclass
class FrameCounts:
    frames: int = 0
    mapped: int = 0
    colored: int = 0
    empty: int = 0
    outside_poses: int = 0
    unpaired: int = 0
    camera_outside_poses: int = 0
    points: int = 0
    colored_points: int = 0
    occluded_points: int = 0


class MapBuilder:
    """Deskews, pairs, colourises and accumulates LiDAR frames one at a time into a VoxelMap.

    `camera_image(j)` returns the RGB image of camera frame j (mid-exposure `camera_mid_ns[j]`, camera clock).
    """

    def __init__(self, cam: CameraModel, T_camera_lidar: np.ndarray, trajectory: Trajectory, cfg: FusionConfig,
                 camera_mid_ns: np.ndarray, camera_image: Callable[[int], np.ndarray], meta=None,
                 occlusion: str = "footprint", camera_name: Callable[[int], str] | None = None) -> None:
        self.cam, self.cfg, self.meta = cam, cfg, meta
        self.T_camera_lidar = np.asarray(T_camera_lidar, float)
        self.traj = trajectory
        self.camera_mid_ns = np.asarray(camera_mid_ns, np.int64)
        self.camera_image = camera_image
        self.camera_name = camera_name or (lambda j: f"camera frame {j}")
        self.occlusion = occlusion
        self.map = VoxelMap(cfg.voxel_size_m, cfg.fusion_method, cfg.separate_sides, cfg.merge_rows)
        self.colorizer: FrameColorizer | None = None
        self.facing: np.ndarray | None = None
        self.max_gap_ns = int(round(cfg.max_time_gap_ms * 1e6))
        self.offset_ns = int(round(cfg.camera_offset_ms * 1e6))
        self.counts = FrameCounts()
        self._refs: list[int] = []
        self._pairs: list[int] = []
        self._offsets: list[int] = []
        self._checked: set[int] = set()
        self.used_cameras: set[int] = set()
        self.lidar_span: list[int] = []

    def _setup(self, frame: LidarFrame) -> None:
        col, beam = lidar_spacing(frame, self.cfg, self.meta)
        self.colorizer = FrameColorizer(self.cam, self.cfg, col, beam, self.occlusion)
        self.facing = facing_columns(frame, self.T_camera_lidar, self.colorizer.projector.hfov_deg, self.meta)

    def process(self, frame: LidarFrame) -> str:
        """Add one frame; returns what became of it: colored, mapped, empty or outside_poses."""
        c = self.counts
        c.frames += 1
        ret = frame.returns
        if not ret.any():
            c.empty += 1
            return "empty"
        t0, t1 = frame_span_ns(frame)
        self.lidar_span = [min(self.lidar_span[0], t0), max(self.lidar_span[1], t1)] if self.lidar_span else [t0, t1]
        if self.colorizer is None or self.facing is None or len(self.facing) != frame.shape[1]:
            self._setup(frame)
        if not self.traj.covers(np.array([t0, t1])).all():
            c.outside_poses += 1
            return "outside_poses"
        r = frame.range_mm * 1e-3
        valid = ret & (r >= self.cfg.min_range_m) & (r <= self.cfg.max_range_m)
        if not valid.any():
            c.empty += 1
            return "empty"
        P = to_map(frame, self.traj)
        origin = self.traj.interpolate([(t0 + t1) // 2])[0][:3, 3]
        pts, nrm = P[valid], grid_normals(P, valid, origin)
        colors = None
        ref = int(reference_stamps([frame], self.facing)[0])
        a = associate(np.array([ref]), self.camera_mid_ns, self.max_gap_ns, self.offset_ns)
        j = int(a.camera_index[0])
        self._refs.append(ref)
        self._pairs.append(j)
        self._offsets.append(int(a.offset_ns[0]))
        if j < 0:
            c.unpaired += 1
        else:
            t_cam = int(self.camera_mid_ns[j]) + self.offset_ns
            if not self.traj.covers(np.array([t_cam]))[0]:
                c.camera_outside_poses += 1
            else:
                image = self.camera_image(j)
                if j not in self._checked:
                    self.colorizer.check_image(image, self.camera_name(j))
                    self._checked.add(j)
                T_camera_map = self.T_camera_lidar @ invert(self.traj.interpolate([t_cam])[0])
                colors = self.colorizer.colorize(pts, image, T_camera_map, nrm)
                c.colored += 1
                c.colored_points += len(colors.index)
                c.occluded_points += colors.occluded
                self.used_cameras.add(j)
        self.map.add(pts, nrm, frame.reflectivity[valid], colors)
        c.mapped += 1
        c.points += len(pts)
        return "colored" if colors is not None else "mapped"

    def association(self) -> Association:
        return Association(np.asarray(self._refs, np.int64), np.asarray(self._pairs, np.int64),
                           np.asarray(self._offsets, np.int64), self.max_gap_ns)


# ---- poses -----------------------------------------------------------------------------------------------------

def _frame_stamps(source: FrameSource, which: str) -> np.ndarray:
    if which not in KITTI_POSE_TIMES:
        raise ConfigError(f"fusion.kitti_pose_time must be one of {', '.join(KITTI_POSE_TIMES)}, got {which!r}")
    out = []
    for f in source.lidar_frames():
        t0, t1 = frame_span_ns(f)
        out.append({"start": t0, "middle": (t0 + t1) // 2, "end": t1}[which])
    return np.asarray(out, np.int64)


def load_poses(poses: str | Path | Trajectory | None, odometry: bool, source: FrameSource, cfg: FusionConfig,
               show_progress: bool) -> tuple[Trajectory, str]:
    """The trajectory to colourise with, and where it came from."""
    if isinstance(poses, Trajectory):
        return poses, "given trajectory"
    if odometry:
        from limrsf.fusion.odometry import odometry_trajectory

        return odometry_trajectory(source.lidar_frames, cfg, source.n_lidar_frames, show_progress), "kiss-icp odometry"
    if poses is not None:
        kind = pose_file_kind(poses)
        if kind == "tum":
            return read_tum(poses), f"TUM file {poses}"
        stamps = _frame_stamps(source, cfg.kitti_pose_time)
        traj = read_kitti(poses, stamps)
        return traj, f"KITTI file {poses} (pose at each LiDAR frame's {cfg.kitti_pose_time})"
    gt = source.ground_truth.get("trajectory")
    if gt is not None and Path(gt).is_file():
        return read_tum(gt), "ground truth of the synthetic session"
    raise FusionError("no poses: give --poses (TUM or KITTI file) or --odometry", source.path)


# ---- the whole session -----------------------------------------------------------------------------------------

@dataclass
class ColorizeResult:
    out: Path | None
    points: int  # voxels in the map
    colored_points: int  # voxels with a colour
    counts: FrameCounts
    association: dict
    pose_source: str
    trajectory: Trajectory
    camera_frames: int
    camera_frames_used: int
    warnings: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)

    def summary_lines(self) -> list[str]:
        c = self.counts
        pct = 100.0 * self.colored_points / max(self.points, 1)
        lines = [
            f"{self.out or 'map'}: {self.points} points ({pct:.1f}% coloured) from {c.mapped} of {c.frames} LiDAR "
            f"frames, {c.colored} coloured by {self.camera_frames_used} of {self.camera_frames} camera frames",
            f"  poses: {self.pose_source}; time pairing within {self.association['max_gap_ms']:.0f} ms: "
            f"{self.association['paired']} paired"
            + (f", |offset| <= {self.association['offset_abs_max_ms']:.1f} ms" if "offset_abs_max_ms" in self.association else ""),
            f"  {c.colored_points} point colours sampled, {c.occluded_points} points hidden from the camera; "
            f"{self.timings_s.get('total', 0.0):.1f} s",
        ]
        return lines + [f"  warning: {w}" for w in self.warnings]


def _span(ns: list[int] | np.ndarray) -> str:
    if len(ns) == 0:
        return "none"
    return f"{int(np.min(ns)) / 1e9:.3f}..{int(np.max(ns)) / 1e9:.3f} s"


@dataclass(frozen=True)
class ColorizeInputs:
    """What a colourising run reads: its frames, the camera model, T_camera_lidar (4x4), and the camera.yaml the
    model came from (None when given as a CameraModel), which messages name."""

    source: FrameSource
    cam: CameraModel
    T_camera_lidar: np.ndarray
    camera_file: str | Path | None = None


def colorize_session(session: str | Path | FrameSource, camera: str | Path | CameraModel,
                     extrinsics: str | Path | np.ndarray, poses: str | Path | Trajectory | None = None,
                     odometry: bool = False, out: str | Path | None = None, cfg: Config | None = None,
                     show_progress: bool = True, lidar_topic: str | None = None, camera_topic: str | None = None,
                     occlusion: str = "footprint") -> tuple[ColorizeResult, VoxelMap]:
    """Colourise and accumulate a session folder or ROS bag; write `out` (binary PLY) if given.

    Without `poses` or `odometry`, a synthetic session's ground-truth trajectory is used. The steps: open the
    inputs and check that they fit together, get the poses and check that they meet the camera's frames,
    accumulate the map, check what came out of it, write it.
    """
    cfg = cfg or Config()
    fc = cfg.fusion
    t_start = time.monotonic()
    timings: dict[str, float] = {}
    inputs = open_colorize_inputs(session, camera, extrinsics, lidar_topic, camera_topic)
    check_colorize_inputs(inputs)
    traj, pose_source = load_poses(poses, odometry, inputs.source, fc, show_progress)
    timings["poses"] = time.monotonic() - t_start
    _check_poses_meet_camera(inputs.source, traj, fc)
    t = time.monotonic()
    builder = accumulate(inputs, traj, fc, occlusion, show_progress)
    timings["map"] = time.monotonic() - t
    notes = _check_map(builder, inputs.source, traj, fc)
    t = time.monotonic()
    if out is not None:
        _write_map(builder.map, out, cfg, pose_source, (inputs.source.path, camera, extrinsics, poses),
                   {"poses": pose_source, "occlusion": occlusion, "lidar_topic": lidar_topic, "camera_topic": camera_topic})
        from limrsf.trajectory import write_tum

        # The trajectory used, whatever its source: `limrsf mesh` orients normals towards the sensor with it.
        write_tum(Path(out).with_name("poses.tum"), traj)
    timings["write"] = time.monotonic() - t
    timings["total"] = time.monotonic() - t_start
    _, ok = builder.map.colors()
    res = ColorizeResult(Path(out) if out is not None else None, len(builder.map), int(ok.sum()), builder.counts,
                         builder.association().report(), pose_source, traj, len(inputs.source.camera_mid_ns),
                         len(builder.used_cameras), notes, timings)
    return res, builder.map


def open_colorize_inputs(session: str | Path | FrameSource, camera: str | Path | CameraModel,
                         extrinsics: str | Path | np.ndarray, lidar_topic: str | None,
                         camera_topic: str | None) -> ColorizeInputs:
    """The frame source, camera model and T_camera_lidar of a colourising run (`colorize_session`, `limrsf live`)."""
    source = session if isinstance(session, FrameSource) else open_source(session, lidar_topic, camera_topic)
    cam = camera if isinstance(camera, CameraModel) else read_camera_yaml(camera)
    T_cl = np.asarray(extrinsics, float) if isinstance(extrinsics, np.ndarray) else read_extrinsics_yaml(extrinsics)
    return ColorizeInputs(source, cam, T_cl, None if isinstance(camera, CameraModel) else camera)


def check_colorize_inputs(inputs: ColorizeInputs) -> None:
    """The session has camera frames, and its images are of the calibrated size: a wrong camera.yaml fails here,
    before any work (odometry included)."""
    source = inputs.source
    if len(source.camera_mid_ns) == 0:
        raise FusionError("the session has no camera frames", source.path)
    first = source.camera_image(0)
    check_image_size(inputs.cam, first.shape[1], first.shape[0], source.camera_name(0), inputs.camera_file)


def _camera_times(source: FrameSource, fc: FusionConfig) -> np.ndarray:
    """The camera frames' mid-exposure stamps on the LiDAR's clock (the known offset added), ns."""
    return source.camera_mid_ns + int(round(fc.camera_offset_ms * 1e6))


def _check_poses_meet_camera(source: FrameSource, traj: Trajectory, fc: FusionConfig) -> None:
    gap = fc.max_time_gap_ms * 1e6
    cam_t = _camera_times(source, fc)
    t0, t1 = traj.span_ns
    if not np.any((cam_t >= t0 - gap) & (cam_t <= t1 + gap)):
        raise FusionError(f"no camera frame falls within the poses' time span ({_span([t0, t1])}); camera frames "
                          f"{_span(cam_t)}: different clocks? (fusion.camera_offset_ms)", source.path)


def accumulate(inputs: ColorizeInputs, traj: Trajectory, fc: FusionConfig, occlusion: str = "footprint",
               show_progress: bool = False) -> MapBuilder:
    """Every LiDAR frame of the session through a MapBuilder (deskew, pair, colourise, add to the map)."""
    source = inputs.source
    builder = MapBuilder(inputs.cam, inputs.T_camera_lidar, traj, fc, source.camera_mid_ns, source.camera_image,
                         source.meta, occlusion, source.camera_name)
    with Progress("colorize", source.n_lidar_frames, show_progress) as prog:
        for frame in source.lidar_frames():
            builder.process(frame)
            prog.update()
    return builder


def _check_map(builder: MapBuilder, source: FrameSource, traj: Trajectory, fc: FusionConfig) -> list[str]:
    """FusionError if no frame could be mapped or coloured; else the warnings about frames left out."""
    c = builder.counts
    t0, t1 = traj.span_ns
    if c.frames == 0:
        raise FusionError("no LiDAR frames in the session", source.path)
    if c.empty == c.frames:
        raise FusionError(f"all {c.frames} LiDAR frames are empty (no returns within "
                          f"{fc.min_range_m}-{fc.max_range_m} m)", source.path)
    if c.mapped == 0:
        raise FusionError(f"the poses ({_span([t0, t1])}) cover none of the {c.frames} LiDAR frames "
                          f"({_span(builder.lidar_span)})", source.path)
    if not builder.association().paired.any():
        raise FusionError(f"no LiDAR frame has a camera frame within {fc.max_time_gap_ms:g} ms: LiDAR frames "
                          f"{_span(builder.lidar_span)}, camera frames {_span(_camera_times(source, fc))} (clocks not "
                          "shared? see docs/hardware-sync.md; fusion.camera_offset_ms, fusion.max_time_gap_ms)", source.path)
    if c.colored == 0:
        raise FusionError("no LiDAR frame could be coloured (paired camera frames lie outside the poses)", source.path)
    notes = []
    if c.empty:
        notes.append(f"{c.empty} of {c.frames} LiDAR frames empty (no returns in range), skipped")
    if c.outside_poses:
        notes.append(f"{c.outside_poses} of {c.frames} LiDAR frames outside the poses' time span "
                     f"({_span([t0, t1])}), skipped")
    if c.camera_outside_poses:
        notes.append(f"{c.camera_outside_poses} paired camera frames outside the poses' time span, not used")
    return notes


def _write_map(vmap: VoxelMap, out: str | Path, cfg: Config, pose_source: str, inputs: tuple, parameters: dict) -> None:
    """The map as a binary PLY at `out`, and its provenance beside it (the inputs that are files, the parameters)."""
    fc = cfg.fusion
    vmap.write_ply(out, fc.uncolored_gray, comments=(
        "limrsf colorize: map frame, metres", f"poses: {pose_source}",
        f"fusion {fc.fusion_method}, voxel {fc.voxel_size_m} m",
    ))
    from limrsf.provenance import write_provenance

    files = [x for x in inputs if isinstance(x, (str, Path)) and Path(x).exists()]
    write_provenance(out, cfg, files, stage="colorize", parameters=parameters)

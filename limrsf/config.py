"""The one typed configuration. Defaults are the paper's parameters (Sec. 3.2, 3.4, 4.3) and the rig's sensors.

Load from YAML or TOML with `load_config(path)`; override single values with `"section.key=value"` strings
(the CLI's `--set`). Every stage takes its section; no stage keeps its own copy of these numbers.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from limrsf.errors import LimrsfError


@dataclass(frozen=True)
class LidarConfig:
    """Ouster OS0-32 (paper Table 4.2): 32 beams, 90 degree vertical field of view, 35 m range."""

    columns: int = 1024  # columns per revolution (512, 1024 or 2048)
    rate_hz: int = 10  # revolutions per second (10 or 20)
    max_range_m: float = 35.0
    min_range_m: float = 0.3  # returns closer than this are dropped by the sensor
    udp_profile: str = "RNG19_RFL8_SIG16_NIR16"
    range_noise_m: float = 0.01  # 1-sigma range noise of the simulated sensor
    dropout_probability: float = 0.002  # simulated returns lost at random
    udp_port: int = 7502


@dataclass(frozen=True)
class CameraConfig:
    """FLIR Blackfly S (paper Table 4.2): 1440 x 1080, about 70 degrees horizontal field of view."""

    width: int = 1440
    height: int = 1080
    hfov_deg: float = 70.0
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = (-0.12, 0.09, 0.0004, -0.0003, -0.02)  # simulated lens (Brown-Conrady)
    noise_sigma_dn: float = 2.0  # 1-sigma sensor noise in 8-bit digital numbers
    exposure_us: float = 8000.0
    gain_db: float = 0.0
    host_latency_ms: float = 3.0  # simulated delay from exposure start to host arrival


@dataclass(frozen=True)
class SimConfig:
    """The synthetic ground-truth world (`limrsf sim room`)."""

    room_length_m: float = 12.0
    room_width_m: float = 10.0  # 12 x 10 = 120 m^2, the paper's MEIC lab
    ceiling_height_m: float = 3.0
    small_room_length_m: float = 6.0
    small_room_width_m: float = 5.0
    element_size_m: float = 0.1  # edge of the surface elements coverage is counted on
    duration_s: float = 90.0  # handheld walk
    small_duration_s: float = 6.0
    walk_speed_mps: float = 0.8
    carry_height_m: float = 1.35  # LiDAR height above the floor while walking
    camera_rate_hz: float = 1.0  # rendered camera frames per second (the real camera runs at 30)
    small_camera_rate_hz: float = 0.5
    calib_views: int = 24  # board views rendered per board type
    small_calib_views: int = 6
    calib_hold_frames: int = 10  # LiDAR frames per calibration view (the board held still for a second)
    calib_supersample: int = 4  # anti-aliasing of board edges in calibration images
    camera_mount_xyz_m: tuple[float, ...] = (0.045, -0.01, 0.065)  # camera centre in the LiDAR frame
    camera_mount_rpy_deg: tuple[float, ...] = (0.8, -0.6, 1.1)  # mount error on top of the nominal axis change
    charuco_board: str = "charuco:11x8:0.06:0.045:DICT_5X5_100"
    chessboard_board: str = "chessboard:9x6:0.08"
    blind_min_returns_per_m2: float = 2000.0  # a surface element with fewer returns (whole session) is blind
    start_time_ns: int = 1_767_225_637_000_000_000  # 2026-01-01T00:00:00 UTC as TAI ns (PTP time base)


@dataclass(frozen=True)
class ExtrinsicsConfig:
    """LiDAR-camera extrinsic calibration by PnP (limrsf.calib.extrinsics)."""

    ransac_threshold_px: float = 8.0  # RANSAC PnP inlier distance; board-rectangle corners are good to ~1 cm
    ransac_confidence: float = 0.999
    ransac_iterations: int = 2000
    robust_loss: str = "soft_l1"  # scipy least_squares loss of the refinement
    robust_scale: float = 2.0  # residuals beyond this many sigmas are down-weighted
    outlier_sigmas: float = 4.0  # residuals beyond this many sigmas are left out of the covariance
    min_sigma_px: float = 0.05  # floor of the estimated pixel noise
    min_sigma_m: float = 0.002  # floor of the estimated LiDAR range noise
    plane_refinement: bool = True  # refine jointly with point-to-plane residuals of the board returns
    min_views: int = 3
    view_outlier_deg: float = 3.0  # a board view whose own rough extrinsic is further off the consensus is dropped
    view_outlier_m: float = 0.10
    readmit_tolerance_m: float = 0.03  # ... but readmitted when 90 % of its returns are this close to its plane
    min_spread_ratio: float = 0.02  # second / first singular value of the 3D points: below this, collinear
    min_image_spread_px: float = 10.0
    max_sigma_rotation_deg: float = 2.0  # a worse 1-sigma rotation means ill-conditioned data
    max_sigma_translation_m: float = 0.2
    hold_window_s: float = 1.0  # LiDAR frames this close to a board image are searched for the held board
    hold_plane_tol_m: float = 0.01  # ... and pooled when their board plane is this close to the nearest frame's
    hold_angle_tol_deg: float = 2.0  # ... and this parallel to it (a still board; loose, so that noise never decides)


@dataclass(frozen=True)
class MeshConfig:
    """Stage 2 of the paper (Sec. 3.2, 4.3): Eq. 1-2 outlier removal, Eq. 3 normals, Eq. 4 Poisson, Eq. 5-6, Eq. 7."""

    outlier_k: int = 20
    outlier_std_ratio: float = 2.0
    normal_radius_m: float = 0.5
    poisson_depth: int = 13
    density_threshold: float = 0.3  # blind vertex when density < this x mean density (Eq. 6)
    full_vertices: int = 150_000  # size of the paper's full mesh
    target_vertices: int = 10_000  # simplified mesh for the headset (Eq. 7)


@dataclass(frozen=True)
class EvalConfig:
    """Blind-spot evaluation (Sec. 3.4, Eq. 11-15). The paper does not state r of Eq. 11; 0.1 m is ours."""

    density_radius_m: float = 0.1
    percentile: float = 60.0
    mapping_radius_m: float = 0.5


@dataclass(frozen=True)
class ServeConfig:
    """ROS-TCP-Endpoint-compatible mesh server for the headset (Sec. 3.3.1)."""

    host: str = "127.0.0.1"
    port: int = 10000
    protocol: str = "ros1"
    topic: str = "/limrsf/mesh"


@dataclass(frozen=True)
class CalibConfig:
    """Camera intrinsics (`limrsf calib intrinsics`): board detection, robust fitting, mrcal, report images."""

    # Detection
    chessboard_detector: str = "classic"  # "classic" (findChessboardCorners + cornerSubPix) or "sb" (findChessboardCornersSB)
    subpix_window_px: int = 11  # largest cornerSubPix half-window; smaller where the squares are small
    subpix_window_fraction: float = 0.4  # half-window at most this fraction of the nearest-corner distance
    subpix_max_iterations: int = 50
    subpix_epsilon_px: float = 1e-4
    charuco_min_markers: int = 2  # adjacent markers needed to interpolate a ChArUco corner (OpenCV's default)
    charuco_legacy_pattern: bool = False  # OpenCV < 4.6 ChArUco layout (old boards with an even row count)
    min_corners_per_view: int = 8  # a view with fewer detected corners is not used
    min_views: int = 5  # fewer usable views is an error
    workers: int = 0  # detection threads; 0: one per core
    # Robust fitting (both backends): reject, refit, until nothing changes
    outlier_sigma_multiple: float = 4.0  # corner rejected when |residual| > this x robust sigma (1.4826 MAD per axis)
    view_rms_sigma_multiple: float = 3.0  # view rejected when its inlier RMS > this x robust sigma
    max_view_outlier_fraction: float = 0.3  # view rejected when more of its corners than this are outliers
    max_iterations: int = 6  # fits of the reject-and-refit loop
    # mrcal backend
    mrcal_lensmodel: str = "LENSMODEL_OPENCV8"
    mrcal_splined_lensmodel: str = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100"
    mrcal_python: str = "/usr/bin/python3"  # the interpreter with Debian's python3-mrcal
    mrcal_timeout_s: float = 900.0
    # Report images and maps
    coverage_cols: int = 8  # corner-coverage grid over the image
    coverage_rows: int = 6
    residual_arrow_px: float = 20.0  # drawn length of the 95th-percentile residual in the residual image


@dataclass(frozen=True)
class FusionConfig:
    """Stage 1 (Sec. 3.1): colourise LiDAR frames from the camera and accumulate them into a voxel map with poses."""

    voxel_size_m: float = 0.05  # map resolution: one point per voxel and surface side
    separate_sides: bool = True  # the two faces of a thin wall (opposite normals) keep separate points
    min_range_m: float = 0.5  # LiDAR returns nearer than this (the operator holding the rig) are dropped
    max_range_m: float = 35.0
    min_depth_m: float = 0.1  # points nearer the camera than this along its axis are not projected
    image_border_px: float = 1.0  # points projecting this close to the image edge are not coloured
    zbuffer_cell_px: int = 4  # z-buffer resolution: cells of this many pixels square
    footprint_beams: float = 1.6  # z-buffer splat height in beam spacings (half of it above and below a point)
    footprint_columns: float = 2.0  # splat width in column spacings (an edge lies up to one column past a return)
    beam_spacing_deg: float = 0.0  # LiDAR beam spacing for the footprint; 0: from the metadata or the cloud's rows
    column_spacing_deg: float = 0.0  # LiDAR column spacing; 0: 360 / columns
    depth_tolerance_m: float = 0.05  # a point is visible if its depth <= nearest depth in its cell * (1 + ratio) + this
    depth_tolerance_ratio: float = 0.03
    fusion_method: str = "inverse_variance"  # inverse_variance, best_view or mean
    reference_range_m: float = 1.0  # range at which one head-on view has weight 1 (inverse-variance and best view)
    max_incidence_deg: float = 80.0  # views more grazing than this (camera ray to surface normal) are not used
    max_time_gap_ms: float = 50.0  # camera mid-exposure to LiDAR frame reference time, for pairing them
    camera_offset_ms: float = 0.0  # known constant camera clock offset, added to camera stamps before pairing
    kitti_pose_time: str = "end"  # KITTI pose files (no stamps): pose of each LiDAR frame's start, middle or end
    uncolored_gray: int = 128  # grey level written for voxels no camera frame coloured (view_count 0)
    merge_rows: int = 1_000_000  # pending observations merged into the voxel map in batches of this size
    kiss_voxel_size_m: float = 0.0  # kiss-icp voxel; 0: kiss-icp's own default (max range / 100)
    kiss_max_range_m: float = 35.0
    kiss_min_range_m: float = 0.5
    kiss_deskew: bool = True
    kiss_refine_passes: int = 2  # extra kiss-icp passes over frames deskewed with the previous pass's trajectory
    kiss_max_points_per_voxel: int = 20
    kiss_threads: int = 0  # 0: all cores


@dataclass(frozen=True)
class Config:
    lidar: LidarConfig = field(default_factory=LidarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    extrinsics: ExtrinsicsConfig = field(default_factory=ExtrinsicsConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    serve: ServeConfig = field(default_factory=ServeConfig)
    calib: CalibConfig = field(default_factory=CalibConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Convert a loaded or command-line value to the field's declared type."""
    origin = typing.get_origin(tp)
    try:
        if origin is tuple:
            if isinstance(value, str):
                value = [v for v in value.replace("[", "").replace("]", "").replace(",", " ").split()]
            return tuple(float(v) for v in value)
        if tp is bool:
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if tp is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return int(value)
        if tp is float:
            return float(value)
        if tp is str:
            return str(value)
    except (TypeError, ValueError):
        raise LimrsfError(f"{where}: cannot read {value!r} as {getattr(tp, '__name__', tp)}") from None
    raise TypeError(f"unsupported config type {tp}")


def _section_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def apply_overrides(cfg: Config, values: dict[str, dict[str, Any]], source: str) -> Config:
    """Return `cfg` with `values[section][key]` replaced; unknown names raise LimrsfError citing `source`."""
    sections = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    for sec_name, sec_values in values.items():
        if sec_name not in sections:
            raise LimrsfError(f"{source}: unknown config section '{sec_name}' (known: {', '.join(sections)})")
        if not isinstance(sec_values, dict):
            raise LimrsfError(f"{source}: section '{sec_name}' must be a mapping of keys to values")
        sec = sections[sec_name]
        types = _section_types(type(sec))
        changes = {}
        for key, val in sec_values.items():
            if key not in types:
                raise LimrsfError(f"{source}: unknown key '{sec_name}.{key}'")
            changes[key] = _coerce(val, types[key], f"{source}: {sec_name}.{key}")
        sections[sec_name] = dataclasses.replace(sec, **changes)
    return Config(**sections)


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the YAML/TOML file at `path` (if any), then `section.key=value` overrides."""
    cfg = Config()
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise LimrsfError("no such config file", p)
        text = p.read_text(encoding="utf-8")
        try:
            data = tomllib.loads(text) if p.suffix.lower() == ".toml" else yaml.safe_load(text)
        except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
            raise LimrsfError(f"not valid {'TOML' if p.suffix.lower() == '.toml' else 'YAML'}: {str(exc).splitlines()[0]}", p) from None
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise LimrsfError("config file must hold a mapping of sections", p)
        cfg = apply_overrides(cfg, data, str(p))
    for item in overrides or []:
        name, sep, val = item.partition("=")
        sec, dot, key = name.strip().partition(".")
        if not sep or not dot:
            raise LimrsfError(f"--set {item!r}: expected section.key=value")
        cfg = apply_overrides(cfg, {sec: {key: val.strip()}}, f"--set {name.strip()}")
    return cfg


def config_to_dict(cfg: Config) -> dict[str, dict[str, Any]]:
    """Plain nested dict (tuples as lists), for printing and writing."""
    out: dict[str, dict[str, Any]] = {}
    for f in dataclasses.fields(cfg):
        sec = dataclasses.asdict(getattr(cfg, f.name))
        out[f.name] = {k: list(v) if isinstance(v, tuple) else v for k, v in sec.items()}
    return out


def format_config(cfg: Config) -> str:
    """The effective configuration as TOML text (loadable again with --config)."""
    lines: list[str] = []
    for sec, values in config_to_dict(cfg).items():
        lines.append(f"[{sec}]")
        for k, v in values.items():
            if isinstance(v, str):
                lines.append(f'{k} = "{v}"')
            elif isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            elif isinstance(v, list):
                lines.append(f"{k} = [{', '.join(repr(x) for x in v)}]")
            else:
                lines.append(f"{k} = {v!r}")
        lines.append("")
    return "\n".join(lines)

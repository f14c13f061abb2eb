"""The one typed configuration. Defaults are the paper's parameters (Sec. 3.2, 3.4, 4.3) and the rig's sensors.

Load from YAML or TOML with `load_config(path)`; override single values with `"section.key=value"` strings
(the CLI's `--set`). Every stage takes its section; no stage keeps its own copy of these numbers.

Every value is checked when its section is made, from a file, `--set` or Python (`FusionConfig(...)`): the
annotations say what a key may hold (`Literal` values, `Annotated[float, Range(...)]`), a section's `_rules`
what its keys must satisfy together; a bad value is a one-line ConfigError naming the key, the value and what
is allowed. Lists of values owned by a stage or a driver (Ouster profiles and modes, distortion models) are
imported from there; those owned here (fusion methods, KITTI pose times) are imported by the stages.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import numbers
import re
import tomllib
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml

from limrsf.camera import DISTORTION_SIZES
from limrsf.drivers.ouster_meta import LIDAR_MODES, PROFILES
from limrsf.errors import ConfigError, LimrsfError

PROVENANCE_SECTION = "provenance"  # skipped by load_config: a provenance file loads as the config that made its output


# ---- what a key may hold ----------------------------------------------------------------------------------------
# A check takes a value and returns None, or what is wrong with it ("must be > 0").

@dataclass(frozen=True)
class Range:
    """lo <= value <= hi; an end may be open (strict) or absent. For a list of numbers, every one of them."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def holds(self, v: float) -> bool:
        return ((self.lo is None or (v > self.lo if self.lo_open else v >= self.lo))
                and (self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)))

    def __call__(self, value: Any) -> str | None:
        if isinstance(value, tuple):
            return None if all(map(self.holds, value)) else f"must be {self} (each value)"
        return None if self.holds(value) else f"must be {self}"

    def __str__(self) -> str:
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"


@dataclass(frozen=True)
class OneOf:
    """One of a fixed set of values (a list owned by another module; the config's own are `Literal` types)."""

    values: tuple[Any, ...]

    def __call__(self, value: Any) -> str | None:
        return None if value in self.values else f"must be one of {', '.join(map(str, self.values))}"


@dataclass(frozen=True)
class Matches:
    """A string of a given form: `pattern` (a regular expression for the whole string), described by `what`."""

    pattern: str
    what: str

    def __call__(self, value: str) -> str | None:
        return None if re.fullmatch(self.pattern, value) else f"must be {self.what}"


@dataclass(frozen=True)
class Length:
    """A list of exactly `n` numbers."""

    n: int

    def __call__(self, value: tuple) -> str | None:
        return None if len(value) == self.n else f"must hold {self.n} numbers, not {len(value)}"


@dataclass(frozen=True)
class Board:
    """A board SPEC (limrsf.boards.parse_board) of the given kind."""

    kind: str

    def __call__(self, value: str) -> str | None:
        from limrsf.boards import parse_board  # imports OpenCV (the ArUco dictionaries): only when checking

        try:
            spec = parse_board(value)
        except LimrsfError as exc:
            return exc.message.removeprefix(f"board spec {value!r}: ")
        return None if spec.kind == self.kind else f"must be a {self.kind} board SPEC"


@dataclass(frozen=True)
class Rule:
    """A check between keys of one section: `check(section)` returns None or what is wrong."""

    keys: tuple[str, ...]
    check: Callable[[Any], str | None]


def _below(low: str, high: str) -> Rule:
    return Rule((low, high), lambda s: None if getattr(s, low) < getattr(s, high) else f"{low} must be below {high}")


Positive = Annotated[float, Range(0.0, lo_open=True)]
NonNegative = Annotated[float, Range(0.0)]
Fraction = Annotated[float, Range(0.0, 1.0, lo_open=True)]  # (0, 1]
Probability = Annotated[float, Range(0.0, 1.0)]
Percent = Annotated[float, Range(0.0, 100.0)]
Count = Annotated[int, Range(1)]
NonNegativeInt = Annotated[int, Range(0)]  # 0 usually means "automatic"
Port = Annotated[int, Range(1, 65535)]
Xyz = Annotated[tuple[float, ...], Length(3)]

FusionMethod = Literal["inverse_variance", "best_view", "mean"]  # limrsf.fusion.colorize explains them
KittiPoseTime = Literal["start", "middle", "end"]  # which instant of a LiDAR frame a KITTI pose is for
ServeProtocol = Literal["ros1", "ros2"]  # ROS-TCP-Endpoint message serialisation
ChessboardDetector = Literal["classic", "sb"]
RobustLoss = Literal["linear", "soft_l1", "huber", "cauchy", "arctan"]  # scipy.optimize.least_squares
WalkShape = Literal["open", "closed"]  # closed: the simulated walk ends as it starts (limrsf.datasets.handheld)
FUSION_METHODS: tuple[str, ...] = typing.get_args(FusionMethod)
KITTI_POSE_TIMES: tuple[str, ...] = typing.get_args(KittiPoseTime)
SERVE_PROTOCOLS: tuple[str, ...] = typing.get_args(ServeProtocol)

# mrcal 2.2's lens models (mrcal.supported_lensmodels()), the configurable ones with their parameters.
_SPLINED = r"LENSMODEL_SPLINED_STEREOGRAPHIC_order=\d+_Nx=\d+_Ny=\d+_fov_x_deg=\d+"
MrcalLensmodel = Annotated[str, Matches(
    r"LENSMODEL_(PINHOLE|STEREOGRAPHIC|LONLAT|LATLON|OPENCV(4|5|8|12)|CAHVOR|CAHVORE_linearity=[0-9.]+)|" + _SPLINED,
    "an mrcal lens model (LENSMODEL_OPENCV8, LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100, ...)")]
MrcalSplinedLensmodel = Annotated[str, Matches(
    _SPLINED, "LENSMODEL_SPLINED_STEREOGRAPHIC_order=N_Nx=N_Ny=N_fov_x_deg=N")]
RosName = Annotated[str, Matches(r"[/~]?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*",
                                 "a ROS name such as /limrsf/mesh")]


class _Section:
    """Base of the config sections: checks every value when a section is made (the dataclass __post_init__)."""

    _rules: typing.ClassVar[tuple[Rule, ...]] = ()  # checks between keys; a ClassVar, not a field

    def __post_init__(self) -> None:
        for name, (tp, checks) in _field_specs(type(self)).items():
            value = getattr(self, name)
            problem = _type_problem(value, tp) or next(filter(None, (check(value) for check in checks)), None)
            if problem:
                raise InvalidValue(self, (name,), problem)
        for rule in self._rules:
            problem = rule.check(self)
            if problem:
                raise InvalidValue(self, rule.keys, problem)


class InvalidValue(ConfigError):
    """A value (or values) that a section's checks refuse; `keys` are the section's fields it is about."""

    def __init__(self, section: _Section, keys: tuple[str, ...], problem: str) -> None:
        name = _section_names().get(type(section), type(section).__name__)
        values = ", ".join(f"{name}.{k} = {getattr(section, k)!r}" for k in keys)
        super().__init__(f"{values}: {problem}")
        self.keys = keys


@functools.cache
def _field_specs(cls: type) -> dict[str, tuple[Any, tuple[Callable[[Any], str | None], ...]]]:
    """Per field of a section: its plain type and its checks, read from the annotations."""
    hints = typing.get_type_hints(cls, include_extras=True)
    out = {}
    for f in dataclasses.fields(cls):
        tp, checks = hints[f.name], ()
        if typing.get_origin(tp) is Annotated:
            tp, checks = tp.__origin__, tp.__metadata__
        if typing.get_origin(tp) is Literal:
            tp, checks = str, (OneOf(typing.get_args(tp)), *checks)
        out[f.name] = (tp, checks)
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _type_problem(value: Any, tp: Any) -> str | None:
    """None if `value` is of the field's type (a finite number for float), else what it must be."""
    if tp is bool:
        return None if isinstance(value, bool) else "must be true or false"
    if tp is int:
        return None if isinstance(value, numbers.Integral) and not isinstance(value, bool) else "must be an integer"
    if tp is float:
        return None if _is_number(value) else "must be a finite number"
    if tp is str:
        return None if isinstance(value, str) else "must be a string"
    if typing.get_origin(tp) is tuple:
        return None if isinstance(value, tuple) and all(map(_is_number, value)) else "must be a list of finite numbers"
    raise TypeError(f"unsupported config type {tp}")


@dataclass(frozen=True)
class LidarConfig(_Section):
    """Ouster OS0-32 (paper Table 4.2): 32 beams, 90 degree vertical field of view, 35 m range."""

    columns: Count = 1024  # columns per revolution (512, 1024 or 2048)
    rate_hz: Count = 10  # revolutions per second (10 or 20)
    max_range_m: Positive = 35.0
    min_range_m: NonNegative = 0.3  # returns closer than this are dropped by the sensor
    udp_profile: Annotated[str, OneOf(PROFILES)] = "RNG19_RFL8_SIG16_NIR16"
    range_noise_m: NonNegative = 0.01  # 1-sigma range noise of the simulated sensor
    dropout_probability: Probability = 0.002  # simulated returns lost at random
    udp_port: Port = 7502

    _rules = (
        Rule(("columns", "rate_hz"), lambda s: None if f"{s.columns}x{s.rate_hz}" in LIDAR_MODES else
             f"not an Ouster lidar mode ({', '.join(LIDAR_MODES)})"),
        _below("min_range_m", "max_range_m"),
    )


@dataclass(frozen=True)
class CameraConfig(_Section):
    """FLIR Blackfly S (paper Table 4.2): 1440 x 1080, about 70 degrees horizontal field of view."""

    width: Count = 1440
    height: Count = 1080
    hfov_deg: Annotated[float, Range(0.0, 180.0, lo_open=True, hi_open=True)] = 70.0
    distortion_model: Annotated[str, OneOf(tuple(DISTORTION_SIZES))] = "plumb_bob"
    distortion: tuple[float, ...] = (-0.12, 0.09, 0.0004, -0.0003, -0.02)  # simulated lens (Brown-Conrady)
    noise_sigma_dn: NonNegative = 2.0  # 1-sigma sensor noise in 8-bit digital numbers
    exposure_us: Positive = 8000.0
    gain_db: float = 0.0
    host_latency_ms: NonNegative = 3.0  # simulated delay from exposure start to host arrival

    _rules = (
        Rule(("distortion_model", "distortion"), lambda s: None if len(s.distortion) == DISTORTION_SIZES[s.distortion_model]
             else f"{s.distortion_model} takes {DISTORTION_SIZES[s.distortion_model]} coefficients"),
    )


@dataclass(frozen=True)
class SimConfig(_Section):
    """The synthetic ground-truth world (`limrsf sim room`)."""

    room_length_m: Positive = 12.0
    room_width_m: Positive = 10.0  # 12 x 10 = 120 m^2, the paper's MEIC lab
    ceiling_height_m: Positive = 3.0
    small_room_length_m: Positive = 6.0
    small_room_width_m: Positive = 5.0
    element_size_m: Positive = 0.1  # edge of the surface elements coverage is counted on
    duration_s: Positive = 90.0  # handheld walk
    small_duration_s: Positive = 6.0
    walk_speed_mps: Positive = 0.8
    walk_shape: WalkShape = "open"  # closed: whole laps, continuous through the seam, to replay lap after lap
    carry_height_m: Positive = 1.35  # LiDAR height above the floor while walking
    camera_rate_hz: Positive = 1.0  # rendered camera frames per second (the real camera runs at 30)
    small_camera_rate_hz: Positive = 0.5
    calib_views: Count = 24  # board views rendered per board type
    small_calib_views: Count = 6
    calib_hold_frames: Count = 10  # LiDAR frames per calibration view (the board held still for a second)
    calib_supersample: Count = 4  # anti-aliasing of board edges in calibration images
    camera_mount_xyz_m: Xyz = (0.045, -0.01, 0.065)  # camera centre in the LiDAR frame
    camera_mount_rpy_deg: Annotated[Xyz, Range(-180.0, 180.0)] = (0.8, -0.6, 1.1)  # mount error on top of the nominal axis change
    charuco_board: Annotated[str, Board("charuco")] = "charuco:11x8:0.06:0.045:DICT_5X5_100"
    chessboard_board: Annotated[str, Board("chessboard")] = "chessboard:9x6:0.08"
    blind_min_returns_per_m2: NonNegative = 2000.0  # a surface element with fewer returns (whole session) is blind
    start_time_ns: NonNegativeInt = 1_767_225_637_000_000_000  # 2026-01-01T00:00:00 UTC as TAI ns (PTP time base)

    _rules = (_below("carry_height_m", "ceiling_height_m"),)


@dataclass(frozen=True)
class ExtrinsicsConfig(_Section):
    """LiDAR-camera extrinsic calibration by PnP (limrsf.calib.extrinsics)."""

    ransac_threshold_px: Positive = 8.0  # RANSAC PnP inlier distance; board-rectangle corners are good to ~1 cm
    ransac_confidence: Annotated[float, Range(0.0, 1.0, lo_open=True, hi_open=True)] = 0.999  # OpenCV asserts 0 < c < 1
    ransac_iterations: Count = 2000
    robust_loss: RobustLoss = "soft_l1"  # scipy least_squares loss of the refinement
    robust_scale: Positive = 2.0  # residuals beyond this many sigmas are down-weighted
    outlier_sigmas: Positive = 4.0  # residuals beyond this many sigmas are left out of the covariance
    min_sigma_px: Positive = 0.05  # floor of the estimated pixel noise
    min_sigma_m: Positive = 0.002  # floor of the estimated LiDAR range noise
    plane_refinement: bool = True  # refine jointly with point-to-plane residuals of the board returns
    use_edges: bool = True  # ... and with where each LiDAR ring leaves the board against its outline (calib.board_edges)
    min_views: Count = 3
    view_outlier_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 3.0  # a board view whose own rough extrinsic is further off the consensus is dropped
    view_outlier_m: Positive = 0.10
    readmit_tolerance_m: NonNegative = 0.03  # ... but readmitted when 90 % of its returns are this close to its plane
    min_spread_ratio: Fraction = 0.02  # second / first singular value of the 3D points: below this, collinear
    min_image_spread_px: NonNegative = 10.0
    max_sigma_rotation_deg: Annotated[float, Range(0.0, 180.0, lo_open=True)] = 2.0  # a worse 1-sigma rotation means ill-conditioned data
    max_sigma_translation_m: Positive = 0.2
    hold_window_s: NonNegative = 1.0  # LiDAR frames this close to a board image are searched for the held board
    hold_plane_tol_m: NonNegative = 0.01  # ... and pooled when their board plane is this close to the nearest frame's
    hold_angle_tol_deg: Annotated[float, Range(0.0, 90.0)] = 2.0  # ... and this parallel to it (a still board; loose, so that noise never decides)


DensityReading = Literal["literal", "minmax"]  # how Eq. 6 reads Open3D's densities (limrsf.mesh.blindspots)
DENSITY_READINGS: tuple[str, ...] = typing.get_args(DensityReading)
BLIND_SPOT_RULES = ("density", "support", "holes", "sampling", "views")  # limrsf.mesh.blindspots explains them
_RULE = "(" + "|".join(BLIND_SPOT_RULES) + ")"
BlindSpotRules = Annotated[str, Matches(f"{_RULE}(,{_RULE})*", f"a comma-separated list of {', '.join(BLIND_SPOT_RULES)}")]


@dataclass(frozen=True)
class MeshConfig(_Section):
    """Stage 2 of the paper (Sec. 3.2, 4.3): Eq. 1-2 outlier removal, Eq. 3 normals, Eq. 4 Poisson, Eq. 5-6, Eq. 7.

    `limrsf mesh --paper` uses the paper's keys; fast mode (the default) uses the `fast_` keys in their place.
    Both compute every blind-spot rule; `blind` is the density rule in paper mode and `rules` in fast mode.
    """

    # The paper (--paper)
    outlier_k: NonNegativeInt = 20  # statistical outlier removal's neighbours (Eq. 1-2); 0: none
    outlier_std_ratio: Positive = 2.0
    normal_radius_m: Positive = 0.5
    normal_max_nn: Count = 30  # neighbours at most within the radius (Open3D's hybrid search; the paper gives the radius)
    poisson_depth: Count = 13
    density_threshold: Fraction = 0.3  # blind vertex when density < this x mean density (Eq. 6)
    density_reading: DensityReading = "minmax"
    full_vertices: Count = 150_000  # size of the paper's full mesh: paper mode decimates to it first
    target_vertices: Count = 10_000  # simplified mesh for the headset (Eq. 7)
    vertex_tolerance: Fraction = 0.02  # the simplified mesh's vertex count is aimed within this share of the target
    poisson_scale: Annotated[float, Range(1.0)] = 1.1  # reconstruction cube / the samples' bounding cube (Open3D's)
    # PoissonRecon's threads (0: all cores). 1: the same mesh on every run, and none of the random crashes its
    # threads have (Open3D#6828; one killed a clean-clone test run here), at 1.2-1.3x the time at depth 8 on 2 cores
    poisson_threads: NonNegativeInt = 1
    max_memory_gb: NonNegative = 0.0  # Poisson refused when its estimated peak is larger; 0: the memory available
    # Fast mode (the default)
    fast_voxel_size_m: Positive = 0.05  # voxel filter: 5 x the OS0-32's 1 cm range noise, about Poisson's finest cell
    fast_normal_radius_m: Positive = 0.15  # three voxels
    fast_cell_m: Positive = 0.06  # Poisson's finest cell at most this; the depth follows from the cloud's extent
    fast_min_depth: Count = 6
    fast_max_depth: Count = 11
    prune_distance_m: Positive = 0.5  # Poisson surface farther than this from every input point is removed
    rules: BlindSpotRules = "support,sampling,holes"  # the union that scored best on the tuning sessions
    # Blind-spot rules (both modes)
    support_tolerance_m: Positive = 0.05  # support: surface farther than this from every input point
    hole_rim_m: NonNegative = 0.4  # holes: vertices this close to a boundary loop
    hole_min_perimeter_m: NonNegative = 0.0  # ... of at least this perimeter
    sampling_cell_m: Positive = 0.05  # sampling, views: sums over 3 x 3 x 3 cells of this size around a vertex
    min_returns_per_m2: NonNegative = 2000.0  # sampling: fewer LiDAR returns per m^2 of surface is blind (as sim.blind_min_returns_per_m2)
    min_view_count: NonNegative = 1.0  # views: points near the vertex coloured by fewer camera frames (mean)
    blind_grow_m: NonNegative = 0.2  # the highlight grown by this margin around every blind vertex (fast mode)
    blind_share: Fraction = 0.25  # a simplified vertex is blind when this share of the surface it replaces is
    # The hologram's look (paper Sec. 4.3), in the GLB and in what `limrsf serve` sends
    glb_alpha: Fraction = 0.7  # opacity of the mesh ("rendered with transparent texture")
    glb_blind_alpha: Fraction = 0.5  # opacity of the red blind spots ("slightly more transparent")

    _rules = (
        Rule(("fast_min_depth", "fast_max_depth"), lambda s: None if s.fast_min_depth <= s.fast_max_depth
             else "fast_min_depth must not exceed fast_max_depth"),
    )


@dataclass(frozen=True)
class EvalConfig(_Section):
    """Blind-spot evaluation (Sec. 3.4, Eq. 11-15). The paper does not state r of Eq. 11; 0.1 m is ours."""

    density_radius_m: Positive = 0.1
    percentile: Percent = 60.0
    mapping_radius_m: Positive = 0.5


QueuePolicy = Literal["latest", "all"]  # a slow client gets only the newest mesh, or every mesh in order (bounded)
QUEUE_POLICIES: tuple[str, ...] = typing.get_args(QueuePolicy)


@dataclass(frozen=True)
class ServeConfig(_Section):
    """ROS-TCP-Endpoint-compatible mesh server for the headset (Sec. 3.3.1) and its WebXR viewer (limrsf.mr_client)."""

    host: str = "127.0.0.1"  # loopback unless told otherwise; all interfaces (0.0.0.0, ::) is warned about
    port: Annotated[int, Range(0, 65535)] = 10000  # ROS-TCP-Connector's default; 0: any free port (printed)
    protocol: ServeProtocol = "ros1"  # as the Unity app's Robotics > ROS Settings (ROS2 = CDR)
    topic: RosName = "/limrsf/mesh"  # limrsf_msgs/ColoredMesh; visualization_msgs/Marker on <topic>_marker
    frame_id: str = "map"  # header frame of the published mesh (the map frame the mesh was built in)
    web_port: Annotated[int, Range(0, 65535)] = 0  # WebXR viewer (HTTP + WebSocket); 0: no viewer
    web_token: str = ""  # shared secret the viewer's URL must carry (?token=...); empty: none
    web_certfile: str = ""  # PEM certificate (and key below) to serve the viewer over HTTPS, as headsets need
    web_keyfile: str = ""
    watch_interval_s: Positive = 0.5  # --watch: how often the mesh file is checked for a change
    max_frame_mib: Positive = 64.0  # a client frame declaring more is refused before it is read
    max_clients: Count = 64  # connections beyond this are closed at once
    queue_policy: QueuePolicy = "latest"
    max_pending_mib: Positive = 256.0  # per client under queue_policy "all": beyond it the client is dropped
    idle_timeout_s: NonNegative = 30.0  # a client silent this long is dropped (Unity keeps alive every 1 s); 0: never
    resubscribe_window_s: NonNegative = 300.0  # a host reconnecting this soon keeps its subscriptions

    _rules = (
        Rule(("web_certfile", "web_keyfile"), lambda s: None if bool(s.web_certfile) == bool(s.web_keyfile)
             else "give both or neither"),
    )


@dataclass(frozen=True)
class RecordConfig(_Section):
    """Recording a session from the live rig (`limrsf record`): what the command line leaves to the config."""

    lidar_timeout_s: Positive = 2.0  # no LiDAR packet for this long: the sensor is gone and the recording stops
    camera_timeout_s: Positive = 3.0  # no camera frame for this long: the camera is gone
    pixel_format: str = "BayerRG8"  # GenICam name (the Blackfly S's raw Bayer); V4L2 cameras take a fourcc
    trigger: str = "free"  # free (free-running), software, or a hardware line such as Line0


@dataclass(frozen=True)
class CalibConfig(_Section):
    """Camera intrinsics (`limrsf calib intrinsics`): board detection, robust fitting, mrcal, report images."""

    # Detection
    chessboard_detector: ChessboardDetector = "classic"  # "classic" (findChessboardCorners + cornerSubPix) or "sb" (findChessboardCornersSB)
    subpix_window_px: Count = 11  # largest cornerSubPix half-window; smaller where the squares are small
    subpix_window_fraction: Fraction = 0.4  # half-window at most this fraction of the nearest-corner distance
    subpix_max_iterations: Count = 50
    subpix_epsilon_px: Positive = 1e-4
    charuco_min_markers: Annotated[int, Range(0, 2)] = 2  # adjacent markers needed to interpolate a ChArUco corner (OpenCV's default; a corner has 2)
    charuco_legacy_pattern: bool = False  # OpenCV < 4.6 ChArUco layout (old boards with an even row count)
    min_corners_per_view: Count = 8  # a view with fewer detected corners is not used
    min_views: Count = 5  # fewer usable views is an error
    workers: NonNegativeInt = 0  # detection threads; 0: one per core
    # Robust fitting (both backends): reject, refit, until nothing changes
    outlier_sigma_multiple: Positive = 4.0  # corner rejected when |residual| > this x robust sigma (1.4826 MAD per axis)
    view_rms_sigma_multiple: Positive = 3.0  # view rejected when its inlier RMS > this x robust sigma
    max_view_outlier_fraction: Fraction = 0.3  # view rejected when more of its corners than this are outliers
    max_iterations: Count = 6  # fits of the reject-and-refit loop
    # mrcal backend
    mrcal_lensmodel: MrcalLensmodel = "LENSMODEL_OPENCV8"
    mrcal_splined_lensmodel: MrcalSplinedLensmodel = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100"
    mrcal_python: str = "/usr/bin/python3"  # the interpreter with Debian's python3-mrcal
    mrcal_timeout_s: Positive = 900.0
    # Report images and maps
    coverage_cols: Count = 8  # corner-coverage grid over the image
    coverage_rows: Count = 6
    residual_arrow_px: Positive = 20.0  # drawn length of the 95th-percentile residual in the residual image


@dataclass(frozen=True)
class FusionConfig(_Section):
    """Stage 1 (Sec. 3.1): colourise LiDAR frames from the camera and accumulate them into a voxel map with poses."""

    voxel_size_m: Positive = 0.05  # map resolution: one point per voxel and surface side
    separate_sides: bool = True  # the two faces of a thin wall (opposite normals) keep separate points
    min_range_m: NonNegative = 0.5  # LiDAR returns nearer than this (the operator holding the rig) are dropped
    max_range_m: Positive = 35.0
    min_depth_m: Positive = 0.1  # points nearer the camera than this along its axis are not projected
    image_border_px: NonNegative = 1.0  # points projecting this close to the image edge are not coloured
    zbuffer_cell_px: Count = 4  # z-buffer resolution: cells of this many pixels square
    footprint_beams: NonNegative = 1.6  # z-buffer splat height in beam spacings (half of it above and below a point)
    footprint_columns: NonNegative = 2.0  # splat width in column spacings (an edge lies up to one column past a return)
    beam_spacing_deg: Annotated[float, Range(0.0, 90.0, hi_open=True)] = 0.0  # LiDAR beam spacing for the footprint; 0: from the metadata or the cloud's rows
    column_spacing_deg: Annotated[float, Range(0.0, 360.0, hi_open=True)] = 0.0  # LiDAR column spacing; 0: 360 / columns
    depth_tolerance_m: NonNegative = 0.05  # a point is visible if its depth <= nearest depth in its cell * (1 + ratio) + this
    depth_tolerance_ratio: NonNegative = 0.03
    fusion_method: FusionMethod = "inverse_variance"  # inverse_variance, best_view or mean
    reference_range_m: Positive = 1.0  # range at which one head-on view has weight 1 (inverse-variance and best view)
    max_incidence_deg: Annotated[float, Range(0.0, 90.0, lo_open=True)] = 80.0  # views more grazing than this (camera ray to surface normal) are not used
    max_time_gap_ms: NonNegative = 50.0  # camera mid-exposure to LiDAR frame reference time, for pairing them
    camera_offset_ms: float = 0.0  # known constant camera clock offset, added to camera stamps before pairing
    kitti_pose_time: KittiPoseTime = "end"  # KITTI pose files (no stamps): pose of each LiDAR frame's start, middle or end
    uncolored_gray: Annotated[int, Range(0, 255)] = 128  # grey level written for voxels no camera frame coloured (view_count 0)
    merge_rows: Count = 1_000_000  # pending observations merged into the voxel map in batches of this size
    kiss_voxel_size_m: NonNegative = 0.0  # kiss-icp voxel; 0: kiss-icp's own default (max range / 100)
    kiss_max_range_m: Positive = 35.0
    kiss_min_range_m: NonNegative = 0.5
    kiss_deskew: bool = True
    kiss_refine_passes: NonNegativeInt = 2  # extra kiss-icp passes over frames deskewed with the previous pass's trajectory
    kiss_max_points_per_voxel: Count = 20
    kiss_threads: NonNegativeInt = 0  # 0: all cores

    _rules = (_below("min_range_m", "max_range_m"), _below("kiss_min_range_m", "kiss_max_range_m"))


@dataclass(frozen=True)
class LiveConfig(_Section):
    """`limrsf live`: the map meshed, highlighted and served while scanning (fusion, mesh and serve sections apply)."""

    update_period_s: Positive = 2.0  # a new mesh this often at most (one at a time: a slower mesh delays the next)
    # Poisson's finest cell for the versions made while scanning (0: mesh.fast_cell_m). The headset's 10,000
    # vertices are ~10 cm triangles over a room, so a finer grid is not seen there. 0.15 m is octree depth 6 in a
    # 7 m room: 0.45 s against depth 7's 1.2 s, at the same blind-spot F1 against the truth on the tuning walks
    # (seeds 101 and 0, docs/benchmarks.md). The last version (at the stop) uses the mesh section's.
    fast_cell_m: NonNegative = 0.15
    # The mesher's time a version may take (0: no limit). The versions' octree depth is the cell's at most; a version
    # whose mesher time exceeded this makes the next one a level coarser (down to `coarsest_cell_m`), and one whose
    # Poisson time, x LEVEL_COST for a level finer, would still have fit makes the next one finer. A frame waits up
    # to a period for its version, then for the version: at the 2 s period, p95 under 3 s needs versions under
    # about 0.8 s with their delivery (docs/benchmarks.md).
    version_budget_s: NonNegative = 0.7
    # ... but no coarser than this cell: depth 5 in a 7 m room, 6 in the 12 x 10 m lab (its map spans 15 m: 0.25 m
    # was still depth 7 there)
    coarsest_cell_m: Positive = 0.3
    # ... and their voxel filter (0: mesh.fast_voxel_size_m), with the support rule's tolerance at least this, as
    # the distance to the filtered points is measured: 0.08 m takes 2.5x fewer points through outlier removal and
    # the rules, at 0.00-0.02 less F1 on the tuning walks.
    fast_voxel_m: NonNegative = 0.08
    # ... and their outlier removal's neighbours (0: none). The voxel map's averaging and the prune step leave it
    # little: without it the versions scored +0.008 F1 against the truth on three held-out walks (-0.013 to +0.035)
    # in 10-23 % less time (10 neighbours before, the paper's 20 before that).
    outlier_k: NonNegativeInt = 0
    # The versions made while scanning take the map's normals (each return's, from its frame's organised grid,
    # facing its sensor) instead of estimating and orienting them anew: a third of a version's time.
    map_normals: bool = True
    # Re-mesh only the map's columns with new surface, re-label those rescanned (mesh.blocks). Off: in the rooms
    # measured (6 x 5 m, 12 x 10 m) a 360-degree LiDAR brings new surface to most columns at every update, and
    # by columns took 1.03-1.17 x the whole map's time (docs/benchmarks.md); for spaces it cannot see at once.
    incremental: bool = False
    block_m: Positive = 2.5  # ... the columns' side, metres
    mesher_threads: NonNegativeInt = 1  # the mesher process's OpenMP and Poisson threads (0: all cores); 1 leaves a core to the frames
    queue_frames: Count = 30  # LiDAR frames waiting to be mapped (3 s at 10 Hz); a frame beyond is dropped, counted
    # While a version is made, the loop waits for it instead of mapping, as long as it can work off the frames queued
    # meanwhile within half a period and a quarter of the queue has not filled: mapping beside it slowed the mesher
    # on 2 cores (they share the memory bandwidth); the frames are mapped after, before the next version.
    yield_to_mesher: bool = True
    blind_regions: NonNegativeInt = 3  # largest connected blind regions on the status line and the topic
    blind_regions_topic: RosName = "/limrsf/blind_regions"  # std_msgs/String, JSON list of regions
    min_region_m2: NonNegative = 0.05  # blind regions smaller than this are not reported
    status_interval_s: Positive = 1.0  # status line refresh
    # A second kiss-icp deskewing each frame by the first's poses (fusion.odometry.GuardedOdometry): 5.1 -> 4.3 cm of
    # trajectory error on the synthetic walk, at twice the odometry's time. Off: plain kiss-icp, as the issue has it
    # (31-36 ms a frame against 50-66 refined, docs/benchmarks.md); `refine_at_end` refines once after a replay.
    refine_odometry: bool = False
    # kiss-icp's voxel while scanning; 0: from the scene, the first frame's 90th-percentile range / 15, not finer
    # than the fusion section's nor coarser than 3x it (limrsf.live.loop.scanning_fusion). kiss-icp's time grows
    # with the surface in view: the 12 x 10 m lab gets 0.41 m (at 0.45 m, 36 ms of a core a frame against 68 at the
    # fusion's 0.35 m, which had the loop take the mesher's core); the small room keeps 0.35 m (a coarser one there
    # moved the last mesh's blind set away from the batch's). The refinement at the end is at the fusion's voxel.
    kiss_voxel_m: NonNegative = 0.0
    # At the end of a replay, the frames registered once more deskewed by the loop's poses (the batch's refinement
    # pass) and the map made again, for the last version and the outputs (LiveLoop._refine_at_end).
    refine_at_end: bool = True
    # Observations merged into the voxel map in batches of this size (fusion.merge_rows is the batch's, 1,000,000 = a
    # whole period of frames): a version's snapshot merges what is still pending in the loop's thread, 0.3-0.4 s
    # at the batch's size; about 3 frames at this one, the rest merged in the background as they come.
    merge_rows: Count = 100_000
    # A pose step faster than a carried rig moves is odometry losing track: warned, kiss-icp restarted, frame unmapped
    max_speed_m_s: Positive = 3.0  # a brisk walk is 1.5 m/s
    max_turn_deg_s: Positive = 360.0  # a fast pan of a handheld rig is about 180 deg/s
    silent_after_s: Positive = 2.0  # no LiDAR frame for this long: the status line says so, the last mesh stays served
    # Live sensors (--lidar, --camera)
    lidar_gone_s: Positive = 60.0  # no LiDAR packet for this long: the sensor is gone, the loop stops and writes
    camera_frames_kept: Count = 60  # newest camera frames held to pair LiDAR frames with (2 s at 30 Hz)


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
    record: RecordConfig = field(default_factory=RecordConfig)
    live: LiveConfig = field(default_factory=LiveConfig)


@functools.cache
def _section_names() -> dict[type, str]:
    """The section name (`fusion`) of each section class (FusionConfig)."""
    return {f.default_factory: f.name for f in dataclasses.fields(Config)}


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
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: cannot read {value!r} as {getattr(tp, '__name__', tp)}") from exc
    raise TypeError(f"unsupported config type {tp}")


def apply_overrides(cfg: Config, values: dict[str, dict[str, Any]], source: str) -> Config:
    """Return `cfg` with `values[section][key]` replaced; unknown names and bad values raise ConfigError citing
    `source`."""
    return _apply_layers(cfg, [(values, source)])


def _apply_layers(cfg: Config, layers: list[tuple[dict[str, Any], str]]) -> Config:
    """`cfg` with each layer's `{section: {key: value}}` applied in turn (a later layer wins); `source` names the
    layer in errors. A changed section is made, and so checked, once after all layers: keys checked together
    (lidar.columns and lidar.rate_hz) may come from different layers."""
    sections = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    changes: dict[str, dict[str, Any]] = {}
    origin: dict[tuple[str, str], str] = {}
    for values, source in layers:
        for sec_name, sec_values in values.items():
            if sec_name not in sections:
                raise ConfigError(f"{source}: unknown config section '{sec_name}' (known: {', '.join(sections)})")
            if not isinstance(sec_values, dict):
                raise ConfigError(f"{source}: section '{sec_name}' must be a mapping of keys to values")
            specs = _field_specs(type(sections[sec_name]))
            for key, val in sec_values.items():
                if key not in specs:
                    near = difflib.get_close_matches(str(key), specs, 1)
                    raise ConfigError(f"{source}: unknown key '{sec_name}.{key}'" + (f" (did you mean {near[0]}?)" if near else ""))
                changes.setdefault(sec_name, {})[key] = _coerce(val, specs[key][0], f"{source}: {sec_name}.{key}")
                origin[sec_name, key] = source
    for sec_name, sec_changes in changes.items():
        try:
            sections[sec_name] = dataclasses.replace(sections[sec_name], **sec_changes)
        except InvalidValue as exc:
            sources = dict.fromkeys(origin[sec_name, k] for k in exc.keys if (sec_name, k) in origin)
            raise ConfigError(f"{' and '.join(sources) or 'config'}: {exc.message}") from exc
    return Config(**sections)


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults, then the YAML/TOML file at `path` (if any), then `section.key=value` overrides; every value checked."""
    layers: list[tuple[dict[str, Any], str]] = []
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError("no such config file", p)
        text = p.read_text(encoding="utf-8")
        try:
            data = tomllib.loads(text) if p.suffix.lower() == ".toml" else yaml.safe_load(text)
        except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
            raise ConfigError(f"not valid {'TOML' if p.suffix.lower() == '.toml' else 'YAML'}: {str(exc).splitlines()[0]}", p) from exc
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError("config file must hold a mapping of sections", p)
        # A provenance file (limrsf.provenance) is a config file with a [provenance] table on top: what made an output.
        data = {k: v for k, v in data.items() if k != PROVENANCE_SECTION}
        layers.append((data, str(p)))
    sets: dict[str, dict[str, str]] = {}
    for item in overrides or []:
        name, sep, val = item.partition("=")
        sec, dot, key = name.strip().partition(".")
        if not sep or not dot:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        sets.setdefault(sec, {})[key] = val.strip()
    layers.append((sets, "--set"))
    return _apply_layers(Config(), layers)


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
                lines.append(f"{k} = {json.dumps(v)}")  # a TOML basic string: quotes and backslashes escaped
            elif isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            elif isinstance(v, list):
                lines.append(f"{k} = [{', '.join(repr(x) for x in v)}]")
            else:
                lines.append(f"{k} = {v!r}")
        lines.append("")
    return "\n".join(lines)

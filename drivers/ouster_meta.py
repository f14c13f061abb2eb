"""Ouster sensor metadata: read both JSON layouts, write the current one, and simulated sensors (OS0-32, OS0-128,
OS1-64 and a 16-beam LiDAR in the same form).

Angles in the metadata are degrees (as Ouster writes them); the numpy properties give radians. Transforms are
4x4 row-major with translations in millimetres, as in the sensor's JSON. Parsing uses only `json`, so the
ouster-sdk is not needed to read or write metadata.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from limrsf.drivers.ouster_profiles import HEADER_FORMATS, PIXEL_FORMATS
from limrsf.errors import PcapError, require_file
from limrsf.fileio import write_text

Matrix4 = tuple[tuple[float, float, float, float], ...]

PROFILES = tuple(PIXEL_FORMATS)  # every lidar UDP profile of ouster-sdk 1.0.1 that carries lidar data
HEADER_TYPES = tuple(HEADER_FORMATS)  # STANDARD, FUSA
LIDAR_MODES = ("512x10", "512x20", "1024x10", "1024x20", "2048x10", "4096x5")
_IDENTITY: Matrix4 = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
_INTRINSICS_FILE = "os0-32-u1-intrinsics.json"


@dataclass(frozen=True)
class OusterMeta:
    """What limrsf needs of an Ouster sensor's metadata (hashable, so it can key caches).

    beam_altitude_deg / beam_azimuth_deg: per beam, degrees. pixel_shift_by_row: destagger shift per beam, in
    columns. Transforms: 4x4, mm. beam_to_lidar_transform is None when the file has none (FW < 2.4); the
    geometry then uses lidar_origin_to_beam_origin_mm, exactly as the SDK does.
    """

    prod_line: str
    serial: str
    init_id: int
    lidar_mode: str
    columns: int
    rate_hz: int
    pixels_per_column: int
    columns_per_packet: int
    udp_profile_lidar: str
    beam_altitude_deg: tuple[float, ...]
    beam_azimuth_deg: tuple[float, ...]
    pixel_shift_by_row: tuple[int, ...]
    lidar_origin_to_beam_origin_mm: float
    beam_to_lidar_transform: Matrix4 | None
    lidar_to_sensor_transform: Matrix4
    imu_to_sensor_transform: Matrix4
    column_window: tuple[int, int]
    udp_port_lidar: int
    udp_port_imu: int
    firmware: str
    header_type: str = "STANDARD"
    udp_profile_imu: str = "LEGACY"
    prod_pn: str = ""
    build_date: str = ""
    image_rev: str = ""
    status: str = "RUNNING"

    # ---- numpy views -------------------------------------------------------------------------------------
    @property
    def altitude_rad(self) -> np.ndarray:
        """(H,) beam elevation angles, radians."""
        return np.radians(np.asarray(self.beam_altitude_deg, dtype=np.float64))

    @property
    def azimuth_rad(self) -> np.ndarray:
        """(H,) beam azimuth offsets, radians (the sign as in the metadata)."""
        return np.radians(np.asarray(self.beam_azimuth_deg, dtype=np.float64))

    @property
    def pixel_shift(self) -> np.ndarray:
        """(H,) int64 destagger shifts, columns."""
        return np.asarray(self.pixel_shift_by_row, dtype=np.int64)

    @property
    def beam_to_lidar(self) -> np.ndarray:
        """4x4 beam-to-lidar transform, mm; synthesised from lidar_origin_to_beam_origin_mm when absent."""
        if self.beam_to_lidar_transform is not None:
            return np.asarray(self.beam_to_lidar_transform, dtype=np.float64)
        m = np.eye(4)
        m[0, 3] = self.lidar_origin_to_beam_origin_mm
        return m

    @property
    def lidar_to_sensor(self) -> np.ndarray:
        """4x4 lidar-to-sensor transform, mm."""
        return np.asarray(self.lidar_to_sensor_transform, dtype=np.float64)

    @property
    def imu_to_sensor(self) -> np.ndarray:
        """4x4 imu-to-sensor transform, mm."""
        return np.asarray(self.imu_to_sensor_transform, dtype=np.float64)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of a frame's images."""
        return (self.pixels_per_column, self.columns)

    @property
    def packets_per_frame(self) -> int:
        """Lidar packets a full revolution is sent in (all columns, ignoring the column window)."""
        return self.columns // self.columns_per_packet

    @property
    def window_columns(self) -> np.ndarray:
        """(W,) bool: columns inside column_window (the window may wrap around column 0)."""
        a, b = self.column_window
        v = np.arange(self.columns)
        return (v >= a) & (v <= b) if a <= b else (v >= a) | (v <= b)


# ---- reading ---------------------------------------------------------------------------------------------

def _need(d: dict[str, Any], key: str, where: str, path: Path) -> Any:
    if key not in d:
        raise PcapError(f"Ouster metadata lacks '{where}{key}'", path)
    return d[key]


def _numbers(v: Any, key: str, path: Path, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise PcapError(f"Ouster metadata '{key}' must be a list of numbers", path)
    if n is not None and len(v) != n:
        raise PcapError(f"Ouster metadata '{key}' has {len(v)} values, expected {n}", path)
    return tuple(float(x) for x in v)


def _matrix(v: Any, key: str, path: Path) -> Matrix4:
    if isinstance(v, list) and len(v) == 4 and all(isinstance(r, list) for r in v):
        v = [x for r in v for x in r]
    flat = _numbers(v, key, path, 16)
    return tuple(tuple(flat[4 * i: 4 * i + 4]) for i in range(4))  # type: ignore[return-value]


def _int(v: Any, key: str, path: Path) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v:
        raise PcapError(f"Ouster metadata '{key}' must be an integer", path)
    return int(v)


def _parse_mode(mode: Any, path: Path) -> tuple[int, int]:
    try:
        w, r = str(mode).split("x")
        return int(w), int(r)
    except ValueError as exc:
        raise PcapError(f"Ouster metadata 'lidar_mode' {mode!r} is not of the form COLUMNSxRATE", path) from exc


def _default_shift(h: int, w: int) -> list[int]:
    """The SDK's pixel shifts for legacy metadata without data_format (OS-1 design values)."""
    return [(18, 12, 6, 0)[i % 4] * w // 1024 for i in range(h)]


def _from_dict(d: dict[str, Any], path: Path) -> OusterMeta:
    nested = "beam_intrinsics" in d
    if nested:
        beam = d["beam_intrinsics"]
        fmt = _need(d, "lidar_data_format", "", path)
        cfg = d.get("config_params", {})
        info = _need(d, "sensor_info", "", path)
        lidar_intr = _need(d, "lidar_intrinsics", "", path)
        imu_intr = d.get("imu_intrinsics", {})
        if not all(isinstance(x, dict) for x in (beam, fmt, cfg, info, lidar_intr, imu_intr)):
            raise PcapError("Ouster metadata sections must be JSON objects", path)
        alt_v = _need(beam, "beam_altitude_angles", "beam_intrinsics.", path)
        az_v = _need(beam, "beam_azimuth_angles", "beam_intrinsics.", path)
        n_v = _need(beam, "lidar_origin_to_beam_origin_mm", "beam_intrinsics.", path)
        b2l_v = beam.get("beam_to_lidar_transform")
        l2s_v = _need(lidar_intr, "lidar_to_sensor_transform", "lidar_intrinsics.", path)
        i2s_v = imu_intr.get("imu_to_sensor_transform")
        mode = cfg.get("lidar_mode")
        ports = (cfg.get("udp_port_lidar", 7502), cfg.get("udp_port_imu", 7503))
        top = info
    else:
        if "beam_altitude_angles" not in d:
            raise PcapError("not Ouster sensor metadata: lacks 'beam_altitude_angles'", path)
        fmt = d.get("data_format")
        if fmt is not None and not isinstance(fmt, dict):
            raise PcapError("Ouster metadata 'data_format' must be a JSON object", path)
        alt_v = d["beam_altitude_angles"]
        az_v = _need(d, "beam_azimuth_angles", "", path)
        n_v = _need(d, "lidar_origin_to_beam_origin_mm", "", path)
        b2l_v = d.get("beam_to_lidar_transform")
        l2s_v = d.get("lidar_to_sensor_transform", [c for r in _IDENTITY for c in r])
        i2s_v = d.get("imu_to_sensor_transform")
        mode = d.get("lidar_mode")
        ports = (d.get("udp_port_lidar", 7502), d.get("udp_port_imu", 7503))
        top = d

    alt = _numbers(alt_v, "beam_altitude_angles", path)
    h = len(alt)
    if h == 0:
        raise PcapError("Ouster metadata 'beam_altitude_angles' is empty", path)
    az = _numbers(az_v, "beam_azimuth_angles", path, h)
    if isinstance(n_v, bool) or not isinstance(n_v, (int, float)):
        raise PcapError("Ouster metadata 'lidar_origin_to_beam_origin_mm' must be a number", path)

    fmt = fmt or {}
    if mode is None:
        if "columns_per_frame" not in fmt or "fps" not in fmt:
            raise PcapError("Ouster metadata lacks 'lidar_mode'", path)
        mode = f"{_int(fmt['columns_per_frame'], 'columns_per_frame', path)}x{_int(fmt['fps'], 'fps', path)}"
    w, rate = _parse_mode(mode, path)
    if "columns_per_frame" in fmt and _int(fmt["columns_per_frame"], "columns_per_frame", path) != w:
        raise PcapError(f"Ouster metadata 'columns_per_frame' {fmt['columns_per_frame']} contradicts "
                          f"lidar_mode {mode}", path)
    pix = _int(fmt.get("pixels_per_column", h), "pixels_per_column", path)
    if pix != h:
        raise PcapError(f"Ouster metadata 'pixels_per_column' is {pix} but there are {h} beam angles", path)
    cpp = _int(fmt.get("columns_per_packet", 16), "columns_per_packet", path)
    if cpp <= 0 or w % cpp:
        raise PcapError(f"Ouster metadata 'columns_per_packet' {cpp} does not divide {w} columns", path)
    shift = fmt.get("pixel_shift_by_row", _default_shift(h, w))
    shift_t = tuple(int(s) for s in _numbers(shift, "pixel_shift_by_row", path, h))
    window_v = fmt.get("column_window", [0, w - 1])
    window = tuple(int(x) for x in _numbers(window_v, "column_window", path, 2))
    if not all(0 <= x < w for x in window):
        raise PcapError(f"Ouster metadata 'column_window' {list(window)} is outside 0..{w - 1}", path)

    def s(key: str, default: str = "") -> str:
        v = top.get(key, default)
        return default if v is None else str(v)

    init_v = top.get("initialization_id", 0)
    return OusterMeta(
        prod_line=s("prod_line"),
        serial=s("prod_sn", "0"),
        init_id=_int(init_v, "initialization_id", path),
        lidar_mode=str(mode),
        columns=w,
        rate_hz=rate,
        pixels_per_column=h,
        columns_per_packet=cpp,
        udp_profile_lidar=str(fmt.get("udp_profile_lidar", "LEGACY")),
        beam_altitude_deg=alt,
        beam_azimuth_deg=az,
        pixel_shift_by_row=shift_t,
        lidar_origin_to_beam_origin_mm=float(n_v),
        beam_to_lidar_transform=None if b2l_v is None else _matrix(b2l_v, "beam_to_lidar_transform", path),
        lidar_to_sensor_transform=_matrix(l2s_v, "lidar_to_sensor_transform", path),
        imu_to_sensor_transform=_IDENTITY if i2s_v is None else _matrix(i2s_v, "imu_to_sensor_transform", path),
        column_window=(window[0], window[1]),
        udp_port_lidar=_int(ports[0] or 0, "udp_port_lidar", path),
        udp_port_imu=_int(ports[1] or 0, "udp_port_imu", path),
        firmware=s("build_rev"),
        header_type=str(fmt.get("header_type", "STANDARD")),
        udp_profile_imu=str(fmt.get("udp_profile_imu", "LEGACY")),
        prod_pn=s("prod_pn"),
        build_date=s("build_date"),
        image_rev=s("image_rev"),
        status=s("status"),
    )


def parse_meta(text: str, path: str | Path = "<metadata>") -> OusterMeta:
    """Parse metadata JSON text (nested 1.0 layout or legacy flat layout); errors name `path`."""
    p = Path(path)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PcapError(f"not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})", p) from exc
    if not isinstance(d, dict):
        raise PcapError("not Ouster sensor metadata: the JSON is not an object", p)
    return _from_dict(d, p)


def load_meta(path: str | Path) -> OusterMeta:
    """Read an Ouster metadata JSON file (either layout) without the SDK."""
    p = require_file(path, "metadata file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PcapError("not Ouster sensor metadata: not a UTF-8 text file", p) from exc
    return parse_meta(text, p)


# ---- writing ---------------------------------------------------------------------------------------------

def _flat(m: Matrix4) -> list[float]:
    return [float(x) for row in m for x in row]


def meta_to_json(meta: OusterMeta) -> str:
    """The current nested layout (as ouster-sdk 1.0 `SensorInfo.to_json_string()` writes it), indented."""
    beam: dict[str, Any] = {
        "beam_altitude_angles": list(meta.beam_altitude_deg),
        "beam_azimuth_angles": list(meta.beam_azimuth_deg),
    }
    if meta.beam_to_lidar_transform is not None:
        beam["beam_to_lidar_transform"] = _flat(meta.beam_to_lidar_transform)
    beam["lidar_origin_to_beam_origin_mm"] = meta.lidar_origin_to_beam_origin_mm
    d = {
        "beam_intrinsics": beam,
        "calibration_status": {},
        "config_params": {
            "lidar_mode": meta.lidar_mode,
            "udp_port_imu": meta.udp_port_imu,
            "udp_port_lidar": meta.udp_port_lidar,
            "udp_profile_lidar": meta.udp_profile_lidar,
        },
        "imu_data_format": {"imu_measurements_per_packet": 0, "imu_packets_per_frame": 0},
        "imu_intrinsics": {"imu_to_sensor_transform": _flat(meta.imu_to_sensor_transform)},
        "lidar_data_format": {
            "column_window": list(meta.column_window),
            "columns_per_frame": meta.columns,
            "columns_per_packet": meta.columns_per_packet,
            "fps": meta.rate_hz,
            "header_type": meta.header_type,
            "pixel_shift_by_row": list(meta.pixel_shift_by_row),
            "pixels_per_column": meta.pixels_per_column,
            "udp_profile_imu": meta.udp_profile_imu,
            "udp_profile_lidar": meta.udp_profile_lidar,
        },
        "lidar_intrinsics": {"lidar_to_sensor_transform": _flat(meta.lidar_to_sensor_transform)},
        "ouster-sdk": {"client_version": "limrsf", "extrinsic": _flat(_IDENTITY), "output_source": "limrsf"},
        "sensor_info": {
            "build_date": meta.build_date,
            "build_rev": meta.firmware,
            "image_rev": meta.image_rev,
            "initialization_id": meta.init_id,
            "prod_line": meta.prod_line,
            "prod_pn": meta.prod_pn,
            "prod_sn": meta.serial,
            "status": meta.status,
        },
        "user_data": "",
    }
    return json.dumps(d, indent=2) + "\n"


def write_meta(path: str | Path, meta: OusterMeta) -> None:
    """Write `meta` atomically in the current nested layout."""
    write_text(path, meta_to_json(meta))


# ---- a simulated OS0-32 ------------------------------------------------------------------------------------

LIDAR_MODELS = ("os0-32", "os0-128", "os1-64", "vlp16")  # what the simulator can be: limrsf sim room --lidar
_MODEL_FILES = {"os0-32": _INTRINSICS_FILE, "os0-128": "os0-128-u1-intrinsics.json",
                "os1-64": "os1-64-design-intrinsics.json"}
_MODEL_NAMES = {"os0-32": "OS0-32", "os0-128": "OS0-128", "os1-64": "OS1-64"}
_MODEL_PN = {"os0-32": "840-103574-06", "os0-128": "840-103574-06", "os1-64": "840-102145-B"}
# A 16-beam spinning LiDAR as Velodyne's VLP-16 manual gives it: beams 2 degrees apart from -15 to +15, no
# azimuth offsets, the beams fanning out from the rotation axis, 0.2 degree columns at 10 Hz (24 per packet).
VLP16_ALTITUDES_DEG = tuple(float(a) for a in range(15, -16, -2))  # top beam first, as the frame's rows
VLP16_COLUMNS, VLP16_COLUMNS_PER_PACKET = 1800, 24


def model_intrinsics(model: str = "os0-32") -> dict[str, Any]:
    """The beam intrinsics of an Ouster `model` shipped as package data: the real OS-0-32-U1's and OS-0-128-U1's
    (Ouster SDK test data) and the OS-1-64's design values (Ouster SDK sources), all BSD-3."""
    res = resources.files("limrsf.drivers").joinpath("data", _MODEL_FILES[model])
    return json.loads(res.read_text(encoding="utf-8"))


def os0_32_intrinsics() -> dict[str, Any]:
    """The real OS-0-32-U1's beam intrinsics shipped as package data (BSD-3 Ouster SDK test data)."""
    return model_intrinsics("os0-32")


def os0_32_meta(columns: int = 1024, rate_hz: int = 10, udp_profile: str = "RNG19_RFL8_SIG16_NIR16",
                serial: str = "992100000001", init_id: int = 5292254) -> OusterMeta:
    """A simulated OS0-32 with the real unit's beam intrinsics; pixel shifts scaled from 1024 columns."""
    return simulated_meta("os0-32", columns, rate_hz, udp_profile, serial, init_id)


def simulated_meta(model: str = "os0-32", columns: int = 1024, rate_hz: int = 10,
                   udp_profile: str = "RNG19_RFL8_SIG16_NIR16", serial: str = "992100000001",
                   init_id: int = 5292254) -> OusterMeta:
    """The metadata of a simulated sensor of `model` (LIDAR_MODELS): an Ouster's beam intrinsics from its
    package data, pixel shifts scaled from 1024 columns; "vlp16" a 16-beam LiDAR's beam geometry in the same
    form (its clouds are written as PCD views, not as an Ouster pcap: `columns` and `rate_hz` are its own)."""
    if model not in LIDAR_MODELS:
        raise PcapError(f"no simulated LiDAR {model!r} (one of {', '.join(LIDAR_MODELS)})")
    if model == "vlp16":
        return _vlp16_meta(serial)
    mode = f"{columns}x{rate_hz}"
    if mode not in LIDAR_MODES:
        raise PcapError(f"lidar mode {mode} is not an Ouster mode (one of {', '.join(LIDAR_MODES)})")
    if udp_profile not in PROFILES:
        raise PcapError(f"udp profile {udp_profile} is not one of {', '.join(PROFILES)}")
    if not 0 <= init_id < 1 << 24:
        raise PcapError(f"init_id {init_id} does not fit the packets' 24 bits")
    if not serial.isdigit() or int(serial) >= 1 << 40:
        raise PcapError(f"serial {serial!r} must be digits fitting the packets' 40 bits")
    src = model_intrinsics(model)
    shift = np.floor(np.asarray(src["pixel_shift_by_row"], np.float64) * columns / src["columns_per_frame"] + 0.5)
    p = Path(_MODEL_FILES[model])
    return OusterMeta(
        prod_line=src["prod_line"],
        serial=serial,
        init_id=int(init_id),
        lidar_mode=mode,
        columns=columns,
        rate_hz=rate_hz,
        pixels_per_column=len(src["beam_altitude_angles"]),
        columns_per_packet=16,
        udp_profile_lidar=udp_profile,
        beam_altitude_deg=tuple(float(x) for x in src["beam_altitude_angles"]),
        beam_azimuth_deg=tuple(float(x) for x in src["beam_azimuth_angles"]),
        pixel_shift_by_row=tuple(int(x) for x in shift),
        lidar_origin_to_beam_origin_mm=float(src["lidar_origin_to_beam_origin_mm"]),
        beam_to_lidar_transform=(_matrix(src["beam_to_lidar_transform"], "beam_to_lidar_transform", p)
                                 if "beam_to_lidar_transform" in src else None),
        lidar_to_sensor_transform=_matrix(src["lidar_to_sensor_transform"], "lidar_to_sensor_transform", p),
        imu_to_sensor_transform=_matrix(src["imu_to_sensor_transform"], "imu_to_sensor_transform", p),
        column_window=(0, columns - 1),
        udp_port_lidar=7502,
        udp_port_imu=7503,
        firmware="v3.1.0",
        prod_pn=_MODEL_PN[model],
        image_rev=f"limrsf simulated {_MODEL_NAMES[model]}",
    )


def _vlp16_meta(serial: str) -> OusterMeta:
    h = len(VLP16_ALTITUDES_DEG)
    return OusterMeta(
        prod_line="VLP-16 (simulated)", serial=serial, init_id=0, lidar_mode=f"{VLP16_COLUMNS}x10",
        columns=VLP16_COLUMNS, rate_hz=10, pixels_per_column=h, columns_per_packet=VLP16_COLUMNS_PER_PACKET,
        udp_profile_lidar="LEGACY", beam_altitude_deg=VLP16_ALTITUDES_DEG, beam_azimuth_deg=(0.0,) * h,
        pixel_shift_by_row=(0,) * h, lidar_origin_to_beam_origin_mm=0.0, beam_to_lidar_transform=None,
        lidar_to_sensor_transform=_IDENTITY, imu_to_sensor_transform=_IDENTITY, column_window=(0, VLP16_COLUMNS - 1),
        udp_port_lidar=2368, udp_port_imu=8308, firmware="", image_rev="limrsf simulated 16-beam LiDAR")


def with_profile(meta: OusterMeta, udp_profile: str) -> OusterMeta:
    """A copy of `meta` with another lidar UDP profile."""
    return replace(meta, udp_profile_lidar=udp_profile)

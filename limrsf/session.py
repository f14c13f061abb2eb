"""The session folder: what a recording (or a simulation) leaves on disk, and its `session.yaml` index.

Layout (design.md): `session.yaml`, `lidar.pcap` + `lidar.json`, `camera/NNNNNN.png` + `camera/frames.csv`;
calibration captures under `calib/`; synthetic sessions add ground truth under `gt/`.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from limrsf.errors import LimrsfError, require_dir
from limrsf.fileio import atomic_path, read_yaml, write_yaml
from limrsf.frames import CameraFrame

SESSION_FORMAT = "limrsf-session/1"
FRAMES_CSV_FIELDS = ("index", "device_stamp_ns", "host_stamp_ns", "exposure_us", "gain_db")


@dataclass(frozen=True)
class CameraRecord:
    """One row of `frames.csv`: the image file and its stamps (int64 ns)."""

    index: int
    path: Path
    device_stamp_ns: int
    host_stamp_ns: int
    exposure_us: float
    gain_db: float


@dataclass(frozen=True)
class Session:
    root: Path
    info: dict[str, Any]

    def path(self, rel: str) -> Path:
        return self.root / rel

    @property
    def lidar_pcap(self) -> Path:
        return self.path(self.info["lidar"]["pcap"])

    @property
    def lidar_meta(self) -> Path:
        return self.path(self.info["lidar"]["meta"])

    @property
    def camera_dir(self) -> Path:
        return self.path(self.info["camera"]["folder"])

    @property
    def ground_truth(self) -> dict[str, Path]:
        return {k: self.path(v) for k, v in (self.info.get("ground_truth") or {}).items()}

    def camera_records(self) -> list[CameraRecord]:
        return read_frames_csv(self.camera_dir / "frames.csv")


def write_session_yaml(root: str | Path, info: dict[str, Any]) -> None:
    """Write `session.yaml` last, so a folder with one is complete."""
    write_yaml(Path(root) / "session.yaml", {"format": SESSION_FORMAT, **info})


def open_session(root: str | Path) -> Session:
    """Open a session folder; a folder without a valid `session.yaml` raises LimrsfError naming it."""
    r = require_dir(root, "session folder")
    index = r / "session.yaml"
    if not index.is_file():
        raise LimrsfError("not a session folder: no session.yaml", r)
    info = read_yaml(index)
    if not isinstance(info, dict) or info.get("format") != SESSION_FORMAT:
        raise LimrsfError(f"session.yaml: expected format '{SESSION_FORMAT}'", r)
    for key in ("lidar", "camera"):
        if key not in info:
            raise LimrsfError(f"session.yaml lacks the '{key}' section", r)
    return Session(r, info)


def write_frames_csv(path: str | Path, records: list[dict[str, Any]], extra_fields: tuple[str, ...] = ()) -> None:
    """Write `frames.csv` (index, device_stamp_ns, host_stamp_ns, exposure_us, gain_db, ...) atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(FRAMES_CSV_FIELDS) + list(extra_fields))
        w.writeheader()
        for rec in records:
            w.writerow(rec)


def read_frames_csv(path: str | Path) -> list[CameraRecord]:
    """Read `frames.csv`; images are `NNNNNN.png` beside it, named by index."""
    p = Path(path)
    if not p.is_file():
        raise LimrsfError("no such frames.csv", p)
    out = []
    with open(p, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [f for f in FRAMES_CSV_FIELDS if f not in (reader.fieldnames or [])]
        if missing:
            raise LimrsfError(f"frames.csv lacks columns {', '.join(missing)}", p)
        for n, row in enumerate(reader, start=2):
            try:
                idx = int(row["index"])
                out.append(
                    CameraRecord(
                        idx, p.parent / image_name(idx), int(row["device_stamp_ns"]), int(row["host_stamp_ns"]),
                        float(row["exposure_us"]), float(row["gain_db"]),
                    )
                )
            except (TypeError, ValueError):
                raise LimrsfError(f"line {n}: malformed row", p) from None
    return out


def image_name(index: int) -> str:
    return f"{index:06d}.png"


def write_image(path: str | Path, rgb: np.ndarray, compression: int = 1) -> None:
    """Write an RGB uint8 image as PNG atomically (fast compression: these are large, textured images)."""
    params = [cv2.IMWRITE_PNG_COMPRESSION, compression, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise LimrsfError("could not encode PNG", path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as RGB uint8; unreadable files raise LimrsfError naming the file."""
    p = Path(path)
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise LimrsfError("no such image" if not p.exists() else "not a readable image", p)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def camera_frames(records: list[CameraRecord]) -> Iterator[CameraFrame]:
    """Load the images of `records` one at a time."""
    for r in records:
        yield CameraFrame(r.index, read_image(r.path), r.device_stamp_ns, r.host_stamp_ns, r.exposure_us, r.gain_db)

"""PCL's PCD point-cloud files, read and written with pypcd4 (a maintained reader of all three encodings).

PCD (pointclouds.org, "The PCD (Point Cloud Data) file format"): a text header (VERSION, FIELDS, SIZE, TYPE,
COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS, DATA) then the body as `ascii` (one point a line), `binary` (packed
records, array of structures) or `binary_compressed` (uint32 compressed size, uint32 size, then LZF of the
fields one after another, structure of arrays). HEIGHT > 1 is an organised cloud (rows x columns). Every field is
kept, with its own type: `intensity`, `ring`, `t`, `reflectivity`, ...; fields of COUNT > 1 become `NAME__0000`,
`NAME__0001`, ... and PCL's padding fields `_` get a unique name (pypcd4's convention).

What pypcd4 leaves unchecked is checked here, so that a bad file is one error naming it: the header's numbers
agree (WIDTH x HEIGHT = POINTS), the field types are PCD's, and the body holds every point the header declares
(bytes after it are allowed: some tools pad the file).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limrsf.errors import InputError
from limrsf.fileio import atomic_path

ENCODINGS = ("ascii", "binary", "binary_compressed")
_TYPES = {"F": (4, 8), "U": (1, 2, 4, 8), "I": (1, 2, 4, 8)}  # PCD TYPE -> the SIZEs it comes in
_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


@dataclass(frozen=True)
class PcdCloud:
    """A PCD file's points: a structured array (HEIGHT, WIDTH) for an organised cloud, else (POINTS,)."""

    points: np.ndarray
    encoding: str  # one of ENCODINGS
    fields: tuple[str, ...]  # as the header names them (padding `_` included)

    @property
    def organised(self) -> bool:
        return self.points.ndim == 2


def _header(raw: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    """The header's lines by key, and the byte offset where the body starts; InputError for a malformed one."""
    keys: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in keys:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputError("not a PCD file: the header ends before its DATA line", path)
        try:
            line = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError as exc:
            raise InputError("not a PCD file: the header is not text", path) from exc
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key.upper() not in _HEADER_KEYS:
            raise InputError(f"not a PCD file: unknown header line {line[:40]!r}", path)
        keys[key.upper()] = values
    return keys, pos


def _check_header(h: dict[str, list[str]], path: Path) -> None:
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "POINTS"):
        if key not in h:
            raise InputError(f"PCD header lacks {key}", path)
    n = len(h["FIELDS"])
    for key in ("SIZE", "TYPE", "COUNT"):
        if key in h and len(h[key]) != n:
            raise InputError(f"PCD header has {n} FIELDS but {len(h[key])} {key} values", path)
    for name, t, s in zip(h["FIELDS"], h["TYPE"], h["SIZE"]):
        if t.upper() not in _TYPES or not s.isdigit() or int(s) not in _TYPES[t.upper()]:
            raise InputError(f"PCD field {name!r} has an unknown type {t} of size {s} (PCD knows F 4/8, U and I "
                             "1/2/4/8)", path)
    try:
        width, points = int(h["WIDTH"][0]), int(h["POINTS"][0])
        height = int(h.get("HEIGHT", ["1"])[0])
        counts = [int(c) for c in h.get("COUNT", ["1"] * n)]
    except ValueError as exc:
        raise InputError("PCD header WIDTH, HEIGHT, POINTS and COUNT must be whole numbers", path) from exc
    if width * height != points:
        raise InputError(f"PCD header says WIDTH {width} x HEIGHT {height} but POINTS {points}", path)
    if min(counts) < 1:
        raise InputError("PCD header has a field of COUNT 0", path)
    if h["DATA"][:1] and h["DATA"][0].lower() not in ENCODINGS:
        raise InputError(f"PCD DATA {h['DATA'][0]!r} is not one of {', '.join(ENCODINGS)}", path)


def read_pcd(path: str | Path) -> PcdCloud:
    """Read a PCD file of any encoding, every field kept; InputError naming the file for anything malformed
    (header, an unknown field type, a truncated or corrupt body)."""
    from pypcd4 import PointCloud

    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the point cloud ({exc.strerror})", p) from exc
    h, body_at = _header(raw, p)
    _check_header(h, p)
    encoding = h["DATA"][0].lower()
    width, height, n = int(h["WIDTH"][0]), int(h.get("HEIGHT", ["1"])[0]), int(h["POINTS"][0])
    itemsize = sum(int(s) * int(c) for s, c in zip(h["SIZE"], h.get("COUNT", ["1"] * len(h["SIZE"]))))
    body = len(raw) - body_at
    if encoding == "binary" and body < n * itemsize:
        raise InputError(f"PCD body is truncated: {n} points of {itemsize} bytes need {n * itemsize} bytes, the "
                         f"file holds {body}", p)
    if encoding == "binary_compressed" and n > 0:
        sizes = np.frombuffer(raw[body_at: body_at + 8], "<u4") if body >= 8 else np.zeros(0)
        if len(sizes) < 2 or body < 8 + int(sizes[0]):
            raise InputError("PCD body is truncated: the compressed block is shorter than its header says", p)
        if int(sizes[1]) != n * itemsize:
            raise InputError(f"PCD compressed block unpacks to {int(sizes[1])} bytes, {n} points of {itemsize} "
                             f"bytes are {n * itemsize}", p)
    try:
        cloud = PointCloud.from_fileobj(io.BytesIO(raw))
        a = cloud.pc_data
    except Exception as exc:  # noqa: BLE001 - pypcd4 raises ValueError, RuntimeError, pydantic's errors alike
        raise InputError(f"unreadable PCD body ({encoding}): {' '.join(str(exc).split())[:160]}", p) from exc
    if len(a) != n:
        raise InputError(f"PCD body is truncated: the header says {n} points, the body holds {len(a)}", p)
    a = np.ascontiguousarray(a)
    return PcdCloud(a.reshape(height, width) if height > 1 else a, encoding, tuple(h["FIELDS"]))


def write_pcd(path: str | Path, points: np.ndarray, encoding: str = "binary") -> None:
    """Write a structured array of points (every field a scalar number) as a PCD file, atomically; an (H, W) array
    is written organised."""
    from pypcd4 import Encoding, PointCloud

    a = np.asarray(points)
    names = a.dtype.names or ()
    cols = [a[n].reshape(-1) for n in names]
    cloud = PointCloud.from_points(cols, names, [a.dtype[n] for n in names])
    if a.ndim == 2:
        cloud.metadata = cloud.metadata.derive(width=a.shape[1], height=a.shape[0])
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        cloud.save(fh, Encoding(encoding))
